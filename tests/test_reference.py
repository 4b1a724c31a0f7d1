"""The compiled loop against the plain NumPy reference of the same laws.

Both paths run from the same wiring (start pose, parameters, delays) and agree sample by
sample. Agreement is measured per physical vector (the hand positions and each force,
x and y together): ``max_k |a_k - b_k| <= 1e-9 max_k |b_k|``.

Measured: 1e-13 .. 1e-15 for ``fixed`` and ``pd-damping``; for ``adaptive`` about 1e-10
(dt = 10 ms over 20 s) and 1e-10 on forces, 1e-12 on positions (dt = 1 ms over 3 s).
The adaptive figure is set by the robot-parameter RLS in the first samples, where
``P_0 = 1000 I`` meets the accelerations of the hand-force step: there the covariance
update is ill-conditioned and even a different order of the same products changes the
result (the last test measures it), which is why the reference follows the kernel's
order for that one update.
"""

import numpy as np
import pytest

from teledelay.keys import ScenarioError
from teledelay.reference import run_reference
from teledelay.scenario import load_scenario
from teledelay.simulation import TRACE_COLUMNS, build_loop, run_loop

VECTORS = {"master position": ("xm", "ym"), "slave position": ("xs", "ys"),
           "f_h": ("fhx", "fhy"), "f_m": ("fmx", "fmy"), "f_s": ("fsx", "fsy"),
           "f_e": ("fex", "fey")}


def disagreement(scenario, controller, overrides, textbook_rls=False):
    sc = load_scenario(scenario, controller=controller, overrides=overrides)
    loop = build_loop(sc)
    raw = run_loop(loop)
    compiled = {c: raw.trace[:, i] for i, c in enumerate(TRACE_COLUMNS)}
    reference = run_reference(build_loop(sc), textbook_rls=textbook_rls)
    assert raw.n == len(reference["t"])
    out = {}
    for name, (cx, cy) in VECTORS.items():
        err = np.hypot(compiled[cx] - reference[cx], compiled[cy] - reference[cy])
        scale = np.max(np.hypot(reference[cx], reference[cy]))
        out[name] = float(np.max(err) / scale) if scale > 0 else float(np.max(err))
    if "xs_pred" in reference:
        predicted = raw.master_log[:, loop.master.signals.index("xs_pred")]
        err = np.max(np.abs(predicted - reference["xs_pred"]))
        out["prediction"] = float(err / np.max(np.abs(reference["xs_pred"])))
    return out


CASES = [("paper-fig3", {"simulation.dt": 0.01}), ("paper-fig4", {"simulation.dt": 0.01}),
         ("paper-fig3", {"simulation.duration": 3.0}),
         ("paper-fig4", {"simulation.duration": 3.0})]


@pytest.mark.parametrize("scenario, overrides", CASES)
@pytest.mark.parametrize("controller", ["adaptive", "pd-damping"])
def test_compiled_and_reference_agree_sample_by_sample(scenario, overrides, controller):
    for name, rel in disagreement(scenario, controller, overrides).items():
        assert rel <= 1e-9, (name, rel)


def test_the_reference_delays_by_the_channel_and_predicts_by_the_assumed_delay():
    """The channel holds each packet for the channel's delay (0.4 s here) while the
    master predicts over the delay it assumes (0.3 s). The reference used to delay its
    channel by the assumed delay too: it then disagreed with the compiled loop by 8.6 %
    of the slave's motion and 36 % of the peak contact force."""
    overrides = {"simulation.dt": 0.01, "simulation.duration": 6.0,
                 "controller.assumed_forward": 0.3}
    for name, rel in disagreement("paper-fig3", "adaptive", overrides).items():
        assert rel <= 1e-9, (name, rel)


def test_the_reference_stops_where_the_compiled_run_leaves_the_envelope():
    """Both stop at the sample the master's tip outran 0.125 m/s, and agree up to it (the
    slave's force is rounding noise then, nothing having arrived: compared in N)."""
    overrides = {"simulation.dt": 0.01, "simulation.max_speed": 0.125}
    sc = load_scenario("paper-fig3", controller="pd-damping", overrides=overrides)
    raw = run_loop(build_loop(sc))
    reference = run_reference(build_loop(sc))
    assert raw.status == 2 and 3 < raw.n < 2000
    assert len(reference["t"]) == raw.n
    for i, column in enumerate(TRACE_COLUMNS):
        np.testing.assert_allclose(raw.trace[:, i], reference[column], rtol=1e-9, atol=1e-12,
                                   err_msg=column)


@pytest.mark.parametrize("controller, key, value", [
    ("adaptive", "controller.local_law", "zoh"),
    ("adaptive", "controller.estimator", "contact"),
    ("adaptive", "controller.use_stamps", True),
    ("adaptive", "slave.max_force", 1.0),
    ("fixed", "master.max_force", 1.0),
    ("pd-damping", "delay.model", "jitter"),
    ("adaptive", "delay.loss", 0.1),
    ("smith", "controller.name", None),
    ("adaptive", "slave.engine", "mujoco"),
])
def test_the_reference_refuses_what_it_does_not_model_in_one_line(controller, key, value):
    overrides = {} if value is None else {key: value}
    loop = build_loop(load_scenario("paper-fig3", controller=controller, overrides=overrides))
    with pytest.raises(ScenarioError) as err:
        run_reference(loop, samples=5)
    assert str(err.value).startswith(f"{key}: ") and "\n" not in str(err.value)


def test_the_reference_refuses_a_urdf_arm():
    pytest.importorskip("pinocchio")
    loop = build_loop(load_scenario("planar-3link", controller="adaptive"))
    with pytest.raises(ScenarioError, match=r"^master\.model: "):
        run_reference(loop, samples=5)


@pytest.mark.parametrize("scenario", ["paper-fig3", "paper-fig4"])
def test_fixed_agrees_with_its_reference(scenario):
    for name, rel in disagreement(scenario, "fixed", {"simulation.dt": 0.01}).items():
        assert rel <= 1e-9, (name, rel)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper-fig3", "paper-fig4"])
@pytest.mark.parametrize("controller", ["adaptive", "fixed", "pd-damping"])
def test_full_paper_runs_at_1_ms_agree(scenario, controller):
    for name, rel in disagreement(scenario, controller, {}).items():
        assert rel <= 1e-9, (name, rel)


def test_the_textbook_order_of_the_rls_shows_its_conditioning():
    # same laws, (32) computed before (30): the ill-conditioned first updates leave a
    # difference far above rounding, but still small in absolute terms
    rel = disagreement("paper-fig3", "adaptive", {"simulation.duration": 1.0},
                       textbook_rls=True)
    assert 1e-8 < rel["f_m"] < 1e-3
    assert rel["slave position"] < 1e-6
