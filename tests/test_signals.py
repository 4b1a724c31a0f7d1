"""Declared signals: packet layouts that the two halves agree on, measurements, trace rows."""

import numpy as np
import pytest

import teledelay
from teledelay.controllers import CONTROLLERS
from teledelay.controllers.base import check_packets
from teledelay.signals import Layout, TraceLayout, measurement_layout
from teledelay.simulation import TRACE_COLUMNS


def test_a_layout_is_an_ordered_mapping_with_offsets():
    lay = Layout([("chi_s", 4), ("f_e", 2), ("E", 1)])
    assert list(lay) == ["chi_s", "f_e", "E"] and dict(lay) == {"chi_s": 4, "f_e": 2, "E": 1}
    assert lay.width == 7 and lay.offset("E") == 6 and lay.slice("f_e") == slice(4, 6)
    off = lay.offsets()
    assert (off.chi_s, off.f_e, off.E) == (0, 4, 6)
    v = lay.encode({"chi_s": [1, 2, 3, 4], "f_e": [5, 6], "E": [7]})
    np.testing.assert_array_equal(v, np.arange(1.0, 8.0))
    parts = lay.decode(v)
    np.testing.assert_array_equal(parts["f_e"], [5.0, 6.0])
    for bad in ([("a", 1), ("a", 2)], [("a b", 1)], [("a", -1)]):
        with pytest.raises(ValueError):
            Layout(bad)
    with pytest.raises(ValueError, match="expected a vector of 7"):
        lay.decode(np.zeros(6))
    with pytest.raises(ValueError, match="missing"):
        lay.encode({"chi_s": np.zeros(4)})


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_each_half_receives_exactly_what_the_other_sends(controller):
    master, slave = teledelay.controller_halves("paper-fig3", controller=controller)
    assert dict(master.sends) == dict(slave.receives)
    assert dict(slave.sends) == dict(master.receives)
    for half in (master, slave):
        assert half.tx_width == sum(half.sends.values()) == half.sends.width
        assert half.rx_width == sum(half.receives.values())
        assert half.rest_packet.shape == (half.tx_width,)
        assert set(half.decode(half.rest_packet)) == set(half.sends)


def test_the_packets_carry_what_their_fields_say():
    res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 3.0})
    loop = teledelay.simulation.build_loop(res.scenario)
    sim = teledelay.simulation.Simulator(loop).advance(2500)
    k = sim.k - 1
    sent = loop.master.decode(sim.wires.tx_m)  # the master's last packet: its state at k
    np.testing.assert_allclose(sent["chi_m"][:2], [res.trace["xm"][k], res.trace["ym"][k]],
                               atol=1e-12)
    back = loop.slave.decode(sim.wires.tx_s)
    np.testing.assert_allclose(back["f_e"], [res.trace["fex"][k], res.trace["fey"][k]], atol=1e-12)
    np.testing.assert_allclose(back["chi_s"][2:], [res.trace["vxs"][k], res.trace["vys"][k]],
                               atol=1e-12)


def test_halves_that_disagree_on_a_packet_are_refused_naming_the_fields():
    master, _ = teledelay.controller_halves("paper-fig3", controller="adaptive")
    _, other_slave = teledelay.controller_halves("paper-fig3", controller="tdpa")
    with pytest.raises(ValueError, match="forward packet: the master sends Layout\\(chi_m=4\\)"):
        check_packets(master, other_slave)


def test_measurements_and_trace_rows_are_declared():
    assert dict(measurement_layout(7, 3)) == {"q": 7, "qd": 7, "qdd": 7, "force": 3}
    planar = TraceLayout(2, 2, 2)
    assert planar.contract == TRACE_COLUMNS == tuple(
        "t,xm,ym,xs,ys,fhx,fhy,fmx,fmy,fsx,fsy,fex,fey".split(","))
    assert planar.columns[13:] == ("vxm", "vym", "vxs", "vys", "qm1", "qm2", "qs1", "qs2")
    spatial = TraceLayout(3, 7, 3)
    assert spatial.columns[:19] == tuple(
        "t,xm,ym,zm,xs,ys,zs,fhx,fhy,fhz,fmx,fmy,fmz,fsx,fsy,fsz,fex,fey,fez".split(","))
    assert spatial.columns[-10:] == tuple(f"qm{i}" for i in range(1, 8)) + ("qs1", "qs2", "qs3")
    assert len(spatial.columns) == spatial.width


# ----------------------------------------------------------------- every field, by name

def _meaning(name, side, half, meas, chi, cmd):
    """What a packet field of this name must hold, from its name alone.

    A field whose name is not here fails the test: give a new field its meaning.
    """
    l = half.l
    log = half.log.decode(cmd.signals) if half.log.width else {}
    if name in ("chi_m", "chi_s"):      # the sender's end-effector state [x - x0, J qd]
        return chi
    if name in ("x_m", "x_s"):          # its position (P+d, wave-variable's drift term)
        return chi[:l]
    if name in ("q_m", "q_s"):          # its joint angles (P+d in joint space)
        return meas.q
    if name == "f_e":                    # the slave's force sensor, as measured
        return meas.force
    if name in ("E_in_m", "E_in_s"):     # the port's input energy, also in its log
        return log["energy"][:1]
    if name in ("u_m", "v_s"):           # the wave it sends, also in its log
        return log[name]
    raise AssertionError(f"packet field {name!r} of {side} has no meaning in this test")


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_packet_field_and_signal_is_written_where_its_layout_says(controller):
    """Each half, stepped from Python in the middle of a motion: every declared element of
    its packet and of its log is written each sample (buffers poisoned with NaN before),
    each packet field decodes by name to what its name says, and the log's fields name
    the trace's columns in order."""
    from teledelay.models.arms import arm_hand, make_arm_data

    loop = teledelay.simulation.build_loop(
        teledelay.load_scenario("paper-fig3", controller=controller))
    rng = np.random.default_rng(3)
    for half, other in ((loop.master, loop.slave), (loop.slave, loop.master)):
        arm = loop.side(half.side)[1]
        n, l = half.n, half.l
        for _ in range(5):
            q = np.asarray(arm.q0) + 0.05 * rng.standard_normal(n)
            meas = teledelay.Measurements(q, 0.1 * rng.standard_normal(n), np.zeros(n),
                                          rng.standard_normal(l), other.rest_packet,
                                          half.k - 1)
            cmd = half.step(meas)
            cmd.packet[:] = np.nan  # the next sample must write every element again
            cmd.signals[:] = np.nan
            cmd = half.step(meas._replace(received_step=half.k - 1))
            assert np.all(np.isfinite(cmd.packet)), (half.side, cmd.packet)
            assert np.all(np.isfinite(cmd.signals)), (half.side, cmd.signals)
            x, xd, J = np.zeros(l), np.zeros(l), np.zeros((l, n))
            arm_hand(arm.model, make_arm_data(arm.model), arm.x0, meas.q, meas.qd, x, xd, J)
            chi = np.concatenate([x, xd])
            for name, value in half.decode(cmd.packet).items():
                np.testing.assert_allclose(
                    value, _meaning(name, half.side, half, meas, chi, cmd), rtol=1e-12,
                    atol=1e-12, err_msg=f"{controller} {half.side} packet field {name}")
        assert tuple(c for f in half.log for c in half.log.field_columns[f]) == half.signals
        assert half.log.width == len(half.signals)


def test_a_signal_layout_names_its_columns_and_may_hold_empty_fields():
    from teledelay.signals import SignalLayout

    log = SignalLayout([("fe_hat", ("fe_hat_x", "fe_hat_y")), ("xc_hat", ()),
                        ("ke_hat", ("ke_hat",))])
    assert log.columns == ("fe_hat_x", "fe_hat_y", "ke_hat") and log.width == 3
    assert (log.offsets().fe_hat, log.offsets().xc_hat, log.offsets().ke_hat) == (0, 2, 2)
    assert sorted(log.decode([1.0, 2.0, 3.0])) == ["fe_hat", "ke_hat", "xc_hat"]
    with pytest.raises(ValueError, match="named twice"):
        SignalLayout([("a", ("c",)), ("b", ("c",))])


def test_the_chi_index_is_the_declared_chi_layout():
    from teledelay.controllers.local import xd_index
    from teledelay.signals import chi_layout

    for l in (2, 3):
        chi = chi_layout(l)
        assert [xd_index(l, i) for i in range(l)] == list(
            range(chi.offset("xd"), chi.offset("xd") + chi["xd"]))
        assert chi.offset("x") == 0 and chi.width == 2 * l


def test_the_predictor_counters_are_named():
    from teledelay.controllers.predictor import (COUNTERS, dropped_maps, make_queue,
                                                  make_window, queue_fill, queue_push)

    assert list(COUNTERS) == ["start", "front", "back", "first", "dropped"]
    q = make_queue(3, 2)
    queue_fill(q, np.eye(2), np.zeros(2), 3, 0)
    for _ in range(4):
        queue_push(q, np.eye(2), np.zeros(2))
    counters = COUNTERS.decode(q.ctr.astype(float))
    assert counters["dropped"][0] == dropped_maps(q) == 4
    assert counters["front"][0] + counters["back"][0] == 3
    assert dropped_maps(make_window(4, 2)) == 0


def test_every_offsets_type_is_found_by_its_name_in_a_fresh_process():
    """The compile cache pickles the kernels' argument types by name: a process that has
    built other controllers must still find each one, those of no fields too (else it
    cannot read the loop's cache index and compiles, and rewrites it, again)."""
    import pickle
    import subprocess
    import sys

    from teledelay.signals import SignalLayout

    types = [type(SignalLayout().offsets("SomeHalfLog")),
             type(Layout([("chi_m", 4), ("f_e", 2)]).offsets("SomeOffsets"))]
    blob = pickle.dumps(types)
    code = ("import pickle, sys; types = pickle.loads(sys.stdin.buffer.read()); "
            "print(' '.join(t.__qualname__ + ':' + ','.join(t._fields) for t in types))")
    out = subprocess.run([sys.executable, "-c", code], input=blob, capture_output=True,
                         check=True).stdout.decode().split()
    assert out == ["SomeHalfLog__:", "SomeOffsets__chi_m__f_e:chi_m,f_e"]


def test_the_loop_cache_index_reads_in_a_process_that_built_nothing():
    import subprocess
    import sys

    from teledelay import schedule

    teledelay.simulate("paper-fig3", controller="position-force",
                       overrides={"simulation.duration": 0.01})
    index = schedule.run_samples._cache._cache_file._index_path
    code = ("import pickle, sys, teledelay.signals\n"
            "with open(sys.argv[1], 'rb') as f:\n"
            "    pickle.load(f)\n"
            "    stamp, overloads = pickle.loads(f.read())\n"
            "print(len(overloads))")
    run = subprocess.run([sys.executable, "-c", code, index], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr.strip().splitlines()[-1:]
    assert int(run.stdout) >= 1


def test_a_field_name_that_would_not_split_back_is_refused():
    from teledelay.signals import named_offsets

    for fields in ({"x_": 0, "y": 1}, {"_x": 0}, {"a__b": 0}):
        with pytest.raises(ValueError, match="must not start or end with '_'"):
            named_offsets("Log", fields)
    with pytest.raises(ValueError, match="offsets type name 'Log_'"):
        named_offsets("Log_", {"x": 0})
