"""A recorded hand reference: the ``operator.csv`` file that ``operator.file`` names.

A recording is the trajectory a person's hand had in mind, ``x_h(t)``, as rows of a
CSV file with one header line::

    t,x,y            (a planar task; t,x,y,z for a spatial one)
    0.000,0.0,0.0
    0.016,0.0012,0.0
    ...

``t`` in seconds from the run's start, strictly increasing and >= 0; positions in metres,
displacements of the hand from the master's start pose, as in the trace. The console's
master station writes one (a row whenever the person's pointer moved, at the control
sample the new position took effect), and ``operator.reference = "recorded"`` replays it
in any run (:mod:`teledelay.models.operator` reads it between rows).

:func:`read_recording` checks a file and refuses it in one line naming ``operator.file``;
:func:`load_recording` is the same, kept in memory for as long as the file is unchanged
(a sweep validates and builds many runs of one recording); :func:`write_recording` writes
one.
"""

import functools
import os
import pathlib

import numpy as np

from .keys import ScenarioError

__all__ = ["KEY", "MAX_ROWS", "header", "read_recording", "load_recording", "version",
           "write_rows", "write_recording", "resolve_path"]

KEY = "operator.file"
MAX_ROWS = 10_000_000  # rows one recording may hold (80 MB per column): a bound on memory


def header(l):
    """The header line's columns for a task of ``l`` coordinates."""
    return ["t"] + list("xyz"[:l])


def resolve_path(text, folder=None):
    """The absolute path of ``operator.file``: relative to the scenario file's folder when
    the file is there, else to the working folder (as a URDF path is)."""
    path = pathlib.Path(os.path.expanduser(text))
    if not path.is_absolute() and folder is not None and (pathlib.Path(folder) / path).is_file():
        path = pathlib.Path(folder) / path
    return str(path.resolve())


def _refuse(path, why):
    raise ScenarioError(f"{KEY}: {path}: {why}")


def read_recording(path, l):
    """The rows ``[t, x, y(, z)]`` (m, 1 + l) of the recording at ``path``, checked.

    Refused, in one line naming ``operator.file``: a file that cannot be read, a header
    other than ``t,x,y`` (or ``t,x,y,z`` for ``l = 3``), a row that is not ``1 + l``
    numbers, a value that is not finite, times below 0 or not strictly increasing, no
    row, or more than :data:`MAX_ROWS`.
    """
    want = header(l)
    try:
        with open(path, "r", encoding="utf-8", newline="") as fh:
            first = fh.readline()
            got = [c.strip() for c in first.strip().split(",")]
            if got != want:
                other = header(5 - l) if l in (2, 3) else None
                hint = (f" (that is a task of {5 - l} coordinates)" if got == other else "")
                _refuse(path, f"the header must be {','.join(want)} for a task of {l} "
                              f"coordinates, got {first.strip()[:60]!r}{hint}")
            rows = _parse(fh, path, len(want))
    except ScenarioError:
        raise
    except FileNotFoundError:
        _refuse(path, "no such file")
    except IsADirectoryError:
        _refuse(path, "is a folder, not a CSV file")
    except UnicodeDecodeError:
        _refuse(path, "not a text file (a recording is UTF-8 CSV)")
    except OSError as exc:
        _refuse(path, f"cannot be read ({exc.strerror})")
    if rows.shape[0] == 0:
        _refuse(path, "holds no row after its header")
    bad = ~np.isfinite(rows)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        _refuse(path, f"line {r + 2}: {want[c]} = {float(rows[r, c])!r} is not a finite number")
    t = rows[:, 0]
    if t[0] < 0.0:
        _refuse(path, f"line 2: t = {t[0]:g} s; times must be >= 0")
    steps = np.diff(t)
    if steps.size and not np.all(steps > 0.0):
        r = int(np.argmax(~(steps > 0.0))) + 1
        _refuse(path, f"line {r + 2}: t = {t[r]:.9g} s after {t[r - 1]:.9g} s; times must "
                      f"increase strictly")
    return rows


def _parse(fh, path, width):
    """The rows after the header as an array; a malformed row is refused with its line."""
    rows = []
    for number, line in enumerate(fh, start=2):
        text = line.strip()
        if not text:
            continue
        cells = text.split(",")
        if len(cells) != width:
            _refuse(path, f"line {number}: {len(cells)} values, expected {width} "
                          f"({','.join(header(width - 1))})")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            _refuse(path, f"line {number}: {text[:60]!r} is not {width} numbers")
        if len(rows) > MAX_ROWS:
            _refuse(path, f"more than {MAX_ROWS} rows")
    return np.array(rows, dtype=np.float64).reshape(-1, width)


@functools.lru_cache(maxsize=16)
def _cached(path, l, stamp):
    rows = read_recording(path, l)
    rows.setflags(write=False)
    return rows


def version(path):
    """What tells one version of the file from another: ``(size, modification time)``,
    or None when it cannot be read (:func:`read_recording` says why)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


def load_recording(path, l):
    """:func:`read_recording`, kept while the file's :func:`version` stays the same; the
    array is read-only (shared by every run that reads the file)."""
    return _cached(str(path), int(l), version(path))


def write_rows(fh, rows):
    """Write rows ``[t, x, y(, z)]`` as a recording into the open text file ``fh`` (the
    header, then one line per row, every float to its last digit: a replay reads back
    the very numbers)."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] not in (3, 4):
        raise ValueError(f"a recording's rows are [t, x, y] or [t, x, y, z], got shape "
                         f"{rows.shape}")
    fh.write(",".join(header(rows.shape[1] - 1)) + "\n")
    for row in rows:
        fh.write(",".join(repr(float(v)) for v in row) + "\n")


def write_recording(path, rows):
    """:func:`write_rows` into the file at ``path``."""
    with open(path, "w", encoding="utf-8", newline="") as fh:
        write_rows(fh, rows)
