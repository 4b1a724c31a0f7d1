"""A one-way packet channel with a delivery schedule.

Section 2 of the paper turns a delay of ``t_1`` seconds into ``d_1`` whole samples with
``(d_1 - 1) T <= t_1 <= d_1 T``, that is ``d_1 = ceil(t_1 / T)``. A sampled network
cannot deliver a packet inside the period it is sent in, so the channel delivers one
sample later at the least: ``d >= 1`` (a zero delay is treated as one sample).

The channel keeps the packets it has carried in a ring buffer and hands the receiver,
at each control sample ``k``, the newest packet (by send time) that has arrived,
together with the sample index it was sent at. *When* a packet arrives is the
channel's *schedule*: ``held[k]``, the send index of the packet the receiver holds at
sample ``k`` (negative: nothing has arrived yet, and the receiver holds the ``rest``
packet, the sender's state before the run started). A constant delay of ``d`` samples
is the schedule ``held[k] = k - d``; time-varying delays, jitter and packet loss are
other schedules, computed before the run since they do not depend on the signals.
Every controller uses this one block in both directions.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import kernel

__all__ = ["Channel", "delay_samples", "constant_schedule", "make_channel",
           "channel_send", "channel_receive"]

Channel = namedtuple("Channel", ["buffer", "rest", "held"])
Channel.__doc__ = """State and schedule of one direction of the channel.

buffer : (capacity, width) float array, packet ``j`` in row ``j % capacity``
rest : (width,) float array, what the receiver holds before anything arrived
held : (n_steps,) int array, send index of the packet held at each sample
"""


def delay_samples(delay, dt):
    """Whole samples for a delay of ``delay`` seconds at period ``dt``: ``ceil``, >= 1.

    A relative slack of 1e-9 keeps ``0.4 / 0.001`` from rounding up to 401.
    """
    if delay < 0:
        raise ValueError("delay must be non-negative")
    return max(1, int(math.ceil(delay / dt - 1e-9)))


def constant_schedule(n_steps, d):
    """The schedule of a constant delay of ``d`` samples."""
    return np.arange(n_steps, dtype=np.int64) - int(d)


def make_channel(held, rest):
    """A channel for the schedule ``held`` whose receiver starts with ``rest``.

    The ring buffer is just long enough for the oldest packet the schedule ever
    hands out.
    """
    held = np.ascontiguousarray(held, dtype=np.int64)
    rest = np.ascontiguousarray(rest, dtype=np.float64)
    k = np.arange(held.size)
    valid = held >= 0
    if np.any(held > k - 1):
        raise ValueError("a schedule cannot deliver a packet before the next sample")
    age = int(np.max(k[valid] - held[valid])) if np.any(valid) else 0
    capacity = max(age + 1, 1)
    buffer = np.zeros((capacity, rest.size))
    return Channel(buffer, rest, held)


@kernel
def channel_send(ch, k, packet):
    """Put the packet sent at sample ``k`` on the channel."""
    row = k % ch.buffer.shape[0]
    for i in range(packet.size):
        ch.buffer[row, i] = packet[i]


@kernel
def channel_receive(ch, k, out):
    """Copy the packet the receiver holds at sample ``k`` into ``out``.

    Returns the sample index it was sent at (negative for the rest packet).
    """
    j = ch.held[k]
    if j < 0:
        for i in range(out.size):
            out[i] = ch.rest[i]
    else:
        row = j % ch.buffer.shape[0]
        for i in range(out.size):
            out[i] = ch.buffer[row, i]
    return j
