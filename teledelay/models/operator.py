"""The human operator: a PD hand that pulls the master towards a reference.

Section 6 of the paper models the hand as a PD controller around the trajectory the
operator has in mind::

    f_h = alpha_0 + K_h (x_h(t) - x_m) + B_h (xd_h(t) - xd_m)

with ``K_h = 5`` N/m, ``B_h = 0.7`` N s/m and ``x_h`` a 0.2 m step in x. With
``reference = "none"`` (``x_h = 0``) this is the form (3) of the paper,
``f_h = alpha_0 - K_h x_m - B_h xd_m``, where ``alpha_0`` is a constant non-passive
force. Positions are end-effector displacements from the start pose.

References
----------
``step``
    ``x_h = target`` from ``onset`` on (``xd_h = 0``: the step's impulse is not fed
    to the damper).
``ramp``
    linear from 0 to ``target`` over ``rise_time`` starting at ``onset``.
``smooth``
    minimum-jerk (quintic) move from 0 to ``target`` over ``rise_time``.
``sine``
    ``target * sin(2 pi frequency (t - onset))`` from ``onset`` on.
``waypoints``
    piecewise-linear through rows ``[t, x, y]``; held before the first and after
    the last row.
``none``
    ``x_h = 0``: the hand only resists, as in eq. (3).
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import inline_kernel, kernel

__all__ = ["Operator", "REFERENCES", "make_operator", "operator_from_section", "hand_reference",
           "hand_reference_xy", "hand_force", "hand_force_xy"]

REFERENCES = ("step", "ramp", "smooth", "sine", "waypoints", "none")
_STEP, _RAMP, _SMOOTH, _SINE, _WAYPOINTS, _NONE = range(len(REFERENCES))

Operator = namedtuple(
    "Operator",
    ["kh", "bh", "alpha0", "reference", "target", "onset", "rise_time", "frequency",
     "waypoints"],
)
Operator.__doc__ = """Parameters of the PD hand (plain floats and arrays, see the module)."""


def make_operator(kh, bh, target, reference="step", alpha0=(0.0, 0.0), onset=0.0,
                  rise_time=1.0, frequency=0.5, waypoints=None):
    """Build the :class:`Operator` tuple the simulation loop reads."""
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {', '.join(REFERENCES)}")
    wp = np.zeros((1, 3)) if waypoints is None or len(waypoints) == 0 else np.asarray(
        waypoints, dtype=np.float64).reshape(-1, 3)
    # vectors as tuples of floats: no reference counting where the plant reads them
    return Operator(float(kh), float(bh), _pair(alpha0), REFERENCES.index(reference), _pair(target),
                    float(onset), float(rise_time), float(frequency),
                    np.ascontiguousarray(wp))


def operator_from_section(section):
    """The :class:`Operator` of a validated ``[operator]`` scenario section."""
    op = section
    return make_operator(op["kh"], op["bh"], op["target"], op["reference"], op["alpha0"],
                         op["onset"], op["rise_time"], op["frequency"], op["waypoints"])


def _pair(v):
    a, b = (float(x) for x in np.asarray(v, dtype=np.float64).reshape(2))
    return (a, b)


@inline_kernel
def hand_reference_xy(op, t):
    """The operator's intended hand position and velocity, ``(x, y, xd, yd)`` at ``t``."""
    kind = op.reference
    tau = t - op.onset
    shape = 0.0
    rate = 0.0
    if kind == _NONE:
        shape = 0.0
    elif kind == _WAYPOINTS:
        w = op.waypoints
        n = w.shape[0]
        if t <= w[0, 0]:
            return w[0, 1], w[0, 2], 0.0, 0.0
        for i in range(n - 1):
            if t < w[i + 1, 0]:
                span = w[i + 1, 0] - w[i, 0]
                a = (t - w[i, 0]) / span
                vx = (w[i + 1, 1] - w[i, 1]) / span
                vy = (w[i + 1, 2] - w[i, 2]) / span
                return w[i, 1] + a * span * vx, w[i, 2] + a * span * vy, vx, vy
        return w[n - 1, 1], w[n - 1, 2], 0.0, 0.0
    elif tau < 0.0:
        shape = 0.0
    elif kind == _STEP:
        shape = 1.0
    elif kind == _RAMP:
        if tau < op.rise_time:
            shape = tau / op.rise_time
            rate = 1.0 / op.rise_time
        else:
            shape = 1.0
    elif kind == _SMOOTH:
        if tau < op.rise_time:
            s = tau / op.rise_time
            shape = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
            rate = 30.0 * s * s * (1.0 - s) * (1.0 - s) / op.rise_time
        else:
            shape = 1.0
    elif kind == _SINE:
        w = 2.0 * math.pi * op.frequency
        shape = math.sin(w * tau)
        rate = w * math.cos(w * tau)
    return (op.target[0] * shape, op.target[1] * shape, op.target[0] * rate,
            op.target[1] * rate)


@kernel
def hand_reference(op, t, x_out, xd_out):
    """:func:`hand_reference_xy` into arrays."""
    x_out[0], x_out[1], xd_out[0], xd_out[1] = hand_reference_xy(op, t)


@inline_kernel
def hand_force_xy(op, t, x, y, xd, yd):
    """Hand force on the master, ``alpha_0 + K_h (x_h - x_m) + B_h (xd_h - xd_m)``."""
    hx, hy, hxd, hyd = hand_reference_xy(op, t)
    return (op.alpha0[0] + op.kh * (hx - x) + op.bh * (hxd - xd),
            op.alpha0[1] + op.kh * (hy - y) + op.bh * (hyd - yd))


@kernel
def hand_force(op, t, x_m, xd_m, out):
    """:func:`hand_force_xy` for array arguments, into ``out``."""
    out[0], out[1] = hand_force_xy(op, t, x_m[0], x_m[1], xd_m[0], xd_m[1])


def reference_extremes(op, duration, samples=2001):
    """Hand reference positions the operator asks for over ``[0, duration]``.

    Used by scenario validation to check that every requested position is reachable.
    """
    x = np.empty(2)
    xd = np.empty(2)
    times = np.linspace(0.0, duration, samples)
    if op.reference == _WAYPOINTS:
        times = np.concatenate([times, op.waypoints[:, 0]])
    pts = np.empty((times.size, 2))
    for i, t in enumerate(times):
        hand_reference(op, float(t), x, xd)
        pts[i] = x
    return pts
