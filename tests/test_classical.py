"""The classical schemes: each one's defining property, and position-force's failure."""

import collections

import numpy as np
import pytest

import teledelay
from teledelay.controllers.wave_variable import master_wave, slave_wave


def test_wave_transform_passes_no_energy_gain_through_a_lossless_delay():
    """Energy into the channel = energy of the waves in flight >= 0, whatever the signals."""
    rng = np.random.default_rng(1)
    b, d1, d2, T = 2.0, 37, 53, 0.001
    fwd = collections.deque([0.0] * d1)
    bwd = collections.deque([0.0] * d2)
    energy = 0.0
    for k in range(5000):
        xd_m = rng.normal()          # any master motion
        f_s = 3.0 * rng.normal()     # any slave force
        v_m = bwd.popleft()
        u_s = fwd.popleft()
        f_m, u_m = master_wave(b, xd_m, v_m)
        xd_sd, v_s = slave_wave(b, u_s, f_s)
        fwd.append(u_m)
        bwd.append(v_s)
        energy += (f_m * xd_m - f_s * xd_sd) * T   # in at the master, out at the slave
        in_flight = 0.5 * T * (sum(u * u for u in fwd) + sum(v * v for v in bwd))
        assert energy == pytest.approx(in_flight, rel=1e-9, abs=1e-12)
        assert energy >= -1e-12


def test_wave_channel_is_passive_in_the_loop():
    res = teledelay.simulate("paper-fig4", controller="wave-variable")
    tr = res.trace
    p_master = 0.5 * (tr["u_mx"] ** 2 + tr["u_my"] ** 2 - tr["v_mx"] ** 2 - tr["v_my"] ** 2)
    p_slave = 0.5 * (tr["u_sx"] ** 2 + tr["u_sy"] ** 2 - tr["v_sx"] ** 2 - tr["v_sy"] ** 2)
    stored = np.cumsum(p_master - p_slave) * 0.001
    assert res.stable and np.min(stored) >= -1e-12


@pytest.fixture(scope="module")
def undamped_runs():
    """The paper's wall at 0.8 s each way with no damping on the master."""
    over = {"controller.master_damping": 0.0, "simulation.duration": 30.0}
    return {c: teledelay.simulate("paper-fig4", controller=c, overrides=over)
            for c in ("position-force", "tdpa")}


def test_tdpa_keeps_each_port_below_the_energy_it_received(undamped_runs):
    tr = undamped_runs["tdpa"].trace
    d1 = d2 = 800
    # what the slave let out by sample k never exceeds what the master had put in by k - d1
    assert np.all(tr["E_out_s"][d1:] <= tr["E_in_m"][:-d1] + 1e-12)
    assert np.all(tr["E_out_s"][:d1] <= 1e-12)
    assert np.all(tr["E_out_m"][d2:] <= tr["E_in_s"][:-d2] + 1e-12)
    observed = tr["E_in_m"] + tr["E_in_s"] - tr["E_out_m"] - tr["E_out_s"]
    assert np.min(observed) >= -1e-12
    assert tr["E_dissipated_s"][-1] > 0.01  # and the controllers did have to act


def test_without_its_passivity_controllers_the_same_loop_is_active_and_oscillates(undamped_runs):
    pf = undamped_runs["position-force"].metrics
    td = undamped_runs["tdpa"].metrics
    assert pf["channel_energy_min"] < -0.1 and not pf["settled"]
    assert td["channel_energy_min"] > -1e-9 and td["settled"]


def test_smith_shows_the_contact_a_forward_delay_early_and_position_force_a_backward_delay_late():
    for controller, lead in (("smith", 0.4), ("position-force", -0.4)):
        tr = teledelay.simulate("paper-fig3", controller=controller).trace
        touched = tr["t"][np.argmax(tr["fex"] > 0.01)]
        felt = tr["t"][np.argmax(tr["fmx"] - 5.0 * tr["vxm"] > 0.01)]  # minus the damping
        assert touched - felt == pytest.approx(lead, abs=0.05), controller


def test_smith_correction_vanishes_when_the_model_is_right():
    master, slave = teledelay.controller_halves("paper-fig3", controller="smith",
                                                overrides={"controller.master_damping": 0.0})
    arm = teledelay.TwoLinkArm()
    d = 800
    history = collections.deque([np.zeros(2)] * d)
    for k in range(3000):
        # the master moves towards the wall; the "slave" is the model itself, d late
        x = np.array([-0.1 + min(k, 2500) * 1e-4, 0.25])
        q = arm.inverse_kinematics(x)
        qd = np.linalg.solve(arm.jacobian(q), np.array([1e-4 / 0.001 if k < 2500 else 0.0, 0.0]))
        received = history.popleft()
        cmd = master.step(teledelay.Measurements(q, qd, np.zeros(2), np.zeros(2),
                                                 received, k - d))
        model_force = master.log.decode(cmd.signals)["fe_model"]
        history.append(model_force)
        np.testing.assert_allclose(cmd.force, model_force, atol=1e-12)
    assert model_force[0] > 0.1  # the model did reach its wall


def test_position_force_never_settles_on_the_wall_at_0_8_s_while_adaptive_does():
    long = {"simulation.duration": 60.0}
    pf = teledelay.simulate("paper-fig4", controller="position-force", overrides=long)
    ad = teledelay.simulate("paper-fig4", overrides=long)
    assert ad.metrics["settled"]
    assert pf.metrics["stable"] and not pf.metrics["settled"]
    last = pf.trace["t"] > 40.0
    fe = pf.trace["fex"][last]
    assert fe.max() - fe.min() > 0.3       # a sustained oscillation against the wall ...
    assert np.mean(fe == 0.0) > 0.1        # ... that keeps leaving it


def test_position_force_at_0_4_s_settles_slowly():
    pf = teledelay.simulate("paper-fig3", controller="position-force",
                            overrides={"simulation.duration": 40.0}).metrics
    ad = teledelay.simulate("paper-fig3").metrics
    assert pf["settled"] and pf["settling_time"] > 1.5 * ad["settling_time"]
