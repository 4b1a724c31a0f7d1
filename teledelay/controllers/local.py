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
    qdd_d = J^+ (xdd_d - Jdot qd) + (I - J^+ J) qdd_posture
    tau   = Y(q, qd, qdd_d) theta_hat - s J^T f_ext

with ``s = +1`` on the master (the hand force enters (1) as ``+J^T f_h``) and ``s = -1``
on the slave (the contact force enters (2) as ``-J^T f_e``): the measured external
force is cancelled, and with ``theta_hat = theta`` the arm follows ``qdd_d`` exactly, so
its end effector follows ``xdd_d`` exactly whatever the second term. For an arm with as
many joints as task coordinates ``J^+ = J^-1`` and the second term vanishes; for a
redundant arm (``n > l``) it is the null-space posture term, a PD towards the posture
``q_p`` (``[master]/[slave] posture``) that moves the joints only in ways the end
effector does not feel: ``qdd_posture = K_p (q_p - q) - K_d qd`` (``controller.
posture_stiffness``, ``posture_damping``, in 1/s^2 and 1/s).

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

Everything is written for ``n`` joints and ``l`` task coordinates; the arm itself is
reached through :mod:`teledelay.models.arms`.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..linalg import solve_spd_rows, solve_square, task_to_joint
from ..models.arms import (arm_dimensions, arm_kinematics, arm_mass_matrix, arm_regressor,
                           make_arm_data)
from .gains import GRAVITY_MODELS, POSTURE_LAWS
from .rls import make_rls, rls_update

__all__ = ["xd_index", "LocalParams", "LocalState", "ACCELERATION_SOURCES", "make_local",
           "end_effector_state", "local_adapt", "local_torque", "GRAVITY_MODELS",
           "gravity_parameters", "make_kinematics", "gravity_compensated_torque",
           "posture_torque", "limit_force", "POSTURE_LAWS"]

ACCELERATION_SOURCES = ("sensor", "difference")
_SENSOR, _DIFFERENCE = range(len(ACCELERATION_SOURCES))
_PASSIVE, _EUCLIDEAN = (POSTURE_LAWS.index(name) for name in ("passive", "euclidean"))
TANK_RAMP = 0.1  # the passive posture spring fades out over the tank's lowest tenth (9.5)

LocalParams = namedtuple("LocalParams",
                         ["arm", "x0", "ext_sign", "adapt", "acceleration", "dt", "posture",
                          "posture_stiffness", "posture_damping", "max_force",
                          "posture_law", "posture_energy"])
LocalParams.__doc__ = """Kinematics the controller knows and how it adapts.

arm : the arm model (:mod:`teledelay.models.arms`; kinematics are known, only the
    dynamics are uncertain), shared; the controller's data of it is ``LocalState.arm``
x0 : (l,) end-effector start position in the base frame, m
ext_sign : +1 on the master (hand force), -1 on the slave (contact force)
adapt : 1 to run the RLS (26)-(33), 0 for the fixed law (9)-(10)
acceleration : index into ACCELERATION_SOURCES
dt : sampling period T, s
posture : (n,) joint angles the redundant motion is pulled to
posture_stiffness, posture_damping : K_p (1/s^2), K_d (1/s) of the null-space PD
max_force : the device limit on the norm of the commanded end-effector force, N
    (``inf``: none); see :func:`limit_force`
posture_law : index into POSTURE_LAWS, the classical schemes' posture torque
    (:func:`posture_torque`; the local law (9)-(10) ignores it)
posture_energy : capacity and initial level of the passive posture law's tank, J
"""

LocalState = namedtuple("LocalState", ["est", "prev_q", "prev_qd", "prev_tau", "prev_f",
                                       "prev_J", "has_prev", "J", "Y", "y", "qdd", "jd", "r",
                                       "qdd_null", "JJt", "lam", "work", "grav", "zero",
                                       "saturated", "tank", "tau_null", "q_null", "has_null",
                                       "Mhat", "JMinv", "chol", "arm"])
LocalState.__doc__ = """est: the RLS of ``theta``; prev_*: q, qd, tau, f_ext of the last
sample and its Jacobian; has_prev: (1,) int; J (l, n), Y (n, p), y (n,) and the rest:
workspace; saturated: (1,) int, the samples whose commanded force was limited; tank (1,):
the passive posture law's stored energy ``T_k``, J; tau_null, q_null (n,): the posture
torque held over the last period and the joints it started from; has_null: (1,) int;
Mhat (n, n), JMinv (l, n), chol (n, n): workspace of :func:`posture_torque`; arm: this
controller's data of the arm model ``LocalParams.arm``
(:func:`~teledelay.models.arms.make_arm_data`)."""


def make_local(arm, x0, ext_sign, theta0, covariance, adapt=True, acceleration="sensor",
               dt=1e-3, posture=None, posture_stiffness=0.0, posture_damping=0.0,
               max_force=math.inf, posture_law="passive", posture_energy=1.0):
    """Parameters and initial state of one local controller on ``arm``.

    ``posture_law`` and ``posture_energy`` choose the classical schemes' posture torque
    (:func:`posture_torque`; ``controller.posture_law``, ``posture_energy``); the local
    law (9)-(10) of the proposed scheme does not use them.
    """
    if acceleration not in ACCELERATION_SOURCES:
        raise ValueError(f"acceleration must be one of {', '.join(ACCELERATION_SOURCES)}")
    if posture_law not in POSTURE_LAWS:
        raise ValueError(f"posture_law must be one of {', '.join(POSTURE_LAWS)}")
    if not float(posture_energy) >= 0.0:
        raise ValueError(f"posture_energy must be >= 0 (inf: no tank), got {posture_energy}")
    if not float(max_force) > 0.0:
        raise ValueError(f"max_force must be > 0 (inf for none), got {max_force}")
    n, l, p = arm_dimensions(arm)
    posture = np.zeros(n) if posture is None else np.asarray(posture, dtype=np.float64)
    params = LocalParams(arm, np.ascontiguousarray(x0, dtype=np.float64).reshape(l),
                         float(ext_sign), int(bool(adapt)),
                         ACCELERATION_SOURCES.index(acceleration), float(dt),
                         np.ascontiguousarray(posture.reshape(n)), float(posture_stiffness),
                         float(posture_damping), float(max_force),
                         POSTURE_LAWS.index(posture_law), float(posture_energy))
    z = np.zeros
    state = LocalState(make_rls(theta0, covariance, outputs=n), z(n), z(n), z(n), z(l),
                       z((l, n)), np.zeros(1, dtype=np.int64), z((l, n)), z((n, p)), z(n), z(n),
                       z(l),
                       z(l), z(n), z((l, l)), z(l), z((l, l + 1)), z(n), z(n),
                       np.zeros(1, dtype=np.int64), np.full(1, float(posture_energy)), z(n),
                       z(n), np.zeros(1, dtype=np.int64), z((n, n)), z((l, n)), z((n, n)),
                       make_arm_data(arm))
    return params, state


@kernel
def limit_force(lp, ls, f):
    """Saturate the commanded end-effector force ``f`` (l,) at the device limit, in place.

    The limit is on the force's norm in task space, ``|f| <= lp.max_force``, and keeps
    its direction (a wall's normal force stays normal). Each limited sample is counted
    in ``ls.saturated``. Returns the factor ``f`` was scaled by (1.0 when within the
    limit), for a scheme whose torque is formed before its end-effector force.
    """
    limit = lp.max_force
    if not limit < math.inf:
        return 1.0
    acc = 0.0
    for i in range(f.shape[0]):
        acc += f[i] * f[i]
    norm = math.sqrt(acc)
    if not norm > limit:
        return 1.0
    scale = limit / norm
    for i in range(f.shape[0]):
        f[i] *= scale
    ls.saturated[0] += 1
    return scale


@kernel
def xd_index(l, i):
    """The index of ``xd_i`` in an end-effector state ``chi = [x, xd]`` of an
    ``l``-coordinate task (:func:`teledelay.signals.chi_layout`); ``x_i`` is at ``i``."""
    return l + i


@kernel
def end_effector_state(lp, ls, q, qd, chi):
    """``chi = [x - x0, J qd]`` (2 l,), the end-effector state of the paper; ``J`` and the
    drift ``Jdot qd`` in ``ls.J``, ``ls.jd``."""
    l = lp.x0.shape[0]
    arm_kinematics(lp.arm, ls.arm, lp.x0, q, qd, chi[0:l], chi[l:2 * l], ls.J, ls.jd)


@kernel
def local_adapt(lp, ls, qd, qdd_sensor):
    """RLS step (30)-(33) on the data of the previous sample, if adapting.

    ``qd`` is the current joint velocity (for ``"difference"``), ``qdd_sensor`` the
    accelerometer reading taken right after the previous torque update.
    """
    if lp.adapt == 0 or ls.has_prev[0] == 0:
        return
    n = qd.shape[0]
    qdd = ls.qdd  # the measured acceleration of the previous sample
    if lp.acceleration == _SENSOR:
        for i in range(n):
            qdd[i] = qdd_sensor[i]
    else:
        for i in range(n):
            qdd[i] = (qd[i] - ls.prev_qd[i]) / lp.dt
    # y = tau + s J^T f_ext at the previous sample (J(q) of that sample, kept by local_torque)
    J = ls.prev_J
    arm_regressor(lp.arm, ls.arm, ls.prev_q, ls.prev_qd, qdd, ls.Y)
    s = lp.ext_sign
    f = ls.prev_f
    for j in range(n):
        acc = 0.0
        for r in range(f.shape[0]):
            acc += J[r, j] * f[r]
        ls.y[j] = ls.prev_tau[j] + s * acc
    rls_update(ls.est, ls.Y, ls.y)


@kernel
def euclidean_null_projection(ls, J, v):
    """``v <- (I - J^+ J) v`` in place, ``J^+ = J^T (J J^T)^-1``: the part of ``v`` the
    tip does not see, nearest in the Euclidean norm (``ls.r``, ``JJt``, ``lam`` and
    ``work`` are its scratch)."""
    n = J.shape[1]
    l = J.shape[0]
    for r in range(l):
        acc = 0.0
        for i in range(n):
            acc += J[r, i] * v[i]
        ls.r[r] = acc
        for c in range(l):
            acc = 0.0
            for i in range(n):
                acc += J[r, i] * J[c, i]
            ls.JJt[r, c] = acc
    solve_square(ls.JJt, ls.r, ls.lam, ls.work)
    for i in range(n):
        acc = v[i]
        for r in range(l):
            acc -= J[r, i] * ls.lam[r]
        v[i] = acc


@kernel
def posture_acceleration(lp, q, qd, out):
    """``K_p (q_p - q) - K_d qd``: the null-space PD's joint acceleration."""
    for i in range(q.shape[0]):
        out[i] = lp.posture_stiffness * (lp.posture[i] - q[i]) - lp.posture_damping * qd[i]


@kernel
def local_torque(lp, ls, q, qd, xdd_des, f_ext, tau):
    """Computed-torque form of (9)/(10), (26)/(27): the torque for ``xdd_des``.

    Call after :func:`end_effector_state` (which leaves ``J(q)`` and ``Jdot qd`` in
    ``ls.J``, ``ls.jd``). Stores ``q, qd, tau, f_ext`` for the next :func:`local_adapt`.
    """
    J = ls.J
    n = q.shape[0]
    l = xdd_des.shape[0]
    for i in range(l):
        ls.r[i] = xdd_des[i] - ls.jd[i]
    if n > l:
        posture_acceleration(lp, q, qd, ls.qdd_null)
    # qdd_d = J^+ (xdd_d - Jdot qd) + (I - J^+ J) qdd_posture
    task_to_joint(J, ls.r, ls.qdd_null, ls.qdd, ls.JJt, ls.lam, ls.work)
    arm_regressor(lp.arm, ls.arm, q, qd, ls.qdd, ls.Y)
    theta = ls.est.theta
    s = lp.ext_sign
    p = theta.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(p):
            acc += ls.Y[i, j] * theta[j]
        # tau = Y(q, qd, qdd_d) theta_hat - s J^T f_ext               (26)/(27), D2
        jtf = 0.0
        for r in range(l):
            jtf += J[r, i] * f_ext[r]
        tau[i] = acc - s * jtf
    for i in range(n):
        ls.prev_q[i] = q[i]
        ls.prev_qd[i] = qd[i]
        ls.prev_tau[i] = tau[i]
    for r in range(l):
        ls.prev_f[r] = f_ext[r]
        for i in range(n):
            ls.prev_J[r, i] = J[r, i]
    ls.has_prev[0] = 1


# --------------------------------------------------------------------------- classical schemes


def gravity_parameters(arm, which):
    """Parameters of the gravity compensation of the classical schemes.

    ``"exact"``: the true parameters (the schemes assume gravity known); ``"model"``: the
    controllers' uncertain model (``uncertainty.mass_scale``). In the controllers'
    parametrisation (the base parameters of ``arm.theta_model``).
    """
    if which not in GRAVITY_MODELS:
        raise ValueError(f"gravity must be one of {', '.join(GRAVITY_MODELS)}")
    return np.array(arm.theta_base if which == "exact" else arm.theta_model, dtype=np.float64)


def make_kinematics(arm, dt, posture_stiffness=0.0, posture_damping=0.0,
                    posture_law="passive", posture_energy=1.0):
    """Local parameters and state for a scheme that only needs ``chi``, ``J`` and ``g``
    (and the arm's device limit ``arm.max_force``).

    Parameters
    ----------
    arm : ArmSetup
        The arm (its model, start, posture and device limit).
    dt : float
        The sampling period, s.
    posture_stiffness, posture_damping : float
        ``K_p`` (1/s^2) and ``K_d`` (1/s) of the posture term of a redundant arm.
    posture_law : {"passive", "euclidean"}
        The posture torque (:func:`posture_torque`; docs/derivation.md, section 9).
    posture_energy : float
        Capacity and initial level ``T_bar`` of the passive law's tank, J (``inf``: no
        tank, the spring always on and the guarantee lost).
    """
    return make_local(arm.model, arm.x0, 0.0, arm.theta_model, 1.0, adapt=False, dt=dt,
                      posture=arm.posture, posture_stiffness=posture_stiffness,
                      posture_damping=posture_damping, max_force=arm.max_force,
                      posture_law=posture_law, posture_energy=posture_energy)


@kernel
def gravity_compensated_torque(lp, ls, theta_g, q, qd, f, tau):
    """``tau = g(q) + J^T f`` (+ the null-space posture torque of a redundant arm).

    Gravity from the regressor at rest, ``g(q) = Y(q, 0, 0) theta_g``. Call after
    :func:`end_effector_state` (``J(q)`` in ``ls.J``) and once per control sample (the
    passive posture law keeps its energy account from one call to the next). For
    ``n > l`` the posture torque of :func:`posture_torque` is added.
    """
    J = ls.J
    n = q.shape[0]
    l = f.shape[0]
    p = theta_g.shape[0]
    zero = ls.zero
    arm_regressor(lp.arm, ls.arm, q, zero, zero, ls.Y)
    for i in range(n):
        acc = 0.0
        for j in range(p):
            acc += ls.Y[i, j] * theta_g[j]
        ls.grav[i] = acc
        for r in range(l):
            acc += J[r, i] * f[r]
        tau[i] = acc
    if n > l:
        posture_torque(lp, ls, theta_g, q, qd, tau)


@kernel
def _model_mass_matrix(lp, ls, theta_g, q, out):
    """``out = M_hat(q)``, the mass matrix of ``theta_g``: the one of the regressor,
    ``M_hat e_j = Y(q, 0, e_j) theta_g - g(q)``, in one pass (the arm's closed form, or
    the chain's CRBA on the full vector with the base parameters ``theta_g``), exactly
    symmetric (the damper's sign, (9.4))."""
    arm_mass_matrix(lp.arm, ls.arm, theta_g, q, out)


@kernel
def posture_torque(lp, ls, theta_g, q, qd, tau):
    """Add the posture torque ``tau_0`` of a redundant arm (``n > l``) to ``tau``.

    ``lp.posture_law`` (docs/derivation.md, section 9):

    ``"passive"`` (the default)
        ``tau_0 = W_hat a``, ``a = beta K_p (I - J^+ J) (q_p - q) - K_d qd`` (9.1)-(9.2),
        ``W_hat = M_hat - J^T Lambda_hat J = N_hat^T M_hat``, ``Lambda_hat = (J M_hat^-1
        J^T)^-1``, ``N_hat^T = I - J^T Lambda_hat J M_hat^-1`` the dynamically consistent
        null-space projector of the model: the same rest postures as ``"euclidean"``
        (``(I - J^+ J)(q_p - q) = 0``), but ``W_hat`` is symmetric positive
        semi-definite, so the damper dissipates for any model (9.4). The spring has no
        storage function; the whole term draws on a tank ``T`` (J) that books the
        energy it gives the arm over each period, ``T_k+1 = min(T_bar, T_k - tau_0,k^T
        (q_k+1 - q_k))`` (9.6), and the spring fades out, ``beta = min(1, T / (0.1
        T_bar))`` (9.5), as the tank empties: the term never gives the arm more than
        ``T_bar`` (9.7).
    ``"euclidean"``
        ``tau_0 = M_hat (I - J^+ J) (K_p (q_p - q) - K_d qd)`` (9.8), ``J^+ = J^T (J
        J^T)^-1``: the posture acceleration nearest in the Euclidean norm, made a torque
        by the model's mass matrix; it leaves the tip alone like the other but its
        power, damper included, has no sign.

    Both give the tip no acceleration when ``M_hat`` is the arm's mass matrix up to a
    factor, ``J M^-1 tau_0 = 0`` (9.3). ``ls.grav`` must hold ``g(q)``, ``ls.J`` ``J(q)``.
    """
    J = ls.J
    n = q.shape[0]
    l = J.shape[0]
    p = theta_g.shape[0]
    zero = ls.zero
    if lp.posture_law == _EUCLIDEAN:
        posture_acceleration(lp, q, qd, ls.qdd_null)
        euclidean_null_projection(ls, J, ls.qdd_null)  # (I - J^+ J) qdd_posture  (9.8)
        arm_regressor(lp.arm, ls.arm, q, zero, ls.qdd_null, ls.Y)
        for i in range(n):  # M (I - J^+ J) qdd_posture
            acc = -ls.grav[i]
            for j in range(p):
                acc += ls.Y[i, j] * theta_g[j]
            tau[i] += acc
        return
    # ------------------------------------------------------------------ "passive"
    if lp.posture_stiffness == 0.0 and lp.posture_damping == 0.0:
        return  # no posture term (nothing given, nothing booked)
    cap = lp.posture_energy
    tank = ls.tank
    if ls.has_null[0] == 1:  # the energy the torque held over the last period gave  (9.6)
        given = 0.0
        for i in range(n):
            given += ls.tau_null[i] * (q[i] - ls.q_null[i])
        tank[0] = min(cap, tank[0] - given)
    if not cap < math.inf:
        beta = 1.0
    elif tank[0] <= 0.0:
        beta = 0.0
    else:
        beta = min(1.0, tank[0] / (TANK_RAMP * cap))  # (9.5)
    _model_mass_matrix(lp, ls, theta_g, q, ls.Mhat)
    # a = beta K_p (I - J^+ J)(q_p - q) - K_d qd,  J^+ = J^T (J J^T)^-1          (9.1)
    a = ls.qdd_null
    for i in range(n):
        a[i] = lp.posture[i] - q[i]
    euclidean_null_projection(ls, J, a)
    for i in range(n):
        a[i] = beta * lp.posture_stiffness * a[i] - lp.posture_damping * qd[i]
    # tau_0 = W_hat a = M_hat a - J^T (J M_hat^-1 J^T)^-1 J a                   (9.2)
    solve_spd_rows(ls.Mhat, J, ls.JMinv, ls.chol)  # J M_hat^-1 (M_hat symmetric)
    for r in range(l):
        for c in range(l):
            acc = 0.0
            for i in range(n):
                acc += ls.JMinv[r, i] * J[c, i]
            ls.JJt[r, c] = acc
        acc = 0.0
        for i in range(n):
            acc += J[r, i] * a[i]
        ls.r[r] = acc
    solve_square(ls.JJt, ls.r, ls.lam, ls.work)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += ls.Mhat[i, j] * a[j]
        for r in range(l):
            acc -= J[r, i] * ls.lam[r]
        ls.tau_null[i] = acc
        ls.q_null[i] = q[i]
        tau[i] += acc
    ls.has_null[0] = 1
