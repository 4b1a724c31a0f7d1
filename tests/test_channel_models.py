"""Realistic channels: varying delay, jitter, loss, and what the receiver holds."""

import numpy as np
import pytest

import teledelay
from teledelay.channel.models import (delivery_schedule, gilbert_elliott_losses, make_schedules,
                                      packet_delays)
from teledelay.scenario import load_scenario

DT = 0.001


def delay_section(**over):
    return load_scenario("paper-fig3", overrides={f"delay.{k}": v for k, v in over.items()})["delay"]


def test_constant_channel_is_the_papers():
    fwd, bwd = make_schedules(delay_section(), 5000, DT)
    np.testing.assert_array_equal(fwd, np.arange(5000) - 400)
    np.testing.assert_array_equal(bwd, np.arange(5000) - 400)


def test_receiver_holds_the_newest_packet_by_send_time():
    # packet 1 is overtaken by packet 2 and never shown; packet 3 is lost: 2 is held
    delays = np.array([0.001, 0.010, 0.002, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001,
                       0.001, 0.001])
    lost = np.zeros(12, dtype=bool)
    lost[3] = True
    held = delivery_schedule(delays, lost, DT, nominal_steps=1)
    assert held[1] == 0          # only packet 0 has arrived
    assert held[4] == 2          # 2 arrived at 4; 1 (due at 11) is older and ignored
    assert held[5] == 4          # 3 is lost, 4 arrived at 5
    assert held[11] == 10        # packet 1 arriving at 11 does not replace 10
    assert held[0] < 0           # the rest packet before anything arrives


def test_jitter_reorders_packets_but_what_is_held_only_gets_newer():
    fwd, _ = make_schedules(delay_section(model="jitter", jitter=0.05, seed=3), 20000, DT)
    got = fwd[fwd >= 0]
    assert np.all(np.diff(got) >= 0)
    ages = (np.arange(20000) - fwd)[fwd >= 0] * DT
    # the newest packet to have arrived is usually one of the quicker ones: what the
    # receiver holds is younger on average than the mean delay
    assert 0.25 < np.mean(ages) < 0.4 and np.std(ages) > 0.005


def test_varying_delay_stays_in_its_band_and_is_smooth():
    rng = np.random.default_rng(0)
    for shape in ("sine", "walk"):
        d = packet_delays("varying", 40000, DT, 0.4, rng, lo=0.2, hi=0.7, period=4.0, shape=shape)
        assert d.min() >= 0.2 - 1e-12 and d.max() <= 0.7 + 1e-12
        assert np.max(np.abs(np.diff(d))) / DT < 1.0  # slower than real time: in order
    sine = packet_delays("varying", 8000, DT, 0.4, rng, lo=0.2, hi=0.7, period=4.0)
    assert sine.max() - sine.min() == pytest.approx(0.4, abs=1e-3)  # a = min(0.2, 0.3) * 2


@pytest.mark.parametrize("loss, burst", [(0.1, 1.0), (0.1, 5.0), (0.3, 2.0)])
def test_gilbert_elliott_loss_rate_and_burst_length(loss, burst):
    lost = gilbert_elliott_losses(200000, loss, burst, np.random.default_rng(7))
    assert lost.mean() == pytest.approx(loss, abs=0.01)
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    runs = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert runs.mean() == pytest.approx(burst, rel=0.08)


def test_the_same_seed_gives_the_same_channel_and_directions_differ():
    a = make_schedules(delay_section(model="jitter", seed=11), 3000, DT)
    b = make_schedules(delay_section(model="jitter", seed=11), 3000, DT)
    c = make_schedules(delay_section(model="jitter", seed=12), 3000, DT)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[0], a[1])


@pytest.mark.parametrize("over, key", [
    ({"delay.model": "lossy"}, "delay.model"),
    ({"delay.loss": 1.0}, "delay.loss"),
    ({"delay.loss": -0.1}, "delay.loss"),
    ({"delay.burst": 0.5}, "delay.burst"),
    ({"delay.jitter": -0.01}, "delay.jitter"),
    ({"delay.seed": -1}, "delay.seed"),
    ({"delay.seed": 1.5}, "delay.seed"),
    ({"delay.shape": "square"}, "delay.shape"),
    ({"delay.period": 0.0}, "delay.period"),
    ({"delay.model": "varying", "delay.min": 0.5, "delay.max": 0.3}, "delay.min"),
    ({"delay.model": "varying", "delay.min": 0.5, "delay.max": 0.9}, "delay.forward"),
    ({"controller.assumed_forward": -0.2}, "controller.assumed_forward"),
    ({"controller.assumed_backward": "late"}, "controller.assumed_backward"),
])
def test_new_channel_keys_are_validated(over, key):
    with pytest.raises(teledelay.ScenarioError) as info:
        load_scenario("paper-fig3", overrides=over)
    assert str(info.value).startswith(key)


def test_assumed_delays_default_to_the_channel_and_set_the_predictor():
    from teledelay.simulation import build_loop

    sc = load_scenario("paper-fig3", overrides={"delay.forward": 0.3})
    assert sc["controller"]["assumed_forward"] == 0.3
    assert sc["controller"]["assumed_backward"] == 0.4
    loop = build_loop(load_scenario("paper-fig3", overrides={"controller.assumed_forward": 0.1}))
    assert loop.setup.forward_delay_steps == 100 and loop.setup.channel_forward_steps == 400
    assert loop.master.state.window.A.shape[0] == 500  # d = 100 + 400


@pytest.mark.parametrize("assumed", [0.2, 0.4, 1.2])
def test_the_proposed_method_tolerates_a_wrong_delay_on_the_paper_wall(assumed):
    # measured, not assumed: on paper-fig4 (0.8 s each way) a predictor built for a delay
    # from a quarter to one and a half times the true one still settles (docs/comparison.md)
    wrong = teledelay.simulate("paper-fig4", overrides={"controller.assumed_forward": assumed,
                                                        "controller.assumed_backward": assumed})
    assert wrong.metrics["stable"] and wrong.metrics["settled"]


def test_the_assumed_delay_acts_and_the_received_state_fades_out_of_a_long_prediction():
    right = teledelay.simulate("paper-fig4").trace["fmx"]
    short = teledelay.simulate("paper-fig4", overrides={"controller.assumed_forward": 0.2,
                                                        "controller.assumed_backward": 0.2})
    long = teledelay.simulate("paper-fig4", overrides={"controller.assumed_forward": 1.2,
                                                       "controller.assumed_backward": 1.2})
    assert np.max(np.abs(short.trace["fmx"] - right)) > 0.01
    # the slave loop's slow pole (about 2.9 1/s) forgets the received state within the
    # 1.6 s round trip, so a longer window changes the force by about a millinewton only
    assert np.max(np.abs(long.trace["fmx"] - right)) < 0.01
