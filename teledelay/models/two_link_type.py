"""The paper's two-link arm as an arm type (``[master] model = "two-link"``).

The closed form of eq. (59) (:mod:`teledelay.models.arm`) behind the arm protocol of
:mod:`teledelay.models.arms`: the model is the two link lengths, a user's data the
sines and cosines of ``q`` that :func:`~teledelay.models.arms.arm_hand` leaves for
:func:`~teledelay.models.arms.arm_plant_accel`. Its kernels are inlined into the loop
(a few lines, no indirection). The arm works in the x-y plane, gravity along -y, with
absolute link angles.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import inline_kernel
from ..keys import ScenarioError
from . import arm as two_link
from .arm_type import ArmSetup, ArmType

__all__ = ["PlanarTwoLink", "TwoLinkData", "make_two_link", "TWO_LINK", "START",
           "WORKSPACE_MARGIN"]

START = [-0.1, 0.25]  # m, the start pose of the paper's runs (base frame)

WORKSPACE_MARGIN = 0.05  # keep hand positions 5 % of the reach away from singular boundaries

PlanarTwoLink = namedtuple("PlanarTwoLink", ["l1", "l2"])
PlanarTwoLink.__doc__ = "The two-link arm of eq. (59): its link lengths, m."

TwoLinkData = namedtuple("TwoLinkData", ["trig"])
TwoLinkData.__doc__ = """One user's data of a two-link arm: the sines and cosines of ``q``
(``[c1, s1, c2, s2]``) that :func:`~teledelay.models.arms.arm_hand` leaves."""


def make_two_link(l1, l2):
    """The model of a two-link arm of links ``l1``, ``l2`` (m)."""
    return PlanarTwoLink(float(l1), float(l2))


def _make_data(arm):
    return TwoLinkData(np.zeros(4))


def _dimensions(arm):
    return 2, 2, two_link.N_PARAMETERS


def _joint_positions(arm, data, q):
    elbow = np.array([arm.l1 * np.cos(q[0]), arm.l1 * np.sin(q[0]), 0.0])  # absolute angles
    tip = elbow + np.array([arm.l2 * np.cos(q[1]), arm.l2 * np.sin(q[1]), 0.0])
    return np.array([np.zeros(3), elbow, tip])


def _plant_parameters(theta):
    return tuple(float(v) for v in theta)  # constants the compiled plant folds in


# --------------------------------------------------------------------------- kernels

@inline_kernel
def _hand(arm, data, x0, q, qd, x, xd, J):
    c1 = np.cos(q[0])
    s1 = np.sin(q[0])
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    t = data.trig
    t[0] = c1
    t[1] = s1
    t[2] = c2
    t[3] = s2
    px, py, vx, vy = two_link.end_effector(arm.l1, arm.l2, c1, s1, c2, s2, qd[0], qd[1])
    x[0] = px - x0[0]
    x[1] = py - x0[1]
    xd[0] = vx
    xd[1] = vy
    J[0, 0] = -arm.l1 * s1
    J[0, 1] = -arm.l2 * s2
    J[1, 0] = arm.l1 * c1
    J[1, 1] = arm.l2 * c2


@inline_kernel
def _kinematics(arm, data, x0, q, qd, x, xd, J, jdqd):
    _hand(arm, data, x0, q, qd, x, xd, J)
    two_link.jacobian_dot_qd(arm.l1, arm.l2, q, qd, jdqd)


@inline_kernel
def _drift(arm, data, q, qd, out):
    two_link.jacobian_dot_qd(arm.l1, arm.l2, q, qd, out)


@inline_kernel
def _regressor(arm, data, q, qd, qdd, out):
    two_link.regressor(q, qd, qdd, out)


@inline_kernel
def _mass_matrix(arm, data, theta, q, out):
    two_link.mass_matrix(theta, q, out)


@inline_kernel
def _plant_accel(arm, data, theta, q, qd, tau, sign, f, J, qdd):
    t = data.trig
    c1, s1, c2, s2 = t[0], t[1], t[2], t[3]
    l1, l2 = arm.l1, arm.l2
    # J^T f with J = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]], as in eqs. (1)-(2)
    g1 = tau[0] + sign * (-l1 * s1 * f[0] + l1 * c1 * f[1])
    g2 = tau[1] + sign * (-l2 * s2 * f[0] + l2 * c2 * f[1])
    qdd[0], qdd[1] = two_link.accelerations(theta, c1, s1, c2, s2, qd[0], qd[1], g1, g2)


# --------------------------------------------------------------------------- the scenario

def _resolve(section, where, gravity, folder=None):
    if gravity[0] != 0.0 or (len(gravity) == 3 and gravity[2] != 0.0):
        raise ScenarioError(
            f"simulation.gravity: the closed-form two-link arm of eq. (59) takes "
            f"gravity along y only (its plane is x-y), got {list(gravity)}")
    if section["start"] is None:
        section["start"] = list(START)
    if len(section["start"]) != 2:
        raise ScenarioError(f"{where}.start: the two-link arm works in the plane: expected "
                            f"2 numbers, got {section['start']}")


def _check_reach(section, where, gravity, points, key):
    l1, l2 = section["l1"], section["l2"]
    reach = l1 + l2
    margin = WORKSPACE_MARGIN * reach
    inner = abs(l1 - l2) + margin
    outer = reach - margin
    if inner >= outer:
        short = "l1" if l1 < l2 else "l2"
        raise ScenarioError(
            f"{where}.{short}: links of {l1:g} and {l2:g} m leave no workspace away from the "
            f"singular boundaries (the shorter must be over {WORKSPACE_MARGIN / (1 - WORKSPACE_MARGIN):.3g} "
            f"of the longer)")
    sx, sy = section["start"]
    r0 = math.hypot(sx, sy)
    if not inner <= r0 <= outer:
        raise ScenarioError(
            f"{where}.start: ({sx:g}, {sy:g}) is {r0:.3g} m from the base; the arm reaches "
            f"{inner:.3g} to {outer:.3g} m away from its singular boundaries")
    for px, py in points:
        r = math.hypot(sx + px, sy + py)
        if not inner <= r <= outer:
            raise ScenarioError(
                f"{key}: the hand reference asks for ({px:g}, {py:g}) m from the start, "
                f"{r:.3g} m from the {where} base; the arm reaches {inner:.3g} to {outer:.3g} m "
                f"away from its singular boundaries")
    two_link.inverse_kinematics(l1, l2, section["start"], section["elbow"])


def _setup(section, mass_scale, gravity):
    l1, l2 = section["l1"], section["l2"]
    g = -float(gravity[1])
    theta_true = two_link.base_parameters(section["m1"], section["m2"], l1, l2, g)
    theta_model = two_link.base_parameters(section["m1"] * mass_scale,
                                           section["m2"] * mass_scale, l1, l2, g)
    q0 = two_link.inverse_kinematics(l1, l2, section["start"], section["elbow"])
    model = make_two_link(l1, l2)
    n, l, p = _dimensions(model)
    return ArmSetup("two-link", model, n, l, p, theta_true, theta_true.copy(), theta_model,
                    np.array(section["start"], dtype=np.float64), q0, q0.copy())


TWO_LINK = ArmType(
    name="two-link", model_class=PlanarTwoLink,
    kernels={"hand": _hand, "kinematics": _kinematics, "drift": _drift,
             "regressor": _regressor, "mass_matrix": _mass_matrix,
             "plant_accel": _plant_accel},
    make_data=_make_data, dimensions=_dimensions, joint_positions=_joint_positions,
    plant_parameters=_plant_parameters, planar=True, task_dimension=lambda section: 2,
    resolve=_resolve, check_reach=_check_reach, setup=_setup)
