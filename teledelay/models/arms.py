"""One interface to the arm models, for the plant and for every controller.

Two models stand behind it:

``PlanarTwoLink``
    the paper's arm of eq. (59), in closed form (:mod:`teledelay.models.arm`): absolute
    link angles, five base parameters with gravity inside them;
``Chain``
    any serial chain of revolute and prismatic joints, read from a URDF
    (:mod:`teledelay.models.chain`, :mod:`teledelay.models.urdf`): ten inertial
    parameters per body for the plant, a base (identifiable) set for the controllers.

The kernels below take the model first, pinocchio style (``algorithm(model, ...)``,
plain arrays in and out, results written into the last arguments). Each is a plain
function that dispatches on the model's type from Python, and an ``overload`` that numba
resolves when the caller is compiled: the loop inlines the closed-form two-link code
(a few lines, no indirection) and calls the chain's kernels, which are compiled once,
cached, and shared by every controller's loop (inlined, the chain's algorithms would
be compiled again into each loop, minutes each). A model holds its own scratch arrays: give each user (the plant,
each controller half) its own instance (:func:`copy_arm`).

``arm_hand(arm, x0, q, qd, x, xd, J)``
    end-effector position ``x`` (task coordinates, minus ``x0``), velocity ``xd = J qd``
    and Jacobian ``J`` (l, n);
``arm_drift(arm, q, qd, out)``
    ``Jdot qd`` (l,), the drift of ``xdd = J qdd + Jdot qd``;
``arm_kinematics(arm, x0, q, qd, x, xd, J, jdqd)``
    ``arm_hand`` and ``arm_drift`` together (one pass over a chain);
``arm_regressor(arm, q, qd, qdd, out)``
    the regressor (n, p) of the controllers' parameters, ``Y theta_hat`` the torque;
``arm_mass_matrix(arm, theta, q, out)``
    the mass matrix ``M(q)`` (n, n) of the controllers' parameters ``theta`` (p,), the
    one ``Y(q, 0, qdd) theta - g(q) = M(q) qdd`` of the regressor, in one pass: the
    closed form of the two-link arm, the chain's CRBA on ``base_to_full(theta)``;
``arm_plant_accel(arm, theta, q, qd, tau, sign, f, J, qdd)``
    the plant's ``qdd = M^-1 (tau + sign J^T f - C qd - g)`` with the true parameters
    ``theta``; call it after ``arm_hand`` on the same arm instance at the same ``q``: ``J``
    is the Jacobian it gave, and both models reuse what it left in their scratch (the
    sines and cosines of the two-link arm, the joint placements of a chain).
"""

from collections import namedtuple

import numpy as np
from numba.core import types
from numba.extending import overload

from .._jit import inline_kernel, kernel
from . import arm as two_link
from . import chain as chain_kernels

__all__ = ["PlanarTwoLink", "Chain", "make_two_link", "make_chain_arm", "copy_arm",
           "arm_hand", "arm_kinematics", "arm_drift", "arm_regressor", "arm_plant_accel",
           "arm_mass_matrix",
           "arm_dimensions", "joint_positions"]

PlanarTwoLink = namedtuple("PlanarTwoLink", ["l1", "l2", "trig"])
PlanarTwoLink.__doc__ = """The two-link arm of eq. (59): link lengths, and scratch for the
sines and cosines of ``q`` (``[c1, s1, c2, s2]``, left by :func:`arm_hand`)."""

Chain = namedtuple("Chain", ["model", "work", "columns", "tau", "full"])
Chain.__doc__ = """A serial chain: its :class:`~teledelay.models.chain.ChainModel`, a
workspace, the columns of its base parameters in the full regressor, and scratch;
``full`` (10 n,) the full parameter vector of :func:`arm_mass_matrix`, zero off
``columns`` (only those entries are ever written)."""


def make_two_link(l1, l2):
    return PlanarTwoLink(float(l1), float(l2), np.zeros(4))


def make_chain_arm(model, columns):
    n = model.jtype.shape[0]
    return Chain(model, chain_kernels.make_work(model), np.ascontiguousarray(columns,
                                                                             dtype=np.int64),
                 np.zeros(n), np.zeros(chain_kernels.N_BODY_PARAMETERS * n))


def copy_arm(arm):
    """An instance with its own scratch arrays (the constants are shared)."""
    if isinstance(arm, PlanarTwoLink):
        return make_two_link(arm.l1, arm.l2)
    return make_chain_arm(arm.model, arm.columns)


def arm_dimensions(arm):
    """``(n, l, p)``: joints, task coordinates, controller parameters."""
    if isinstance(arm, PlanarTwoLink):
        return 2, 2, two_link.N_PARAMETERS
    return arm.model.jtype.shape[0], arm.model.task.shape[0], arm.columns.shape[0]


def joint_positions(arm, q):
    """The base, every joint origin and the tip, in the base frame (k, 3): to draw the arm."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    if isinstance(arm, PlanarTwoLink):  # absolute link angles
        elbow = np.array([arm.l1 * np.cos(q[0]), arm.l1 * np.sin(q[0]), 0.0])
        tip = elbow + np.array([arm.l2 * np.cos(q[1]), arm.l2 * np.sin(q[1]), 0.0])
        return np.array([np.zeros(3), elbow, tip])
    task = np.empty(arm.model.task.shape[0])
    chain_kernels.chain_forward_kinematics(arm.model, arm.work, q, task)
    return np.vstack([np.zeros(3), arm.work.p, arm.work.tip])


# --------------------------------------------------------------------------- two-link

@inline_kernel
def _two_link_hand(arm, x0, q, qd, x, xd, J):
    c1 = np.cos(q[0])
    s1 = np.sin(q[0])
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    t = arm.trig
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
def _two_link_kinematics(arm, x0, q, qd, x, xd, J, jdqd):
    _two_link_hand(arm, x0, q, qd, x, xd, J)
    two_link.jacobian_dot_qd(arm.l1, arm.l2, q, qd, jdqd)


@inline_kernel
def _two_link_drift(arm, q, qd, out):
    two_link.jacobian_dot_qd(arm.l1, arm.l2, q, qd, out)


@inline_kernel
def _two_link_regressor(arm, q, qd, qdd, out):
    two_link.regressor(q, qd, qdd, out)


@inline_kernel
def _two_link_mass_matrix(arm, theta, q, out):
    two_link.mass_matrix(theta, q, out)


@inline_kernel
def _two_link_plant_accel(arm, theta, q, qd, tau, sign, f, J, qdd):
    t = arm.trig
    c1, s1, c2, s2 = t[0], t[1], t[2], t[3]
    l1, l2 = arm.l1, arm.l2
    # J^T f with J = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]], as in eqs. (1)-(2)
    g1 = tau[0] + sign * (-l1 * s1 * f[0] + l1 * c1 * f[1])
    g2 = tau[1] + sign * (-l2 * s2 * f[0] + l2 * c2 * f[1])
    qdd[0], qdd[1] = two_link.accelerations(theta, c1, s1, c2, s2, qd[0], qd[1], g1, g2)


# --------------------------------------------------------------------------- chain

@kernel
def _chain_hand(arm, x0, q, qd, x, xd, J):
    m = arm.model
    chain_kernels.chain_forward_kinematics(m, arm.work, q, x)
    chain_kernels.tip_jacobian(m, arm.work, J)  # the placements of this q are in work
    n = q.shape[0]
    for r in range(x.shape[0]):
        x[r] -= x0[r]
        acc = 0.0
        for j in range(n):
            acc += J[r, j] * qd[j]
        xd[r] = acc


@kernel
def _chain_kinematics(arm, x0, q, qd, x, xd, J, jdqd):
    chain_kernels.chain_kinematics(arm.model, arm.work, q, qd, x, xd, J, jdqd)
    for r in range(x.shape[0]):
        x[r] -= x0[r]


@kernel
def _chain_drift(arm, q, qd, out):
    chain_kernels.chain_jacobian_dot_qd(arm.model, arm.work, q, qd, out)


@kernel
def _chain_regressor(arm, q, qd, qdd, out):
    chain_kernels.chain_base_regressor(arm.model, arm.work, arm.columns, q, qd, qdd, out)


@kernel
def _chain_mass_matrix(arm, theta, q, out):
    # base_to_full(theta): the base parameters at their columns of the full vector, the
    # rest zero; the CRBA is linear in the parameters, so this is the M of Y theta
    full = arm.full
    for c in range(arm.columns.shape[0]):
        full[arm.columns[c]] = theta[c]
    chain_kernels.chain_mass_matrix(arm.model, arm.work, full, q, out)


@kernel
def _chain_plant_accel(arm, theta, q, qd, tau, sign, f, J, qdd):
    # the forward dynamics of chain.chain_forward_dynamics, at the placements of q that
    # arm_hand (called first, on this arm and this q) left in the workspace
    m, work = arm.model, arm.work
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


# --------------------------------------------------------------------------- dispatch

_IMPLEMENTATIONS = {
    PlanarTwoLink: {"hand": _two_link_hand, "kinematics": _two_link_kinematics,
                    "drift": _two_link_drift,
                    "regressor": _two_link_regressor, "plant_accel": _two_link_plant_accel,
                    "mass_matrix": _two_link_mass_matrix},
    Chain: {"hand": _chain_hand, "kinematics": _chain_kinematics, "drift": _chain_drift,
            "regressor": _chain_regressor,
            "plant_accel": _chain_plant_accel, "mass_matrix": _chain_mass_matrix},
}


def _implementation(arm_type, name):
    if not isinstance(arm_type, types.BaseNamedTuple):
        return None
    table = _IMPLEMENTATIONS.get(arm_type.instance_class)
    return None if table is None else table[name]


def arm_hand(arm, x0, q, qd, x, xd, J):
    _IMPLEMENTATIONS[type(arm)]["hand"](arm, x0, q, qd, x, xd, J)


@overload(arm_hand, inline="always")
def _arm_hand(arm, x0, q, qd, x, xd, J):
    impl = _implementation(arm, "hand")
    if impl is None:
        return None
    return lambda arm, x0, q, qd, x, xd, J: impl(arm, x0, q, qd, x, xd, J)


def arm_kinematics(arm, x0, q, qd, x, xd, J, jdqd):
    _IMPLEMENTATIONS[type(arm)]["kinematics"](arm, x0, q, qd, x, xd, J, jdqd)


@overload(arm_kinematics, inline="always")
def _arm_kinematics(arm, x0, q, qd, x, xd, J, jdqd):
    impl = _implementation(arm, "kinematics")
    if impl is None:
        return None
    return lambda arm, x0, q, qd, x, xd, J, jdqd: impl(arm, x0, q, qd, x, xd, J, jdqd)


def arm_drift(arm, q, qd, out):
    _IMPLEMENTATIONS[type(arm)]["drift"](arm, q, qd, out)


@overload(arm_drift, inline="always")
def _arm_drift(arm, q, qd, out):
    impl = _implementation(arm, "drift")
    if impl is None:
        return None
    return lambda arm, q, qd, out: impl(arm, q, qd, out)


def arm_regressor(arm, q, qd, qdd, out):
    _IMPLEMENTATIONS[type(arm)]["regressor"](arm, q, qd, qdd, out)


@overload(arm_regressor, inline="always")
def _arm_regressor(arm, q, qd, qdd, out):
    impl = _implementation(arm, "regressor")
    if impl is None:
        return None
    return lambda arm, q, qd, qdd, out: impl(arm, q, qd, qdd, out)


def arm_mass_matrix(arm, theta, q, out):
    _IMPLEMENTATIONS[type(arm)]["mass_matrix"](arm, theta, q, out)


@overload(arm_mass_matrix, inline="always")
def _arm_mass_matrix(arm, theta, q, out):
    impl = _implementation(arm, "mass_matrix")
    if impl is None:
        return None
    return lambda arm, theta, q, out: impl(arm, theta, q, out)


def arm_plant_accel(arm, theta, q, qd, tau, sign, f, J, qdd):
    _IMPLEMENTATIONS[type(arm)]["plant_accel"](arm, theta, q, qd, tau, sign, f, J, qdd)


@overload(arm_plant_accel, inline="always")
def _arm_plant_accel(arm, theta, q, qd, tau, sign, f, J, qdd):
    impl = _implementation(arm, "plant_accel")
    if impl is None:
        return None
    return lambda arm, theta, q, qd, tau, sign, f, J, qdd: impl(arm, theta, q, qd, tau, sign,
                                                                f, J, qdd)
