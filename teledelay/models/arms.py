"""The arm protocol: one interface to every arm type, for the plant and every controller.

An arm is an immutable *model* and per-user *data* (pinocchio's ``Model``/``Data``,
MuJoCo's ``MjModel``/``MjData``): the model holds what the arm is and is shared; each
user (the plant, each controller half, a device) makes its own data with
:func:`make_arm_data`, the scratch the kernels write. The arm types are the table
:data:`ARM_TYPES`, one module each (:class:`~teledelay.models.arm_type.ArmType`):

``"two-link"``
    the paper's arm of eq. (59), in closed form (:mod:`teledelay.models.two_link_type`):
    absolute link angles, five base parameters with gravity inside them;
``"urdf"``
    any serial chain of revolute and prismatic joints, read from a URDF
    (:mod:`teledelay.models.urdf_type`): ten inertial parameters per body for the plant,
    a base (identifiable) set for the controllers.

The kernels below take the model and the data first, pinocchio style
(``algorithm(model, data, ...)``, plain arrays in and out, results written into the last
arguments). Each is a plain function that dispatches on the model's type from Python,
and an ``overload`` that numba resolves when the caller is compiled, to the kernel of
that type (the two-link arm's are inlined, a chain's are compiled once and called).

``arm_hand(arm, data, x0, q, qd, x, xd, J)``
    end-effector position ``x`` (task coordinates, minus ``x0``), velocity ``xd = J qd``
    and Jacobian ``J`` (l, n);
``arm_drift(arm, data, q, qd, out)``
    ``Jdot qd`` (l,), the drift of ``xdd = J qdd + Jdot qd``;
``arm_kinematics(arm, data, x0, q, qd, x, xd, J, jdqd)``
    ``arm_hand`` and ``arm_drift`` together (one pass over a chain);
``arm_regressor(arm, data, q, qd, qdd, out)``
    the regressor (n, p) of the controllers' parameters, ``Y theta_hat`` the torque;
``arm_mass_matrix(arm, data, theta, q, out)``
    the mass matrix ``M(q)`` (n, n) of the controllers' parameters ``theta`` (p,), the
    one ``Y(q, 0, qdd) theta - g(q) = M(q) qdd`` of the regressor;
``arm_plant_accel(arm, data, theta, q, qd, tau, sign, f, J, qdd)``
    the plant's ``qdd = M^-1 (tau + sign J^T f - C qd - g)`` with the true parameters
    ``theta``; call it after ``arm_hand`` with the same data at the same ``q``: ``J``
    is the Jacobian it gave, and both types reuse what it left in the data (the sines
    and cosines of the two-link arm, the joint placements of a chain).
"""

import numpy as np
from numba.core import types
from numba.extending import overload

from .two_link_type import TWO_LINK
from .urdf_type import URDF

__all__ = ["ARM_TYPES", "arm_type", "make_arm_data", "arm_dimensions", "joint_positions",
           "arm_hand", "arm_kinematics", "arm_drift", "arm_regressor", "arm_plant_accel",
           "arm_mass_matrix"]

ARM_TYPES = {t.name: t for t in (TWO_LINK, URDF)}
"""The arm types by the scenario's ``model`` name; a new type is its module and a line here."""

_BY_MODEL = {t.model_class: t for t in ARM_TYPES.values()}


def arm_type(arm):
    """The :class:`~teledelay.models.arm_type.ArmType` of an arm model, or of a ``model``
    name."""
    found = ARM_TYPES.get(arm) if isinstance(arm, str) else _BY_MODEL.get(type(arm))
    if found is None:
        raise ValueError(f"not an arm model of a known type: {arm!r} (the types: "
                         f"{', '.join(ARM_TYPES)})")
    return found


def make_arm_data(arm):
    """A fresh data of the arm model ``arm``: the scratch of one user."""
    return arm_type(arm).make_data(arm)


def arm_dimensions(arm):
    """``(n, l, p)``: joints, task coordinates, controller parameters."""
    return arm_type(arm).dimensions(arm)


def joint_positions(arm, q, data=None):
    """The base, every joint origin and the tip, in the base frame (k, 3): to draw the arm.
    ``data``: the user's data to work in (default: a fresh one)."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    kind = arm_type(arm)
    return kind.joint_positions(arm, kind.make_data(arm) if data is None else data, q)


# --------------------------------------------------------------------------- dispatch

def _implementation(arm_type_, name):
    if not isinstance(arm_type_, types.BaseNamedTuple):
        return None
    kind = _BY_MODEL.get(arm_type_.instance_class)
    return None if kind is None else kind.kernels[name]

def arm_hand(arm, data, x0, q, qd, x, xd, J):
    arm_type(arm).kernels["hand"](arm, data, x0, q, qd, x, xd, J)


@overload(arm_hand, inline="always")
def _arm_hand(arm, data, x0, q, qd, x, xd, J):
    impl = _implementation(arm, "hand")
    if impl is None:
        return None
    return lambda arm, data, x0, q, qd, x, xd, J: impl(arm, data, x0, q, qd, x, xd, J)


def arm_kinematics(arm, data, x0, q, qd, x, xd, J, jdqd):
    arm_type(arm).kernels["kinematics"](arm, data, x0, q, qd, x, xd, J, jdqd)


@overload(arm_kinematics, inline="always")
def _arm_kinematics(arm, data, x0, q, qd, x, xd, J, jdqd):
    impl = _implementation(arm, "kinematics")
    if impl is None:
        return None
    return lambda arm, data, x0, q, qd, x, xd, J, jdqd: impl(arm, data, x0, q, qd, x, xd, J, jdqd)


def arm_drift(arm, data, q, qd, out):
    arm_type(arm).kernels["drift"](arm, data, q, qd, out)


@overload(arm_drift, inline="always")
def _arm_drift(arm, data, q, qd, out):
    impl = _implementation(arm, "drift")
    if impl is None:
        return None
    return lambda arm, data, q, qd, out: impl(arm, data, q, qd, out)


def arm_regressor(arm, data, q, qd, qdd, out):
    arm_type(arm).kernels["regressor"](arm, data, q, qd, qdd, out)


@overload(arm_regressor, inline="always")
def _arm_regressor(arm, data, q, qd, qdd, out):
    impl = _implementation(arm, "regressor")
    if impl is None:
        return None
    return lambda arm, data, q, qd, qdd, out: impl(arm, data, q, qd, qdd, out)


def arm_mass_matrix(arm, data, theta, q, out):
    arm_type(arm).kernels["mass_matrix"](arm, data, theta, q, out)


@overload(arm_mass_matrix, inline="always")
def _arm_mass_matrix(arm, data, theta, q, out):
    impl = _implementation(arm, "mass_matrix")
    if impl is None:
        return None
    return lambda arm, data, theta, q, out: impl(arm, data, theta, q, out)


def arm_plant_accel(arm, data, theta, q, qd, tau, sign, f, J, qdd):
    arm_type(arm).kernels["plant_accel"](arm, data, theta, q, qd, tau, sign, f, J, qdd)


@overload(arm_plant_accel, inline="always")
def _arm_plant_accel(arm, data, theta, q, qd, tau, sign, f, J, qdd):
    impl = _implementation(arm, "plant_accel")
    if impl is None:
        return None
    return lambda arm, data, theta, q, qd, tau, sign, f, J, qdd: impl(arm, data, theta, q, qd, tau, sign, f, J, qdd)
