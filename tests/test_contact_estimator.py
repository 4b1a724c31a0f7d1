"""``controller.estimator = "contact"``: an affine wall learnt in contact only, that finds
the wall's stiffness, damping and position where the paper's linear estimate cannot."""

import numpy as np
import pytest

import teledelay
from teledelay.controllers.contact_estimator import (contact_force, contact_point,
                                                     contact_update, make_contact_estimate)

KE, BE, WALL = 30.0, 1.0, 0.14
SERIES = 20.0 * KE / (20.0 + KE)  # the slave PD's K_s in series with the wall: 12 N/m


def test_the_estimate_finds_an_affine_wall_and_never_pulls():
    est = make_contact_estimate(1000.0)
    rng = np.random.default_rng(5)
    for _ in range(20000):  # x and 1 are nearly collinear on a 2 cm band: it takes a while
        x = WALL + rng.uniform(0.0, 0.02)
        xd = rng.normal(scale=0.05)
        contact_update(est, x, xd, KE * (x - WALL) + BE * xd, 0.999)
    assert est.theta[0] == pytest.approx(KE, rel=1e-3)
    assert est.theta[1] == pytest.approx(BE, rel=1e-3)
    assert contact_point(est) == pytest.approx(WALL, abs=1e-5)
    assert contact_force(est, WALL - 0.01, 0.0) == 0.0           # out of contact: nothing
    assert contact_force(est, WALL + 0.001, -1.0) == 0.0          # a wall does not pull
    assert contact_force(est, WALL + 0.01, 0.0) == pytest.approx(KE * 0.01)


def test_the_estimate_is_used_with_non_negative_stiffness_and_damping():
    """The recursion is left unconstrained (a clip inside it would bias the estimate);
    what the master renders never uses a negative stiffness or damping."""
    from teledelay.controllers.contact_estimator import used_damping, used_stiffness

    est = make_contact_estimate(1000.0)
    for k in range(200):  # data of a "wall" that pulls harder the further in
        x = 0.1 + 0.001 * k
        contact_update(est, x, 0.01 * (-1) ** k, -5.0 * x - 3.0 * 0.01 * (-1) ** k, 0.99)
    assert est.theta[0] < 0.0 and est.theta[1] < 0.0
    assert used_stiffness(est) == 0.0 and used_damping(est) == 0.0
    for x in (0.0, 0.1, 0.3):
        for xd in (-1.0, 0.0, 1.0):
            assert contact_force(est, x, xd) == 0.0


@pytest.fixture(scope="module")
def probes():
    out = {}
    for est in ("paper", "contact"):
        out[est] = teledelay.simulate("wall-probe", overrides={"controller.estimator": est})
        out[est, "no delay"] = teledelay.simulate("wall-probe", overrides={
            "controller.estimator": est, "delay.forward": 0.001, "delay.backward": 0.001})
    return out


def test_in_wall_probe_the_contact_estimate_finds_the_wall(probes):
    """Measured: k_e_hat 30.0000 N/m, b_e_hat 1.0000 N s/m, x_c_hat 0.14000 m (the
    paper's estimate ends at 1.7 N/m and -1.6 N s/m); the same with the metre prior."""
    trace = probes["contact"].trace
    assert trace["ke_hat"][-1] == pytest.approx(KE, rel=0.10)
    assert trace["be_hat"][-1] == pytest.approx(BE, rel=0.10)
    assert trace["xc_hat"][-1] == pytest.approx(WALL, abs=1e-3)
    assert probes["paper"].trace["ke_hat"][-1] < 0.2 * KE


def test_the_operator_feels_the_wall_through_the_contact_estimate(probes):
    """Without delay the felt stiffness is the series limit K_s k_e / (K_s + k_e) = 12 N/m
    (measured 12.0 with the contact estimate, 11.4 with the paper's). At 0.4 s each way
    and the probe's 0.5 Hz the delay costs 29 % of it (8.6 N/m; 8.8 N/m with the metre
    prior, 10.2 N/m with the scaled prior before the predictor's re-roll), against
    0.7 N/m with the paper's estimate."""
    assert probes["contact", "no delay"].metrics["felt_stiffness"] == pytest.approx(
        SERIES, rel=0.05)
    delayed = probes["contact"].metrics["felt_stiffness"]
    assert delayed > 10 * probes["paper"].metrics["felt_stiffness"]
    assert 0.5 * SERIES < delayed < 1.1 * SERIES


def test_paper_fig4_settles_sooner_with_a_lower_contact_peak():
    """Measured: settling 15.7 s -> 5.9 s (4.8 s before the predictor's re-roll, 5.9 s
    with the metre prior), peak f_e 0.557 -> 0.538 N."""
    paper = teledelay.simulate("paper-fig4").metrics
    contact = teledelay.simulate("paper-fig4", overrides={"controller.estimator": "contact"}).metrics
    assert contact["stable"] and contact["settled"]
    assert contact["settling_time"] < paper["settling_time"] - 5.0
    assert contact["peak_fe"] < paper["peak_fe"]
    assert contact["steady_contact_force_mismatch"] < 0.01


def test_the_estimator_keys_belong_to_the_adaptive_controller():
    with pytest.raises(teledelay.ScenarioError, match=r"^controller\.estimator: "):
        teledelay.load_scenario("paper-fig3", overrides={"controller.estimator": "kalman"})
    with pytest.raises(teledelay.ScenarioError, match=r"^controller\.environment_forgetting: "):
        teledelay.load_scenario("paper-fig3", overrides={"controller.environment_forgetting": 0.5})
    with pytest.raises(teledelay.ScenarioError, match="estimator"):
        teledelay.load_scenario("paper-fig3", controller="pd-damping",
                                overrides={"controller.estimator": "contact"})


# --------------------------------------------------------------------------- the prior
# docs/derivation.md, section 5: the sine about a constant push of examples/estimator_study.py,
# against a wall in contact all along once reached (wall_x 0.14 m) or left during part of
# every period (0.20 m, the middle of the free motion 0.189-0.211 m)

SINE = {"controller.estimator": "contact", "operator.reference": "sine",
        "operator.target": [0.03, 0.0], "operator.frequency": 0.3,
        "operator.alpha0": [1.0, 0.0], "simulation.duration": 10.0}
STIFF = 1000.0
CONTACT = {"continuous": 0.14, "intermittent": 0.20}
METRE_PRIOR = {"length": 1.0, "centre": 0.0}  # the estimate before the scales: P_0 in m, from x = 0


def wall_data(ke, samples=3000, seed=5):
    """Exact contact samples of a wall at 0.14 m pressed with a force of 0.3 +- 0.05 N
    (and a little noise on it), the penetration what the force gives: a stiff wall moves
    little."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) * 1e-3
    force = 0.3 + 0.05 * np.sin(2 * np.pi * 0.7 * t) + 0.01 * rng.standard_normal(samples)
    x = WALL + force / ke
    xd = np.gradient(x, 1e-3)
    return x, xd, ke * (x - WALL) + BE * xd


def test_the_prior_leaves_exactly_its_weight_over_the_information():
    """With exact data the error of the RLS is Lambda_N P_N P_0^-1 (theta_0 - theta)
    (section 5): checked on both priors, with forgetting, on walls of 1 to 10 000 N/m."""
    from teledelay.controllers.contact_estimator import prior_bias

    for ke in (1.0, 100.0, 1e4):
        x, xd, f = wall_data(ke)
        theta = np.array([ke, BE, -ke * WALL])
        for scales in ({}, METRE_PRIOR):
            est = make_contact_estimate(1000.0, **scales)
            assert np.allclose(prior_bias(est, theta), -theta)      # before any data
            for j in range(x.size):
                contact_update(est, x[j], xd[j], f[j], 0.999)
            predicted = prior_bias(est, theta)
            assert est.theta - theta == pytest.approx(predicted, rel=1e-6, abs=1e-9 * ke)


def test_the_default_prior_is_negligible_on_stiff_walls_and_the_metre_prior_is_not():
    """3 s of the same presses: the default prior's relative error on k is below 1e-4 on
    every wall (measured 1.6e-8 at 1 N/m, 1.1e-8 at 100 N/m, 4.5e-5 at 10 000 N/m); the
    metre prior's grows with the stiffness: 4.8e-5, 40 %, 99.99 %."""
    errors = {}
    for ke in (1.0, 100.0, 1e4):
        x, xd, f = wall_data(ke)
        for name, scales in (("default", {}), ("metre", METRE_PRIOR)):
            est = make_contact_estimate(1000.0, **scales)
            for j in range(x.size):
                contact_update(est, x[j], xd[j], f[j], 0.999)
            errors[name, ke] = abs(est.theta[0] / ke - 1.0)
    assert max(errors["default", ke] for ke in (1.0, 100.0, 1e4)) < 1e-4
    assert errors["metre", 100.0] > 0.3 and errors["metre", 1e4] > 0.99


def test_resting_on_the_wall_does_not_wind_the_covariance_up():
    """100 s pressed still against a 10 000 N/m wall after 3 s of presses: the trace of P
    stops at its initial value (forgetting suspended), P stays symmetric positive
    definite, the estimate stays on the wall (it only loses some of the prior's bias,
    4.5e-5 -> 1.4e-5: the still data are exact too); the next presses are fitted exactly."""
    ke = 1e4
    x, xd, f = wall_data(ke)
    est = make_contact_estimate(1000.0)
    for j in range(x.size):
        contact_update(est, x[j], xd[j], f[j], 0.999)
    wall = np.array([ke, BE, -ke * WALL])
    for _ in range(100_000):
        contact_update(est, x[-1], 0.0, ke * (x[-1] - WALL), 0.999)
    assert np.trace(est.P) <= est.trace0 / 0.999 * (1 + 1e-9)
    assert np.array_equal(est.P, est.P.T) and np.linalg.eigvalsh(est.P)[0] > 0.0
    assert est.theta == pytest.approx(wall, rel=1e-4)
    x, xd, f = wall_data(ke, samples=2000, seed=6)
    for j in range(x.size):
        contact_update(est, x[j], xd[j], f[j], 0.999)
    assert est.theta == pytest.approx([ke, BE, -ke * WALL], rel=1e-6)


@pytest.fixture(scope="module")
def stiff_walls():
    """10 s of the sine against a 1000 N/m wall, in contact all along and intermittently."""
    return {kind: teledelay.simulate("paper-fig3", overrides=dict(
        SINE, **{"environment.ke": STIFF, "environment.wall_x": wall}))
        for kind, wall in CONTACT.items()}


def test_a_stiff_wall_in_continuous_contact_is_learnt_within_10_s(stiff_walls):
    """Measured at 10 s: k_e_hat 1000.00 N/m, b_e_hat 1.0000 N s/m, within 1 % from
    2.2 s (first contact 1.8 s); with the metre prior 219 N/m and 0.58 N s/m, 607 N/m at
    40 s."""
    run = stiff_walls["continuous"]
    t = run.trace
    assert t["ke_hat"][-1] == pytest.approx(STIFF, rel=0.01)
    assert t["be_hat"][-1] == pytest.approx(BE, rel=0.05)
    assert t["xc_hat"][-1] == pytest.approx(CONTACT["continuous"], abs=1e-4)
    first = int(np.argmax(t["fex"] > 0))
    assert run.metrics["stable"] and np.mean(t["fex"][first:] > 0) > 0.8


def test_a_stiff_wall_touched_intermittently_is_learnt_within_10_s(stiff_walls):
    """Measured at 10 s: k_e_hat 999.999 N/m, b_e_hat 1.0000 N s/m, in contact 25 % of
    the time. The metre prior learnt 2.7 N/m with its contact point at 0.164 m: a soft
    phantom wall 3.6 cm before the real one, which kept the slave from touching it again
    (2 % of the time in contact)."""
    run = stiff_walls["intermittent"]
    t = run.trace
    assert t["ke_hat"][-1] == pytest.approx(STIFF, rel=0.01)
    assert t["be_hat"][-1] == pytest.approx(BE, rel=0.05)
    assert t["xc_hat"][-1] == pytest.approx(CONTACT["intermittent"], abs=1e-4)
    assert run.metrics["stable"] and 0.15 < np.mean(t["fex"] > 0) < 0.5


def test_the_master_runs_the_estimate_the_prior_predicts(stiff_walls):
    """The contact packets the master has received by the end of the run (those sent
    d_2 samples before it), replayed through the estimate, give the logged k_e_hat; on
    the same data the metre prior's error is the one section 5 predicts, and most of k."""
    from teledelay.controllers.contact_estimator import prior_bias

    for run in stiff_walls.values():
        t = run.trace
        last = len(t["t"]) - 1 - run.metrics["backward_delay_steps"]
        used = np.flatnonzero(t["fex"][:last + 1] > 0.0)
        theta = np.array([STIFF, BE, -STIFF * run.scenario["environment"]["wall_x"]])
        for scales in ({}, METRE_PRIOR):
            est = make_contact_estimate(run.scenario["controller"]["environment_covariance"],
                                        **scales)
            for j in used:
                contact_update(est, t["xs"][j], t["vxs"][j], t["fex"][j],
                               run.scenario["controller"]["environment_forgetting"])
            if not scales:
                assert est.theta[0] == pytest.approx(t["ke_hat"][-1], rel=1e-9)
                assert est.theta[1] == pytest.approx(t["be_hat"][-1], rel=1e-9)
            else:
                assert est.theta - theta == pytest.approx(prior_bias(est, theta), rel=1e-6,
                                                          abs=1e-6)
                assert est.theta[0] < 0.5 * STIFF


@pytest.mark.parametrize("kind", sorted(CONTACT))
def test_the_stiffest_wall_is_stable_and_learnt(kind):
    """10 000 N/m, 20 s (the table of section 5): stable at T = 1 ms, k_e_hat within
    0.01 % (measured 10000.0 and 9999.96 N/m), b_e_hat within 0.1 %."""
    run = teledelay.simulate("paper-fig3", overrides=dict(
        SINE, **{"environment.ke": 1e4, "environment.wall_x": CONTACT[kind],
                 "simulation.duration": 20.0}))
    t = run.trace
    assert run.metrics["stable"]
    assert t["ke_hat"][-1] == pytest.approx(1e4, rel=1e-4)
    assert t["be_hat"][-1] == pytest.approx(BE, rel=1e-3)


# --------------------------------------------------------------------------- the re-roll
# docs/derivation.md, section 4: the window is re-rolled with the estimate when it moves
# materially, and the jump of the prediction is faded out of the master law over the window


def test_the_first_contact_packets_do_not_spike_the_master_force(stiff_walls):
    """Peak |f_m,x| from the first contact on: measured 0.50 N in continuous contact and
    0.18 N touched intermittently, 9 and 6 re-rolls; before the re-roll 21.1 and 3.3 N
    (the learnt stiffness on the 2 cm the wall-less maps predicted into the wall)."""
    for kind, run in stiff_walls.items():
        t = run.trace
        first = int(np.argmax(t["fex"] > 0))
        assert np.max(np.abs(t["fmx"][first:])) < 2.0, kind
        assert 1 <= t["predictor_rebuilds"][-1] <= 20, kind
        assert np.max(np.abs(t["fmx"][-1000:] - t["fex"][-1000:])) < 0.1, kind


def test_the_paper_estimator_never_re_rolls_its_window():
    """The re-roll is the contact estimator's only: a paper-estimator run never re-rolls,
    and a key only the contact path reads leaves its trace bit-identical."""
    from teledelay.simulation import build_loop, run_loop

    loop = build_loop(teledelay.load_scenario("paper-fig3",
                                              overrides={"simulation.duration": 5.0}))
    run_loop(loop)
    assert loop.master.state.rebuilds[0] == 0 and loop.master.state.fade[1] == 0
    assert "predictor_rebuilds" not in loop.master.signals
    base = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 5.0}).trace
    other = teledelay.simulate("paper-fig3", overrides={
        "simulation.duration": 5.0, "controller.environment_forgetting": 0.95}).trace
    assert base.keys() == other.keys()
    for name in base:
        assert np.array_equal(base[name], other[name], equal_nan=True), name
