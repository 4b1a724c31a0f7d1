"""Figures: one run (``plot.png``) and the paper's six-panel comparison.

The proposed master force carries a one-sample spike when the hand force steps (see
``docs/derivation.md``, "the feed-through"). Autoscaling on it would flatten every
other curve, so the force axes are scaled on the samples after the first
``metrics.transient`` seconds and anything off scale is named in the panel.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .scenario.resolved import scenario_label  # noqa: E402

__all__ = ["plot_run", "run_figure", "plot_comparison", "plot_columns"]

COLORS = {"master": "#1f77b4", "slave": "#d62728", "hand": "#2ca02c", "env": "#9467bd"}


def _limits(t, series, transient):
    keep = t >= transient
    if not np.any(keep):
        keep = np.ones_like(t, dtype=bool)
    vals = np.concatenate([np.asarray(s)[keep] for s in series])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return -1.0, 1.0
    lo, hi = float(vals.min()), float(vals.max())
    span = hi - lo
    pad = 0.08 * span if span > 0 else max(abs(hi), 1e-3) * 0.1
    return lo - pad, hi + pad


def _off_scale_note(ax, t, named_series, lims):
    lo, hi = lims
    notes = []
    for label, s in named_series:
        s = np.asarray(s)
        bad = np.nonzero((s < lo) | (s > hi))[0]
        if bad.size:
            i = bad[np.argmax(np.abs(s[bad]))]
            notes.append(f"{label} reaches {s[i]:.3g} N at t = {t[i]:.3f} s (off scale)")
    if notes:
        ax.text(0.99, 0.04, "\n".join(notes), transform=ax.transAxes, ha="right", va="bottom",
                fontsize=7, color="0.3")


def _positions(ax, res, title=None):
    tr = res.trace
    t = tr["t"]
    ax.plot(t, tr["xm"], color=COLORS["master"], label="$x_m$ (master)")
    ax.plot(t, tr["xs"], color=COLORS["slave"], label="$x_s$ (slave)", ls="--")
    ax.plot(t, tr["ym"], color=COLORS["master"], lw=0.8, alpha=0.6, label="$y_m$")
    ax.plot(t, tr["ys"], color=COLORS["slave"], lw=0.8, alpha=0.6, ls="--", label="$y_s$")
    if "zm" in tr and "zs" in tr:  # a spatial task (xyz)
        ax.plot(t, tr["zm"], color=COLORS["master"], lw=1.0, alpha=0.8, ls="-.",
                label="$z_m$")
        ax.plot(t, tr["zs"], color=COLORS["slave"], lw=1.0, alpha=0.8, ls=":", label="$z_s$")
    env = res.scenario["environment"]
    axis = _wall_axis(res)
    if env["model"] == "wall" and axis is not None:  # the wall across one task axis
        c, sign = axis
        ax.axhline(sign * env["wall_x"], color="0.5", lw=0.8, ls=":",
                   label="wall" if c == "x" else f"wall (along {c})")
    ax.set_ylabel("position (m)")
    ax.legend(loc="lower right", fontsize=7, ncol=4 if "zm" in tr else 3)
    if title:
        ax.set_title(title, fontsize=9)


def _wall_axis(res):
    """``(axis letter, sign)`` when the wall's normal is a task axis, else ``None``."""
    from .models.environment import normal_axis

    found = normal_axis(res.scenario["environment"].get("normal"))
    return None if found is None else ("xyz"[found[0]], found[1])


def _forces(ax, res, first, second, transient):
    """Two forces along the wall's normal: the x components for the paper's wall."""
    from .metrics import normal_component, wall_normal

    tr = res.trace
    t = tr["t"]
    normal = wall_normal(res.scenario, "xyz" if "zm" in tr or "zs" in tr else "xy")
    (g1, l1, col1), (g2, l2, col2) = first, second
    s1 = normal_component(tr, lambda c: f"{g1}{c}", normal)
    s2 = normal_component(tr, lambda c: f"{g2}{c}", normal)
    lims = _limits(t, [s1, s2], transient)
    ax.plot(t, s1, color=col1, label=l1)
    ax.plot(t, s2, color=col2, label=l2, ls="--")
    ax.set_ylim(*lims)
    _off_scale_note(ax, t, [(l1, s1), (l2, s2)], lims)
    ax.set_ylabel("force, x (N)" if normal == {"x": 1.0} else "force along the wall normal (N)")
    ax.legend(loc="upper right", fontsize=7)


def _panel_column(axes, res, title):
    transient = res.scenario["metrics"]["transient"]
    _positions(axes[0], res, title)
    _forces(axes[1], res, ("fm", "$F_m$ (master)", COLORS["master"]),
            ("fe", "$F_e$ (environment)", COLORS["env"]), transient)
    _forces(axes[2], res, ("fh", "$F_h$ (hand)", COLORS["hand"]),
            ("fs", "$F_s$ (slave)", COLORS["slave"]), transient)
    axes[2].set_xlabel("time (s)")
    t = res.trace["t"]
    t0 = float(t[0]) if t.size else 0.0
    t1 = float(t[-1]) if t.size > 1 else t0 + res.scenario["simulation"]["dt"]
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_xlim(t0, t1)
    if not res.stable:
        axes[0].text(0.02, 0.95, f"unstable ({res.metrics['status']}): stopped early",
                     transform=axes[0].transAxes, ha="left", va="top", color="red", fontsize=8,
                     bbox=dict(facecolor="white", edgecolor="red", alpha=0.9))


def _run_title(res):
    sc = res.scenario
    return (f"{scenario_label(sc)}: {res.controller}, delay {sc['delay']['forward']:g} s / "
            f"{sc['delay']['backward']:g} s, T = {sc['simulation']['dt'] * 1e3:g} ms")


RUN_LAYOUT = dict(left=0.12, right=0.98, top=0.954, bottom=0.078, hspace=0.12)
"""The margins of :func:`run_figure`: the envelope of what ``tight_layout`` gave for
every shipped scenario (left 0.101 to 0.117, hspace 0.097 to 0.118)."""

_FIXED_TICK_CHARS = 6  # the longest y tick label RUN_LAYOUT's left margin holds


def _fits_run_layout(axes):
    """Whether every y tick label is short and no axis has an offset or a multiplier
    above it: then :data:`RUN_LAYOUT` holds the labels. Read from the formatters, without
    drawing anything (measuring the drawn labels is what makes ``tight_layout`` cost as
    much as drawing the figure)."""
    for ax in axes:
        formatter = ax.yaxis.get_major_formatter()
        lo, hi = ax.get_ylim()
        locs = [v for v in ax.get_yticks() if min(lo, hi) <= v <= max(lo, hi)]
        labels = formatter.format_ticks(locs)
        if any(len(label) > _FIXED_TICK_CHARS for label in labels):
            return False
        if getattr(formatter, "get_offset", lambda: "")():
            return False
    return True


def run_figure(res):
    """The figure of :func:`plot_run` (the caller closes it): laid out by
    :data:`RUN_LAYOUT` when its labels fit there, else by ``tight_layout``."""
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    _panel_column(axes, res, _run_title(res))
    if _fits_run_layout(axes):
        fig.subplots_adjust(**RUN_LAYOUT)
    else:
        fig.tight_layout()
    return fig


def plot_run(res, path):
    """Positions and forces of one run against time, three panels, to ``path``."""
    fig = run_figure(res)
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def plot_comparison(proposed, compared, path, title):
    """The paper's layout: (a) (c) (e) proposed on the left, (b) (d) (f) compared right."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    _panel_column(axes[:, 0], proposed, f"proposed ({proposed.controller})")
    _panel_column(axes[:, 1], compared, f"compared ({compared.controller})")
    for ax, letter in zip(axes.ravel(), "abcdef"):
        ax.text(0.01, 0.97, f"({letter})", transform=ax.transAxes, va="top", fontsize=9,
                fontweight="bold")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_columns(results, path, title, dpi=110):
    """The same three panels for each run, side by side (``teledelay compare``)."""
    n = len(results)
    fig, axes = plt.subplots(3, n, figsize=(3.6 * n + 1.0, 8.5), sharex=True, squeeze=False)
    for j, res in enumerate(results):
        _panel_column(axes[:, j], res, res.controller)
        if j:
            for ax in axes[:, j]:
                ax.set_ylabel("")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
