"""``plot.png``: the positions panel shows every task coordinate of the run."""

import numpy as np
import pytest

from teledelay import plots
from teledelay.result import Result


def result_of(task):
    t = np.arange(300) * 1e-3
    trace = {"t": t}
    for side in "ms":
        for i, axis in enumerate(task):
            trace[f"{axis}{side}"] = 0.01 * (i + 1) * np.sin(t)
    for group in ("fh", "fm", "fs", "fe"):
        for axis in task:
            trace[f"{group}{axis}"] = 0.1 * np.cos(t)
    if task == "xy":  # the adaptive controller's own signals are named like zm_x
        trace["zm_x"] = trace["zs_x"] = 0 * t
    scenario = {"environment": {"model": "wall", "wall_x": 0.1}, "metrics": {"transient": 0.05},
                "simulation": {"dt": 1e-3}, "delay": {"forward": 0.4, "backward": 0.4},
                "controller": {"name": "adaptive"}}
    return Result(scenario, trace, {"stable": True, "status": "completed"})


def position_labels(monkeypatch, tmp_path, res):
    """The line labels of the positions panel of ``plot_run``'s figure."""
    kept = []
    monkeypatch.setattr(plots.plt, "close", kept.append)  # keep the figure to look at it
    plots.plot_run(res, tmp_path / "plot.png")
    assert (tmp_path / "plot.png").stat().st_size > 1000
    (fig,) = kept
    try:
        return [line.get_label() for line in fig.axes[0].get_lines()]
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


@pytest.mark.parametrize("task, expected", [
    ("xyz", {"$x_m$ (master)", "$x_s$ (slave)", "$y_m$", "$y_s$", "$z_m$", "$z_s$"}),
    ("xy", {"$x_m$ (master)", "$x_s$ (slave)", "$y_m$", "$y_s$"}),
])
def test_the_positions_panel_has_a_line_per_task_coordinate(monkeypatch, tmp_path, task,
                                                            expected):
    labels = position_labels(monkeypatch, tmp_path, result_of(task))
    assert {label for label in labels if label.startswith("$")} == expected


def _text_outside_or_overlapping(fig):
    """The texts of a drawn figure that leave the figure, and the y labels that overlap
    their axis's tick labels."""
    import matplotlib.pyplot as plt

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    bad = []
    for ax in fig.axes:
        lo, hi = sorted(ax.get_ylim())
        ticks = [t for v, t in zip(ax.get_yticks(), ax.get_yticklabels())
                 if lo <= v <= hi and t.get_visible() and t.get_text()]  # the drawn ones
        texts = ticks + [ax.yaxis.label, ax.title, ax.xaxis.label]
        for text in texts:
            if not text.get_text():
                continue
            e = text.get_window_extent(renderer)
            if e.x0 < box.x0 or e.x1 > box.x1 or e.y0 < box.y0 or e.y1 > box.y1:
                bad.append(f"outside: {text.get_text()!r}")
        label = ax.yaxis.label.get_window_extent(renderer)
        for t in ticks:
            if label.overlaps(t.get_window_extent(renderer)):
                bad.append(f"y label over tick {t.get_text()!r}")
    plt.close(fig)
    return bad


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e8])
def test_the_run_figure_keeps_every_label_inside_and_apart(scale):
    # at the paper's scale the fixed margins are used; tiny and huge forces (tick labels
    # like 0.0002 or 10000000, or an offset above the axis) take tight_layout instead
    res = result_of("xy")
    for key in list(res.trace):
        if key[:2] in ("fh", "fm", "fs", "fe"):
            res.trace[key] = res.trace[key] * scale
    fig = plots.run_figure(res)
    used_fixed = abs(fig.subplotpars.left - plots.RUN_LAYOUT["left"]) < 1e-12
    assert used_fixed == (scale == 1.0)
    assert _text_outside_or_overlapping(fig) == []


def test_the_fixed_margins_hold_a_shipped_run():
    import teledelay

    res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 2.0})
    fig = plots.run_figure(res)
    assert abs(fig.subplotpars.left - plots.RUN_LAYOUT["left"]) < 1e-12
    assert _text_outside_or_overlapping(fig) == []
