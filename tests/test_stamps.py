"""``controller.use_stamps``: the adaptive master's predictor rolls the slave forward from
the sample the held packet was sent at, so a varying delay no longer misleads it."""

import numpy as np
import pytest

import teledelay

# forward constant at 0.8 s (its mean is its max), backward varying 0.2 .. 0.8 s
VARYING_BACK = {"delay.model": "varying", "delay.forward": 0.8, "delay.backward": 0.5,
                "delay.min": 0.2, "delay.max": 0.8, "simulation.duration": 6.0}


def prediction_error(result, d1=800):
    """RMS of the master's prediction of the slave position against where the slave was
    d1 samples later."""
    e = result.trace["xs_pred"][:-d1] - result.trace["xs"][d1:]
    return float(np.sqrt(np.mean(e ** 2)))


def test_with_a_constant_delay_the_stamps_say_what_the_assumption_says():
    plain = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 5.0})
    stamped = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 5.0,
                                                          "controller.use_stamps": True})
    for col in ("xs", "xs_pred", "fmx", "fex"):
        np.testing.assert_allclose(stamped.trace[col], plain.trace[col], rtol=0, atol=1e-9)


def test_the_stamps_cut_the_prediction_error_under_a_varying_delay_in_free_space():
    """In free space the predictor's model is exact up to the slave's own adaptation,
    so what is left of its error is the packet's age it gets wrong: with the stamps
    the error falls by more than ten times (1.9e-4 -> 1.0e-5 m over 10 s; 1.3e-4 ->
    1.0e-5 m over 20 s, docs/comparison.md)."""
    over = dict(VARYING_BACK, **{"environment.model": "free"})
    plain = teledelay.simulate("paper-fig4", overrides=over)
    stamped = teledelay.simulate("paper-fig4", overrides=dict(over, **{
        "controller.use_stamps": True}))
    assert plain.stable and stamped.stable
    assert prediction_error(stamped) < 0.1 * prediction_error(plain)


def test_use_stamps_is_a_key_of_the_adaptive_controller_only():
    with pytest.raises(teledelay.ScenarioError, match="use_stamps"):
        teledelay.load_scenario("paper-fig3", controller="fixed",
                                overrides={"controller.use_stamps": True})


def test_a_queue_that_fills_counts_what_it_drops_and_a_run_reports_it():
    """Packets that stop for longer than the stamped queue's capacity (the expected
    delays plus 1000 samples) make it drop its oldest maps: counted, and in
    ``metrics.json`` as ``predictor_dropped_maps`` (0 when nothing was dropped)."""
    over = {"controller.use_stamps": True, "delay.forward": 0.01, "delay.backward": 0.01,
            "simulation.duration": 0.1}
    master, slave = teledelay.controller_halves("paper-fig3", overrides=over)
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    meas = teledelay.Measurements(q=q0, qd=np.zeros(2), qdd=np.zeros(2), force=np.zeros(2),
                                  received=slave.rest_packet, received_step=-1)
    capacity = master.state.window.A.shape[0]
    for _ in range(capacity + 25):  # the rest packet held all along
        master.step(meas)
    # the first sample keeps the maps from the held stamp minus the forward delay on
    # (11 of the 20 it starts with), and every sample pushes one: the queue is full
    # after capacity - 11 samples and drops one map per sample from then on
    assert master.dropped_predictor_maps == 11 + 25
    assert slave.dropped_predictor_maps == 0
    run = teledelay.simulate("paper-fig3", overrides=over)
    assert run.metrics["predictor_dropped_maps"] == 0
    plain = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.1})
    assert plain.metrics["predictor_dropped_maps"] == 0
