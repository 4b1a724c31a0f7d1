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
