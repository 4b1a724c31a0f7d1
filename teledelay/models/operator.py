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
           "hand_reference_axis", "hand_force", "reference_extremes", "waypoint_rows"]

REFERENCES = ("step", "ramp", "smooth", "sine", "waypoints", "none")
_STEP, _RAMP, _SMOOTH, _SINE, _WAYPOINTS, _NONE = range(len(REFERENCES))

Operator = namedtuple(
    "Operator",
    ["kh", "bh", "alpha0", "reference", "target", "onset", "rise_time", "frequency",
     "waypoints"],
)
Operator.__doc__ = """Parameters of the PD hand (plain floats, tuples and arrays, see the module).

``target`` and ``alpha0`` have one entry per task coordinate (2 or 3); ``waypoints`` holds
the rows ``[t, x, y]`` or ``[t, x, y, z]`` one after the other, in one flat array
(:func:`waypoint_rows` gives them as a table)."""


def make_operator(kh, bh, target, reference="step", alpha0=None, onset=0.0,
                  rise_time=1.0, frequency=0.5, waypoints=None):
    """Build the :class:`Operator` tuple the simulation loop reads (task from ``target``)."""
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {', '.join(REFERENCES)}")
    target = _vector(target)
    l = len(target)
    alpha0 = (0.0,) * l if alpha0 is None else _vector(alpha0)
    if len(alpha0) != l:
        raise ValueError(f"alpha0 has {len(alpha0)} entries for a task of {l}")
    wp = np.zeros((1, 1 + l)) if waypoints is None or len(waypoints) == 0 else np.asarray(
        waypoints, dtype=np.float64).reshape(-1, 1 + l)
    # Vectors as tuples of floats (read at every RK4 stage), the waypoints as one flat
    # array: the plant's model, which holds the operator, is handed by value to its
    # kernels, and a two-dimensional array in it made one master RK4 step 2.7 times
    # slower than the slave's (490 ns against 180 ns, compiled; a flat one: 180 ns).
    return Operator(float(kh), float(bh), alpha0, REFERENCES.index(reference), target,
                    float(onset), float(rise_time), float(frequency),
                    np.ascontiguousarray(wp).ravel())


def waypoint_rows(op):
    """The operator's waypoints as a table, one row ``[t, x, y(, z)]`` each (a view)."""
    return op.waypoints.reshape(-1, 1 + len(op.target))


def operator_from_section(section):
    """The :class:`Operator` of a validated ``[operator]`` scenario section."""
    op = section
    return make_operator(op["kh"], op["bh"], op["target"], op["reference"], op["alpha0"],
                         op["onset"], op["rise_time"], op["frequency"], op["waypoints"])


def _vector(v):
    return tuple(float(x) for x in np.asarray(v, dtype=np.float64).ravel())


@inline_kernel
def _shape(op, t):
    """``(shape, rate)`` of the non-waypoint references: ``x_h = target shape(t)``."""
    kind = op.reference
    tau = t - op.onset
    shape = 0.0
    rate = 0.0
    if kind == _NONE or tau < 0.0:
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
    return shape, rate


@inline_kernel
def hand_reference_axis(op, t, i):
    """The operator's intended position and velocity along task axis ``i`` at ``t``."""
    if op.reference == _WAYPOINTS:
        w = op.waypoints  # rows [t, x, y(, z)], one after the other
        width = 1 + len(op.target)
        n = w.shape[0] // width
        if t <= w[0]:
            return w[1 + i], 0.0
        for r in range(n - 1):
            a0 = r * width  # row r, then row r + 1
            a1 = a0 + width
            if t < w[a1]:
                span = w[a1] - w[a0]
                a = (t - w[a0]) / span
                v = (w[a1 + 1 + i] - w[a0 + 1 + i]) / span
                return w[a0 + 1 + i] + a * span * v, v
        return w[(n - 1) * width + 1 + i], 0.0
    shape, rate = _shape(op, t)
    return op.target[i] * shape, op.target[i] * rate


@kernel
def hand_reference(op, t, x_out, xd_out):
    """The intended hand position and velocity (l,) into arrays."""
    for i in range(x_out.shape[0]):
        x_out[i], xd_out[i] = hand_reference_axis(op, t, i)


@inline_kernel
def hand_force(op, t, x_m, xd_m, out):
    """Hand force on the master, ``alpha_0 + K_h (x_h - x_m) + B_h (xd_h - xd_m)``.

    The plant evaluates it at every RK4 stage: the reference's shape is computed once
    for all axes (what :func:`hand_reference_axis` gives, axis by axis)."""
    if op.reference == _WAYPOINTS:
        for i in range(out.shape[0]):
            h, hd = hand_reference_axis(op, t, i)
            out[i] = op.alpha0[i] + op.kh * (h - x_m[i]) + op.bh * (hd - xd_m[i])
        return
    shape, rate = _shape(op, t)
    for i in range(out.shape[0]):
        target = op.target[i]
        out[i] = (op.alpha0[i] + op.kh * (target * shape - x_m[i])
                  + op.bh * (target * rate - xd_m[i]))


def reference_extremes(op, duration, samples=2001):
    """Hand reference positions (samples, l) the operator asks for over ``[0, duration]``.

    Used by scenario validation to check that every requested position is reachable.
    """
    l = len(op.target)
    x = np.empty(l)
    xd = np.empty(l)
    times = np.linspace(0.0, duration, samples)
    if op.reference == _WAYPOINTS:
        times = np.concatenate([times, waypoint_rows(op)[:, 0]])
    pts = np.empty((times.size, l))
    for i, t in enumerate(times):
        hand_reference(op, float(t), x, xd)
        pts[i] = x
    return pts
