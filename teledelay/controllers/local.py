"""Local (adaptive) impedance controllers, section 3.1 and section 4.1 of the paper.

Each arm gets a controller that cancels its nonlinear dynamics ``Y(q, qd, qdd) theta``
and imposes the end-effector impedance

    master:  M xdd_m + B xd_m = f_h - f_m            (13)
    slave:   R M xdd_s + R B xd_s = f_s - f_e        (14)

The laws (9)-(10) and (26)-(27) are implicit in the acceleration (``Y`` is evaluated
at the acceleration the torque itself produces). Resolving that loop with the
controller's model gives the computed-torque form used here (derivation D2 in
``docs/derivation.md``)::

    xdd_d = acceleration the impedance asks for, from (13) or (14)
    qdd_d = J^-1 (xdd_d - Jdot qd)
    tau   = Y(q, qd, qdd_d) theta_hat - s J^T f_ext

with ``s = +1`` on the master (the hand force enters (1) as ``+J^T f_h``) and ``s = -1``
on the slave (the contact force enters (2) as ``-J^T f_e``): the measured external
force is cancelled, and with ``theta_hat = theta`` the arm follows ``qdd_d`` exactly.

The adaptation (30)-(33) runs on the *measured* data equation of the previous sample,
``Y(q, qd, qdd) theta = tau + s J^T f_ext``, one sample late because the acceleration
that ``tau_k`` produces is only measured after ``tau_k`` is applied. Two ways to get it:

``"sensor"``
    an ideal accelerometer read right after the torque update (the paper's
    assumption, Remark 1); the simulator supplies ``qdd(t_k+)``, so the regressor
    data are exact.
``"difference"``
    the backward difference of the sampled joint velocities,
    ``(qd_{k+1} - qd_k) / T``, the mean acceleration over the period.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..models.arm import forward_kinematics, gravity_torque, jacobian, jacobian_dot_qd, regressor
from .rls import make_rls, rls_update

__all__ = ["LocalParams", "LocalState", "ACCELERATION_SOURCES", "make_local",
           "end_effector_state", "local_adapt", "local_torque", "GRAVITY_MODELS",
           "gravity_parameters", "make_kinematics", "gravity_compensated_torque"]

ACCELERATION_SOURCES = ("sensor", "difference")
_SENSOR, _DIFFERENCE = range(len(ACCELERATION_SOURCES))

LocalParams = namedtuple("LocalParams",
                         ["l1", "l2", "x0", "ext_sign", "adapt", "acceleration", "dt"])
LocalParams.__doc__ = """Kinematics the controller knows and how it adapts.

l1, l2 : link lengths, m (kinematics are known; only the dynamics are uncertain)
x0 : (2,) end-effector start position in the base frame, m
ext_sign : +1 on the master (hand force), -1 on the slave (contact force)
adapt : 1 to run the RLS (26)-(33), 0 for the fixed law (9)-(10)
acceleration : index into ACCELERATION_SOURCES
dt : sampling period T, s
"""

LocalState = namedtuple("LocalState", ["est", "prev", "has_prev", "J", "Y", "y", "work"])
LocalState.__doc__ = """est: the RLS of ``theta``; prev: q, qd, tau, f_ext of the last
sample (8,); has_prev: (1,) int; J, Y, y, work: workspace."""


def make_local(l1, l2, x0, ext_sign, theta0, covariance, adapt=True,
               acceleration="sensor", dt=1e-3):
    """Parameters and initial state of one local controller."""
    if acceleration not in ACCELERATION_SOURCES:
        raise ValueError(f"acceleration must be one of {', '.join(ACCELERATION_SOURCES)}")
    params = LocalParams(float(l1), float(l2), np.asarray(x0, dtype=np.float64).reshape(2),
                         float(ext_sign), int(bool(adapt)),
                         ACCELERATION_SOURCES.index(acceleration), float(dt))
    state = LocalState(make_rls(theta0, covariance), np.zeros(8), np.zeros(1, dtype=np.int64),
                       np.zeros((2, 2)), np.zeros((2, 5)), np.zeros(2), np.zeros(8))
    return params, state


@kernel
def end_effector_state(lp, ls, q, qd, chi):
    """``chi = [x - x0, J qd]`` (4,), the end-effector state of the paper, and ``J``."""
    forward_kinematics(lp.l1, lp.l2, q, chi[0:2])
    chi[0] -= lp.x0[0]
    chi[1] -= lp.x0[1]
    J = ls.J
    jacobian(lp.l1, lp.l2, q, J)
    chi[2] = J[0, 0] * qd[0] + J[0, 1] * qd[1]
    chi[3] = J[1, 0] * qd[0] + J[1, 1] * qd[1]


@kernel
def local_adapt(lp, ls, qd, qdd_sensor):
    """RLS step (30)-(33) on the data of the previous sample, if adapting.

    ``qd`` is the current joint velocity (for ``"difference"``), ``qdd_sensor`` the
    accelerometer reading taken right after the previous torque update.
    """
    if lp.adapt == 0 or ls.has_prev[0] == 0:
        return
    prev = ls.prev
    work = ls.work
    # work[0:2] = measured acceleration of the previous sample
    if lp.acceleration == _SENSOR:
        work[0] = qdd_sensor[0]
        work[1] = qdd_sensor[1]
    else:
        work[0] = (qd[0] - prev[2]) / lp.dt
        work[1] = (qd[1] - prev[3]) / lp.dt
    regressor(prev[0:2], prev[2:4], work[0:2], ls.Y)
    # y = tau + s J^T f_ext at the previous sample
    jacobian(lp.l1, lp.l2, prev[0:2], ls.J)
    J = ls.J
    s = lp.ext_sign
    ls.y[0] = prev[4] + s * (J[0, 0] * prev[6] + J[1, 0] * prev[7])
    ls.y[1] = prev[5] + s * (J[0, 1] * prev[6] + J[1, 1] * prev[7])
    rls_update(ls.est, ls.Y, ls.y)


@kernel
def local_torque(lp, ls, q, qd, xdd_des, f_ext, tau):
    """Computed-torque form of (9)/(10), (26)/(27): the torque for ``xdd_des``.

    Call after :func:`end_effector_state` (which leaves ``J(q)`` in ``ls.J``).
    Stores ``q, qd, tau, f_ext`` for the next :func:`local_adapt`.
    """
    J = ls.J
    work = ls.work
    # qdd_d = J^-1 (xdd_d - Jdot qd)
    jacobian_dot_qd(lp.l1, lp.l2, q, qd, work[2:4])
    r0 = xdd_des[0] - work[2]
    r1 = xdd_des[1] - work[3]
    det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    work[4] = (J[1, 1] * r0 - J[0, 1] * r1) / det
    work[5] = (J[0, 0] * r1 - J[1, 0] * r0) / det
    regressor(q, qd, work[4:6], ls.Y)
    theta = ls.est.theta
    s = lp.ext_sign
    for i in range(2):
        acc = 0.0
        for j in range(5):
            acc += ls.Y[i, j] * theta[j]
        # tau = Y(q, qd, qdd_d) theta_hat - s J^T f_ext               (26)/(27), D2
        tau[i] = acc - s * (J[0, i] * f_ext[0] + J[1, i] * f_ext[1])
    prev = ls.prev
    prev[0] = q[0]
    prev[1] = q[1]
    prev[2] = qd[0]
    prev[3] = qd[1]
    prev[4] = tau[0]
    prev[5] = tau[1]
    prev[6] = f_ext[0]
    prev[7] = f_ext[1]
    ls.has_prev[0] = 1


# --------------------------------------------------------------------------- classical schemes

GRAVITY_MODELS = ("exact", "model")


def gravity_parameters(arm, which):
    """Parameters of the gravity compensation of the classical schemes.

    ``"exact"``: the true parameters (the schemes assume gravity known); ``"model"``: the
    controllers' uncertain model (``uncertainty.mass_scale``).
    """
    if which not in GRAVITY_MODELS:
        raise ValueError(f"gravity must be one of {', '.join(GRAVITY_MODELS)}")
    return np.array(arm["theta_true"] if which == "exact" else arm["theta_model"], dtype=np.float64)


def make_kinematics(arm, dt):
    """Local parameters and state for a scheme that only needs ``chi`` and ``J``."""
    return make_local(arm["l1"], arm["l2"], arm["x0"], 0.0, arm["theta_model"], 1.0,
                      adapt=False, dt=dt)


@kernel
def gravity_compensated_torque(theta_g, J, q, f, grav, tau):
    """``tau = g(q) + J^T f``: gravity compensation and the force ``f`` at the hand."""
    gravity_torque(theta_g, q, grav)
    tau[0] = grav[0] + J[0, 0] * f[0] + J[1, 0] * f[1]
    tau[1] = grav[1] + J[0, 1] * f[0] + J[1, 1] * f[1]
