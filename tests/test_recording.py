"""A recorded hand reference: ``operator.reference = "recorded"``, ``operator.file``."""

import os

import numpy as np
import pytest

import teledelay
from teledelay.cli import main
from teledelay.keys import ScenarioError
from teledelay.models.operator import hand_reference, make_operator
from teledelay.recording import read_recording, write_recording
from teledelay.reference import run_reference
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

ROWS = np.array([[0.0, 0.0, 0.0], [0.7, 0.05, 0.01], [1.3, 0.12, -0.01], [2.2, 0.2, 0.0]])
SHORT = {"simulation.duration": 3.0}


def recorded(path, interpolation="hold", **more):
    return {"operator.reference": "recorded", "operator.file": str(path),
            "operator.interpolation": interpolation, **SHORT, **more}


@pytest.fixture
def csv(tmp_path):
    path = tmp_path / "operator.csv"
    write_recording(path, ROWS)
    return path


def test_a_written_recording_reads_back_the_very_numbers(tmp_path):
    rng = np.random.default_rng(3)
    rows = np.column_stack([np.cumsum(rng.uniform(1e-4, 0.1, 500)),
                            rng.normal(0, 0.1, (500, 3))])
    write_recording(tmp_path / "r.csv", rows)
    assert (tmp_path / "r.csv").read_text().splitlines()[0] == "t,x,y,z"
    assert np.array_equal(read_recording(tmp_path / "r.csv", 3), rows)


def _hold(rows, t):
    r = max(int(np.searchsorted(rows[:, 0], t, side="right")) - 1, 0)
    return rows[r, 1:]


def test_hold_keeps_each_rows_position_until_the_next_row():
    # many rows, so that the bisection is exercised, against NumPy's search
    rng = np.random.default_rng(7)
    rows = np.column_stack([np.cumsum(rng.uniform(1e-3, 0.02, 9000)),
                            rng.normal(0, 0.05, (9000, 2))])
    op = make_operator(5.0, 0.7, [0.0, 0.0], "recorded", recording=rows)
    x, xd = np.zeros(2), np.zeros(2)
    times = np.concatenate([rng.uniform(-1.0, rows[-1, 0] + 1.0, 3000), rows[:, 0],
                            rows[:, 0] - 1e-12, rows[:, 0] + 1e-12])
    for t in times:
        hand_reference(op, float(t), x, xd)
        assert np.array_equal(x, _hold(rows, t)), t
        assert not xd.any()


def test_a_held_row_takes_effect_at_its_time():
    op = make_operator(5.0, 0.7, [0.0, 0.0], "recorded",
                       recording=[[0.0, 0.1, 0.0], [1.0, 0.2, 0.0], [2.0, 0.3, 0.0]])
    x, xd = np.zeros(2), np.zeros(2)
    for t, want in ((-1.0, 0.1), (0.0, 0.1), (0.5, 0.1), (1.0 - 1e-9, 0.1), (1.0, 0.2),
                    (2.0, 0.3), (2.5, 0.3)):
        hand_reference(op, t, x, xd)
        assert x[0] == want, t


def test_linear_reads_a_recording_as_waypoints_bit_for_bit(csv):
    # the same rows as waypoints and as a recording read "linear": the same run
    way = teledelay.simulate("paper-fig3", controller="adaptive", overrides={
        "operator.reference": "waypoints", "operator.waypoints": ROWS.tolist(), **SHORT})
    rec = teledelay.simulate("paper-fig3", controller="adaptive",
                             overrides=recorded(csv, "linear"))
    for column in ("xm", "ym", "xs", "ys", "fhx", "fhy", "fex"):
        assert np.array_equal(way.trace[column], rec.trace[column]), column


def test_hold_replays_a_step_bit_for_bit(tmp_path):
    # a step at 0.5 s is the recording [0: 0, 0.5: target] held
    path = tmp_path / "step.csv"
    write_recording(path, [[0.0, 0.0, 0.0], [0.5, 0.2, 0.0]])
    step = teledelay.simulate("paper-fig3", controller="pd-damping", overrides={
        "operator.reference": "step", "operator.onset": 0.5, **SHORT})
    rec = teledelay.simulate("paper-fig3", controller="pd-damping", overrides=recorded(path))
    assert step.metrics["samples"] == rec.metrics["samples"]
    for column in ("xm", "ym", "xs", "fhx", "fhy", "fmx", "fex"):
        assert np.array_equal(step.trace[column], rec.trace[column]), column


@pytest.mark.parametrize("interpolation", ["hold", "linear"])
def test_the_numpy_reference_replays_a_recording_sample_by_sample(csv, interpolation):
    sc = load_scenario("paper-fig3", controller="pd-damping",
                       overrides=recorded(csv, interpolation))
    raw = teledelay.simulate(sc)
    ref = run_reference(build_loop(sc))
    for cx in ("xm", "ym", "xs", "ys", "fhx", "fhy"):
        scale = np.max(np.abs(ref[cx])) or 1.0
        assert np.max(np.abs(raw.trace[cx] - ref[cx])) <= 1e-9 * scale, cx


def test_a_relative_file_is_read_beside_the_scenario_file(tmp_path, monkeypatch):
    folder = tmp_path / "session"
    folder.mkdir()
    write_recording(folder / "operator.csv", ROWS)
    (folder / "scenario.toml").write_text(
        '[operator]\nreference = "recorded"\nfile = "operator.csv"\n'
        '[simulation]\nduration = 1.0\n')
    monkeypatch.chdir(tmp_path)  # not the scenario's folder
    sc = load_scenario(str(folder / "scenario.toml"))
    assert sc["operator"]["file"] == str((folder / "operator.csv").resolve())
    assert teledelay.simulate(sc).metrics["status"] == "completed"


def test_an_edited_recording_is_read_again(csv):
    first = teledelay.simulate("paper-fig3", controller="pd-damping", overrides=recorded(csv))
    write_recording(csv, ROWS * [1.0, 0.5, 0.5])
    stat = os.stat(csv)
    os.utime(csv, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # another version
    second = teledelay.simulate("paper-fig3", controller="pd-damping", overrides=recorded(csv))
    assert not np.array_equal(first.trace["xm"], second.trace["xm"])


BAD = [
    ("t,x,y,z\n0,0,0,0\n", "header must be t,x,y for a task of 2 coordinates"),
    ("t;x;y\n0;0;0\n", "header must be t,x,y"),
    ("t,x,y\n", "holds no row"),
    ("t,x,y\n0,0,0\n1,0\n", "line 3: 2 values, expected 3"),
    ("t,x,y\n0,0,0\n1,a,0\n", "line 3"),
    ("t,x,y\n0,0,0\n1,nan,0\n", "line 3: x = nan is not a finite number"),
    ("t,x,y\n-1,0,0\n", "times must be >= 0"),
    ("t,x,y\n0,0,0\n1,0,0\n1,0,0\n", "line 4: t = 1 s after 1 s; times must increase strictly"),
    (b"t,x,y\n\xff\xfe\n", "not a text file"),
]


@pytest.mark.parametrize("text, said", BAD)
def test_a_bad_recording_is_refused_in_one_line_naming_the_key(tmp_path, text, said):
    path = tmp_path / "bad.csv"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-fig3", overrides=recorded(path))
    line = str(err.value)
    assert line.startswith("operator.file: ") and said in line and "\n" not in line


def test_the_recorded_reference_needs_a_file_and_the_file_needs_the_recorded_reference(csv):
    with pytest.raises(ScenarioError, match="operator.file: the recorded reference needs"):
        load_scenario("paper-fig3", overrides={"operator.reference": "recorded"})
    with pytest.raises(ScenarioError, match="operator.file: not used with"):
        load_scenario("paper-fig3", overrides={"operator.file": str(csv)})
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario("paper-fig3", overrides=recorded(csv.parent / "missing.csv"))
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenario("paper-fig3", overrides=recorded(csv.parent))


def test_a_recording_out_of_reach_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "far.csv"
    write_recording(path, [[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    with pytest.raises(ScenarioError, match=r"^operator.file: the hand reference asks for"):
        load_scenario("paper-fig3", overrides=recorded(path))
    # a row the run never reaches is not asked for
    load_scenario("paper-fig3", overrides=recorded(path, **{"simulation.duration": 0.5}))


def test_run_with_a_bad_recording_exits_2_and_writes_nothing(tmp_path, capsys):
    path = tmp_path / "bad.csv"
    path.write_text("t,x,y\n0,0,0\n0,0,0\n")
    out = tmp_path / "runs"
    code = main(["run", "paper-fig3", "--out", str(out), "--set", "operator.reference=recorded",
                 "--set", f"operator.file={path}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].count("operator.file") == 1
    assert not out.exists() or not any(out.iterdir())
