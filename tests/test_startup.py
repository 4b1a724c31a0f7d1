"""What ``teledelay run`` does to start quickly, each checked to change nothing it writes:
the figure drawn in a second process, the trace written a block of rows at a time, the
import statements of the kernels' sources kept from one process to the next, and the
program's objects left to its exit."""

import io
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import teledelay
from teledelay import _jit
from teledelay.result import Result, write_trace_csv


@pytest.fixture(scope="module")
def short_run():
    return teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.5})


def _in_fresh_process(code, tmp_path):
    """Run ``code`` in a fresh interpreter (one thread: the plotter forks there)."""
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_forked_plotter_draws_the_figure_plot_run_draws(tmp_path):
    out = _in_fresh_process("""
        import numpy as np, matplotlib.image as image, teledelay
        from teledelay.plot_process import Plotter
        from teledelay.plots import plot_run
        plotter = Plotter()
        assert plotter.forked
        pid = plotter._proc.pid
        res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.5})
        plotter.draw(res, "forked.png")
        plotter.wait()
        assert plotter._proc is None  # one figure, then the process is gone
        plot_run(res, "inline.png")
        a, b = image.imread("forked.png"), image.imread("inline.png")
        print(bool(np.array_equal(a, b)), a.shape[0] > 100, pid > 0)
        """, tmp_path)
    assert out.split() == ["True", "True", "True"], out


def test_what_drawing_raises_in_the_second_process_is_raised_by_wait(tmp_path):
    out = _in_fresh_process("""
        import teledelay
        from teledelay.plot_process import Plotter
        res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.1})
        with Plotter() as plotter:
            assert plotter.forked
            plotter.draw(res, "no-such-folder/plot.png")
            try:
                plotter.wait()
            except FileNotFoundError as exc:
                print("raised", type(exc).__name__)
        """, tmp_path)
    assert out.strip() == "raised FileNotFoundError"
    assert not (tmp_path / "no-such-folder").exists()


def test_a_plotter_closed_before_it_draws_ends_its_process(tmp_path):
    out = _in_fresh_process("""
        from teledelay.plot_process import Plotter
        plotter = Plotter()
        proc = plotter._proc
        plotter.close()
        print(proc.is_alive(), proc.exitcode)
        """, tmp_path)
    assert out.split() == ["False", "0"]


def test_with_other_threads_running_the_figure_is_drawn_in_the_process(short_run, tmp_path):
    import threading

    from teledelay.plot_process import Plotter

    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        with Plotter() as plotter:
            assert not plotter.forked
            plotter.draw(short_run, tmp_path / "plot.png")
            assert (tmp_path / "plot.png").stat().st_size > 0  # written when draw returns
            plotter.wait()
    finally:
        stop.set()
        other.join()


@pytest.mark.parametrize("rows", [0, 1, 7, 9000])
def test_the_trace_is_written_as_savetxt_writes_it(short_run, tmp_path, rows):
    # 9000 rows: more than one block of rows is formatted (4096 a block)
    trace = {k: np.resize(np.asarray(v, dtype=np.float64), rows)
             for k, v in short_run.trace.items()}
    if rows:
        trace["xm"][0] = np.nan
        trace["ym"][-1] = -np.inf
        trace["xs"][0] = 1e-300
    res = Result(short_run.scenario, trace, short_run.metrics)
    write_trace_csv(res, tmp_path / "trace.csv")
    expected = io.StringIO()
    expected.write(",".join(trace) + "\n")
    np.savetxt(expected, np.column_stack(list(trace.values())) if rows else
               np.zeros((0, len(trace))), delimiter=",", fmt="%.10g")
    assert (tmp_path / "trace.csv").read_text() == expected.getvalue()


def test_the_kept_import_statements_are_the_parsed_ones_and_are_used(monkeypatch):
    module = "teledelay.controllers.local"
    parsed = _jit._parse_statements(_jit._source(module))
    table = {}
    monkeypatch.setattr(_jit, "_known_statements", lambda: (table, [True]))
    _jit._imports.cache_clear()
    try:
        first = _jit._imports(module)
        assert len(table) >= 1
        # through JSON, as the next process reads them
        table.update(json.loads(json.dumps(table)))
        assert _jit._statements(module) == [tuple(s) for s in parsed]

        def refuse(source):
            raise AssertionError("parsed again")

        monkeypatch.setattr(_jit, "_parse_statements", refuse)
        _jit._imports.cache_clear()
        assert _jit._imports(module) == first  # from the table, not parsed
    finally:
        _jit._imports.cache_clear()
    assert "teledelay.models.arms" in first and "teledelay.controllers.rls" in first


def test_the_program_leaves_its_objects_to_the_exit_and_main_does_not(tmp_path):
    out = _in_fresh_process("""
        import contextlib, gc, io
        from teledelay.cli import console, main
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["list"]) == 0
            frozen_by_main = gc.get_freeze_count()
            assert console(["list"]) == 0
        print(frozen_by_main, gc.get_freeze_count())
    """, tmp_path)
    by_main, by_console = map(int, out.split())
    assert by_main == 0 and by_console > 0


def test_the_installed_command_is_the_program_entry_point():
    import pathlib
    import tomllib

    project = tomllib.loads((pathlib.Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["teledelay"] == "teledelay.cli:console"
