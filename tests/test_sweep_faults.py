"""Sweeps under faults and abuse: reserved and overlapping names, huge integers, worker
deaths, a killed main process, two sweeps into one folder, torn journals, the size cap,
broken result files and specs that are not UTF-8 (``docs/sweeps.md``, "What is
guaranteed ...")."""

import io
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

pq = pytest.importorskip("pyarrow.parquet")
import pyarrow as pa  # noqa: E402

import teledelay  # noqa: E402
from teledelay import ScenarioError  # noqa: E402
from teledelay import sweep as sweep_module  # noqa: E402
from teledelay.cli import main  # noqa: E402
from teledelay.metrics import METRIC_NAMES  # noqa: E402
from teledelay.sweep import expand, load_spec, run_sweep  # noqa: E402
from teledelay.sweep import spec as spec_module  # noqa: E402
from teledelay.sweep import storage  # noqa: E402

HEAD = 'base = "paper-fig3"\ncontrollers = ["adaptive"]\n'
SHORT = '[set]\n"simulation.duration" = 0.2\n'


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def refused(tmp_path, capsys, text, *needles):
    """The spec is refused by load_spec and by the command, with one line naming
    every needle, and nothing is written."""
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_spec(path)
    message = str(info.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, (needle, message)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needles[0] in err
    assert not out.exists()
    return message


def journal_lines(out):
    return (out / ".sweep" / "journal.jsonl").read_bytes().split(b"\n")


# --------------------------------------------- names that are columns already

@pytest.mark.parametrize("name", ["id", "status", "error", "seed", "run_time", "controller",
                                  "simulation_status", "settling_time", "stable",
                                  "wall_time", "real_time_factor", "warnings"])
def test_a_tie_named_like_a_column_of_the_results_is_refused(tmp_path, capsys, name):
    text = (HEAD + SHORT + f'[ties]\n"{name}" = ["master.m2", "slave.m2"]\n'
            f'[grid]\n"{name}" = [0.2]\n')
    message = refused(tmp_path, capsys, text, f"ties.{name}")
    assert "reserved" in message


def test_the_declared_metric_names_cover_real_runs():
    # the reserved names must hold every field of metrics.json: with a wall and a moving
    # hand (felt impedance), and in free space
    runs = [teledelay.simulate("wall-probe", overrides={"simulation.duration": 0.3}),
            teledelay.simulate("paper-fig3", controller="position-force",
                               overrides={"simulation.duration": 0.2,
                                          "environment.model": "free"})]
    try:  # a spatial task writes the z coordinates too
        import pinocchio  # noqa: F401
    except ImportError:
        pass
    else:
        runs.append(teledelay.simulate("panda-wall", controller="pd-damping",
                                       overrides={"simulation.duration": 0.2}))
    for result in runs:
        missing = set(result.metrics) - set(METRIC_NAMES)
        assert not missing, f"add {sorted(missing)} to teledelay.metrics.METRIC_NAMES"
    # and the list names nothing that no run writes (wall-probe writes every planar field)
    stale = set(METRIC_NAMES) - set().union(*(r.metrics for r in runs))
    assert not stale, f"{sorted(stale)}: in teledelay.metrics.METRIC_NAMES, in no metrics.json"
    assert set(sweep_module.RESERVED_COLUMNS) >= {"id", "status", "seed", "wall_time"}
    assert set(sweep_module.RESERVED_COLUMNS) >= set(METRIC_NAMES)


# ------------------------------------------------------ two names for one key

@pytest.mark.parametrize("body, first, second", [
    ('[grid]\n"delay.both" = [0.1, 0.2]\n"delay.forward" = [0.3]\n', "delay.both", "delay.forward"),
    ('[random]\nn = 3\n"delay.forward" = [0.1, 0.2]\n"delay.both" = [0.0, 1.0]\n',
     "delay.forward", "delay.both"),
    ('[ties]\n"arms.m2" = ["master.m2", "slave.m2"]\n'
     '[grid]\n"arms.m2" = [0.2, 0.3]\n"slave.m2" = [0.25]\n', "arms.m2", "slave.m2"),
])
def test_two_swept_names_that_set_the_same_key_are_refused(tmp_path, capsys, body, first, second):
    message = refused(tmp_path, capsys, HEAD + SHORT + body, first, second)
    assert "both set" in message


def test_a_controller_gain_swept_twice_for_the_controller_that_runs_is_refused(tmp_path, capsys):
    text = ('base = "paper-fig3"\ncontrollers = ["pd-damping"]\n' + SHORT
            + '[grid]\n"controller.master_damping" = [6.0, 8.0]\n'
            '"controller.pd-damping.master_damping" = [7.0]\n')
    refused(tmp_path, capsys, text, "controller.master_damping",
            "controller.pd-damping.master_damping")


# ---------------------------------------------- integers Parquet cannot store

@pytest.mark.parametrize("body, needle", [
    ('[grid]\n"delay.seed" = [1, 99999999999999999999]\n', "grid.delay.seed"),
    ('[grid]\n"delay.seed" = [1, 9223372036854775808]\n', "grid.delay.seed"),
    ('[set]\n"delay.seed" = 9223372036854775808\n[grid]\n"delay.both" = [0.1]\n',
     "set.delay.seed"),
    ('[grid]\n"environment.ke" = [10, 99999999999999999999]\n', "grid.environment.ke"),
    ('[random]\nn = 2\nseed = 9223372036854775808\n"delay.both" = [0.0, 1.0]\n', "random.seed"),
])
def test_integers_beyond_int64_are_refused_in_the_spec(tmp_path, capsys, body, needle):
    text = HEAD + body.replace("[grid]", '[grid]\n"simulation.duration" = [0.2]', 1)
    refused(tmp_path, capsys, text, needle)


def test_the_largest_seed_still_runs_and_is_written(tmp_path):
    text = HEAD + SHORT + '[grid]\n"delay.seed" = [1, 9223372036854775807]\n'
    out = tmp_path / "out"
    summary = run_sweep(load_spec(write(tmp_path, text)), out, workers=1, stream=io.StringIO())
    assert summary["failed"] == 0
    assert pq.read_table(out / "results.parquet").to_pydict()["seed"] == [1, 2**63 - 1]


# ------------------------------------------------- a worker process that dies

def test_a_worker_killed_on_one_run_costs_only_that_run(tmp_path, monkeypatch):
    text = HEAD + SHORT + '[grid]\n"delay.both" = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]\n'
    spec = load_spec(write(tmp_path, text))
    poison = expand(spec)[1]["id"]
    # test-only hook (docs/sweeps.md): the worker that starts this run SIGKILLs itself
    monkeypatch.setenv("TELEDELAY_SWEEP_TEST_KILL", poison)
    stream = io.StringIO()
    out = tmp_path / "out"
    summary = run_sweep(spec, out, workers=2, stream=stream)
    assert summary["failed"] == 1 and summary["ran"] == 6
    assert summary["worker_deaths"] == sweep_module.MAX_WORKER_DEATHS == 3
    table = pq.read_table(out / "results.parquet").to_pydict()
    status = dict(zip(table["id"], table["status"]))
    error = dict(zip(table["id"], table["error"]))
    assert status.pop(poison) == "failed" and set(status.values()) == {"ok"}
    assert "worker process died 3 times" in error[poison]
    assert "3 worker deaths" in stream.getvalue()


# ----------------------------- a killed sweep's workers; one sweep per folder

def _long_sweep(tmp_path, duration=5.0):
    values = ", ".join(f"{0.01 * i:.2f}" for i in range(1, 101))
    text = (HEAD + f'[set]\n"simulation.duration" = {duration}\n'
            f'[grid]\n"delay.both" = [{values}]\n')
    return write(tmp_path, text, "long.toml")


def _start(spec_path, out, workers=2):
    cmd = [sys.executable, "-m", "teledelay.cli", "sweep", str(spec_path), "--out", str(out),
           "--workers", str(workers)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    journal = out / ".sweep" / "journal.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if journal.exists() and journal.read_bytes().count(b"\n") >= 2:
            return proc
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"the sweep did not start: {proc.stderr.read().decode()[-500:]}")


def _alive(pid):
    psutil = pytest.importorskip("psutil")
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_workers_exit_when_the_sweep_is_killed(tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = _start(_long_sweep(tmp_path), tmp_path / "out")
    workers = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
    try:
        assert len(workers) >= 2
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 5
        while time.time() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.05)
        assert not any(_alive(p) for p in workers), "workers outlived their sweep"
    finally:
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_second_sweep_into_the_same_folder_is_refused_at_once(tmp_path, capsys):
    pytest.importorskip("fcntl")
    spec_path = _long_sweep(tmp_path, duration=1.0)
    out = tmp_path / "out"
    proc = _start(spec_path, out, workers=1)
    proc.send_signal(signal.SIGSTOP)  # holds its lock, runs nothing more
    try:
        before = (out / ".sweep" / "journal.jsonl").read_bytes()
        start = time.time()
        assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "1"]) == 2
        assert time.time() - start < 10
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--out" in err and "another sweep" in err
        assert str(proc.pid) in err
        assert (out / ".sweep" / "journal.jsonl").read_bytes() == before
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # the lock dies with its process: the same command now resumes
    summary = run_sweep(load_spec(spec_path), out, workers=2, stream=io.StringIO())
    assert summary["skipped"] >= 2 and summary["runs"] == 100 and summary["failed"] == 0


def test_the_temporary_parquet_file_is_unique_and_beside_the_results(tmp_path, monkeypatch):
    spec = load_spec(write(tmp_path, HEAD + SHORT + '[grid]\n"delay.both" = [0.1]\n'))
    renamed, synced = [], []
    real_replace, real_fsync = os.replace, os.fsync
    monkeypatch.setattr(os, "replace", lambda src, dst: (renamed.append((str(src), str(dst))),
                                                         real_replace(src, dst)))
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(len(renamed)), real_fsync(fd)))
    row = {"id": "x", "controller": "adaptive", "delay.both": 0.1, "status": "ok"}
    for _ in range(2):
        storage.write_parquet([row], spec, tmp_path / "results.parquet")
    assert len(renamed) == 2 and renamed[0][0] != renamed[1][0]
    assert all(os.path.dirname(src) == str(tmp_path) for src, _ in renamed)
    assert all(dst == str(tmp_path / "results.parquet") for _, dst in renamed)
    assert synced == [0, 1]  # each temporary file is on disk before it takes the name
    assert pq.read_table(tmp_path / "results.parquet").to_pydict()["id"] == ["x"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.parquet", "spec.toml"]


# --------------------------------------------- torn and foreign journal lines

def test_torn_and_foreign_journal_lines_are_skipped_counted_and_never_glue_rows(tmp_path):
    text = HEAD + SHORT + '[grid]\n"delay.both" = [0.1, 0.2, 0.3, 0.4]\n'
    spec = load_spec(write(tmp_path, text))
    out = tmp_path / "out"
    run_sweep(spec, out, workers=1, stream=io.StringIO())
    journal = out / ".sweep" / "journal.jsonl"
    lines = journal.read_bytes().splitlines()
    assert len(lines) == 4
    # hand damage in the middle, then the last row torn by a kill (no newline)
    damaged = (lines[:2] + [b"[1, 2]", b'{"foo": 1}', b'"just a string"', b"\xff\xfe\x00 junk",
                            lines[2], lines[3][:25]])
    journal.write_bytes(b"\n".join(damaged))
    stream = io.StringIO()
    summary = run_sweep(spec, out, workers=1, stream=stream)
    assert "3 already done (skipping them), 1 to run; skipped 5 unreadable journal lines" \
        in stream.getvalue()
    assert summary["ran"] == 1 and summary["failed"] == 0
    # the row appended after the torn one is whole: nothing is left to run
    stream = io.StringIO()
    again = run_sweep(spec, out, workers=1, stream=stream)
    assert again["ran"] == 0 and again["skipped"] == 4
    assert "4 already done (skipping them), 0 to run; skipped 5 unreadable" in stream.getvalue()
    assert len(pq.read_table(out / "results.parquet").to_pydict()["id"]) == 4


# ---------------------------- the size cap and the validation of large sweeps

def test_sweeps_above_the_cap_are_refused_before_any_case_is_built(tmp_path, capsys):
    start = time.time()
    huge = HEAD + '[random]\nn = 1000000000\n"delay.both" = [0.0, 1.0]\n'
    message = refused(tmp_path, capsys, huge,
                      "random.n", "max_runs")
    assert "1000000000 runs" in message and "1000000" in message
    values = ", ".join(str(0.001 * i) for i in range(1001))
    big = ('base = "paper-fig3"\ncontrollers = ["adaptive", "smith"]\n'
           f'[grid]\n"delay.both" = [{values}]\n"uncertainty.mass_scale" = [{values}]\n')
    refused(tmp_path, capsys, big, "grid", "max_runs")
    assert time.time() - start < 10
    assert sweep_module.MAX_RUNS == 10**6


def test_max_runs_sets_the_cap(tmp_path, capsys):
    grid = '[grid]\n"delay.both" = [0.1, 0.2, 0.3]\n"uncertainty.mass_scale" = [0.5, 1.0]\n'
    refused(tmp_path, capsys, "max_runs = 5\n" + HEAD + SHORT + grid, "grid", "max_runs = 5")
    assert len(expand(load_spec(write(tmp_path, "max_runs = 6\n" + HEAD + SHORT + grid)))) == 6
    for bad in ("0", "true", "2.5", '"many"'):
        refused(tmp_path, capsys, f"max_runs = {bad}\n" + HEAD + SHORT + grid, "max_runs")


def test_validation_shows_its_progress_and_still_refuses_every_bad_run(tmp_path, monkeypatch):
    monkeypatch.setattr(spec_module, "VALIDATION_PROGRESS_AFTER", 0.0)
    grid = ('[grid]\n"delay.both" = [0.1, 0.2, 0.3]\n"uncertainty.mass_scale" = [0.5, 1.0]\n'
            '"environment.ke" = [10.0, 20.0, 30.0]\n')
    stream = io.StringIO()
    load_spec(write(tmp_path, HEAD + SHORT + grid), stream=stream)
    # delay.both in every combination, each value of the independent keys once
    assert re.search(r"validating 18 runs: (\d+)/\1 checks\n$", stream.getvalue())
    assert "validating 18 runs: 6/6 checks" in stream.getvalue()
    # one bad value of a key, in one place of the grid, among many good runs
    with pytest.raises(ScenarioError, match=r"environment\.ke.*environment\.ke = -1"):
        load_spec(write(tmp_path, HEAD + SHORT + grid.replace("30.0]", "-1.0]")),
                  stream=io.StringIO())
    # a bad combination of two keys that are each fine alone: a round trip of 2 x 0.6 s
    # at dt = 1 ms holds more than the predictor's window only with dt = 1e-6
    coupled = ('[grid]\n"delay.both" = [0.1, 0.6]\n"simulation.dt" = [0.001, 0.000001]\n'
               '"uncertainty.mass_scale" = [0.5, 1.0]\n')
    with pytest.raises(ScenarioError,
                       match=r"delay\.forward.*delay\.both = 0\.6.*simulation\.dt = 1e-06"):
        load_spec(write(tmp_path, HEAD + SHORT + coupled, "c.toml"), stream=io.StringIO())


# ------------------------------------------------ plot-sweep on broken tables

def _results(out, table):
    out.mkdir()
    pq.write_table(table, out / "results.parquet")
    return out


def test_plot_sweep_refuses_empty_tables_and_broken_metadata(tmp_path, capsys):
    meta = {"teledelay.swept": json.dumps(["delay.both"]), "teledelay.sweep": "x"}
    empty = pa.table({"id": pa.array([], pa.string()), "controller": pa.array([], pa.string()),
                      "delay.both": pa.array([], pa.float64()),
                      "status": pa.array([], pa.string()),
                      "settling_time": pa.array([], pa.float64())}).replace_schema_metadata(meta)
    one = pa.table({"id": ["a"], "controller": ["adaptive"], "delay.both": [0.1],
                    "status": ["ok"], "settling_time": [1.0]})
    cases = {
        "empty": (empty, "no runs"),
        "bad-json": (one.replace_schema_metadata({"teledelay.swept": "[not json"}), "metadata"),
        "not-a-list": (one.replace_schema_metadata({"teledelay.swept": "{\"a\": 1}"}), "metadata"),
        "bad-utf8": (one.replace_schema_metadata({b"teledelay.swept": b'["\xff"]'}), "metadata"),
        "foreign": (pa.table({"a": [1.0]}), "controller"),
    }
    for name, (table, needle) in cases.items():
        folder = _results(tmp_path / name, table)
        assert main(["plot-sweep", str(folder)]) == 2, name
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, (name, err)


# --------------------------------------------------- files that are not UTF-8

def test_specs_and_base_scenarios_that_are_not_utf8_are_refused(tmp_path, capsys):
    text = HEAD + SHORT + '[grid]\n"delay.both" = [0.1]\n'
    refused(tmp_path, capsys, text.encode() + b'description = "caf\xe9"\n', "spec.toml", "UTF-8")
    write(tmp_path, b'[delay]\nforward = 0.3 # caf\xe9\n', "base.toml")
    refused(tmp_path, capsys, text.replace('"paper-fig3"', '"base.toml"'), "base", "UTF-8")


def test_the_keys_validated_once_per_value_are_read_by_no_cross_check():
    # A grid validates each value of these keys once, not in every combination: that
    # is right only while the scenario code checks them on their own value (Key.check)
    # and no cross-check reads them. Look for any mention of them (or of their sections),
    # as a string or an attribute, in the scenario code outside the key table: a new
    # cross-check must take its key out of the list.
    import ast
    import pathlib

    from teledelay import scenario
    from teledelay.controllers import CONTROLLERS

    where = pathlib.Path(scenario.__file__)
    files = sorted(where.parent.glob("*.py")) if where.name == "__init__.py" else [where]
    words = set()
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        table = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Key":
                table.update(id(n) for n in ast.walk(node))
            if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict)
                    and any(getattr(t, "id", None) == "SECTIONS" for t in node.targets)):
                table.update(id(k) for k in node.value.keys)
        # sc["environment"]["normal"] reads one key of a section, not the whole section:
        # it counts as the word "environment.normal", not "environment"
        keyed = {}
        for n in ast.walk(tree):
            if (isinstance(n, ast.Subscript) and isinstance(n.value, ast.Subscript)
                    and isinstance(n.slice, ast.Constant) and isinstance(n.slice.value, str)
                    and isinstance(n.value.slice, ast.Constant)
                    and isinstance(n.value.slice.value, str)):
                keyed[id(n.value.slice)] = f"{n.value.slice.value}.{n.slice.value}"
        for n in ast.walk(tree):
            if id(n) in table:
                continue
            if id(n) in keyed:
                words.add(keyed[id(n)])
            elif isinstance(n, ast.Constant) and isinstance(n.value, str):
                words.add(n.value)
            elif isinstance(n, ast.Attribute):
                words.add(n.attr)
            elif isinstance(n, ast.keyword) and n.arg:
                words.add(n.arg)
    assert words, files
    for dotted in spec_module.INDEPENDENT_KEYS:
        section, name = dotted.split(".")
        assert name in {k.name for k in scenario.SECTIONS[section]}, dotted
        assert name not in words and section not in words, dotted
        assert not any(dotted in text for text in words), dotted  # also sc[...][...] reads
    # a controller gain that defaults to one of them must accept all its values
    for spec in CONTROLLERS.values():
        for key in spec.keys:
            if key.default_doc in spec_module.INDEPENDENT_KEYS:
                section, name = key.default_doc.split(".")
                own = next(k for k in scenario.SECTIONS[section] if k.name == name)
                assert (key.low is None or (own.low is not None and own.low >= key.low
                                            and (own.low_open or not key.low_open))), key
                assert (key.high is None or (own.high is not None and own.high <= key.high
                                             and (own.high_open or not key.high_open))), key
