"""Running a sweep: one case (:func:`run_sweep_case`), and every case of a spec not yet
in its folder (:func:`run_sweep`), on local worker processes (:mod:`.pool`) or on a Dask
cluster, with a progress line on stderr."""

import math
import os
import pathlib
import sys
import time

from ..extras import install_hint
from ..keys import ScenarioError
from ..scenario import load_scenario, to_toml
from .pool import run_local, kill_hook_for_tests
from .spec import expand
from .storage import JOURNAL, append_row, journal_rows, lock_folder, open_journal, write_parquet

__all__ = ["run_sweep_case", "run_sweep"]


def run_sweep_case(base, case):
    """Run one case of a sweep and return its row (a flat dict). Never raises.

    The same function runs in a local worker process and on a Dask worker. Test hook
    (:func:`.pool.kill_hook_for_tests`): when the environment variable
    ``TELEDELAY_SWEEP_TEST_KILL`` holds this case's id, the process running it kills
    itself (SIGKILL), as an out-of-memory kill would.
    """
    from ..batch import run_case

    kill_hook_for_tests(case)
    start = time.perf_counter()
    try:
        result = run_case({"scenario": base, "controller": case["controller"],
                           "overrides": case["overrides"]}, keep_trace=False)
    except Exception as exc:  # noqa: BLE001 - recorded as the run's outcome
        return _row(case, {}, status="failed", error=f"{type(exc).__name__}: {exc}",
                    seed=case["overrides"].get("delay.seed"),
                    run_time=time.perf_counter() - start)
    m = result.metrics
    metrics = {}
    for key, value in m.items():
        if key in ("controller", "status"):
            continue
        if isinstance(value, (list, tuple)):
            metrics[key] = "; ".join(str(v) for v in value)
        else:
            metrics[key] = value
    return _row(case, metrics, status="ok" if m["stable"] else "unstable", error="",
                seed=result.scenario["delay"]["seed"], run_time=time.perf_counter() - start,
                simulation_status=m["status"])


def _row(case, metrics, **fields):
    """A row: id, controller, the swept values, the outcome, then the metrics. The swept
    names cannot be reserved columns (refused in the spec); should a metric ever share a
    name with one, the run's identity and outcome still win."""
    row = {"id": case["id"], "controller": case["controller"]}
    row.update(case["values"])
    row.update(fields)
    for key, value in metrics.items():
        row.setdefault(key, value)
    return row


def _failed(case, error):
    return _row(case, {}, status="failed", error=error, seed=case["overrides"].get("delay.seed"),
                run_time=None)


# --------------------------------------------------------------------------- a sweep

class Progress:
    """One line on stderr: done, failed, unstable, worker deaths, time left."""

    def __init__(self, total, stream, every=0.5):
        self.total = total
        self.done = self.failed = self.unstable = self.deaths = 0
        self.start = time.perf_counter()
        self.stream = stream
        self.every = every
        self.last = 0.0
        self.tty = getattr(stream, "isatty", lambda: False)()

    def update(self, row, force=False):
        if row is not None:
            self.done += 1
            self.failed += row["status"] == "failed"
            self.unstable += row["status"] == "unstable"
        now = time.perf_counter()
        if not force and now - self.last < (self.every if self.tty else 10.0):
            return
        self.last = now
        elapsed = now - self.start
        rate = self.done / elapsed if elapsed > 0 and self.done else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        width = 30
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        eta = f"{left:6.0f} s left" if math.isfinite(left) else "   ... s left"
        deaths = f", {self.deaths} worker deaths (restarted)" if self.deaths else ""
        line = (f"[{bar}] {self.done}/{self.total} done, {self.failed} failed, "
                f"{self.unstable} unstable{deaths}, {eta}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def note(self, message):
        """A line of its own (a worker death), between progress lines."""
        self.stream.write(("\r\033[K" if self.tty else "") + message + "\n")
        self.stream.flush()

    def close(self):
        if not self.total:
            return
        self.update(None, force=True)
        if self.tty:
            self.stream.write("\n")


def _check_same_spec(saved_spec, spec, out):
    if saved_spec.exists() and saved_spec.read_bytes() != spec.text.encode("utf-8"):
        raise ScenarioError(f"--out: {out} holds the results of a different sweep spec; "
                            "use another folder")


def run_sweep(spec, out_dir, workers=None, scheduler=None, retry_failed=False, stream=None,
              flush_every=2.0):
    """Run every case of ``spec`` not yet in ``out_dir``; returns the summary dict."""
    stream = stream or sys.stderr
    out = pathlib.Path(out_dir)
    state = out / ".sweep"
    cases = getattr(spec, "cases", None) or expand(spec)
    saved_spec = state / "spec.toml"
    _check_same_spec(saved_spec, spec, out)  # before anything is written
    client = _connect(scheduler) if scheduler else None
    try:
        state.mkdir(parents=True, exist_ok=True)
        lock = lock_folder(state, out)
    except BaseException:
        if client is not None:
            client.close()
        raise
    try:
        _check_same_spec(saved_spec, spec, out)  # again, now that the folder is ours
        prior_rows, unreadable = journal_rows(out)
        previous = {row["id"]: row for row in prior_rows}
        del prior_rows
        wanted = {c["id"] for c in cases}
        previous = {k: v for k, v in previous.items() if k in wanted}
        if retry_failed:
            previous = {k: v for k, v in previous.items() if v.get("status") != "failed"}
        todo = [c for c in cases if c["id"] not in previous]
        if not saved_spec.exists():
            saved_spec.write_bytes(spec.text.encode("utf-8"))
            (out / "sweep.toml").write_bytes(spec.text.encode("utf-8"))
            (out / "base-scenario.toml").write_text(to_toml(load_scenario(spec.payload)),
                                                    encoding="utf-8")
        skipped_lines = (f"; skipped {unreadable} unreadable journal lines" if unreadable
                         else "")
        stream.write(f"sweep: {len(cases)} runs, {len(previous)} already done (skipping them), "
                     f"{len(todo)} to run{skipped_lines}\n")
        rows = dict(previous)
        progress = Progress(len(todo), stream)
        journal = open_journal(state / JOURNAL)
        last_flush = time.perf_counter()
        try:
            for row in _execute(spec, todo, workers, client, progress):
                append_row(journal, row)
                rows[row["id"]] = row
                progress.update(row)
                if time.perf_counter() - last_flush > flush_every:
                    write_parquet(_ordered(rows, cases), spec, out / "results.parquet")
                    last_flush = time.perf_counter()
        finally:
            journal.close()
            if rows:
                write_parquet(_ordered(rows, cases), spec, out / "results.parquet")
        progress.close()
    finally:
        if lock is not None:
            lock.close()
    statuses = [r["status"] for r in rows.values()]
    return {"runs": len(cases), "skipped": len(previous), "ran": progress.done,
            "failed": statuses.count("failed"), "unstable": statuses.count("unstable"),
            "worker_deaths": progress.deaths}


def _ordered(rows, cases):
    return [rows[c["id"]] for c in cases if c["id"] in rows]


CONNECT_TIMEOUT = 10.0  # s: a Dask scheduler that does not answer by then is refused


def _connect(address):
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--scheduler: Dask is not installed "
                            f"({install_hint('sweep')})") from None
    # in a thread of its own with a hard deadline: the client's own timeout has been
    # seen to leave a connection attempt waiting for good
    import threading

    result = {}

    def connect():
        try:
            result["client"] = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            result["error"] = exc
        except Exception as exc:  # noqa: BLE001 - reported in one line below
            result["error"] = exc

    attempt = threading.Thread(target=connect, daemon=True, name="teledelay-dask-connect")
    attempt.start()
    attempt.join(CONNECT_TIMEOUT + 5.0)
    if "client" in result:
        return result["client"]
    reason = result.get("error", f"no answer in {CONNECT_TIMEOUT + 5.0:g} s")
    raise ScenarioError(f"--scheduler: cannot reach {address} ({reason})")


def _execute(spec, todo, workers, client, progress):
    """Yield the row of every case as it finishes, on local processes or a Dask cluster."""
    if not todo:
        if client is not None:
            client.close()
        return
    if client is not None:
        from distributed import as_completed

        try:
            futures = [client.submit(run_sweep_case, spec.payload, case,
                                     key=f"teledelay-{case['id']}", pure=False) for case in todo]
            for future in as_completed(futures):
                try:
                    yield future.result()
                except Exception as exc:  # noqa: BLE001 - Dask gave up on it (KilledWorker)
                    yield _lost(future.key, todo, exc)
        finally:
            client.close()
        return
    workers = workers or os.cpu_count() or 1
    if workers <= 1:
        for case in todo:
            yield run_sweep_case(spec.payload, case)
        return
    yield from run_local(run_sweep_case, _failed, spec.payload, todo, workers, progress)


def _lost(key, todo, exc):
    ident = str(key).removeprefix("teledelay-")
    case = next(c for c in todo if c["id"] == ident)
    return _failed(case, f"{type(exc).__name__}: {exc}")
