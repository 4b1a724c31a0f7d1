"""The package's own plant: one rigid arm, integrated by RK4, with what acts on its tip.

The arm (:mod:`teledelay.models.arms`: the closed-form two-link arm or any chain) with
its true parameters, and the *load* on its end effector: the operator's hand
(:func:`teledelay.models.operator.hand_force`, pushing, ``sign = +1``) on the master,
the environment (:func:`teledelay.models.environment.contact_force`, pushing back,
``sign = -1``) on the slave::

    M(q) qdd + C(q, qd) qd + g(q) = tau + sign J(q)^T f(t, x, xd)      eqs. (1)-(2)

with ``x`` the tip's displacement from its start pose ``x0``. The state ``y = [q, qd]``
is advanced over a control period by ``substeps`` classical Runge-Kutta steps with the
torque held.

A :data:`RigidArm` is an immutable :data:`RigidArmModel` and its own
:data:`RigidArmData` (the state, the held torque, scratch): :func:`make_rigid_arm`
gives each user (a simulator, a device) its own data. The two arms of a loop are two
such plants: they are not coupled in the plant, so each integrates only itself.
"""

from collections import namedtuple

import numpy as np
from numba.core import types
from numba.extending import overload

from .._jit import inline_kernel, kernel
from ..models.arms import arm_hand, arm_plant_accel, make_arm_data
from ..models.environment import Environment, contact_force
from ..models.operator import Operator, hand_force
from .base import register_plant

__all__ = ["RigidArmModel", "RigidArmData", "RigidArm", "make_rigid_arm", "load_force",
           "rigid_sense", "rigid_command", "rigid_advance", "rigid_derivative"]

RigidArmModel = namedtuple("RigidArmModel", ["arm", "theta", "x0", "load", "sign", "dt",
                                             "substeps"])
RigidArmModel.__doc__ = """What does not change during a run: the arm's model ``arm``
(:mod:`teledelay.models.arms`), its true parameters ``theta`` (a tuple of floats for the
two-link arm, the array of ten per body for a chain), the start tip ``x0`` (tuple, m),
the ``load`` on the tip (an :data:`~teledelay.models.operator.Operator` or an
:data:`~teledelay.models.environment.Environment`), its ``sign`` (+1 for the hand, -1
for the wall), the control period ``dt`` (s) and the RK4 steps per period."""

RigidArmData = namedtuple("RigidArmData", ["y", "tau", "x", "xd", "J", "f", "k1", "k2", "k3",
                                           "k4", "ytmp", "arm"])
RigidArmData.__doc__ = """One user's state of a rigid arm: ``y = [q, qd]`` (2n,), the held
torque ``tau`` (n,), and scratch: the tip's ``x``, ``xd``, Jacobian ``J`` (l, n) and load
force ``f`` of the last evaluation, the RK4 stages, and ``arm``, this plant's data of
the arm model (:func:`~teledelay.models.arms.make_arm_data`)."""

RigidArm = namedtuple("RigidArm", ["model", "data"])
RigidArm.__doc__ = "A rigid-arm plant: its :data:`RigidArmModel` and :data:`RigidArmData`."


def make_rigid_arm(model, q0, qd0=None):
    """A plant of ``model`` at rest at ``q0`` (or moving at ``qd0``), with its own data.

    The model is shared; the data, the arm's among it, are the plant's own.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    n = q0.shape[0]
    l = len(model.x0)
    y = np.concatenate([q0, np.zeros(n) if qd0 is None else np.asarray(qd0, dtype=np.float64)])
    z = np.zeros
    data = RigidArmData(y, z(n), z(l), z(l), z((l, n)), z(l), z(2 * n), z(2 * n), z(2 * n),
                        z(2 * n), z(2 * n), make_arm_data(model.arm))
    return RigidArm(model, data)


# --------------------------------------------------------------------------- the load

def _contact(env, t, x, xd, out):
    contact_force(env, x, xd, out)


_LOADS = {Operator: hand_force, Environment: inline_kernel(_contact)}


def load_force(load, t, x, xd, out):
    """The force of the load on the tip (l,) into ``out``, at ``t`` and the tip's state."""
    _LOADS[type(load)](load, t, x, xd, out)


@overload(load_force)  # (forced inlining of it made numba warn of a variable out of scope)
def _load_force_compiled(load, t, x, xd, out):
    if not isinstance(load, types.BaseNamedTuple) or load.instance_class not in _LOADS:
        return None
    impl = _LOADS[load.instance_class]
    return lambda load, t, x, xd, out: impl(load, t, x, xd, out)


# --------------------------------------------------------------------------- kernels

@inline_kernel
def rigid_derivative(m, d, t, y, dy):
    """``dy = f(t, y)`` under the held torque ``d.tau``; leaves the tip's ``x``, ``xd``,
    ``J`` and the load force ``f`` at ``(t, y)`` in ``d``."""
    n = d.tau.shape[0]
    q = y[:n]
    qd = y[n:]
    arm_hand(m.arm, d.arm, m.x0, q, qd, d.x, d.xd, d.J)
    load_force(m.load, t, d.x, d.xd, d.f)
    for i in range(n):
        dy[i] = qd[i]
    arm_plant_accel(m.arm, d.arm, m.theta, q, qd, d.tau, m.sign, d.f, d.J, dy[n:])


@kernel
def rk4_step(m, d, t, h):
    """One classical Runge-Kutta step of length ``h`` of ``d.y`` in place."""
    y = d.y
    size = y.shape[0]
    rigid_derivative(m, d, t, y, d.k1)
    for i in range(size):
        d.ytmp[i] = y[i] + 0.5 * h * d.k1[i]
    rigid_derivative(m, d, t + 0.5 * h, d.ytmp, d.k2)
    for i in range(size):
        d.ytmp[i] = y[i] + 0.5 * h * d.k2[i]
    rigid_derivative(m, d, t + 0.5 * h, d.ytmp, d.k3)
    for i in range(size):
        d.ytmp[i] = y[i] + h * d.k3[i]
    rigid_derivative(m, d, t + h, d.ytmp, d.k4)
    for i in range(size):
        y[i] += h / 6.0 * (d.k1[i] + 2.0 * d.k2[i] + 2.0 * d.k3[i] + d.k4[i])


@kernel
def rigid_sense(p, t, meas, x, xd):
    """The joint sensors, the load's force and the tip's state at ``t`` (the plant's)."""
    m, d = p.model, p.data
    n = d.tau.shape[0]
    y = d.y
    arm_hand(m.arm, d.arm, m.x0, y[:n], y[n:], d.x, d.xd, d.J)
    load_force(m.load, t, d.x, d.xd, d.f)
    for i in range(n):
        meas.q[i] = y[i]
        meas.qd[i] = y[n + i]
    for i in range(d.f.shape[0]):
        meas.force[i] = d.f[i]
        x[i] = d.x[i]
        xd[i] = d.xd[i]


@kernel
def rigid_command(p, tau, meas):
    """Hold ``tau``; the accelerometer ``qdd(t_k+)`` at the state, tip and force of the
    last :func:`rigid_sense` into ``meas.qdd``."""
    m, d = p.model, p.data
    n = d.tau.shape[0]
    for i in range(n):
        d.tau[i] = tau[i]
    arm_plant_accel(m.arm, d.arm, m.theta, d.y[:n], d.y[n:], d.tau, m.sign, d.f, d.J, meas.qdd)


@kernel
def rigid_advance(p, t):
    """Advance the state over one control period from ``t``, ``substeps`` RK4 steps."""
    m = p.model
    h = m.dt / m.substeps
    for i in range(m.substeps):
        rk4_step(m, p.data, t + i * h, h)


register_plant(RigidArm, rigid_sense, rigid_command, rigid_advance)
