"""An environment estimate that can represent a wall: ``controller.estimator = "contact"``.

The paper's estimate (34)-(37), ``f_e = Theta_e chi_s``, is linear in the slave state: it
has no offset, so a wall standing away from the start (and the free-motion samples,
fitted with ``f_e = 0`` too, without forgetting) leave it a secant through the origin,
far softer than the wall (``docs/derivation.md``, section 5). Here the environment is
modelled along the wall's normal (the task's x axis) as the affine spring-damper

    f_e = k (x - x_c) + b xd    in contact (x >= x_c),    0 out of contact,

estimated as ``f_e = theta . [x, xd, 1]`` with ``theta = [k, b, -k x_c]`` by recursive
least squares with exponential forgetting, on the packets received while the slave
reported contact (``f_e,x > 0``) only. The estimate itself is left unconstrained (a
clip inside the recursion would bias it for good in its weakly excited directions);
the constraint ``k >= 0``, ``b >= 0`` is applied where the estimate is used
(:func:`contact_force`, :func:`used_stiffness`, :func:`used_damping`). Forgetting is suspended while the covariance's trace exceeds its initial
value, so that the unexcited directions of a slave resting against the wall do not wind
the covariance up. Out of contact, and before any contact was seen, the estimate is
zero: the master renders no environment force.

*The prior.* The recursion runs on the regressor in the scale of the data it expects,

    y = [(x - x_1) / LENGTH_SCALE, xd / VELOCITY_SCALE, 1],

``x_1`` the first contact sample's position, and starts from ``theta_n = 0`` with
``P_0 = covariance I`` in these units (``controller.environment_covariance``, the same
number as the paper's estimator's ``P_e,0``). An RLS started at ``P_0`` minimises the
data's squared error plus the prior term ``theta_n^T P_0^-1 theta_n``: on exact data
(a wall is exactly this affine map in contact) its error is ``Lambda_N P_N P_0^-1
(0 - theta_n)`` (``Lambda_N`` the product of the forgetting factors applied,
:func:`prior_bias`), the prior's weight over the information. A stiff wall is entered
by little, so its stiffness is carried by a small regressor: in metres from ``x = 0``,
``P_0 = 1000 I`` outweighed the data of a 1000 N/m wall for longer than a 40 s run (and
its weight on ``-k x_c`` pulled ``k`` down with it). :data:`LENGTH_SCALE` is the
penetration of the stiffest wall declared, :data:`STIFFEST_WALL`, under
:data:`FORCE_SCALE`: with it the default prior biases ``k`` and ``b`` by less than
0.01 % after 10 s of the excitation of ``docs/derivation.md``, section 5, on walls from
10 to 10 000 N/m (``examples/estimator_study.py``; 1 N/m in the tests).
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel

__all__ = ["ContactEstimate", "make_contact_estimate", "contact_update", "contact_force",
           "contact_point", "used_stiffness", "used_damping", "prior_bias", "ESTIMATORS",
           "STIFFEST_WALL", "FORCE_SCALE", "LENGTH_SCALE", "VELOCITY_SCALE"]

ESTIMATORS = ("paper", "contact")
"""``controller.estimator``: the paper's linear estimate (34)-(37), or this module's."""

STIFFEST_WALL = 1.0e4
"""N/m: the stiffest wall the default prior is made for (the range is 1 to 10 000 N/m)."""

FORCE_SCALE = 1.0
"""N: the contact force the prior's scales are taken at (the scenarios' forces are 0.1-1 N)."""

LENGTH_SCALE = FORCE_SCALE / STIFFEST_WALL
"""m (0.1 mm): the unit of the penetration regressor, the stiffest wall's under FORCE_SCALE."""

VELOCITY_SCALE = LENGTH_SCALE / 1.0
"""m/s: the unit of the velocity regressor, LENGTH_SCALE per second."""

ContactEstimate = namedtuple("ContactEstimate", ["theta", "P", "Py", "trace0", "updates",
                                                 "theta_n", "scale", "centre", "memory"])
ContactEstimate.__doc__ = """theta (3,): [k, b, -k x_c]; P (3, 3): covariance of theta_n;
Py (3,): workspace; trace0: the initial trace of P; updates (1,) int: packets used;
theta_n (3,): the estimate in the regressor's units, [k l, b v, f_e at x_1]; scale (2,):
[l, v], the units of the penetration and velocity regressors; centre (1,): x_1, the
position the penetration is counted from (NaN: the first contact sample's); memory (1,):
Lambda_N, the product of the forgetting factors applied (the prior's remaining weight)."""


def make_contact_estimate(covariance, length=LENGTH_SCALE, velocity=None, centre=np.nan):
    """An empty estimate (``theta = 0``, ``P = covariance I`` in the regressor's units).

    ``length`` (m) and ``velocity`` (m/s, default ``length`` per second) are the units of
    the penetration and velocity regressors, ``centre`` (m) the position penetration is
    counted from (NaN: the first contact sample's). ``length = 1, centre = 0`` is the
    estimate before the scales: ``P_0 = covariance I`` in metres, from ``x = 0``.
    """
    length = float(length)
    velocity = length if velocity is None else float(velocity)
    if not (length > 0.0 and velocity > 0.0):
        raise ValueError("the regressor's scales must be positive")
    return ContactEstimate(np.zeros(3), float(covariance) * np.eye(3), np.zeros(3),
                           3.0 * float(covariance), np.zeros(1, dtype=np.int64), np.zeros(3),
                           np.array([length, velocity]), np.array([float(centre)]),
                           np.ones(1))


@kernel
def contact_update(est, x, xd, f, forgetting):
    """One RLS step on a contact sample ``f = theta . [x, xd, 1]``."""
    if est.centre[0] != est.centre[0]:  # NaN: penetration is counted from the first sample
        est.centre[0] = x
    y0 = (x - est.centre[0]) / est.scale[0]
    y1 = xd / est.scale[1]
    y2 = 1.0
    th, P, Py = est.theta_n, est.P, est.Py
    for i in range(3):
        Py[i] = P[i, 0] * y0 + P[i, 1] * y1 + P[i, 2] * y2
    s = Py[0] * y0 + Py[1] * y1 + Py[2] * y2
    trace = P[0, 0] + P[1, 1] + P[2, 2]
    lam = forgetting if trace <= est.trace0 else 1.0
    s += lam
    e = f - (th[0] * y0 + th[1] * y1 + th[2] * y2)
    for i in range(3):
        th[i] += Py[i] / s * e
    for i in range(3):
        for j in range(3):
            P[i, j] = (P[i, j] - Py[i] * Py[j] / s) / lam
    est.memory[0] *= lam
    k = th[0] / est.scale[0]
    est.theta[0] = k
    est.theta[1] = th[1] / est.scale[1]
    est.theta[2] = th[2] - k * est.centre[0]
    est.updates[0] += 1


def prior_bias(est, theta):
    """The error the prior leaves in the estimate after exact data of the wall ``theta``
    (``[k, b, -k x_c]``): ``Lambda_N P_N P_0^-1 (0 - theta_n)``, in the units of ``theta``.

    From the information form of the update, ``P_N^-1 = Lambda_N P_0^-1 + sum_j
    (Lambda_N / Lambda_j) y_j y_j^T`` and ``P_N^-1 theta_N = sum_j (Lambda_N /
    Lambda_j) y_j f_j``: with ``f_j = y_j . theta_n`` the data cancel and only the prior's
    term is left (``docs/derivation.md``, section 5). Before any update: ``-theta``.
    """
    k, b, c = (float(v) for v in theta)
    length, velocity = est.scale
    centre = est.centre[0] if est.updates[0] > 0 else 0.0
    theta_n = np.array([k * length, b * velocity, c + k * centre])
    p0 = est.trace0 / 3.0
    err_n = -est.memory[0] / p0 * (est.P @ theta_n)
    return np.array([err_n[0] / length, err_n[1] / velocity,
                     err_n[2] - err_n[0] / length * centre])


@kernel
def used_stiffness(est):
    """``max(k_hat, 0)``: a wall does not pull the slave in."""
    return est.theta[0] if est.theta[0] > 0.0 else 0.0


@kernel
def used_damping(est):
    """``max(b_hat, 0)``: a wall does not feed energy in."""
    return est.theta[1] if est.theta[1] > 0.0 else 0.0


@kernel
def contact_force(est, x, xd):
    """The estimated normal force at ``(x, xd)``: zero out of contact, never pulling."""
    k = used_stiffness(est)
    if not k > 0.0:
        return 0.0
    if k * x + est.theta[2] < 0.0:  # x < x_c
        return 0.0
    f = k * x + used_damping(est) * xd + est.theta[2]
    return f if f > 0.0 else 0.0


@kernel
def contact_point(est):
    """``x_c`` of the estimate (NaN before a stiffness was learnt)."""
    k = est.theta[0]
    return -est.theta[2] / k if k > 0.0 else np.nan
