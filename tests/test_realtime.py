"""Controller halves stepped one sample at a time from Python give what the simulator gives."""

import numpy as np
import pytest

import teledelay
from teledelay.channel import channel_receive, channel_send
from teledelay.scenario import load_scenario
from teledelay.controllers.base import make_meas
from teledelay.plants import plant_advance, plant_command, plant_sense
from teledelay.simulation import build_loop, make_plant, run_loop


@pytest.mark.parametrize("controller", ["adaptive", "fixed", "pd-damping"])
def test_a_python_loop_of_step_calls_reproduces_the_simulation(controller):
    sc = load_scenario("paper-fig3", controller=controller,
                       overrides={"simulation.duration": 2.5})
    expected = run_loop(build_loop(sc)).trace
    loop = build_loop(sc)  # fresh halves and channels
    master, slave = loop.master, loop.slave
    pm, _ = make_plant(loop, "master")
    ps, _ = make_plant(loop, "slave")
    meas_m, meas_s = make_meas(2, 2), make_meas(2, 2)
    xm, vm, xs, vs = (np.zeros(2) for _ in range(4))
    rx_m = np.zeros(loop.backward.buffer.shape[1])
    rx_s = np.zeros(loop.forward.buffer.shape[1])
    expected = expected[:, :13]
    got = np.zeros_like(expected)
    dt = loop.setup.dt
    for k in range(loop.setup.n_steps):
        t = k * dt
        plant_sense(pm, t, meas_m, xm, vm)                     # sensors
        plant_sense(ps, t, meas_s, xs, vs)
        step_m = channel_receive(loop.backward, k, rx_m)
        step_s = channel_receive(loop.forward, k, rx_s)
        cm = master.step(teledelay.Measurements(meas_m.q, meas_m.qd, meas_m.qdd, meas_m.force,
                                                rx_m, step_m))
        cs = slave.step(teledelay.Measurements(meas_s.q, meas_s.qd, meas_s.qdd, meas_s.force,
                                               rx_s, step_s))
        channel_send(loop.forward, k, cm.packet)
        channel_send(loop.backward, k, cs.packet)
        got[k] = [t, *xm, *xs, *meas_m.force, *cm.force, *cs.force, *meas_s.force]
        plant_command(pm, cm.tau, meas_m)                      # accelerometers at t_k+
        plant_command(ps, cs.tau, meas_s)
        plant_advance(pm, t)
        plant_advance(ps, t)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)
    assert master.k == slave.k == loop.setup.n_steps


def test_halves_keep_their_state_between_calls():
    master, slave = teledelay.controller_halves("paper-fig3")
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    z = np.zeros(2)
    theta0 = master.state.local.est.theta.copy()
    meas = teledelay.Measurements(q0, z, np.array([0.0, -5.0]), z, slave.rest_packet, -1)
    master.step(meas)
    master.step(meas)  # the second call adapts on the first call's data
    assert master.k == 2
    assert not np.allclose(master.state.local.est.theta, theta0)
    assert master.signals[:2] == ("fe_hat_x", "fe_hat_y")
