"""Local (adaptive) controllers (9)-(10), (26)-(33) and Theorem 1."""

import numpy as np
import pytest

from teledelay import TwoLinkArm
from teledelay.controllers.local import end_effector_state, local_torque, make_local
from teledelay.models.two_link_type import make_two_link
from teledelay.scenario import load_scenario
from teledelay.simulation import Simulator, build_loop

RNG = np.random.default_rng(26)


def ee_acceleration(arm, q, qd, tau, f, sign):
    J = arm.jacobian(q)
    qdd = arm.forward_dynamics(q, qd, tau + sign * J.T @ f)
    return J @ qdd + arm.jacobian_dot_qd(q, qd)


@pytest.mark.parametrize("sign", [+1.0, -1.0])
def test_known_parameters_impose_the_demanded_acceleration(sign):
    """With theta_hat = theta the torque gives exactly xdd_d, so z = 0 (D1-D2)."""
    arm = TwoLinkArm(0.3, 0.2, 0.2, 0.2)
    x0 = np.array([-0.1, 0.25])
    lp, ls = make_local(make_two_link(0.2, 0.2), x0, sign, arm.parameters(), 1.0, adapt=False)
    for _ in range(20):
        q = arm.inverse_kinematics(x0 + RNG.uniform(-0.05, 0.05, 2))
        qd = RNG.normal(0, 1, 2)
        xdd_d = RNG.normal(0, 5, 2)
        f = RNG.normal(0, 1, 2)
        chi = np.zeros(4)
        end_effector_state(lp, ls, q, qd, chi)
        tau = np.zeros(2)
        local_torque(lp, ls, q, qd, xdd_d, f, tau)
        np.testing.assert_allclose(ee_acceleration(arm, q, qd, tau, f, sign), xdd_d, atol=1e-9)
        # the printed (26)/(27) carry an extra -/+ f inside the bracket, i.e. the torque
        # differs by s J^T f: the impedance is then off by the force
        J = arm.jacobian(q)
        printed = tau + sign * J.T @ f
        err = ee_acceleration(arm, q, qd, printed, f, sign) - xdd_d
        assert np.linalg.norm(err) > 1e-3 * np.linalg.norm(f)


def parameter_lyapunov(half, theta_true):
    est = half.state.local.est
    err = theta_true - est.theta
    return float(err @ np.linalg.solve(est.P, err))


def lyapunov_history(overrides):
    """V_k every 10 samples over 3 s of the paper's Figure 3 scenario."""
    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 3.0, **overrides})
    loop = build_loop(sc)
    sim = Simulator(loop)
    theta_m = loop.setup.master.theta_base
    theta_s = loop.setup.slave.theta_base

    def value():
        return parameter_lyapunov(loop.master, theta_m) + parameter_lyapunov(loop.slave, theta_s)

    v = [value()]
    while not sim.done:
        sim.advance(10)
        v.append(value())
    assert sim.status == 0
    return np.array(v)


def test_theorem_1_functional_never_increases_with_exact_regressor_data():
    """V_k = |theta_m error|^2_{P_m^-1} + |theta_s error|^2_{P_s^-1} in the full loop.

    With the accelerometer read right after each torque update the data equation
    Y(q, qd, qdd) theta = tau + s J^T f is exact, and V_k must not grow (Theorem 1,
    with the slave estimator indexed without the spurious d1, D3).
    """
    v = lyapunov_history({})
    increase = np.diff(v)
    assert np.all(increase <= 1e-9 * v[:-1] + 1e-12), increase.max()
    assert v[-1] < 0.1 * v[0]  # and it does decrease: the estimates converge


def test_adaptation_removes_the_gravity_sag_that_the_fixed_model_leaves():
    import teledelay

    fixed = teledelay.simulate("paper-fig3", controller="fixed",
                               overrides={"simulation.duration": 6.0})
    adaptive = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 6.0})
    sag_fixed = abs(fixed.metrics["steady_ys"])
    sag_adaptive = abs(adaptive.metrics["steady_ys"])
    assert sag_fixed > 0.02  # half the masses: the slave hangs centimetres low
    assert sag_adaptive < 1e-3


def test_with_differenced_accelerations_the_data_are_not_exact_and_the_functional_can_grow():
    # the counterpart of the test above: it is the exactness of the data that matters
    v = lyapunov_history({"controller.acceleration": "difference"})
    assert np.max(np.diff(v)) > 1e-6 * v[0]
