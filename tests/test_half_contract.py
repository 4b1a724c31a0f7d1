"""What a controller half declares beyond its step: its local controller (the device
limit's count, the torque its law adapts on, its robot-parameter estimate) and its
diagnostics, read through the half's methods, never by searching its state."""

import numpy as np
import pytest

import teledelay
from teledelay.controllers import CONTROLLERS


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_half_declares_its_local_controller_and_diagnostics(controller):
    for half in teledelay.controller_halves("paper-fig3", controller=controller):
        assert half.local is not None, f"{controller} {half.side}: no local= declared"
        names = set(half.diagnostics())
        expected = {"saturated_samples"}
        if controller == "adaptive" and half.side == "master":
            expected.add("predictor_dropped_maps")
        assert names == expected
        theta = half.robot_parameters()
        assert theta is half.local.est.theta and theta.shape == (5,)


def test_the_torque_applied_instead_of_the_command_is_what_the_local_law_adapts_on():
    master, slave = teledelay.controller_halves("paper-fig3", controller="adaptive")
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    meas = teledelay.Measurements(q0, np.zeros(2), np.zeros(2), np.zeros(2),
                                  slave.rest_packet, -1)
    cmd = master.step(meas)
    np.testing.assert_array_equal(master.local.prev_tau, cmd.tau)
    held = np.array([0.3, -0.2])
    master.torque_applied(held)
    np.testing.assert_array_equal(master.local.prev_tau, held)
    # the next sample's regressor update uses the torque applied, not the command
    before = master.local.est.theta.copy()
    master.step(meas._replace(qdd=np.array([1.0, -1.0]), received_step=0))
    other, _ = teledelay.controller_halves("paper-fig3", controller="adaptive")
    other.step(meas)
    other.step(meas._replace(qdd=np.array([1.0, -1.0]), received_step=0))
    assert not np.allclose(master.local.est.theta, other.local.est.theta)
    assert not np.allclose(master.local.est.theta, before)


def test_the_predictor_counts_its_dropped_maps_as_a_diagnostic():
    master, _ = teledelay.controller_halves("paper-fig3", controller="adaptive",
                                            overrides={"controller.use_stamps": True})
    assert master.diagnostics()["predictor_dropped_maps"] == master.dropped_predictor_maps == 0
