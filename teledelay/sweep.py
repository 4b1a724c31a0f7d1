"""Studies of many runs: sweep specs, resumable execution, local cores or a Dask cluster.

A sweep spec is a TOML file (``docs/sweeps.md``)::

    base = "paper-fig3"                 # built-in scenario, or a scenario path
    controllers = ["adaptive", "pd-damping"]
    description = "..."

    [set]                               # dotted keys fixed for every run
    "simulation.duration" = 30.0

    [grid]                              # the runs are the product of the lists ...
    "delay.both" = [0.0, 0.5, 1.0]
    "uncertainty.mass_scale" = [0.5, 1.0, 1.5]

    [random]                            # ... or n random draws
    n = 200
    seed = 1
    "delay.both" = [0.0, 1.5]                             # uniform
    "environment.ke" = {range = [10.0, 1000.0], scale = "log"}

    [ties]                              # a swept name that sets several keys
    "delay.both" = ["delay.forward", "delay.backward"]    # built in

One function, :func:`run_sweep_case`, runs one case and returns its row; the local
worker processes and the Dask workers both call it. Every finished row is appended to
a journal in ``DIR/.sweep/`` at once, and ``DIR/results.parquet`` is rewritten from the
journal as runs finish (at most every few seconds) and at the end: an interrupted sweep
loses only the runs in flight, and the same command again runs only what is missing.
"""

import hashlib
import itertools
import json
import math
import os
import pathlib
import sys
import time
import tomllib

import numpy as np

from .controllers import CONTROLLERS, check_controller_names
from .keys import ScenarioError
from .scenario import BUILTINS, load_scenario, to_toml

__all__ = ["SweepSpec", "load_spec", "expand", "run_sweep_case", "run_sweep", "read_results",
           "BUILTIN_SWEEPS", "TIES"]

TIES = {"delay.both": ("delay.forward", "delay.backward")}
BUILTIN_SWEEP_DIR = pathlib.Path(__file__).resolve().parent / "sweeps"
BUILTIN_SWEEPS = {p.stem: p for p in sorted(BUILTIN_SWEEP_DIR.glob("*.toml"))}
_TOP = {"base", "controllers", "description", "set", "grid", "random", "ties"}
JOURNAL = "journal.jsonl"


class SweepSpec:
    """A validated sweep: ``cases`` (see :func:`expand`) and what produced them."""

    def __init__(self, path, base, controllers, description, fixed, grid, random, ties, text,
                 payload):
        self.path = path
        self.base = base
        self.payload = payload  # what the workers get: a built-in name or the base's mapping
        self.controllers = controllers
        self.description = description
        self.fixed = fixed
        self.grid = grid
        self.random = random
        self.ties = ties
        self.text = text
        self.swept = list(grid) if grid else [k for k in random if k not in ("n", "seed")]


def _spec_error(msg):
    return ScenarioError(msg)


def load_spec(source):
    """Read and validate a sweep spec (a built-in name or a TOML path)."""
    text_source = str(source)
    if text_source in BUILTIN_SWEEPS:
        path = BUILTIN_SWEEPS[text_source]
    else:
        path = pathlib.Path(text_source)
        if not path.is_file():
            raise _spec_error(f"unknown sweep \"{text_source}\" (built-ins: "
                              f"{', '.join(BUILTIN_SWEEPS)}; or a .toml path)")
    text = path.read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _spec_error(f"{path}: not valid TOML ({exc})") from None
    unknown = set(raw) - _TOP
    if unknown:
        raise _spec_error(f"{sorted(unknown)[0]}: unknown key of a sweep spec "
                          f"(known: {', '.join(sorted(_TOP))})")
    if "base" not in raw or not isinstance(raw["base"], str):
        raise _spec_error("base: a sweep needs a base scenario (a built-in name or a path)")
    base = raw["base"]
    payload = base
    if base not in BUILTINS:
        candidate = (path.parent / base) if not pathlib.Path(base).is_absolute() else pathlib.Path(base)
        if not candidate.is_file():
            raise _spec_error(f"base: no built-in scenario or file \"{base}\"")
        base = str(candidate)
        try:
            payload = tomllib.loads(candidate.read_text())  # travels to remote workers
        except tomllib.TOMLDecodeError as exc:
            raise _spec_error(f"base: {base} is not valid TOML ({exc})") from None
    controllers = raw.get("controllers")
    if (not isinstance(controllers, list) or not controllers
            or not all(isinstance(c, str) for c in controllers)):
        raise _spec_error("controllers: expected a non-empty list of controller names")
    check_controller_names(controllers, "controllers")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise _spec_error("description: expected a string")
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise _spec_error("set: expected a table of dotted keys")
    ties = dict(TIES)
    for name, targets in raw.get("ties", {}).items():
        if (not isinstance(targets, list) or not targets
                or not all(isinstance(t, str) and "." in t for t in targets)):
            raise _spec_error(f"ties.{name}: expected a list of dotted scenario keys")
        if _is_scenario_key(name):
            raise _spec_error(f"ties.{name}: a tie's name must not be a scenario key "
                              "(it would hide that key)")
        ties[name] = tuple(targets)
    grid = raw.get("grid")
    random = raw.get("random")
    if (grid is None) == (random is None):
        raise _spec_error("grid: a sweep has either a [grid] or a [random] section, not both or "
                          "neither")
    if grid is not None:
        if not isinstance(grid, dict) or not grid:
            raise _spec_error("grid: expected a table of dotted keys to lists of values")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise _spec_error(f"grid.{key}: expected a non-empty list of values")
    else:
        if not isinstance(random, dict):
            raise _spec_error("random: expected a table")
        n = random.get("n")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise _spec_error("random.n: expected a positive integer number of runs")
        seed = random.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _spec_error("random.seed: expected a non-negative integer")
        ranges = {k: v for k, v in random.items() if k not in ("n", "seed")}
        if not ranges:
            raise _spec_error("random: give at least one key with a [low, high] range")
        for key, rng in ranges.items():
            _parse_range(key, rng)
    spec = SweepSpec(path, base, controllers, description, fixed, grid, random, ties, text,
                     payload)
    fixed_targets = {t for key in fixed for t in _targets(spec, key)}
    for key in spec.swept:
        both = fixed_targets.intersection(_targets(spec, key))
        if both:
            raise _spec_error(f"set.{sorted(both)[0]}: also swept (by {key}); fix it or sweep it")
    for key in list(fixed) + spec.swept:
        for target in _targets(spec, key):
            if "." not in target:
                raise _spec_error(f"{key}: expected a dotted scenario key (section.key)")
    cases = expand(spec)
    _validate_cases(spec, cases)
    return spec


def _is_scenario_key(dotted):
    from .scenario import SECTIONS

    section, _, key = dotted.partition(".")
    if section in SECTIONS:
        return any(k.name == key for k in SECTIONS[section])
    if section == "controller":
        return any(spec.key(key.split(".")[-1]) is not None for spec in CONTROLLERS.values())
    return False


def _parse_range(key, rng):
    where = f"random.{key}"
    scale = "uniform"
    if isinstance(rng, dict):
        extra = set(rng) - {"range", "scale"}
        if extra:
            raise _spec_error(f"{where}: unknown field {sorted(extra)[0]} (range, scale)")
        scale = rng.get("scale", "uniform")
        rng = rng.get("range")
    if (not isinstance(rng, list) or len(rng) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in rng)):
        raise _spec_error(f"{where}: expected [low, high] or {{range = [low, high], scale = ...}}")
    low, high = float(rng[0]), float(rng[1])
    if not low < high:
        raise _spec_error(f"{where}: low must be below high, got [{low:g}, {high:g}]")
    if scale not in ("uniform", "log"):
        raise _spec_error(f"{where}.scale: must be \"uniform\" or \"log\", got \"{scale}\"")
    if scale == "log" and low <= 0:
        raise _spec_error(f"{where}: a log-uniform range needs low > 0, got {low:g}")
    return low, high, scale


def _targets(spec, key):
    return spec.ties.get(key, (key,))


def _assign(spec, overrides, key, value):
    for target in _targets(spec, key):
        overrides[target] = value


def expand(spec):
    """The cases of a sweep, in a fixed order.

    Each case is ``{"id", "controller", "values", "overrides"}``: ``values`` the swept
    names to their values, ``overrides`` the dotted scenario keys for
    :func:`teledelay.simulate` (``[set]`` with the ties expanded, then the swept ones).
    """
    points = []
    if spec.grid is not None:
        keys = list(spec.grid)
        for combo in itertools.product(*(spec.grid[k] for k in keys)):
            points.append(dict(zip(keys, combo)))
    else:
        rng = np.random.default_rng(spec.random.get("seed", 0))
        ranges = {k: _parse_range(k, v) for k, v in spec.random.items() if k not in ("n", "seed")}
        for _ in range(spec.random["n"]):
            point = {}
            for key, (low, high, scale) in ranges.items():
                u = rng.uniform()
                point[key] = (float(math.exp(math.log(low) + u * (math.log(high) - math.log(low))))
                              if scale == "log" else float(low + u * (high - low)))
            points.append(point)
    cases = []
    for controller in spec.controllers:
        for point in points:
            overrides = {}
            for key, value in spec.fixed.items():
                _assign(spec, overrides, key, value)
            for key, value in point.items():
                _assign(spec, overrides, key, value)
            ident = hashlib.sha1(json.dumps([controller, sorted(overrides.items())],
                                            sort_keys=True, default=str).encode()).hexdigest()[:16]
            cases.append({"id": ident, "controller": controller, "values": point,
                          "overrides": overrides})
    ids = [c["id"] for c in cases]
    if len(set(ids)) != len(ids):
        raise _spec_error("grid: two runs of the sweep are the same (a value is repeated)")
    return cases


def _validate_cases(spec, cases):
    for case in cases:
        try:
            load_scenario(spec.payload, controller=case["controller"], overrides=case["overrides"])
        except ScenarioError as exc:
            where = ", ".join(f"{k} = {v!r}" for k, v in case["values"].items())
            raise _spec_error(f"{exc} (in the run {case['controller']}, {where})") from None


# --------------------------------------------------------------------------- one run

def run_sweep_case(base, case):
    """Run one case of a sweep and return its row (a flat dict). Never raises.

    The same function runs in a local worker process and on a Dask worker.
    """
    from .batch import run_case

    row = {"id": case["id"], "controller": case["controller"]}
    row.update(case["values"])
    start = time.perf_counter()
    try:
        result = run_case({"scenario": base, "controller": case["controller"],
                           "overrides": case["overrides"]}, keep_trace=False)
    except Exception as exc:  # noqa: BLE001 - recorded as the run's outcome
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}",
                   seed=case["overrides"].get("delay.seed"), run_time=time.perf_counter() - start)
        return row
    m = result.metrics
    row["status"] = "ok" if m["stable"] else "unstable"
    row["error"] = ""
    row["seed"] = result.scenario["delay"]["seed"]
    row["run_time"] = time.perf_counter() - start
    row["simulation_status"] = m["status"]
    for key, value in m.items():
        if key in ("controller", "status"):
            continue
        if isinstance(value, (list, tuple)):
            row[key] = "; ".join(str(v) for v in value)
        else:
            row[key] = value
    return row


# --------------------------------------------------------------------------- storage

def _journal_rows(folder):
    path = pathlib.Path(folder) / ".sweep" / JOURNAL
    rows = []
    if not path.exists():
        return rows
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by an interruption: that run is redone
    return rows


def _write_parquet(rows, spec, path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = (["id", "controller"] + spec.swept
               + ["status", "error", "seed", "run_time", "simulation_status"])
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    data = {c: [row.get(c) for row in rows] for c in columns}
    table = pa.table({c: pa.array(v, from_pandas=True) if any(x is not None for x in v)
                      else pa.array(v, type=pa.float64()) for c, v in data.items()})
    table = table.replace_schema_metadata({"teledelay.sweep": spec.text,
                                           "teledelay.swept": json.dumps(spec.swept)})
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_results(folder):
    """``(columns dict of lists, swept names, spec text)`` of a sweep folder."""
    import pyarrow.parquet as pq

    import pyarrow

    path = pathlib.Path(folder) / "results.parquet"
    if not path.exists():
        raise ScenarioError(f"{folder}: no results.parquet here (run teledelay sweep first)")
    try:
        table = pq.read_table(path)
    except (pyarrow.ArrowInvalid, OSError) as exc:
        raise ScenarioError(f"{path}: cannot be read as Parquet ({exc})") from None
    meta = table.schema.metadata or {}
    swept = json.loads(meta.get(b"teledelay.swept", b"[]"))
    return table.to_pydict(), swept, meta.get(b"teledelay.sweep", b"").decode()


# --------------------------------------------------------------------------- running

class Progress:
    """One line on stderr: done, failed, unstable, time left."""

    def __init__(self, total, stream, every=0.5):
        self.total = total
        self.done = self.failed = self.unstable = 0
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
        line = (f"[{bar}] {self.done}/{self.total} done, {self.failed} failed, "
                f"{self.unstable} unstable, {eta}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self):
        if not self.total:
            return
        self.update(None, force=True)
        if self.tty:
            self.stream.write("\n")


def run_sweep(spec, out_dir, workers=None, scheduler=None, retry_failed=False, stream=None,
              flush_every=2.0):
    """Run every case of ``spec`` not yet in ``out_dir``; returns the summary dict."""
    stream = stream or sys.stderr
    out = pathlib.Path(out_dir)
    state = out / ".sweep"
    cases = expand(spec)
    saved_spec = state / "spec.toml"
    if saved_spec.exists() and saved_spec.read_text() != spec.text:
        raise ScenarioError(f"--out: {out} holds the results of a different sweep spec; "
                            "use another folder")
    previous = {row["id"]: row for row in _journal_rows(out)}
    wanted = {c["id"] for c in cases}
    previous = {k: v for k, v in previous.items() if k in wanted}
    if retry_failed:
        previous = {k: v for k, v in previous.items() if v.get("status") != "failed"}
    todo = [c for c in cases if c["id"] not in previous]
    client = _connect(scheduler) if scheduler else None  # before anything is written
    state.mkdir(parents=True, exist_ok=True)
    if not saved_spec.exists():
        saved_spec.write_text(spec.text)
        (out / "sweep.toml").write_text(spec.text)
        (out / "base-scenario.toml").write_text(to_toml(load_scenario(spec.payload)))
    stream.write(f"sweep: {len(cases)} runs, {len(previous)} already done (skipping them), "
                 f"{len(todo)} to run\n")
    rows = dict(previous)
    progress = Progress(len(todo), stream)
    journal = open(state / JOURNAL, "a")
    last_flush = time.perf_counter()
    try:
        for row in _execute(spec, todo, workers, client):
            journal.write(json.dumps(row, default=_json_default) + "\n")
            journal.flush()
            os.fsync(journal.fileno())
            rows[row["id"]] = row
            progress.update(row)
            if time.perf_counter() - last_flush > flush_every:
                _write_parquet(_ordered(rows, cases), spec, out / "results.parquet")
                last_flush = time.perf_counter()
    finally:
        journal.close()
        if rows:
            _write_parquet(_ordered(rows, cases), spec, out / "results.parquet")
    progress.close()
    statuses = [r["status"] for r in rows.values()]
    return {"runs": len(cases), "skipped": len(previous), "ran": progress.done,
            "failed": statuses.count("failed"), "unstable": statuses.count("unstable")}


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(type(v).__name__)


def _ordered(rows, cases):
    return [rows[c["id"]] for c in cases if c["id"] in rows]


def _connect(address):
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--scheduler: Dask is not installed (pip install "
                            "'teledelay[sweep]')") from None
    try:
        return Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError(f"--scheduler: cannot reach {address} ({exc})") from None


def _execute(spec, todo, workers, client):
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
                except Exception as exc:  # noqa: BLE001 - a worker died
                    yield _lost(future.key, todo, exc)
        finally:
            client.close()
        return
    workers = workers or os.cpu_count() or 1
    if workers <= 1:
        for case in todo:
            yield run_sweep_case(spec.payload, case)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_sweep_case, spec.payload, case): case for case in todo}
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as exc:  # noqa: BLE001 - a worker process died
                case = futures[future]
                yield {"id": case["id"], "controller": case["controller"], **case["values"],
                       "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                       "seed": None, "run_time": None}


def _lost(key, todo, exc):
    ident = str(key).removeprefix("teledelay-")
    case = next(c for c in todo if c["id"] == ident)
    return {"id": case["id"], "controller": case["controller"], **case["values"],
            "status": "failed", "error": f"{type(exc).__name__}: {exc}", "seed": None,
            "run_time": None}
