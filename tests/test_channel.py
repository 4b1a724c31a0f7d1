"""The channel: whole-sample delays (section 2) and delivery."""

import numpy as np
import pytest

from teledelay.channel import (channel_receive, channel_send, constant_schedule, delay_samples,
                               make_channel)


@pytest.mark.parametrize("delay, dt, d", [(0.4, 0.001, 400), (0.4, 0.01, 40), (0.8, 0.001, 800),
                                          (0.0405, 0.01, 5), (0.0, 0.001, 1), (1e-5, 0.001, 1),
                                          (0.003, 0.002, 2)])
def test_delay_in_samples_is_the_ceiling_and_at_least_one(delay, dt, d):
    # (d - 1) T <= t_1 <= d T, section 2 of the paper
    assert delay_samples(delay, dt) == d
    assert (d - 1) * dt <= max(delay, dt) <= d * dt + 1e-12


@pytest.mark.parametrize("d", [1, 3, 40])
def test_a_signal_crosses_the_channel_exactly_d_samples_later(d):
    n = 200
    rng = np.random.default_rng(d)
    sent = rng.normal(size=(n, 3))
    rest = np.array([7.0, 8.0, 9.0])
    ch = make_channel(constant_schedule(n, d), rest)
    got = np.zeros((n, 3))
    stamps = np.zeros(n, dtype=int)
    out = np.zeros(3)
    for k in range(n):
        stamps[k] = channel_receive(ch, k, out)  # receive, then send, as the loop does
        got[k] = out
        channel_send(ch, k, sent[k])
    np.testing.assert_array_equal(got[d:], sent[:-d])
    np.testing.assert_array_equal(got[:d], np.tile(rest, (d, 1)))
    np.testing.assert_array_equal(stamps, np.arange(n) - d)
    assert ch.buffer.shape[0] == d + 1


def test_a_schedule_cannot_deliver_within_the_sample():
    with pytest.raises(ValueError):
        make_channel(np.arange(10), np.zeros(2))
