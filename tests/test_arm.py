"""The two-link arm of eq. (59): regressor, dynamics, kinematics."""

import numpy as np
import pytest

from teledelay import TwoLinkArm
from teledelay.models.arm import base_parameters

RNG = np.random.default_rng(59)


def random_states(n):
    return [(RNG.uniform(-np.pi, np.pi, 2), RNG.normal(0, 3, 2), RNG.normal(0, 30, 2))
            for _ in range(n)]


@pytest.mark.parametrize("masses", [(0.2, 0.2, 0.2, 0.2), (0.7, 0.3, 0.35, 0.25)])
def test_regressor_times_parameters_is_inverse_dynamics(masses):
    arm = TwoLinkArm(*masses)
    theta = arm.parameters()
    for q, qd, qdd in random_states(200):
        np.testing.assert_allclose(arm.regressor(q, qd, qdd) @ theta,
                                   arm.inverse_dynamics(q, qd, qdd), rtol=1e-13, atol=1e-13)


def test_inverse_dynamics_is_equation_59_as_printed():
    m1, m2, L1, L2, g = 0.3, 0.25, 0.22, 0.18, 9.81
    arm = TwoLinkArm(m1, m2, L1, L2, g)
    for (t1, t2), (w1, w2), (a1, a2) in random_states(50):
        c, s = np.cos(t1 - t2), np.sin(t1 - t2)
        tau1 = ((m1 / 2 + m2) * g * L1 * np.cos(t1) + (m1 + 3 * m2) * L1**2 * a1 / 3
                + m2 * L1 * L2 * a2 * c / 2 + m2 * L1 * L2 * w2**2 * s / 2)
        tau2 = (m2 / 2 * g * L2 * np.cos(t2) + m2 * L2**2 * a2 / 3 + m2 * L1 * L2 * a1 * c / 2
                - m2 * L1 * L2 * w1**2 * s / 2)
        np.testing.assert_allclose(arm.inverse_dynamics([t1, t2], [w1, w2], [a1, a2]),
                                   [tau1, tau2], rtol=1e-12, atol=1e-14)


def test_forward_dynamics_inverts_inverse_dynamics():
    arm = TwoLinkArm()
    for q, qd, qdd in random_states(100):
        tau = arm.inverse_dynamics(q, qd, qdd)
        np.testing.assert_allclose(arm.forward_dynamics(q, qd, tau), qdd, rtol=1e-9, atol=1e-9)


def test_mass_matrix_is_symmetric_positive_definite_and_mdot_minus_2c_is_skew():
    arm = TwoLinkArm()
    h = 1e-6
    for q, qd, _ in random_states(50):
        M = arm.mass_matrix(q)
        assert np.allclose(M, M.T)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
        N = mdot - 2 * arm.coriolis_matrix(q, qd)
        np.testing.assert_allclose(N, -N.T, atol=1e-7)


def test_coriolis_and_gravity_make_up_the_bias():
    arm = TwoLinkArm()
    for q, qd, qdd in random_states(20):
        tau = arm.mass_matrix(q) @ qdd + arm.coriolis_matrix(q, qd) @ qd + arm.gravity_torque(q)
        np.testing.assert_allclose(tau, arm.inverse_dynamics(q, qd, qdd), atol=1e-12)


def test_jacobian_and_drift_match_finite_differences_of_kinematics():
    arm = TwoLinkArm(l1=0.25, l2=0.15)
    h = 1e-6
    for q, qd, _ in random_states(30):
        J = arm.jacobian(q)
        Jfd = np.column_stack([(arm.forward_kinematics(q + h * e) - arm.forward_kinematics(q - h * e))
                               / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(J, Jfd, atol=1e-8)
        jdot = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(arm.jacobian_dot_qd(q, qd), jdot @ qd, atol=1e-6)


@pytest.mark.parametrize("elbow", ["right", "left"])
def test_inverse_kinematics_reaches_the_point(elbow):
    arm = TwoLinkArm()
    for p in ([-0.1, 0.25], [0.1, 0.25], [0.3, -0.05], [0.05, 0.12]):
        q = arm.inverse_kinematics(p, elbow=elbow)
        np.testing.assert_allclose(arm.forward_kinematics(q), p, atol=1e-12)
        det = np.linalg.det(arm.jacobian(q))
        assert (det > 0) == (elbow == "right")


def test_inverse_kinematics_refuses_out_of_reach():
    with pytest.raises(ValueError, match="out of reach"):
        TwoLinkArm().inverse_kinematics([0.5, 0.0])


def test_parameters_scale_with_the_masses():
    a = base_parameters(0.2, 0.2, 0.2, 0.2, 9.81)
    b = base_parameters(0.1, 0.1, 0.2, 0.2, 9.81)
    np.testing.assert_allclose(b, 0.5 * a)


def test_bad_arm_is_refused():
    with pytest.raises(ValueError, match="m1"):
        TwoLinkArm(m1=0.0)
