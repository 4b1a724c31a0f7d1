"""``teledelay animate``: a run's arms as a GIF, from the run folder alone."""

import json
import math
import os

import numpy as np
import pytest

from teledelay import animate
from teledelay.cli import main

PIL = pytest.importorskip("PIL.Image")


def write_run(tmp_path, scenario, duration, controller="pd-damping"):
    out = tmp_path / "run"
    assert main(["run", scenario, "--controller", controller, "--set",
                 f"simulation.duration={duration}", "--out", str(out)]) == 0
    return out


def frames_of(path):
    with PIL.open(path) as image:
        count, sizes, durations = 0, set(), []
        try:
            while True:
                count += 1
                sizes.add(image.size)
                durations.append(image.info.get("duration"))
                image.seek(image.tell() + 1)
        except EOFError:
            pass
        return count, sizes, np.asarray(image.convert("L")), durations


# --------------------------------------------------------------------------- synthetic runs
# A run folder written here, without simulating: the paper's scenario and a trace of the
# columns animate reads (t, the joint angles, the hand and wall forces), the tip moving
# `reach` m along x from the start.

@pytest.fixture(scope="module")
def paper_toml():
    from teledelay.scenario import load_scenario, to_toml

    return to_toml(load_scenario("paper-fig3"))


def paper_trace(samples=500, reach=0.08, dt=0.001):
    from teledelay.models.arm import inverse_kinematics

    t = np.arange(samples) * dt
    x = -0.1 + reach * np.minimum(t / max(t[-1], dt), 1.0)
    q = np.array([inverse_kinematics(0.2, 0.2, [xi, 0.25], "right") for xi in x])
    return {"t": t, "xm": x + 0.1, "ym": 0 * t, "xs": x + 0.1, "ys": 0 * t,
            "fhx": 0.5 + 0 * t, "fhy": 0 * t, "fex": 0.5 + 0 * t, "fey": 0 * t,
            "qm1": q[:, 0].copy(), "qm2": q[:, 1].copy(), "qs1": q[:, 0].copy(),
            "qs2": q[:, 1].copy()}


def write_folder(path, toml, trace, metrics=None, fmt="%.10g"):
    path.mkdir(parents=True, exist_ok=True)
    (path / "scenario.toml").write_text(toml)
    cols = list(trace)
    with open(path / "trace.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        np.savetxt(fh, np.column_stack([trace[c] for c in cols]), delimiter=",", fmt=fmt)
    if metrics is not None:
        (path / "metrics.json").write_text(json.dumps(metrics))
    return path


def refusal(capsys, argv):
    """The one line ``teledelay animate`` prints on stderr for bad input (exit status 2)."""
    capsys.readouterr()
    assert main(["animate"] + argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "\n" not in err and err.startswith("teledelay: error: "), err
    assert "Traceback" not in err
    return err


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# --------------------------------------------------------------------------- real runs


@pytest.mark.parametrize("scenario", ["paper-fig3", "planar-3link"])
def test_a_planar_run_becomes_a_gif_with_one_frame_per_tick(tmp_path, capsys, scenario):
    run = write_run(tmp_path, scenario, 0.8)
    capsys.readouterr()
    assert main(["animate", str(run), "--fps", "5"]) == 0
    captured = capsys.readouterr()
    # 0.8 s at 1 kHz: samples at 0 ... 0.799 s, so frames at 0, 0.2, 0.4 and 0.6 s
    assert "(4 frames at 5 per second)" in captured.out
    # progress on stderr: frames done of the total
    assert "animate: 4/4 frames" in captured.err
    gif = run / "animation.gif"
    assert gif.stat().st_size > 1000
    count, sizes, last, durations = frames_of(gif)
    assert count == 4 and len(sizes) == 1
    assert durations == [200] * 4  # 5 per second
    assert last.std() > 1.0  # something is drawn, not a blank canvas
    assert leftovers(run) == []  # no temporary file left


def test_animate_refuses_what_it_cannot_draw_in_one_line(tmp_path, capsys):
    err = refusal(capsys, [str(tmp_path / "missing")])
    assert err.startswith("teledelay: error: RUN_DIR:")
    run = write_run(tmp_path, "paper-fig3", 0.2)
    assert "--out" in refusal(capsys, [str(run), "--out", str(tmp_path / "a.png")])
    assert "--fps" in refusal(capsys, [str(run), "--fps", "0"])
    assert not (run / "animation.gif").exists()


# --------------------------------------------------------------------------- refusals


def test_a_binary_trace_is_not_a_csv_trace(tmp_path, capsys, paper_toml):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(50))
    (run / "trace.csv").write_bytes(bytes(range(256)) * 4)
    err = refusal(capsys, [str(run)])
    assert "trace.csv is not a CSV trace" in err and "binary" in err
    (run / "trace.csv").write_bytes(b"t,qm1\n\xff\xfe1,2\n")  # no NUL, not UTF-8
    err = refusal(capsys, [str(run)])
    assert "trace.csv is not a CSV trace (not UTF-8 text: byte 0xff at offset 6)" in err


def test_nan_joint_angles_are_refused_naming_column_and_row(tmp_path, capsys, paper_toml):
    trace = paper_trace(200)
    trace["qs2"][119] = math.nan  # row 120: rows are counted from 1 after the header
    run = write_folder(tmp_path / "run", paper_toml, trace)
    err = refusal(capsys, [str(run)])
    assert "trace.csv column 'qs2' is not finite at row 120 (nan)" in err
    assert not (run / "animation.gif").exists()


def test_the_last_sample_of_a_run_that_stopped_early_is_left_out(tmp_path, capsys, paper_toml):
    trace = paper_trace(301)
    trace["qm1"][-1] = math.nan  # the non-finite state that stopped the run
    run = write_folder(tmp_path / "run", paper_toml, trace,
                       metrics={"stable": False, "status": "non-finite state"})
    capsys.readouterr()
    assert main(["animate", str(run), "--fps", "5"]) == 0
    captured = capsys.readouterr()
    assert "(2 frames at 5 per second)" in captured.out  # 0 ... 0.299 s: 0 and 0.2 s
    assert "the last sample (row 301, where the run stopped) is not finite" in captured.err
    # the same row in a run that completed is refused
    write_folder(run, paper_toml, trace, metrics={"stable": True, "status": "completed"})
    assert "column 'qm1' is not finite at row 301" in refusal(capsys, [str(run)])


def test_a_header_without_t_is_refused(tmp_path, capsys, paper_toml):
    trace = paper_trace(50)
    trace["time"] = trace.pop("t")
    run = write_folder(tmp_path / "run", paper_toml, trace)
    err = refusal(capsys, [str(run)])
    assert "trace.csv is not a CSV trace of teledelay: its header has no column 't'" in err


def test_missing_force_columns_are_named(tmp_path, capsys, paper_toml):
    trace = paper_trace(50)
    del trace["fey"]
    run = write_folder(tmp_path / "run", paper_toml, trace)
    assert "has no column 'fey' (the wall force)" in refusal(capsys, [str(run)])


def test_a_value_that_is_not_a_number_names_its_row(tmp_path, capsys, paper_toml):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(50))
    lines = (run / "trace.csv").read_text().splitlines()
    cols = lines[0].split(",")
    row = lines[7].split(",")
    row[cols.index("qm2")] = "abc"
    lines[7] = ",".join(row)
    (run / "trace.csv").write_text("\n".join(lines) + "\n")
    assert "column 'qm2' is not a number at row 7 ('abc')" in refusal(capsys, [str(run)])
    lines[7] = "1,2,3"
    (run / "trace.csv").write_text("\n".join(lines) + "\n")
    assert f"row 7 has 3 values, the header names {len(cols)} columns" in refusal(
        capsys, [str(run)])


def test_one_corrupted_time_is_refused_not_drawn(tmp_path, capsys, paper_toml):
    trace = paper_trace(300)
    trace["t"][-1] = 1e9  # the old code asked for 74.5 GiB of frames
    run = write_folder(tmp_path / "run", paper_toml, trace)
    err = refusal(capsys, [str(run)])
    assert ("column 't' jumps from 0.298 s to 1000000000 s at row 300; the samples of this "
            "run are 0.001 s apart (simulation.dt)") in err
    trace["t"][-1] = 0.299
    trace["t"][150] = 1e9  # in the middle
    write_folder(run, paper_toml, trace)
    assert "jumps from 0.149 s to 1000000000 s at row 151" in refusal(capsys, [str(run)])


def test_time_running_backwards_is_refused(tmp_path, capsys, paper_toml):
    trace = paper_trace(300)
    trace["t"] = trace["t"][::-1].copy()  # the old code drew one frame without complaint
    run = write_folder(tmp_path / "run", paper_toml, trace)
    err = refusal(capsys, [str(run)])
    assert "trace.csv column 't' is not increasing at row 2 (0.299 s, then 0.298 s)" in err
    trace = paper_trace(300)
    trace["t"][200] = trace["t"][199]  # a repeated sample
    write_folder(run, paper_toml, trace)
    assert "column 't' is not increasing at row 201" in refusal(capsys, [str(run)])


@pytest.mark.parametrize("fps", ["inf", "-inf", "nan", "1e-9", "0.5", "1e9", "51"])
def test_fps_out_of_range_is_refused_before_reading(tmp_path, capsys, paper_toml, fps):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(50))
    err = refusal(capsys, [str(run), f"--fps={fps}"])
    assert err == ("teledelay: error: --fps: frames per second must be a number from 1 to 50 "
                   f"for .gif (1 to 120 for .mp4), got {float(fps)}")
    assert not (run / "animation.gif").exists() and leftovers(run) == []


def test_fps_range_arithmetic():
    assert animate.check_fps(50, ".gif") == 50.0
    assert animate.check_fps(120, ".mp4") == 120.0
    with pytest.raises(animate.ScenarioError, match="from 1 to 120 for .mp4"):
        animate.check_fps(121, ".mp4")


def test_an_output_that_cannot_be_written_is_refused_before_drawing(tmp_path, capsys,
                                                                    paper_toml, monkeypatch):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(50))
    drawn = []
    monkeypatch.setattr(animate, "_Figure", lambda *a: drawn.append(a))
    err = refusal(capsys, [str(run), "--out", "/proc/x.gif"])
    assert err == ("teledelay: error: --out: cannot write /proc/x.gif: no file can be created "
                   "in /proc (No such file or directory)")
    (tmp_path / "x.gif").mkdir()
    err = refusal(capsys, [str(run), "--out", str(tmp_path / "x.gif")])
    assert err.endswith(f"--out: {tmp_path / 'x.gif'} is a folder; give a file name ending "
                        "in .gif or .mp4")
    err = refusal(capsys, [str(run), "--out", str(tmp_path / "no" / "x.gif")])
    assert err.endswith(f"--out: the folder {tmp_path / 'no'} of x.gif does not exist")
    (tmp_path / "file").write_text("")
    err = refusal(capsys, [str(run), "--out", str(tmp_path / "file" / "x.gif")])
    assert err.endswith(f"--out: {tmp_path / 'file'} is not a folder, so "
                        f"{tmp_path / 'file' / 'x.gif'} cannot be written")
    assert "must not be empty" in refusal(capsys, [str(run), "--out", " "])
    assert drawn == [] and not (tmp_path / "no").exists()


def test_a_failed_rendering_leaves_the_old_file_and_no_temporary(tmp_path, capsys, paper_toml,
                                                                 monkeypatch):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(50))
    (run / "animation.gif").write_bytes(b"old")

    def boom(*args):
        raise animate.ScenarioError("--out: the disk is full")

    monkeypatch.setattr(animate, "_render_gif", boom)
    capsys.readouterr()
    assert main(["animate", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()  # the progress, then the one line
    assert err[-1] == "teledelay: error: --out: the disk is full"
    assert (run / "animation.gif").read_bytes() == b"old"
    assert leftovers(run) == []


def test_a_station_folder_gets_an_accurate_message(tmp_path, capsys, paper_toml):
    trace = {c: v for c, v in paper_trace(50).items() if not c.startswith(("qs", "xs", "ys",
                                                                               "fe"))}
    run = write_folder(tmp_path / "station", paper_toml, trace, metrics={"side": "master"})
    (run / "loop.json").write_text(json.dumps({"side": "master", "status": "completed"}))
    err = refusal(capsys, [str(run)])
    assert err == (f"teledelay: error: RUN_DIR: {run} is the folder of one station (teledelay "
                   "station master; its loop.json says side = 'master'): its trace.csv holds "
                   "the master's samples only, no slave joint angles (qs1, ...), and animate "
                   "draws both arms; give the folder of teledelay live, which merges both "
                   "stations, or of teledelay run")
    assert "before joint angles were traced" not in err


def test_a_live_folder_with_both_sides_is_a_run_folder(tmp_path, capsys, paper_toml):
    run = write_folder(tmp_path / "live", paper_toml, paper_trace(50))
    (run / "loop.json").write_text(json.dumps({"master": {}, "slave": {}, "watchdog": 0.1}))
    capsys.readouterr()
    assert main(["animate", str(run), "--fps", "20"]) == 0
    assert "(1 frames at 20 per second)" in capsys.readouterr().out


# --------------------------------------------------------------------------- frames, speed


def test_frames_are_bounded_and_a_long_run_plays_faster():
    t = np.arange(20000) * 1e-3  # 20 s
    index, step = animate.frame_plan(t, 10)
    assert index.size == 200 and step == pytest.approx(0.1)
    assert list(index[:3]) == [0, 100, 200] and index[-1] == 19900
    t = np.arange(200001) * 1e-3  # 200 s: 2001 frames at 10 per second, bounded
    index, step = animate.frame_plan(t, 10)
    assert index.size == animate.MAX_FRAMES == 600
    assert index[0] == 0 and index[-1] == 200000
    assert step * 10 == pytest.approx(200 / 599 * 10)  # 3.34x real time


def test_a_long_run_says_how_much_faster_it_plays(tmp_path, capsys, paper_toml, monkeypatch):
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(1000))
    monkeypatch.setattr(animate, "MAX_FRAMES", 5)
    capsys.readouterr()
    assert main(["animate", str(run), "--fps", "10"]) == 0
    # 0.999 s of run in 5 frames at 10 per second: 0.24975 s of run per 0.1 s shown
    assert "(5 frames at 10 per second, 2.5x real time)" in capsys.readouterr().out


def test_gif_delays_are_whole_centiseconds_without_drift():
    d = animate._gif_durations(30, 30)
    assert all(x % 10 == 0 for x in d) and sum(d) == 1000
    assert animate._gif_durations(3, 10) == [100, 100, 100]
    assert sum(animate._gif_durations(120, 50)) == 2400


# --------------------------------------------------------------------------- what is drawn


def figure_of(run, fps=10):
    sc, arms, trace, _ = animate.read_run(run)
    index, _ = animate.frame_plan(trace["t"], fps)
    return animate._Figure(sc, arms, trace, index, 60)


def test_axes_are_equal_aspect_titled_and_zoomed_on_the_tip(tmp_path, paper_toml):
    fig = figure_of(write_folder(tmp_path / "run", paper_toml, paper_trace(500, 0.08)))
    try:
        axes = fig.fig.axes
        titles = [ax.get_title() for ax in axes]
        assert titles[0] == "master: two-link" and titles[2] == "slave: two-link"
        assert titles[1].startswith("master tip, zoomed")
        for ax in axes:
            assert ax.get_aspect() == 1.0  # equal scale on x and y
        top, zoom = axes[0], axes[1]
        # the 8 cm of motion fill a good part of the zoom (the hand reference, 0.2 m from
        # the start, is in it too)
        width = np.diff(zoom.get_xlim())[0]
        assert 0.08 / width > 0.25
        assert width == pytest.approx(fig.window[0])
        tip = fig.tips["m"]
        lo, hi = zoom.get_xlim()
        assert lo < tip[:, 0].min() and tip[:, 0].max() < hi
        # the top panel holds the whole arm at every frame
        lo, hi = top.get_xlim()
        assert lo <= fig.joints["m"][:, :, 0].min() and fig.joints["m"][:, :, 0].max() <= hi
        rgba = fig.draw(3)
        assert rgba.shape[2] == 4 and rgba[:, :, :3].std() > 1.0
    finally:
        fig.close()


def test_robot_names_for_the_titles(tmp_path):
    assert animate.robot_name({"model": "two-link"}) == "two-link"
    assert animate.robot_name({"model": "urdf", "urdf": "panda"}) == "panda"
    urdf = tmp_path / "my_arm.urdf"
    urdf.write_text('<?xml version="1.0"?>\n<!-- x -->\n<robot name="arm7"><link name="a"/>'
                    "</robot>\n")
    assert animate.robot_name({"model": "urdf", "urdf": str(urdf)}) == "arm7"
    assert animate.robot_name({"model": "urdf", "urdf": str(tmp_path / "gone.urdf")}) == "gone"


def test_a_spatial_run_is_drawn_in_3d_at_equal_scale_with_a_zoom(tmp_path):
    pytest.importorskip("pinocchio")
    from teledelay.models.arm_setup import arm_setup
    from teledelay.scenario import load_scenario, to_toml

    sc = load_scenario("panda-wall")
    arm = arm_setup(sc["master"], 1.0, sc["simulation"]["gravity"])
    n = 300
    t = np.arange(n) * 1e-3
    q = arm.q0 + np.outer(np.linspace(0, 1, n), [0, 0.2, 0, 0.3, 0, -0.1, 0])
    trace = {"t": t}
    for side in "ms":
        trace.update({f"q{side}{i + 1}": q[:, i] for i in range(7)})
    for c in ("fhx", "fhy", "fhz", "fex", "fey", "fez"):
        trace[c] = 0.1 * np.ones(n)
    fig = figure_of(write_folder(tmp_path / "run", to_toml(sc), trace))
    try:
        top, zoom = fig.fig.axes[0], fig.fig.axes[1]
        assert top.name == "3d" and top.get_title() == "master: panda"
        spans = [np.diff(getattr(top, f"get_{a}lim")())[0] for a in "xyz"]
        assert spans == pytest.approx([spans[0]] * 3)  # a cube ...
        box = np.asarray(top.get_box_aspect())
        assert box / box[0] == pytest.approx([1, 1, 1])  # ... shown as a cube
        assert zoom.get_aspect() == 1.0
        assert np.diff(zoom.get_xlim())[0] < 0.5 * spans[0]
        assert "x-z plane" in zoom.get_title() or "x-y plane" in zoom.get_title()
        fig.draw(1)
    finally:
        fig.close()


FAKE_FFMPEG = """#!{python}
import sys
args = sys.argv
if {fail}:
    sys.stderr.write("starting\\nUnknown encoder 'libx264'\\n")
    sys.exit(1)
data = sys.stdin.buffer.read()
w, h = map(int, args[args.index("-s") + 1].split("x"))
rate = args[args.index("-r") + 1]
with open(args[-1], "w") as fh:
    fh.write(f"{{len(data) // (w * h * 4)}} frames of {{w}}x{{h}} at {{rate}}")
"""


@pytest.mark.parametrize("fail", [False, True])
def test_an_mp4_is_piped_to_ffmpeg_and_renamed_when_done(tmp_path, capsys, paper_toml,
                                                         monkeypatch, fail):
    import sys

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "ffmpeg"
    fake.write_text(FAKE_FFMPEG.format(python=sys.executable, fail=fail))
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    run = write_folder(tmp_path / "run", paper_toml, paper_trace(300))
    out = tmp_path / "a.mp4"
    capsys.readouterr()
    code = main(["animate", str(run), "--out", str(out), "--fps", "100"])
    captured = capsys.readouterr()
    if fail:
        assert code == 2
        assert captured.err.strip().splitlines()[-1] == (
            "teledelay: error: --out: ffmpeg could not write the MP4 (exit status 1): Unknown "
            "encoder 'libx264'")
        assert not out.exists()
    else:
        assert code == 0 and "(30 frames at 100 per second)" in captured.out
        assert out.read_text().startswith("30 frames of ") and out.read_text().endswith("at 100")
    assert leftovers(tmp_path) == []


def test_a_table_is_drawn_where_its_normal_puts_it(tmp_path):
    """panda-table's wall, normal -z, 0.1 m under the slave's start tip: the plane
    z = z0 - 0.1 in the slave's 3-D view, and its line in the x-z zoom."""
    pytest.importorskip("pinocchio")
    from teledelay.models.arm_setup import arm_setup
    from teledelay.scenario import load_scenario, to_toml

    sc = load_scenario("panda-table")
    arm = arm_setup(sc["slave"], 1.0, sc["simulation"]["gravity"])
    n = 300
    q = arm.q0 + np.outer(np.linspace(0, 1, n), [0, 0.2, 0, 0.3, 0, -0.1, 0])
    trace = {"t": np.arange(n) * 1e-3}
    for side in "ms":
        trace.update({f"q{side}{i + 1}": q[:, i] for i in range(7)})
    for c in ("fhx", "fhy", "fhz", "fex", "fey", "fez"):
        trace[c] = np.zeros(n)
    fig = figure_of(write_folder(tmp_path / "run", to_toml(sc), trace))
    try:
        z_table = float(arm.x0[2]) - 0.1
        assert fig.wall == (2, pytest.approx(z_table, abs=1e-12))
        slave_zoom = fig.fig.axes[3]
        levels = [ln.get_ydata()[0] for ln in slave_zoom.get_lines()
                  if ln.get_label() == "wall"]
        assert levels == [pytest.approx(z_table, abs=1e-12)]
        fig.draw(1)
    finally:
        fig.close()
