"""Several controllers on one scenario, side by side (``teledelay compare``)."""

import csv
import io
import pathlib

from .batch import simulate_many
from .reproduce import TABLE_METRICS, metrics_table
from .result import atomic_write, write_run
from .scenario.resolved import scenario_label

__all__ = ["compare", "COMPARE_METRICS"]

COMPARE_METRICS = TABLE_METRICS + (
    ("channel_energy_min", "lowest energy in the channel two-port", "J"),
    ("teleoperator_energy_min", "lowest energy, hand to environment", "J"),
    ("felt_stiffness", "felt stiffness in contact", "N/m"),
    ("felt_damping", "felt damping in contact", "N s/m"),
    ("transparency_error", "transparency error at 1 Hz", ""),
)


def compare(scenario, controllers, out_dir, overrides=None, workers=1, dpi=110):
    """Run ``controllers`` on ``scenario``; write the figure, the tables and the runs.

    Writes ``compare.png``, ``metrics.md``, ``metrics.csv`` and one run folder per
    controller (as ``teledelay run`` writes it) into ``out_dir``. Returns the results.
    """
    from .plots import plot_columns

    out = pathlib.Path(out_dir)
    results = simulate_many([{"scenario": scenario, "controller": c, "overrides": overrides}
                             for c in controllers], workers=workers)
    out.mkdir(parents=True, exist_ok=True)
    for res in results:
        write_run(res, out / res.controller)
    sc = results[0].scenario
    title = (f"{scenario_label(sc)}: delay {sc['delay']['forward']:g} s / "
             f"{sc['delay']['backward']:g} s ({sc['delay']['model']}"
             + (f", {sc['delay']['loss'] * 100:g} % loss" if sc["delay"]["loss"] else "")
             + f"), T = {sc['simulation']['dt'] * 1e3:g} ms")
    plot_columns(results, out / "compare.png", title, dpi=dpi)
    columns = [(r.controller, r.metrics) for r in results]
    text = f"# teledelay compare: {title}\n\n" + metrics_table(columns, COMPARE_METRICS)
    atomic_write(out / "metrics.md", lambda fh: fh.write(text))
    buf = io.StringIO()
    # one column per metric name (a row of the table that shows the first of several
    # names, the force along the wall's normal or its x component, gives each its column)
    keys = [name for k, _, _ in COMPARE_METRICS for name in (k if isinstance(k, tuple) else (k,))]
    keys = list(dict.fromkeys(keys))
    writer = csv.writer(buf)
    writer.writerow(["controller"] + keys)
    for r in results:
        writer.writerow([r.controller] + ["" if r.metrics.get(k) is None else r.metrics.get(k)
                                          for k in keys])
    atomic_write(out / "metrics.csv", lambda fh: fh.write(buf.getvalue()))
    return results
