"""The stations' clocks: one exchange to align them, and the wait for a deadline.

The master's monotonic clock is the common time base. Before sample 0 the slave sends
stamped requests; for each one the master notes when it came (``t1``) and when it
answers (``t2``), and the slave when the answer comes back (``t3``). As in NTP, with
``t0`` the request's send time, the offset of the master's clock from the slave's and
the round trip are::

    theta = ((t1 - t0) + (t2 - t3)) / 2        delta = (t3 - t0) - (t2 - t1)

and the estimate of the exchange with the shortest round trip is kept (its error is at
most half that round trip). The first answer names the instant at which both stations
start sample 0 (on the master's clock; the slave starts at ``start - theta`` on its
own). A station without a peer gives the exchange up after a bounded time and runs
on its own clock.
"""

import ctypes
import math
import os
import platform
import struct
import sys
import time

import numpy as np

from .pairing import (PairingError, decode_announcement, differences, encode_announcement,
                      new_nonce, session_id)
from .wire import HELLO, SYNC_REPLY, SYNC_REQUEST

__all__ = ["now", "wait_until", "request_slice", "slice_now", "SLICE", "ClockSync", "master_sync",
           "slave_sync"]

now = time.monotonic


def wait_until(deadline, spin=3e-4):
    """Sleep until ``spin`` s before ``deadline`` (monotonic clock), then busy-wait."""
    remaining = deadline - now()
    if remaining > spin:
        time.sleep(remaining - spin)
    while now() < deadline:
        pass


SLICE = 1e-4  # s: the time slice a station asks of the scheduler (Linux's smallest)
# sched_setattr(2) and sched_getattr(2): their system call numbers per machine, and
# struct sched_attr (its first version: size, policy, flags, nice, priority, runtime,
# deadline, period)
_SETATTR = {"x86_64": (314, 315), "aarch64": (274, 275), "arm64": (274, 275),
            "i686": (351, 352), "armv7l": (380, 381)}
_ATTR = struct.Struct("=IIQiIQQQ")


def request_slice(seconds=SLICE):
    """Ask Linux's fair scheduler (EEVDF, kernel 6.12 and later) for a short time slice.

    A task with a shorter slice has an earlier virtual deadline, and on waking it
    preempts a task with a longer one: a station that sleeps until its next sample is
    run when the sample is due rather than at the end of another process's slice. On
    two cores shared with two busy processes, a 1 kHz sleep-then-spin loop woke more
    than 0.5 ms late 42-126 times in 5000 with the default slice and 12-48 times with
    0.1 ms (p99 lateness 0.33-2.2 ms against 0.001-0.45 ms; four runs each). Any process may ask it for itself,
    without privileges; the policy and the nice value stay as they were. It applies to
    the calling thread. Returns what is now in effect, in words, read back from the
    kernel; ``OSError`` where it cannot be had (another system, another policy, or a
    kernel that keeps no slice per task: before 6.12 the request is accepted and
    ignored, and reads back as 0).
    """
    numbers = _SETATTR.get(platform.machine()) if sys.platform.startswith("linux") else None
    if numbers is None:
        raise OSError("a time slice can be asked for on Linux only")
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        raise OSError("not under the fair scheduler")
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    want = int(seconds * 1e9)
    attr = ctypes.create_string_buffer(_ATTR.pack(_ATTR.size, os.SCHED_OTHER, 0, nice, 0,
                                                  want, 0, 0))
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(numbers[0], 0, attr, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    got = slice_now()
    if got != want:
        raise OSError(f"the kernel keeps a slice of {got} ns, not the {want} ns asked for "
                      "(a slice per task needs Linux 6.12 or later)")
    return f"fair, slice {seconds * 1e3:g} ms"


def slice_now():
    """The calling thread's time slice as the kernel reports it, ns."""
    numbers = _SETATTR.get(platform.machine()) if sys.platform.startswith("linux") else None
    if numbers is None:
        raise OSError("a time slice can be read on Linux only")
    attr = ctypes.create_string_buffer(_ATTR.size)
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(numbers[1], 0, attr, _ATTR.size, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    return _ATTR.unpack(attr.raw)[5]


class ClockSync:
    """The outcome of the exchange: ``offset`` (s, master clock minus this station's),
    ``round_trip`` (s), ``start`` (this station's clock at sample 0), ``exchanges``,
    ``synced`` (False: no peer answered, this station runs on its own clock)."""

    def __init__(self, offset, round_trip, start, exchanges, synced):
        self.offset = float(offset)
        self.round_trip = None if round_trip is None else float(round_trip)
        self.start = float(start)
        self.exchanges = int(exchanges)
        self.synced = bool(synced)

    def as_dict(self):
        return {"offset": self.offset, "round_trip": self.round_trip,
                "exchanges": self.exchanges, "synced": self.synced}


def master_sync(link, announcement, timeout, lead=0.3, on_data=None, stop=None):
    """The master's side: pair with the slave (:mod:`.pairing`), then answer its clock
    requests; the start instant is ``lead`` s after the first request of the session
    (or, without one within ``timeout`` s, now: the master runs on its own clock).

    ``PairingError`` when the slave's announcement differs from ``announcement``.
    """
    give_up = now() + timeout
    nonce = new_nonce()
    offered = set()  # the sessions of the slave's fresh announcements
    start = None
    answered = 0
    announced = 0.0  # when this master last announced itself unasked
    while True:
        t = now()
        if link.session is None and t - announced >= 0.05:
            # announced unasked too, so that a peer that is not a slave learns it
            link.send(HELLO, 0, t, encode_announcement(announcement, nonce), session=nonce)
            announced = t
        if start is None and t >= give_up:
            return ClockSync(0.0, None, now() + 0.01, 0, False)
        if start is not None and t >= start - 0.01:
            return ClockSync(0.0, None, start, answered, True)
        if stop is not None and stop:
            return ClockSync(0.0, None, now(), answered, answered > 0)
        limit = (give_up if start is None else start - 0.01) - t
        got = link.receive() if link.wait(min(limit, 0.05)) else None
        if not got:  # nothing, or refused
            continue
        packet, t1 = got
        if packet.kind == HELLO:
            theirs = _on_hello(link, packet, announcement, nonce, "master")
            if theirs is not None and len(offered) < 64:
                offered.add(session_id(nonce, theirs))
        elif packet.kind == SYNC_REQUEST:
            if link.session is None and packet.session in offered:
                link.session = packet.session  # the slave has seen this master's nonce
            if packet.session != link.session or link.session is None:
                link.drop("session")
                continue
            if packet.payload.size != 1 or not math.isfinite(packet.payload[0]):
                link.drop("malformed")
                continue
            if start is None:
                start = t1 + lead
            t2 = now()
            link.send(SYNC_REPLY, packet.index, t2,
                      np.array([packet.payload[0], t1, t2, start]))
            answered += 1
        elif on_data is not None and link.session is not None:
            on_data(packet, t1)
        else:
            link.drop("session")


def slave_sync(link, announcement, timeout, exchanges=24, interval=0.005, on_data=None,
               stop=None):
    """The slave's side: pair with the master (:mod:`.pairing`), then up to ``exchanges``
    clock requests, every ``interval`` s once answered (every ``interval`` s, until
    ``timeout`` s, while not).

    A reply is used only if it answers a request of this exchange (its sequence number
    and send time echoed), its values are finite, its round trip lies in
    ``[0, timeout]`` and its start instant, on this station's clock, in
    ``[now, now + timeout]``; any other is dropped as ``stale``, never obeyed.
    ``PairingError`` when the master's announcement differs from ``announcement``.
    """
    give_up = now() + timeout
    nonce = new_nonce()
    hello = encode_announcement(announcement, nonce)
    asked = {}  # sequence number -> send time of each request
    best = None  # (round trip, offset)
    start_master = None
    sent = 0
    replies = 0
    while True:
        t = now()
        if start_master is None and t >= give_up:
            return ClockSync(0.0, None, now() + 0.01, 0, False)
        if start_master is not None and (replies >= exchanges
                                         or t >= start_master - best[1] - 0.05):
            offset = best[1]
            return ClockSync(offset, best[0], start_master - offset, replies, True)
        if stop is not None and stop:
            return ClockSync(0.0, None, now(), replies, False)
        t0 = now()
        if link.session is None:
            link.send(HELLO, sent, t0, hello, session=nonce)
        else:
            link.send(SYNC_REQUEST, sent, t0, np.array([t0]))
            asked[sent] = t0
        sent += 1
        until = t0 + interval
        while now() < until:
            got = link.receive() if link.wait(until - now()) else None
            if not got:  # nothing, or refused
                continue
            packet, t3 = got
            if packet.kind == HELLO:
                theirs = _on_hello(link, packet, announcement, nonce, "slave")
                if theirs is not None and link.session is None:
                    link.session = session_id(theirs, nonce)
                    # a fresh announcement of this slave for the master, before the
                    # first clock request of the session
                    _answer(link, packet, announcement, nonce)
            elif packet.kind == SYNC_REPLY and link.session is not None:
                reply = _clock_reply(packet, asked, t3, timeout)
                if reply is None:
                    link.drop("stale")
                    continue
                delta, theta, start = reply
                if best is None or delta < best[0]:
                    best = (delta, theta)
                start_master = start
                replies += 1
            elif on_data is not None and link.session is not None:
                on_data(packet, t3)
            else:
                link.drop("session")


def _answer(link, packet, announcement, nonce):
    """This station's announcement, echoing the nonce of the HELLO ``packet``."""
    link.send(HELLO, packet.index, now(),
              encode_announcement(announcement, nonce, echo=packet.session), session=nonce)


def _on_hello(link, packet, announcement, nonce, side):
    """A HELLO from the peer; the peer's nonce when it is a fresh announcement that
    matches this station's, else None.

    A HELLO that echoes no nonce may be a replay (of an earlier session with the same
    key, or this station's own, reflected): it is answered with this station's
    announcement echoing its nonce, and nothing more. Only one that echoes this
    station's own nonce is fresh, and only a fresh one is compared: a difference is
    then refused (``PairingError``), after this station's answer, so that the peer
    names it too. An answer to another nonce is dropped as ``stale``.
    """
    theirs = decode_announcement(packet)
    if theirs is None:
        link.drop("malformed")
        return None
    if packet.session == nonce:  # this station's own HELLO, sent back
        link.drop("session")
        return None
    if "echo" not in theirs:
        _answer(link, packet, announcement, nonce)
        return None
    if theirs["echo"] != nonce:
        link.drop("stale")
        return None
    wrong = differences(announcement, theirs)
    if wrong:
        for _ in range(3):  # a datagram may be lost
            _answer(link, packet, announcement, nonce)
        raise PairingError(f"the {theirs['role']} station does not make one loop with "
                           f"this {side}: " + "; ".join(wrong))
    return packet.session


def _clock_reply(packet, asked, t3, timeout):
    """``(round trip, offset, start)`` of a clock reply that answers one of ``asked``
    with plausible values, else None."""
    p = packet.payload
    if p.size != 4 or not all(math.isfinite(v) for v in p):
        return None
    r0, t1, t2, start = (float(v) for v in p)
    if asked.get(packet.index) != r0:
        return None  # not an answer to a request of this exchange
    delta = (t3 - r0) - (t2 - t1)
    theta = ((t1 - r0) + (t2 - t3)) / 2.0
    if not (-1e-3 <= delta <= timeout and t2 >= t1):
        return None
    if not (t3 <= start - theta <= t3 + timeout):
        return None
    del asked[packet.index]  # answered: a second reply to it is a replay
    return delta, theta, start
