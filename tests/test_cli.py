"""The command line: exit codes, one-line errors, the files of a run."""

import json
import subprocess
import sys

import pytest

from teledelay.cli import main

RUN_FILES = {"trace.csv", "metrics.json", "scenario.toml", "plot.png"}


def test_list_names_scenarios_and_controllers(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("paper-fig3", "paper-fig4", "adaptive", "fixed", "pd-damping"):
        assert name in out


WITHOUT_EXTRAS = ("import sys; sys.modules['pinocchio'] = None; sys.modules['mujoco'] = None; "
                  "sys.modules['pyarrow'] = None; "
                  "import teledelay.cli as c; sys.exit(c.main(sys.argv[1:]))")


def test_list_works_without_the_extras_and_marks_what_needs_them():
    """``list`` on the core install (no pinocchio, no MuJoCo): it loaded the URDF
    scenarios and exited 2 before; now it lists them, marked."""
    done = subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS, "list"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = {line.split()[0]: line for line in done.stdout.splitlines() if line.startswith("  ")}
    assert "[robots: not installed]" in lines["panda-wall"]
    assert "[robots: not installed]" in lines["planar-3link"]
    assert "[robots" not in lines["paper-fig3"]
    assert "[sweep: not installed]" in lines["paper-delay-map"]
    assert "pip install '.[EXTRA]' from a clone" in done.stdout


def test_run_writes_the_four_files(tmp_path, capsys):
    out = tmp_path / "deep" / "fig3"
    assert main(["run", "paper-fig3", "--out", str(out), "--set", "simulation.duration=2"]) == 0
    assert {p.name for p in out.iterdir()} == RUN_FILES
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert header[:13] == ["t", "xm", "ym", "xs", "ys", "fhx", "fhy", "fmx", "fmy", "fsx", "fsy",
                           "fex", "fey"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stable"] is True
    assert "duration = 2.0" in (out / "scenario.toml").read_text()
    assert "rms_position_error" in capsys.readouterr().out


def test_run_pd_damping_on_figure_4(tmp_path):
    out = tmp_path / "fig4"
    assert main(["run", "paper-fig4", "--controller", "pd-damping", "--out", str(out),
                 "--set", "simulation.duration=1"]) == 0
    assert {p.name for p in out.iterdir()} == RUN_FILES
    assert 'name = "pd-damping"' in (out / "scenario.toml").read_text()


@pytest.mark.parametrize("args, needle", [
    (["run", "paper-fig9"], "paper-fig9"),
    (["run", "paper-fig3", "--controller", "nope"], "nope"),
    (["run", "paper-fig3", "--set", "delay.forward=-1"], "delay.forward"),
    (["run", "paper-fig3", "--set", "delay.foward=1"], "delay.foward"),
    (["run", "paper-fig3", "--set", "operator.target=[0.7, 0]"], "operator.target"),
    (["run", "paper-fig3", "--set", "simulation.dt"], "simulation.dt"),
    (["reproduce", "--set", "impedance.m=0"], "impedance.m"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    assert main(args + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert needle in err
    assert not out.exists()


def test_console_script_exit_status(tmp_path):
    cmd = [sys.executable, "-m", "teledelay.cli", "run", "paper-fig3", "--set",
           "master.m1=0", "--out", str(tmp_path / "x")]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "teledelay: error: master.m1: must be > 0, got 0"
    proc = subprocess.run([sys.executable, "-m", "teledelay.cli", "frobnicate"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_unstable_run_is_still_a_success_and_says_so(tmp_path, capsys):
    # P+d with almost no damping on the 0.8 s delay and a stiff coupling diverges
    out = tmp_path / "unstable"
    code = main(["run", "paper-fig4", "--controller", "pd-damping", "--out", str(out),
                 "--set", "controller.master_damping=0", "--set", "controller.slave_damping=0",
                 "--set", "controller.master_stiffness=400",
                 "--set", "controller.slave_stiffness=400"])
    assert code == 0
    captured = capsys.readouterr()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stable"] is False
    assert "unstable" in captured.err
    assert metrics["samples"] < 20000
    assert {p.name for p in out.iterdir()} == RUN_FILES


def test_compare_writes_the_figure_the_tables_and_a_folder_per_controller(tmp_path, capsys):
    out = tmp_path / "cmp"
    names = ["adaptive", "pd-damping", "wave-variable", "tdpa", "smith", "position-force"]
    assert main(["compare", "paper-fig3", "--controllers", ",".join(names), "--out", str(out),
                 "--set", "simulation.duration=1"]) == 0
    assert {p.name for p in out.iterdir()} == {"compare.png", "metrics.md", "metrics.csv", *names}
    for name in names:
        assert {p.name for p in (out / name).iterdir()} == RUN_FILES
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("controller,stable,settled") and len(rows) == 7
    assert "| felt stiffness in contact |" in (out / "metrics.md").read_text()


@pytest.mark.parametrize("args, needle", [
    (["compare", "paper-fig3", "--controllers", "adaptive,nope"], "nope"),
    (["compare", "paper-fig3", "--controllers", "adaptive,adaptive"], "twice"),
    (["compare", "paper-fig3", "--controllers", ""], "--controllers"),
    (["compare", "paper-fig3", "--controllers", "adaptive", "--set", "delay.loss=2"],
     "delay.loss"),
    (["compare", "paper-fig3", "--controllers", "smith,tdpa", "--set",
      "controller.model_ke=-1"], "controller.model_ke"),
])
def test_compare_refuses_bad_input_before_writing(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    assert main(args + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not out.exists()


def test_out_below_a_file_and_other_refusals(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["run", "paper-fig3", "--out", str(f / "sub")]) == 2
    assert main(["compare", "paper-fig3", "--controllers", "adaptive", "--workers", "0",
                 "--out", str(tmp_path / "c")]) == 2
    assert main(["reproduce", "--set", "controller.name=fixed", "--out", str(tmp_path / "r")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe\x00junk")
    assert main(["run", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert main(["run", str(tmp_path), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("teledelay: error: ") for line in err)
    assert not any((tmp_path / n).exists() for n in "crbd")
