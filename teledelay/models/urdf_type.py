"""Any serial arm read from a URDF as an arm type (``[master] model = "urdf"``).

The chain's recursions (:mod:`teledelay.models.chain`) behind the arm protocol of
:mod:`teledelay.models.arms`: the model is the :class:`~teledelay.models.chain.ChainModel`
and the columns of its base (identifiable) parameters in the full regressor, a user's
data the chain's workspace. Its kernels are compiled once, cached, and called by every
controller's loop (inlined, the chain's algorithms would be compiled again into each
loop, minutes each). The robot is read with pinocchio (the ``robots`` extra) and kept in
a cache, so that a sweep of many runs reads each robot once.
"""

import functools
import pathlib
from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..extras import install_hint
from ..keys import ScenarioError
from . import chain as chain_kernels
from .arm_type import ArmSetup, ArmType

__all__ = ["Chain", "ChainData", "make_chain_arm", "urdf_arm", "start_joints", "URDF",
           "REACH_SAMPLES"]

REACH_SAMPLES = 40  # hand reference points checked on a URDF arm (inverse kinematics each)

Chain = namedtuple("Chain", ["model", "columns"])
Chain.__doc__ = """A serial chain: its :class:`~teledelay.models.chain.ChainModel` and the
columns (int64) of its base parameters in the full regressor."""

ChainData = namedtuple("ChainData", ["work", "full"])
ChainData.__doc__ = """One user's data of a chain: the chain's workspace
(:func:`~teledelay.models.chain.make_work`; the joint placements that
:func:`~teledelay.models.arms.arm_hand` leaves for
:func:`~teledelay.models.arms.arm_plant_accel`), and ``full`` (10 n,), the full parameter
vector of :func:`~teledelay.models.arms.arm_mass_matrix`, zero off ``columns``."""


def make_chain_arm(model, columns):
    """The arm model of a :class:`~teledelay.models.chain.ChainModel` whose controllers
    estimate the base parameters at ``columns`` of the full regressor."""
    return Chain(model, np.ascontiguousarray(columns, dtype=np.int64))


def _make_data(arm):
    n = arm.model.jtype.shape[0]
    return ChainData(chain_kernels.make_work(arm.model),
                     np.zeros(chain_kernels.N_BODY_PARAMETERS * n))


def _dimensions(arm):
    return arm.model.jtype.shape[0], arm.model.task.shape[0], arm.columns.shape[0]


def _joint_positions(arm, data, q):
    task = np.empty(arm.model.task.shape[0])
    chain_kernels.chain_forward_kinematics(arm.model, data.work, q, task)
    return np.vstack([np.zeros(3), data.work.p, data.work.tip])


def _plant_parameters(theta):
    return np.ascontiguousarray(theta, dtype=np.float64)


# --------------------------------------------------------------------------- kernels

@kernel
def _hand(arm, data, x0, q, qd, x, xd, J):
    m = arm.model
    chain_kernels.chain_forward_kinematics(m, data.work, q, x)
    chain_kernels.tip_jacobian(m, data.work, J)  # the placements of this q are in work
    n = q.shape[0]
    for r in range(x.shape[0]):
        x[r] -= x0[r]
        acc = 0.0
        for j in range(n):
            acc += J[r, j] * qd[j]
        xd[r] = acc


@kernel
def _kinematics(arm, data, x0, q, qd, x, xd, J, jdqd):
    chain_kernels.chain_kinematics(arm.model, data.work, q, qd, x, xd, J, jdqd)
    for r in range(x.shape[0]):
        x[r] -= x0[r]


@kernel
def _drift(arm, data, q, qd, out):
    chain_kernels.chain_jacobian_dot_qd(arm.model, data.work, q, qd, out)


@kernel
def _regressor(arm, data, q, qd, qdd, out):
    chain_kernels.chain_base_regressor(arm.model, data.work, arm.columns, q, qd, qdd, out)


@kernel
def _mass_matrix(arm, data, theta, q, out):
    # base_to_full(theta): the base parameters at their columns of the full vector, the
    # rest zero; the CRBA is linear in the parameters, so this is the M of Y theta
    full = data.full
    for c in range(arm.columns.shape[0]):
        full[arm.columns[c]] = theta[c]
    chain_kernels.chain_mass_matrix(arm.model, data.work, full, q, out)


@kernel
def _plant_accel(arm, data, theta, q, qd, tau, sign, f, J, qdd):
    # the forward dynamics of chain.chain_forward_dynamics, at the placements of q that
    # arm_hand (called first, on this data and this q) left in the workspace
    m, work = arm.model, data.work
    b = work.b
    n = q.shape[0]
    chain_kernels.motion_pass(m, work, qd, qd, False, True)
    chain_kernels.world_inertia(m, work, theta)
    chain_kernels.newton_euler(m, work, b)
    chain_kernels.crba(m, work, work.M)
    for j in range(n):
        acc = tau[j] - b[j]
        for r in range(f.shape[0]):
            acc += sign * J[r, j] * f[r]
        b[j] = acc
    chain_kernels.cholesky_forward(work.M, b, qdd)
    chain_kernels.cholesky_backward(work.M, qdd)


# --------------------------------------------------------------------------- the robot

@functools.lru_cache(maxsize=32)
def _load(source, tip, joints, lock, task, gravity):
    from .urdf import SerialArm

    return SerialArm.from_urdf(source, tip, joints=list(joints) or None,
                               task=task, gravity=list(gravity), lock=dict(lock) or None)


def urdf_arm(section, gravity, where="arm"):
    """The :class:`~teledelay.models.urdf.SerialArm` of a URDF arm section (cached).

    Raises :class:`~teledelay.keys.ScenarioError` naming ``<where>.<key>`` when it
    cannot be built.
    """
    try:
        import pinocchio  # noqa: F401 - the extra that reads URDFs
    except ImportError:
        raise ScenarioError(f"{where}.model: \"urdf\" arms are read with pinocchio: "
                            f"{install_hint('robots')}") from None
    if not section["urdf"]:
        raise ScenarioError(f"{where}.urdf: a URDF arm needs its robot (a file or a robot name)")
    if not section["tip"]:
        raise ScenarioError(f"{where}.tip: a URDF arm needs the frame of its end effector")
    try:
        return _load(section["urdf"], section["tip"], tuple(section["joints"]),
                     tuple(sorted(section["lock"].items())), section["task"], tuple(gravity))
    except ValueError as exc:
        text = str(exc)
        before, colon, rest = text.partition(":")
        head = before.split(" ", 1)[0]
        key = {"source": "urdf", "tip": "tip", "joints": "joints", "lock": "lock",
               "task": "task"}.get(head, "urdf")
        # "tip: no frame ..." -> "<where>.tip: no frame ...", the key not said twice
        detail = rest.strip() if colon and before == head and head in (
            "source", "tip", "joints", "lock", "task") else text
        raise ScenarioError(f"{where}.{key}: {detail}") from None


def start_joints(robot, section):
    """The joint angles of a URDF arm's start pose, sought from its posture."""
    posture = np.array(section["posture"], dtype=np.float64)
    return robot.inverse_kinematics(section["start"], q0=posture, posture=posture)


# --------------------------------------------------------------------------- the scenario

def _resolve(section, where, gravity, folder=None):
    if folder is not None and section["urdf"] and not pathlib.Path(section["urdf"]).is_absolute():
        candidate = pathlib.Path(folder) / section["urdf"]
        if candidate.is_file():
            section["urdf"] = str(candidate.resolve())
    robot = urdf_arm(section, gravity, where=where)
    n = robot.n_joints
    if not section["posture"]:
        section["posture"] = [float(v) for v in robot.neutral]
    if len(section["posture"]) != n:
        raise ScenarioError(f"{where}.posture: expected {n} joint angles "
                            f"({', '.join(robot.joint_names)}), got {len(section['posture'])}")
    posture = np.array(section["posture"])
    if np.any(posture < robot.lower - 1e-12) or np.any(posture > robot.upper + 1e-12):
        j = int(np.argmax((posture < robot.lower) | (posture > robot.upper)))
        raise ScenarioError(f"{where}.posture: {robot.joint_names[j]} = {posture[j]:g} is "
                            f"outside its limits [{robot.lower[j]:g}, {robot.upper[j]:g}]")
    if n < robot.n_task:
        raise ScenarioError(f"{where}.joints: {n} moving joint(s) cannot follow a task of "
                            f"{robot.n_task} coordinates (\"{section['task']}\")")
    sv = np.linalg.svd(robot.jacobian(posture), compute_uv=False)
    if not sv[-1] > 1e-6 * sv[0]:
        raise ScenarioError(
            f"{where}.task: at the posture the tip cannot move along every axis of "
            f"\"{section['task']}\" (the Jacobian has rank {int(np.sum(sv > 1e-6 * sv[0]))} "
            f"< {robot.n_task}); choose another task or posture")
    if section["start"] is None:
        section["start"] = [float(v) for v in robot.forward_kinematics(posture)]
    if len(section["start"]) != robot.n_task:
        raise ScenarioError(f"{where}.start: expected {robot.n_task} numbers for the task "
                            f"\"{section['task']}\", got {section['start']}")


def _check_reach(section, where, gravity, points, key):
    robot = urdf_arm(section, gravity, where=where)
    try:
        q = start_joints(robot, section)
    except ValueError:
        raise ScenarioError(f"{where}.start: {section['start']} is out of reach of the "
                            f"{where} arm from its posture") from None
    start = np.asarray(section["start"])
    pts = np.asarray(points, dtype=np.float64)
    step = max(1, len(pts) // REACH_SAMPLES)
    for p in list(pts[::step]) + [pts[np.argmax(np.linalg.norm(pts, axis=1))]]:
        try:
            q = robot.inverse_kinematics(start + p, q0=q)
        except ValueError:
            raise ScenarioError(
                f"{key}: the hand reference asks for {np.round(p, 6).tolist()} m from the start, "
                f"out of reach of the {where} arm") from None


def _setup(section, mass_scale, gravity):
    robot = urdf_arm(section, gravity)
    model = make_chain_arm(robot.model, robot.base_columns)
    n, l, p = _dimensions(model)
    theta_base = robot.parameters()
    q0 = start_joints(robot, section)
    return ArmSetup("urdf", model, n, l, p, robot.full_parameters(), theta_base,
                    mass_scale * theta_base, np.array(section["start"], dtype=np.float64),
                    q0, np.array(section["posture"], dtype=np.float64))


URDF = ArmType(
    name="urdf", model_class=Chain,
    kernels={"hand": _hand, "kinematics": _kinematics, "drift": _drift,
             "regressor": _regressor, "mass_matrix": _mass_matrix,
             "plant_accel": _plant_accel},
    make_data=_make_data, dimensions=_dimensions, joint_positions=_joint_positions,
    plant_parameters=_plant_parameters, planar=False,
    task_dimension=lambda section: len(section["task"]),
    resolve=_resolve, check_reach=_check_reach, setup=_setup)
