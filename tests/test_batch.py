"""simulate_many: many runs, in order, in this process or in workers."""

import numpy as np
import pytest

import teledelay

SHORT = {"simulation.duration": 1.0}


def cases():
    return [{"scenario": "paper-fig3", "overrides": SHORT},
            {"scenario": "paper-fig4", "controller": "pd-damping", "overrides": SHORT},
            {"scenario": "paper-fig3", "overrides": {**SHORT, "delay.forward": 0.2}}]


def test_results_come_back_in_order_and_equal_single_runs():
    many = teledelay.simulate_many(cases())
    assert [r.controller for r in many] == ["adaptive", "pd-damping", "adaptive"]
    single = teledelay.simulate("paper-fig3", overrides={**SHORT, "delay.forward": 0.2})
    np.testing.assert_array_equal(many[2].trace["fmx"], single.trace["fmx"])
    assert many[2].metrics["forward_delay_steps"] == 200


def test_worker_processes_give_the_same_results():
    local = teledelay.simulate_many(cases(), keep_trace=False)
    pooled = teledelay.simulate_many(cases(), workers=2, keep_trace=False)
    for a, b in zip(local, pooled):
        assert a.trace == {} and b.trace == {}
        for key in ("rms_position_error", "steady_fex", "peak_fm", "free_motion_fm_rms"):
            assert a.metrics[key] == b.metrics[key]


def test_a_failing_case_is_kept_in_its_place_or_raised():
    bad = cases()[:1] + [{"scenario": "paper-fig3", "overrides": {"delay.forward": -1}}]
    out = teledelay.simulate_many(bad, errors="return")
    assert out[0].stable
    assert isinstance(out[1], teledelay.CaseError) and "delay.forward" in str(out[1])
    with pytest.raises(teledelay.ScenarioError, match="delay.forward"):
        teledelay.simulate_many(bad)


def test_cases_are_checked_before_anything_runs():
    with pytest.raises(TypeError, match="case 1: unknown argument"):
        teledelay.simulate_many([{"scenario": "paper-fig3"}, {"scenario": "x", "gains": 1}])
