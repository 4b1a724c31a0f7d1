"""A hand reference fed to a running master station from outside: a person's pointer.

The paper's hand (:mod:`teledelay.models.operator`) pulls the master towards the
position ``x_h`` the operator has in mind. At a console the person's pointer *is*
``x_h``: its positions arrive at the page's event rate (60 Hz or so, irregular), and
the master station, at each control sample ``k``, takes the newest one that came and
holds it over the period that follows, ``(t_k, t_k+1]``, with ``xd_h = 0``: a
zero-order hold at the control rate, which adds at most one control period (1 ms at
the paper's rate) to the path from a pointer event to the hand, beyond the event rate
of the page itself.

Each change is one row ``(t_k + STAMP T, x_h)`` of the operator's table, read by the
compiled plant as the ``"recorded"`` reference with ``interpolation = "hold"`` reads a
file; those rows are the session's ``operator.csv``, so that ``teledelay run`` of a
session replays what the person did, the plant evaluating the very same numbers. The
row is stamped a millionth of a period after ``t_k`` (:data:`STAMP`): the plant
evaluates the hand at ``t_k`` twice, at the last RK4 stage of the period before (when
the station could not know the new position yet) and at the sense of sample ``k``, and
both must see the old row in the replay as they did live; the first evaluation after,
the first RK4 stage of the period, is half a substep later (``T / (2 substeps)``,
0.125 ms at the paper's rate), and rounding in the stage times is below 1e-13 s over
hours.

:class:`LiveHand` is the table and its rows; :class:`HandInput` reads positions from a
pipe, one line ``x,y`` (or ``x,y,z``) each, without ever blocking the loop, and refuses
what is not a finite position within :data:`LIMIT` of the start pose.
"""

import math
import os

import numpy as np

from ..models.operator import make_operator, waypoint_rows

__all__ = ["LiveHand", "HandInput", "LIMIT", "READ_BYTES", "STAMP"]

STAMP = 1e-6  # of a control period: how long after t_k the row of sample k is stamped
LIMIT = 2.0  # m: the largest displacement of the hand a station takes from its input
READ_BYTES = 65536  # the most a station reads of its hand input in one sample


class LiveHand:
    """The master's hand, its reference set sample by sample from outside.

    Parameters
    ----------
    operator : :data:`~teledelay.models.operator.Operator`
        The scenario's hand: its gains ``kh``, ``bh``, ``alpha0`` and task are kept, its
        reference replaced by the rows set here.
    samples : int
        The samples of the run: the table has room for a change at every one.
    dt : float
        The control period, s.

    Before the first position arrives the hand is at the start pose (``x_h = 0``).
    """

    def __init__(self, operator, samples, dt):
        l = len(operator.target)
        # one row per sample at most, the unwritten ones at t = inf (never reached)
        table = np.full((int(samples) + 1, 1 + l), np.inf)
        table[0] = 0.0
        self.operator = make_operator(operator.kh, operator.bh, operator.target, "recorded",
                                      operator.alpha0, recording=table, interpolation="hold")
        self.table = waypoint_rows(self.operator)  # the operator's own memory
        if not np.shares_memory(self.table, self.operator.rows):
            raise RuntimeError("the hand's table is not the operator's own")
        self.count = 1  # rows written
        self.l = l
        self.dt = float(dt)

    def apply(self, k, t, x):
        """The position ``x`` (l,) read at sample ``k`` (time ``t``), from just after
        ``t`` on."""
        x = np.asarray(x, dtype=np.float64)
        last = self.table[self.count - 1]
        if k == 0:
            last[1:] = x  # at the start: the first row itself, from t = 0 on
            return
        if np.array_equal(last[1:], x):
            return
        if self.count >= self.table.shape[0]:
            raise RuntimeError("the hand's table is full: more changes than samples")
        row = self.table[self.count]
        row[1:] = x
        row[0] = t + STAMP * self.dt  # the time last: the row is read from then on
        self.count += 1

    def rows(self):
        """The rows written, ``[t, x, y(, z)]`` (a copy): the session's ``operator.csv``."""
        return self.table[:self.count].copy()


class HandInput:
    """Positions read from a pipe (or any file descriptor), never blocking.

    One line per position, ``x,y`` or ``x,y,z`` (m, from the start pose, as many as the
    task has coordinates). :meth:`poll` reads what has come (at most
    :data:`READ_BYTES`) and returns the newest valid position, or None; a line that is
    not ``l`` finite numbers, or whose position is farther than ``limit`` from the start
    pose, is refused and counted (:attr:`refused`), and the hand keeps its last
    position. The end of the input (the writer closed it) is kept in :attr:`closed`.
    """

    def __init__(self, fd, l, limit=LIMIT):
        self.fd = int(fd)
        os.set_blocking(self.fd, False)
        self.l = int(l)
        self.limit = float(limit)
        self.pending = b""
        self.received = 0
        self.refused = 0
        self.closed = False

    def poll(self):
        if self.closed:
            return None
        try:
            data = os.read(self.fd, READ_BYTES)
        except BlockingIOError:
            return None
        except OSError:
            self.closed = True
            return None
        if not data:
            self.closed = True
            return None
        lines = (self.pending + data).split(b"\n")
        self.pending = lines.pop()  # an incomplete last line waits for its end
        if len(self.pending) > READ_BYTES:  # no line is that long: junk
            self.pending = b""
            self.refused += 1
        newest = None
        for line in lines:
            x = self._parse(line)
            if x is not None:
                newest = x
        return newest

    def _parse(self, line):
        line = line.strip()
        if not line:
            return None
        self.received += 1
        try:
            x = np.array([float(v) for v in line.split(b",")], dtype=np.float64)
        except ValueError:
            self.refused += 1
            return None
        if x.shape != (self.l,) or not np.all(np.isfinite(x)) or \
                not math.hypot(*x) <= self.limit:  # hypot: no overflow for 1e200
            self.refused += 1
            return None
        return x
