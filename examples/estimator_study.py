"""The environment estimates on walls of other stiffness and position: the two tables of
docs/derivation.md, section 5.

    python examples/estimator_study.py           # both tables
    python examples/estimator_study.py prior     # the contact estimate's prior, 10-10 000 N/m
    python examples/estimator_study.py walls     # paper's estimate against contact, paper-fig4

``prior``: paper-fig3 with a sine hand reference (0.03 m at 0.3 Hz about a constant push
``alpha_0`` = 1 N), 40 s, the contact estimate, walls of 10 to 10 000 N/m (b_e = 1 N s/m).
In free space this hand moves the slave between 0.189 and 0.211 m: the paper's wall at
0.14 m is in contact all along once reached ("continuous"); a wall at 0.20 m, the middle
of the motion, is left during part of every period ("intermittent").

The last column is the prior's weight on k over the information the data carry about k
by 10 s, ``w / I_k``: ``w = 1 / P_0,kk`` (m^2 over the regressor's units, section 5),
``I_k = 1 / (R^-1)_kk`` with ``R = sum y y^T`` over the contact packets the master has
received by 10 s. The estimate's relative error in k is ``(w / I_k) / (1 + w / I_k)``
without forgetting; forgetting only shrinks it.
"""

import sys
import warnings

import numpy as np

import teledelay
from teledelay.controllers.contact_estimator import LENGTH_SCALE, VELOCITY_SCALE

VARIANTS = (("the paper's wall", {}),
            ("softer, k_e = 10 N/m", {"environment.ke": 10.0}),
            ("stiffer, k_e = 100 N/m", {"environment.ke": 100.0}),
            ("much stiffer, k_e = 300 N/m, b_e = 3 N s/m",
             {"environment.ke": 300.0, "environment.be": 3.0}),
            ("nearer, wall_x = 0.08 m", {"environment.wall_x": 0.08}),
            ("further, wall_x = 0.18 m", {"environment.wall_x": 0.18}))

SINE = {"controller.estimator": "contact", "operator.reference": "sine",
        "operator.target": [0.03, 0.0], "operator.frequency": 0.3,
        "operator.alpha0": [1.0, 0.0], "simulation.duration": 40.0}
CONTACT = (("continuous", 0.14), ("intermittent", 0.20))
STIFFNESS = (10.0, 30.0, 100.0, 1000.0, 10000.0)
TIMES = (10.0, 20.0, 40.0)
TOLERANCE = 0.01  # the settling band of k_hat and b_hat


def cell(v, fmt=".3g"):
    return "n/a" if v is None else ("yes" if v is True else "**no**" if v is False
                                    else format(v, fmt))


def at(trace, name, time):
    i = min(int(np.searchsorted(trace["t"], time - 1e-9)), len(trace["t"]) - 1)
    return float(trace[name][i])


def settling(trace, ke, be):
    """The time from which k_hat and b_hat stay within TOLERANCE of the wall's (None:
    not by the end)."""
    off = ((np.abs(trace["ke_hat"] - ke) > TOLERANCE * ke)
           | (np.abs(trace["be_hat"] - be) > TOLERANCE * be) | ~np.isfinite(trace["ke_hat"]))
    if off[-1]:
        return None
    last = np.flatnonzero(off)
    return float(trace["t"][last[-1] + 1]) if last.size else float(trace["t"][0])


def contact_fm_peak(result):
    """The largest master force |f_m| from the first contact on (N; None: no contact)."""
    first = result.metrics["first_contact_time"]
    if first is None:
        return None
    t = result.trace
    return float(np.max(np.hypot(t["fmx"], t["fmy"])[t["t"] >= first]))


def prior_over_information(result, time=10.0):
    """``w / I_k`` of the module docstring (None: no contact data by ``time``)."""
    t = result.trace
    sc = result.scenario
    p0 = sc["controller"]["environment_covariance"]
    received = t["t"] <= time - sc["delay"]["backward"] + 1e-9
    used = received & (t["fex"] > 0.0)
    if used.sum() < 3:
        return None
    x = t["xs"][used]
    y = np.column_stack([(x - x[0]) / LENGTH_SCALE, t["vxs"][used] / VELOCITY_SCALE,
                         np.ones(x.size)])
    info_k = 1.0 / np.linalg.inv(y.T @ y)[0, 0]
    return 1.0 / (p0 * info_k)


def prior_table():
    print("| k_e (N/m) | contact | stable | in contact | k_e_hat at 10 / 20 / 40 s (N/m) | "
          "b_e_hat at 40 s (N s/m) | x_c_hat at 40 s (m) | first contact (s) | "
          "k_e_hat, b_e_hat within 1 % from (s) | prior / information on k, 10 s | "
          "peak f_m from first contact (N) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for kind, wall in CONTACT:
        for ke in STIFFNESS:
            r = teledelay.simulate("paper-fig3", overrides=dict(
                SINE, **{"environment.ke": ke, "environment.wall_x": wall}))
            t, be = r.trace, r.scenario["environment"]["be"]
            ks = " / ".join(format(at(t, "ke_hat", s), "#.6g") for s in TIMES)
            settled = settling(t, ke, be)
            print(f"| {ke:g} | {kind} (wall_x = {wall:g} m) | {cell(r.metrics['stable'])} | "
                  f"{np.mean(t['fex'] > 0):.0%} | {ks} | {at(t, 'be_hat', TIMES[-1]):.4f} | "
                  f"{at(t, 'xc_hat', TIMES[-1]):.5f} | {r.metrics['first_contact_time']:.2f} | "
                  f"{'not by 40 s' if settled is None else format(settled, '.2f')} | "
                  f"{cell(prior_over_information(r), '.1e')} | {cell(contact_fm_peak(r))} |",
                  flush=True)


def walls_table():
    print("| wall (paper-fig4 otherwise) | estimator | stable | settling (s) | peak f_e (N) | "
          "final k_e_hat (N/m) | final b_e_hat (N s/m) | final x_c_hat (m) | steady f_e vs f_m | "
          "peak f_m from first contact (N) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, over in VARIANTS:
        for estimator in ("paper", "contact"):
            r = teledelay.simulate("paper-fig4", overrides=dict(
                over, **{"controller.estimator": estimator}))
            m, t = r.metrics, r.trace
            xc = cell(float(t["xc_hat"][-1]), ".4f") if "xc_hat" in t else "n/a"
            print(f"| {label} | {estimator} | {cell(m['stable'])} | {cell(m['settling_time'])} | "
                  f"{cell(m['peak_fe'])} | {cell(float(t['ke_hat'][-1]), '#.5g')} | "
                  f"{cell(float(t['be_hat'][-1]), '#.5g')} | {xc} | "
                  f"{cell(m['steady_contact_force_mismatch'])} | {cell(contact_fm_peak(r))} |",
                  flush=True)


def main(which=("prior", "walls")):
    if "prior" in which:
        prior_table()
    if "prior" in which and "walls" in which:
        print()
    if "walls" in which:
        walls_table()


if __name__ == "__main__":
    warnings.simplefilter("ignore")
    main(tuple(sys.argv[1:]) or ("prior", "walls"))
