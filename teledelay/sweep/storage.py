"""What a sweep keeps in its folder: the journal, ``results.parquet`` and the lock.

``DIR/.sweep/journal.jsonl`` gets every finished row at once, on disk before the next
one is counted (:func:`append_row`); reading it skips torn and foreign lines and counts
them (:func:`journal_rows`). ``DIR/results.parquet`` is rewritten from the rows through
a temporary file beside it (:func:`write_parquet`) and read back by
:func:`read_results`. ``DIR/.sweep/lock`` keeps a second sweep out of the folder
(:func:`lock_folder`).
"""

import json
import os
import pathlib

import numpy as np

from ..keys import ScenarioError
from ..result import atomic_write, hold_folder

__all__ = ["read_results"]

JOURNAL = "journal.jsonl"
LOCK = "lock"
_STATUSES = ("ok", "unstable", "failed")


def _is_row(row):
    return (isinstance(row, dict) and isinstance(row.get("id"), str)
            and isinstance(row.get("controller"), str) and row.get("status") in _STATUSES)


def journal_rows(folder):
    """``(rows, unreadable)``: the rows of the journal, and how many of its lines were
    torn (an interruption) or are not rows (damage); those are skipped."""
    path = pathlib.Path(folder) / ".sweep" / JOURNAL
    rows = []
    unreadable = 0
    if not path.exists():
        return rows, unreadable
    with open(path, "rb") as fh:
        for line in fh:
            if not line.strip():
                continue
            try:
                row = json.loads(line.decode("utf-8"))
            except ValueError:  # JSONDecodeError, UnicodeDecodeError
                unreadable += 1
                continue
            if not _is_row(row):
                unreadable += 1
                continue
            rows.append(row)
    return rows, unreadable


def open_journal(path):
    """The journal, open for appending, on a fresh line (a torn last line stays alone)."""
    journal = open(path, "ab")
    if journal.tell() > 0:
        with open(path, "rb") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                journal.write(b"\n")
                journal.flush()
    return journal


def append_row(journal, row):
    """Append ``row`` to the open journal, flushed to disk (fsync) before it returns."""
    journal.write((json.dumps(row, default=_json_default) + "\n").encode("utf-8"))
    journal.flush()
    os.fsync(journal.fileno())


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(type(v).__name__)


def _column(values):
    import pyarrow as pa

    if not any(x is not None for x in values):
        return pa.array(values, type=pa.float64())
    try:
        return pa.array(values, from_pandas=True)
    except (pa.ArrowException, OverflowError, TypeError, ValueError):
        # mixed or out-of-range values (a journal damaged by hand): keep them as text
        return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def write_parquet(rows, spec, path):
    """Write ``rows`` to ``path``: the fixed columns, then the others as they come, and
    the spec in the metadata. Through a temporary file beside ``path``
    (:func:`teledelay.result.atomic_write`), on disk before it takes the name: a reader
    sees the old table or the new one, never half of one."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = (["id", "controller"] + spec.swept
               + ["status", "error", "seed", "run_time", "simulation_status"])
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    data = {c: [row.get(c) for row in rows] for c in columns}
    table = pa.table({c: _column(v) for c, v in data.items()})
    table = table.replace_schema_metadata({"teledelay.sweep": spec.text,
                                           "teledelay.swept": json.dumps(spec.swept)})

    def write(fh):
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())  # on disk before it takes the name (a power cut)

    atomic_write(path, write, mode="wb")


def read_results(folder):
    """``(columns dict of lists, swept names, spec text)`` of a sweep folder."""
    import pyarrow
    import pyarrow.parquet as pq

    path = pathlib.Path(folder) / "results.parquet"
    if not path.exists():
        raise ScenarioError(f"{folder}: no results.parquet here (run teledelay sweep first)")
    try:
        table = pq.read_table(path)
    except (pyarrow.ArrowException, OSError) as exc:
        raise ScenarioError(f"{path}: cannot be read as Parquet ({exc})") from None
    meta = table.schema.metadata or {}
    try:
        swept = json.loads(meta.get(b"teledelay.swept", b"[]").decode("utf-8"))
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ScenarioError(f"{path}: its metadata teledelay.swept cannot be read "
                            f"({type(exc).__name__}); not written by teledelay sweep?") from None
    if not isinstance(swept, list) or not all(isinstance(s, str) for s in swept):
        raise ScenarioError(f"{path}: its metadata teledelay.swept is not a list of column "
                            "names; not written by teledelay sweep?")
    text = meta.get(b"teledelay.sweep", b"").decode("utf-8", errors="replace")
    return table.to_pydict(), swept, text


def lock_folder(state, out):
    """Hold ``DIR/.sweep/lock`` (flock) for this sweep, or refuse at once. The OS drops
    the lock when its process ends, however it ends."""
    return hold_folder(out, "sweep", lockfile=state / LOCK)
