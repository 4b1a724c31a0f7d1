"""The arms of a scenario: defaults that depend on the arm, and what each arm can reach.

``[master]`` and ``[slave]`` are each the paper's two-link arm (closed form) or a serial
chain read from a URDF; both work in the same task (``l = 2`` for ``"xy"``, 3 for
``"xyz"``). Resolving them fills what depends on the arm: ``simulation.gravity``
(``[0, -9.81]`` for two two-link arms, ``[0, 0, -9.81]`` otherwise), each arm's
``start`` (the paper's pose, or a URDF arm's tip at its posture) and ``posture`` (the
neutral pose), ``operator.target`` and ``alpha0`` sized to the task; and it refuses an
arm that cannot be built, a start out of reach, or a hand reference that leaves the
workspace, naming the key. A URDF no physical arm has (a negative or missing mass, an
impossible inertia, a zero joint axis, a closed loop, a moving ``<mimic>`` joint, see
:func:`teledelay.models.urdf.check_urdf`) is refused as ``<arm>.urdf``, in one line; a
two-link slave MuJoCo would refuse (``[slave] engine = "mujoco"``, links too light for
its inertia check) as ``slave.m1`` / ``slave.m2``, before anything is built; a URDF
slave MuJoCo cannot build (a collision mesh it cannot find or read, such as a COLLADA
``.dae``, or an inertia it refuses) as ``slave.urdf``, MuJoCo's reason at the end of the
line (:func:`teledelay.plants.mujoco.check_urdf_slave` compiles the arm once).

URDF arms are loaded with pinocchio (the ``robots`` extra) and kept in a cache, so that
a sweep of many runs reads each robot once.
"""

import functools
import math
import pathlib

import numpy as np

from ..extras import install_hint
from ..keys import ScenarioError
from ..models.arm import inverse_kinematics
from ..models.environment import unit_normal
from .schema import TWO_LINK_START, WORKSPACE_MARGIN

__all__ = ["resolve_arms", "urdf_arm", "task_dimension", "check_reach"]

REACH_SAMPLES = 40  # hand reference points checked on a URDF arm (inverse kinematics each)


def task_dimension(section):
    """``l`` of an arm section (two-link: 2)."""
    return 2 if section["model"] == "two-link" else len(section["task"])


@functools.lru_cache(maxsize=32)
def _load(source, tip, joints, lock, task, gravity):
    from ..models.urdf import SerialArm

    return SerialArm.from_urdf(source, tip, joints=list(joints) or None,
                               task=task, gravity=list(gravity), lock=dict(lock) or None)


def urdf_arm(section, gravity, where="arm"):
    """The :class:`~teledelay.models.urdf.SerialArm` of a URDF arm section (cached).

    Raises :class:`ScenarioError` naming ``<where>.<key>`` when it cannot be built.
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


def _default_gravity(sc):
    """Down is -y in the plane of the two-link arm of eq. (59), -z for URDF arms; a
    two-link arm beside a URDF arm keeps its plane's -y, in three components."""
    models = {sc[arm]["model"] for arm in ("master", "slave")}
    if models == {"two-link"}:
        return [0.0, -9.81]
    return [0.0, -9.81, 0.0] if "two-link" in models else [0.0, 0.0, -9.81]


def resolve_arms(sc, folder=None):
    """Fill the arm-dependent defaults of a scenario and check its arms, in place.

    ``folder``: where the scenario file is, for URDF paths given relative to it.
    """
    sim = sc["simulation"]
    two_link = all(sc[arm]["model"] == "two-link" for arm in ("master", "slave"))
    if sim["gravity"] is None:
        sim["gravity"] = _default_gravity(sc)
    want = 2 if two_link else 3
    if len(sim["gravity"]) != want:
        raise ScenarioError(
            f"simulation.gravity: expected {want} components "
            f"({'two two-link arms: the x-y plane' if two_link else 'a URDF arm: x, y, z'}), "
            f"got {sim['gravity']}")
    for name in ("master", "slave"):
        arm = sc[name]
        if arm["model"] == "two-link":
            if sim["gravity"][0] != 0.0 or (len(sim["gravity"]) == 3 and sim["gravity"][2] != 0.0):
                raise ScenarioError(
                    f"simulation.gravity: the closed-form two-link arm of eq. (59) takes "
                    f"gravity along y only (its plane is x-y), got {sim['gravity']}")
            if name == "slave" and arm.get("engine", "builtin") == "mujoco":
                from ..plants.mujoco import check_slave_arm

                check_slave_arm(arm["m1"], arm["m2"], arm["l1"], arm["l2"], where=name)
            if arm["start"] is None:
                arm["start"] = list(TWO_LINK_START)
            if len(arm["start"]) != 2:
                raise ScenarioError(f"{name}.start: the two-link arm works in the plane: expected "
                                    f"2 numbers, got {arm['start']}")
            continue
        if folder is not None and arm["urdf"] and not pathlib.Path(arm["urdf"]).is_absolute():
            candidate = pathlib.Path(folder) / arm["urdf"]
            if candidate.is_file():
                arm["urdf"] = str(candidate.resolve())
        robot = urdf_arm(arm, sim["gravity"], where=name)
        if name == "slave" and arm.get("engine", "builtin") == "mujoco":
            from ..plants.mujoco import check_urdf_slave

            check_urdf_slave(arm, robot, sim["gravity"], where=name)
        n = robot.n_joints
        if not arm["posture"]:
            arm["posture"] = [float(v) for v in robot.neutral]
        if len(arm["posture"]) != n:
            raise ScenarioError(f"{name}.posture: expected {n} joint angles "
                                f"({', '.join(robot.joint_names)}), got {len(arm['posture'])}")
        posture = np.array(arm["posture"])
        if np.any(posture < robot.lower - 1e-12) or np.any(posture > robot.upper + 1e-12):
            j = int(np.argmax((posture < robot.lower) | (posture > robot.upper)))
            raise ScenarioError(f"{name}.posture: {robot.joint_names[j]} = {posture[j]:g} is "
                                f"outside its limits [{robot.lower[j]:g}, {robot.upper[j]:g}]")
        if n < robot.n_task:
            raise ScenarioError(f"{name}.joints: {n} moving joint(s) cannot follow a task of "
                                f"{robot.n_task} coordinates (\"{arm['task']}\")")
        sv = np.linalg.svd(robot.jacobian(posture), compute_uv=False)
        if not sv[-1] > 1e-6 * sv[0]:
            raise ScenarioError(
                f"{name}.task: at the posture the tip cannot move along every axis of "
                f"\"{arm['task']}\" (the Jacobian has rank {int(np.sum(sv > 1e-6 * sv[0]))} "
                f"< {robot.n_task}); choose another task or posture")
        if arm["start"] is None:
            arm["start"] = [float(v) for v in robot.forward_kinematics(posture)]
        if len(arm["start"]) != robot.n_task:
            raise ScenarioError(f"{name}.start: expected {robot.n_task} numbers for the task "
                                f"\"{arm['task']}\", got {arm['start']}")
    l = task_dimension(sc["master"])
    if task_dimension(sc["slave"]) != l:
        raise ScenarioError(f"slave.task: the master works in {l} task coordinates and the slave "
                            f"in {task_dimension(sc['slave'])}; the two must share the task")
    op = sc["operator"]
    for key, default in (("target", [0.2, 0.0]), ("alpha0", [0.0, 0.0])):
        if op[key] is None:
            op[key] = default + [0.0] * (l - 2)
        if len(op[key]) != l:
            raise ScenarioError(f"operator.{key}: expected {l} numbers for a task of {l} "
                                f"coordinates, got {op[key]}")
    try:  # the one key of the environment that depends on another (the task's size)
        sc["environment"]["normal"] = [float(v) for v in
                                       unit_normal(sc["environment"]["normal"], l)]
    except ValueError as exc:
        raise ScenarioError(f"environment.normal: {exc}") from None
    for i, row in enumerate(op["waypoints"]):
        if len(row) != 1 + l:
            raise ScenarioError(f"operator.waypoints[{i}]: expected rows [t, {', '.join('xyz'[:l])}]"
                                f" for a task of {l} coordinates, got {row}")
    return l


def check_reach(sc, points, key):
    """Every start pose and every hand reference point is reachable by both arms."""
    for name in ("master", "slave"):
        arm = sc[name]
        if arm["model"] == "two-link":
            _check_two_link_reach(arm, name, points, key)
            inverse_kinematics(arm["l1"], arm["l2"], arm["start"], arm["elbow"])
        else:
            _check_urdf_reach(sc, name, points, key)


def start_joints(robot, section):
    """The joint angles of a URDF arm's start pose, sought from its posture."""
    posture = np.array(section["posture"], dtype=np.float64)
    return robot.inverse_kinematics(section["start"], q0=posture, posture=posture)


def _check_urdf_reach(sc, name, points, key):
    arm = sc[name]
    robot = urdf_arm(arm, sc["simulation"]["gravity"], where=name)
    try:
        q = start_joints(robot, arm)
    except ValueError:
        raise ScenarioError(f"{name}.start: {arm['start']} is out of reach of the {name} arm "
                            f"from its posture") from None
    start = np.asarray(arm["start"])
    pts = np.asarray(points, dtype=np.float64)
    step = max(1, len(pts) // REACH_SAMPLES)
    for p in list(pts[::step]) + [pts[np.argmax(np.linalg.norm(pts, axis=1))]]:
        try:
            q = robot.inverse_kinematics(start + p, q0=q)
        except ValueError:
            raise ScenarioError(
                f"{key}: the hand reference asks for {np.round(p, 6).tolist()} m from the start, "
                f"out of reach of the {name} arm") from None


def _check_two_link_reach(arm, arm_name, points, key):
    l1, l2 = arm["l1"], arm["l2"]
    reach = l1 + l2
    margin = WORKSPACE_MARGIN * reach
    inner = abs(l1 - l2) + margin
    outer = reach - margin
    if inner >= outer:
        short = "l1" if l1 < l2 else "l2"
        raise ScenarioError(
            f"{arm_name}.{short}: links of {l1:g} and {l2:g} m leave no workspace away from the "
            f"singular boundaries (the shorter must be over {WORKSPACE_MARGIN / (1 - WORKSPACE_MARGIN):.3g} "
            f"of the longer)")
    sx, sy = arm["start"]
    r0 = math.hypot(sx, sy)
    if not inner <= r0 <= outer:
        raise ScenarioError(
            f"{arm_name}.start: ({sx:g}, {sy:g}) is {r0:.3g} m from the base; the arm reaches "
            f"{inner:.3g} to {outer:.3g} m away from its singular boundaries")
    for px, py in points:
        r = math.hypot(sx + px, sy + py)
        if not inner <= r <= outer:
            raise ScenarioError(
                f"{key}: the hand reference asks for ({px:g}, {py:g}) m from the start, "
                f"{r:.3g} m from the {arm_name} base; the arm reaches {inner:.3g} to {outer:.3g} m "
                f"away from its singular boundaries")
