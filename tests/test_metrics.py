"""Metrics on synthetic traces, where the right answer is known."""

import numpy as np
import pytest

from teledelay import TRACE_COLUMNS, load_scenario
from teledelay.metrics import compute_metrics


def synthetic(n=5000, dt=0.001, d1=100):
    t = np.arange(n) * dt
    tr = {c: np.zeros(n) for c in TRACE_COLUMNS}
    tr["t"] = t
    ramp = np.minimum(t / 2.0, 1.0) * 0.15
    tr["xm"] = ramp
    tr["xs"] = np.concatenate([np.zeros(d1), ramp[:-d1]])  # exactly the master, d1 later
    tr["fhx"] = 0.2 + 0.1 * np.sin(t)
    tr["fsx"] = np.concatenate([np.zeros(d1 + 1), tr["fhx"][:-d1 - 1]])
    tr["fmx"] = 0.3 * np.cos(2 * t)
    tr["fex"] = np.concatenate([np.zeros(d1), tr["fmx"][:-d1]])
    return tr


def scenario(dt=0.001):
    return load_scenario("paper-fig3", overrides={"simulation.dt": dt,
                                                  "simulation.duration": 5.0})


def test_perfectly_delayed_tracking_scores_zero_error():
    m = compute_metrics(synthetic(), scenario(), 100, 100, True)
    assert m["rms_position_error"] == pytest.approx(0.0, abs=1e-15)
    assert m["rms_slave_force_error"] == pytest.approx(0.0, abs=1e-15)
    assert m["rms_contact_force_error"] == pytest.approx(0.0, abs=1e-15)


def test_a_wrong_lag_is_seen():
    m = compute_metrics(synthetic(), scenario(), 90, 100, True)
    assert m["rms_position_error"] > 1e-4


def test_free_motion_window_and_transient():
    tr = synthetic()
    tr["fex"][:] = 0.0
    tr["fex"][3000:] = 0.5           # first contact at t = 3 s
    tr["fmx"][:] = 0.1
    tr["fmx"][0] = -40.0             # the feed-through spike
    m = compute_metrics(tr, scenario(), 100, 100, True)
    assert m["first_contact_time"] == pytest.approx(3.0)
    assert m["free_motion_fm_rms"] == pytest.approx(0.1)
    assert m["initial_fm_peak"] == pytest.approx(40.0)
    assert m["peak_fm"] == pytest.approx(40.0)
    assert m["peak_fm_after_transient"] == pytest.approx(0.1)


def test_settling_time_and_an_oscillation_that_never_settles():
    n, dt = 10000, 0.001
    t = np.arange(n) * dt
    tr = {c: np.zeros(n) for c in TRACE_COLUMNS}
    tr["t"] = t
    tr["xs"] = 0.14 * (1 - np.exp(-t / 0.5))
    tr["xm"] = tr["xs"].copy()
    tr["fex"] = 0.2 * (1 - np.exp(-t / 0.5))
    tr["fhx"] = tr["fex"].copy()
    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 10.0})
    m = compute_metrics(tr, sc, 1, 1, True)
    # x within 2 mm of 0.14 when 0.14 e^{-t/0.5} < 0.002 -> t = 0.5 ln 70 = 2.12 s;
    # f within 5 % when e^{-t/0.5} < 0.05 -> t = 1.50 s
    assert m["settled"] and m["settling_time"] == pytest.approx(0.5 * np.log(70), abs=2e-3)
    tr["xs"] = tr["xs"] + 0.01 * np.sin(2 * np.pi * t / 4.5)  # a limit cycle
    m = compute_metrics(tr, sc, 1, 1, True)
    assert not m["settled"] and m["settling_time"] is None


def test_an_unstable_run_is_never_settled():
    m = compute_metrics(synthetic(), scenario(), 100, 100, False, "force beyond")
    assert m["stable"] is False and m["settled"] is False


def test_a_spike_inside_the_transient_is_left_out_of_lagged_errors():
    tr = synthetic()
    tr["fmx"][0] = -40.0  # the spike, at t = 0 on the master
    clean = compute_metrics(synthetic(), scenario(), 100, 100, True)
    m = compute_metrics(tr, scenario(), 100, 100, True)
    assert m["rms_contact_force_error"] == pytest.approx(clean["rms_contact_force_error"], abs=1e-12)
