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
``recorded``
    a person's recorded hand, the rows ``[t, x, y(, z)]`` of ``operator.file``
    (:mod:`teledelay.recording`), read with ``interpolation = "hold"`` as each row's
    position from its time until the next row's (``xd_h = 0``; the first row's before
    it), as the console's master station applied it; or with ``"linear"`` as
    waypoints.

The rows of a table reference are found by bisection (a recording has one row per
pointer event: 18,000 for five minutes at 60 Hz).
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import inline_kernel, kernel

__all__ = ["Operator", "REFERENCES", "INTERPOLATIONS", "make_operator", "operator_from_section",
           "hand_reference", "hand_reference_axis", "hand_force", "reference_extremes",
           "waypoint_rows"]

REFERENCES = ("step", "ramp", "smooth", "sine", "waypoints", "none", "recorded")
INTERPOLATIONS = ("hold", "linear")
# what the compiled code reads in ``Operator.reference``: the index in REFERENCES, with a
# recording read "linear" coded as waypoints (the same reading of the same rows)
_STEP, _RAMP, _SMOOTH, _SINE, _WAYPOINTS, _NONE, _HOLD = range(len(REFERENCES))

Operator = namedtuple(
    "Operator",
    ["kh", "bh", "alpha0", "reference", "target", "onset", "rise_time", "frequency",
     "rows"],
)
Operator.__doc__ = """Parameters of the PD hand (plain floats, tuples and arrays, see the module).

``target`` and ``alpha0`` have one entry per task coordinate (2 or 3); ``rows`` holds
the rows ``[t, x, y]`` or ``[t, x, y, z]`` of the waypoints or the recording one after
the other, in one flat array (:func:`waypoint_rows` gives them as a table)."""


def make_operator(kh, bh, target, reference="step", alpha0=None, onset=0.0,
                  rise_time=1.0, frequency=0.5, waypoints=None, recording=None,
                  interpolation="hold"):
    """Build the :class:`Operator` tuple the simulation loop reads (task from ``target``).

    ``waypoints``: the rows of the ``"waypoints"`` reference; ``recording``: those of the
    ``"recorded"`` one (:func:`teledelay.recording.read_recording`), read between rows
    as ``interpolation`` says (``"hold"`` or ``"linear"``).
    """
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {', '.join(REFERENCES)}")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}")
    target = _vector(target)
    l = len(target)
    alpha0 = (0.0,) * l if alpha0 is None else _vector(alpha0)
    if len(alpha0) != l:
        raise ValueError(f"alpha0 has {len(alpha0)} entries for a task of {l}")
    code = REFERENCES.index(reference)
    table = waypoints
    if reference == "recorded":
        if recording is None or len(recording) == 0:
            raise ValueError("the recorded reference needs the rows of a recording")
        table = recording
        code = _HOLD if interpolation == "hold" else _WAYPOINTS
    wp = np.zeros((1, 1 + l)) if table is None or len(table) == 0 else np.asarray(
        table, dtype=np.float64).reshape(-1, 1 + l)
    # Vectors as tuples of floats (read at every RK4 stage), the waypoints as one flat
    # array: the plant's model, which holds the operator, is handed by value to its
    # kernels, and a two-dimensional array in it made one master RK4 step 2.7 times
    # slower than the slave's (490 ns against 180 ns, compiled; a flat one: 180 ns).
    return Operator(float(kh), float(bh), alpha0, code, target, float(onset),
                    float(rise_time), float(frequency), np.ascontiguousarray(wp).ravel())


def waypoint_rows(op):
    """The rows of the operator's waypoints or recording as a table, one row
    ``[t, x, y(, z)]`` each (a view)."""
    return op.rows.reshape(-1, 1 + len(op.target))


def operator_from_section(section):
    """The :class:`Operator` of a validated ``[operator]`` scenario section (a recorded
    reference reads ``operator.file``, :func:`teledelay.recording.load_recording`)."""
    op = section
    recording, interpolation = None, "hold"
    if op["reference"] == "recorded":
        from ..recording import load_recording

        recording = load_recording(op["file"], len(op["target"]))
        interpolation = op["interpolation"]
    return make_operator(op["kh"], op["bh"], op["target"], op["reference"], op["alpha0"],
                         op["onset"], op["rise_time"], op["frequency"], op["waypoints"],
                         recording, interpolation)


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
def _row_at(w, width, t):
    """The last row of the table ``w`` (rows of ``width`` one after the other, times
    increasing) whose time is <= ``t``; -1 if none. By bisection."""
    lo = -1  # row lo's time is <= t (or lo = -1), row hi's is not (or hi = n)
    hi = w.shape[0] // width
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if w[mid * width] <= t:
            lo = mid
        else:
            hi = mid
    return lo


@inline_kernel
def hand_reference_axis(op, t, i):
    """The operator's intended position and velocity along task axis ``i`` at ``t``."""
    if op.reference == _WAYPOINTS or op.reference == _HOLD:
        w = op.rows  # rows [t, x, y(, z)], one after the other
        width = 1 + len(op.target)
        n = w.shape[0] // width
        if t <= w[0]:
            return w[1 + i], 0.0
        r = _row_at(w, width, t)  # >= 0: t is past the first row
        if op.reference == _HOLD or r == n - 1:
            return w[r * width + 1 + i], 0.0
        a0 = r * width  # row r, then row r + 1: t in [t_r, t_r+1)
        a1 = a0 + width
        span = w[a1] - w[a0]
        a = (t - w[a0]) / span
        v = (w[a1 + 1 + i] - w[a0 + 1 + i]) / span
        return w[a0 + 1 + i] + a * span * v, v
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
    if op.reference == _WAYPOINTS or op.reference == _HOLD:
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
    """Hand reference positions (m, l) the operator asks for over ``[0, duration]``:
    ``samples`` instants evenly spread, and the position of every row of a table
    reference that the run reaches.

    Used by scenario validation to check that every requested position is reachable.
    """
    l = len(op.target)
    x = np.empty(l)
    xd = np.empty(l)
    times = np.linspace(0.0, duration, samples)
    pts = np.empty((times.size, l))
    for i, t in enumerate(times):
        hand_reference(op, float(t), x, xd)
        pts[i] = x
    if op.reference == _WAYPOINTS or op.reference == _HOLD:
        rows = waypoint_rows(op)
        pts = np.concatenate([pts, rows[rows[:, 0] <= duration, 1:]])
    return pts
