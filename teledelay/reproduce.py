"""The paper's simulation study (section 6): Figures 3 and 4 and a metrics table."""

import pathlib

from .result import atomic_write, write_run
from .batch import simulate_many

__all__ = ["reproduce", "STUDY", "TABLE_METRICS", "metrics_table"]

PROPOSED = "adaptive"
COMPARED = "pd-damping"
STUDY = (("figure3", "paper-fig3", "Figure 3: 0.4 s delay each way"),
         ("figure4", "paper-fig4", "Figure 4: 0.8 s delay each way"))

TABLE_METRICS = (
    ("stable", "stable", ""),
    ("settled", "settled", ""),
    ("settling_time", "settling time", "s"),
    ("rms_position_error", "RMS x_s - x_m(k-d1)", "m"),
    ("rms_contact_force_error", "RMS f_e - R f_m(k-d1)", "N"),
    ("rms_slave_force_error", "RMS f_s - R f_h(k-d1-1)", "N"),
    ("free_motion_fh_rms", "felt force (hand's f_h) in free motion, RMS", "N"),
    ("free_motion_fh_peak", "felt force (hand's f_h) in free motion, peak", "N"),
    ("free_motion_fm_rms", "master control force f_m in free motion, RMS", "N"),
    ("free_motion_fm_peak", "master control force f_m in free motion, peak", "N"),
    ("initial_fm_peak", "f_m peak in the first 50 ms", "N"),
    ("peak_fe", "peak f_e", "N"),
    ("max_penetration", "max wall penetration", "m"),
    ("steady_xm", "steady x_m", "m"),
    ("steady_xs", "steady x_s", "m"),
    ("steady_penetration", "steady wall penetration", "m"),
    # the forces along the wall's normal (the x components without a wall)
    (("steady_fh_normal", "steady_fhx"), "steady f_h along the wall normal", "N"),
    (("steady_fm_normal", "steady_fmx"), "steady f_m along the wall normal", "N"),
    (("steady_fs_normal", "steady_fsx"), "steady f_s along the wall normal", "N"),
    (("steady_fe_normal", "steady_fex"), "steady f_e along the wall normal", "N"),
    ("steady_contact_force_mismatch", "steady mismatch of f_e and R f_m, relative", ""),
    ("steady_slave_force_mismatch", "steady mismatch of f_s and R f_h, relative", ""),
)


def _fmt(v):
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _pick(metrics, key):
    """The metric ``key``, or for a tuple of names the first one the run has."""
    if isinstance(key, tuple):
        return next((metrics[k] for k in key if k in metrics), None)
    return metrics.get(key)


def metrics_table(columns, metrics=TABLE_METRICS):
    """Markdown table: one row per metric, one column per ``(title, metrics)``; a row's key
    may be a tuple of names, the first the run has shown (the forces along the wall's
    normal, or their x components when there is no wall)."""
    head = "| metric | unit | " + " | ".join(title for title, _ in columns) + " |"
    rule = "|---|---|" + "---|" * len(columns)
    rows = [head, rule]
    for key, label, unit in metrics:
        rows.append(f"| {label} | {unit} | " + " | ".join(_fmt(_pick(m, key)) for _, m in columns)
                    + " |")
    return "\n".join(rows) + "\n"


def reproduce(out_dir, overrides=None, progress=print):
    """Run the study; write ``figure3.png``, ``figure4.png``, ``metrics.md`` and the runs.

    ``overrides`` (dotted keys) apply to every run, e.g. ``{"simulation.dt": 0.002}``.
    Returns ``{(scenario, controller): Result}``.
    """
    from .plots import plot_comparison

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = [(scenario, controller) for _, scenario, _ in STUDY
            for controller in (PROPOSED, COMPARED)]
    runs = simulate_many([{"scenario": s, "controller": c, "overrides": overrides}
                          for s, c in keys])
    results = dict(zip(keys, runs))
    columns = []
    for fig_name, scenario, title in STUDY:
        pair = [results[(scenario, PROPOSED)], results[(scenario, COMPARED)]]
        for res in pair:
            write_run(res, out / "runs" / f"{scenario}-{res.controller}")
            m = res.metrics
            progress(f"{scenario} {res.controller}: stable={m['stable']} settled={m['settled']} "
                     f"(run {m['wall_time']:.2f} s"
                     + (f", compile or load {m['compile_time']:.1f} s" if m["compile_time"] else "")
                     + ")")
            columns.append((f"{scenario} {res.controller}", m))
        sc = pair[0].scenario
        plot_comparison(pair[0], pair[1], out / f"{fig_name}.png",
                        f"{title}, T = {sc['simulation']['dt'] * 1e3:g} ms, masses known to "
                        f"{sc['uncertainty']['mass_scale'] * 100:g} %")
    text = ("# teledelay reproduce: the simulation study of Abidi, Yildiz & Korpe (2016)\n\n"
            "Proposed method: `adaptive`; compared method: `pd-damping` (P+d, standing in for "
            "the paper's reference [13]). Alignments and windows: see `teledelay.metrics`.\n\n"
            + metrics_table(columns))
    atomic_write(out / "metrics.md", lambda fh: fh.write(text))
    return results
