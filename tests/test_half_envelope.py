"""A finite but absurd input is refused by ``ControllerHalf.step`` and leaves the half as
it was (issue 19, part 6): before, one packet of 1e20 made the slave command about
-3.2e20 N m for the 3000 samples after it, and 1e308 gave NaN torques for good."""

import copy
import math

import numpy as np
import pytest

import teledelay
from teledelay.controllers import CONTROLLERS
from teledelay.controllers.base import Measurements
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

GOOD = 40  # samples before and after the refused one


def _halves(controller, scenario="paper-fig3"):
    return teledelay.controller_halves(scenario, controller)


_START = {}


def _inputs(half, other, k):
    """A good sample for ``half``: its arm at rest at the start pose, the other side's
    rest packet a little moved (so that the state changes from sample to sample)."""
    if not _START:
        setup = build_loop(load_scenario("paper-fig3")).setup
        _START.update(master=setup.master.q0, slave=setup.slave.q0)
    rx = other.rest_packet.copy()
    rx += 1e-3 * np.sin(0.1 * k + np.arange(rx.size))
    return Measurements(_START[half.side].copy(), np.zeros(half.n), np.zeros(half.n),
                        np.zeros(half.l), rx, k - 1)


def _command(cmd):
    return [np.array(a) for a in (cmd.tau, cmd.force, cmd.packet, cmd.signals)]


def _cases():
    for controller in sorted(CONTROLLERS):
        master, slave = _halves(controller)
        for half in (master, slave):
            for field in half.receives:
                yield controller, half.side, field


@pytest.mark.parametrize("value", [1e20, -1e308])
@pytest.mark.parametrize("controller, side, field", list(_cases()))
def test_a_packet_beyond_the_envelope_is_refused_and_changes_nothing(controller, side, field,
                                                                     value):
    master, slave = _halves(controller)
    half, other = (master, slave) if side == "master" else (slave, master)
    for k in range(GOOD):
        half.step(_inputs(half, other, k))
    twin = copy.deepcopy(half)
    bad = _inputs(half, other, GOOD)
    received = bad.received.copy()
    received[half.receives.slice(field)] = value
    with pytest.raises(ValueError) as refused:
        half.step(bad._replace(received=received))
    line = str(refused.value)
    assert f"received {field}[0]" in line and "beyond the envelope" in line, line
    assert half.k == twin.k == GOOD
    for k in range(GOOD, 2 * GOOD):  # as if the refused sample had never come
        a = _command(half.step(_inputs(half, other, k)))
        b = _command(twin.step(_inputs(twin, other, k)))
        for x, y in zip(a, b):
            assert np.array_equal(x, y), (k, x, y)
            assert np.all(np.isfinite(x))


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_a_force_reading_beyond_max_force_is_refused(controller):
    master, slave = _halves(controller)
    for half, other in ((master, slave), (slave, master)):
        good = _inputs(half, other, 0)
        with pytest.raises(ValueError, match=r"force\[1\]: 20000.0 is beyond the envelope"):
            half.step(good._replace(force=np.array([0.0, 2e4])))
        assert half.k == 0
        half.step(good)  # the bound is |f| <= simulation.max_force (1e4 N): 0 is fine
        assert half.k == 1


def test_the_bounds_are_the_scenario_s_envelope():
    master, slave = _halves("adaptive")
    b = master.bounds
    # the paper's arms reach 0.4 m: a tip moves at most 0.8 m from its start pose
    assert b.received[:2].tolist() == [0.8, 0.8]
    assert b.received[2:4].tolist() == [10.0, 10.0]  # simulation.max_speed
    assert b.received[4:].tolist() == [1e4, 1e4]  # simulation.max_force
    assert np.isinf(b.measurements[:6]).all() and b.measurements[6:].tolist() == [1e4, 1e4]
    tighter = teledelay.controller_halves("paper-fig3", overrides={
        "simulation.max_force": 50.0, "simulation.max_speed": 2.0})[0]
    assert tighter.bounds.received[2:].tolist() == [2.0, 2.0, 50.0, 50.0]
    # within the envelope: accepted, and the station's check says nothing
    inside = slave.rest_packet.copy()
    assert master.refusal(np.array([0.79, -0.79, 9.9, -9.9, 9999.0, -9999.0])) is None
    said = master.refusal(np.array([0.81, 0, 0, 0, 0, 0]))
    assert said.startswith("received chi_s[0]: 0.81 is beyond the envelope (|value| <= 0.8 m, "
                           "twice the arms' reach)"), said  # its own bound, not all of them
    assert master.refusal(inside) is None


def test_a_station_drops_a_packet_beyond_its_half_s_envelope_as_malformed():
    """Authenticated or not, a packet the half would refuse never reaches the channel:
    counted as ``malformed`` (here handed to the station as its link would, after the
    tag checked)."""
    from teledelay.live import Station
    from teledelay.live.wire import DATA, Packet

    sc = load_scenario("paper-fig3")
    st = Station("master", sc, ("127.0.0.1", 0), ("127.0.0.1", 9))
    try:
        payload = st.channel.rest.copy()
        payload[0] = 1e20
        st._on_packet(Packet(DATA, 2, 0, 0, 0.0, payload), 0.0)
        assert st.link.dropped["malformed"] == 1 and st.channel.received == 0
        payload[0] = 0.01
        st._on_packet(Packet(DATA, 2, 0, 1, 0.0, payload), 0.0)
        assert st.channel.received == 1 and st.link.dropped["malformed"] == 1
    finally:
        st.close()
    assert math.isfinite(payload[0])
