"""The recursive least squares of eqs. (30)-(33) and (36)-(37)."""

import numpy as np

from teledelay.controllers.rls import make_rls, rls_update

RNG = np.random.default_rng(32)


def test_properties_2_and_3_of_the_covariance():
    est = make_rls(np.zeros(5), 10.0)
    for _ in range(50):
        Y = RNG.normal(size=(2, 5))
        P0 = est.P.copy()
        rls_update(est, Y, RNG.normal(size=2))
        P1 = est.P
        # Property 2: P_{k+1}^-1 = P_k^-1 + Y^T Y
        np.testing.assert_allclose(np.linalg.inv(P1), np.linalg.inv(P0) + Y.T @ Y, rtol=1e-8,
                                   atol=1e-8)
        # Property 3: Y P_{k+1} Y^T = (I + Y P_k Y^T)^-1 Y P_k Y^T
        np.testing.assert_allclose(Y @ P1 @ Y.T,
                                   np.linalg.solve(np.eye(2) + Y @ P0 @ Y.T, Y @ P0 @ Y.T),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(P1, P1.T)
        assert np.all(np.linalg.eigvalsh(P1) > 0)


def test_update_uses_the_new_covariance():
    # theta_{k+1} = theta_k + P_{k+1} Y^T (y - Y theta_k), as in (30)/(36)
    est = make_rls(RNG.normal(size=4), 3.0)
    Y = RNG.normal(size=(2, 4))
    y = RNG.normal(size=2)
    theta0 = est.theta.copy()
    rls_update(est, Y, y)
    np.testing.assert_allclose(est.theta, theta0 + est.P @ Y.T @ (y - Y @ theta0), rtol=1e-12)


def test_is_the_regularised_least_squares_solution_and_its_lyapunov_function_never_grows():
    theta = RNG.normal(size=5)
    p0 = 100.0
    est = make_rls(np.zeros(5), p0)
    v_prev = np.inf
    gram = np.eye(5) / p0
    rhs = np.zeros(5)
    for _ in range(100):
        Y = RNG.normal(size=(2, 5))
        rls_update(est, Y, Y @ theta)
        gram += Y.T @ Y
        rhs += Y.T @ (Y @ theta)
        err = theta - est.theta
        v = err @ np.linalg.solve(est.P, err)
        assert v <= v_prev * (1 + 1e-9)
        v_prev = v
    # RLS from theta_0 = 0, P_0 = p0 I is exactly argmin |theta|^2 / p0 + sum |y - Y theta|^2
    np.testing.assert_allclose(est.theta, np.linalg.solve(gram, rhs), rtol=1e-9)
    np.testing.assert_allclose(est.theta, theta, rtol=1e-3)


def test_shared_covariance_form_is_equation_37_row_by_row():
    # vec(Theta_e) with Y = kron(I, chi^T) and covariance kron(I, P_e) is (36)-(37)
    est = make_rls(np.zeros(8), 50.0)
    Pe = 50.0 * np.eye(4)
    Theta = np.zeros((2, 4))
    for _ in range(30):
        chi = RNG.normal(size=4)
        f = RNG.normal(size=2)
        Y = np.kron(np.eye(2), chi[None, :])
        rls_update(est, Y, f)
        Pe = Pe - np.outer(Pe @ chi, chi @ Pe) / (1 + chi @ Pe @ chi)  # (37)
        Theta = Theta + np.outer(f - Theta @ chi, Pe @ chi)  # (36), sign derived (D9)
    np.testing.assert_allclose(est.P, np.kron(np.eye(2), Pe), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.theta, Theta.ravel(), rtol=1e-9, atol=1e-12)
