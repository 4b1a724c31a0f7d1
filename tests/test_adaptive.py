"""The environment estimator (34)-(37) and what it does in the loop."""

import numpy as np
import teledelay
from teledelay.controllers.rls import make_rls, rls_update

RNG = np.random.default_rng(36)


def test_estimator_with_the_derived_sign_converges_and_the_printed_sign_diverges():
    """(36) as printed subtracts P chi (f_e - f_e_hat); the RLS objective needs + (D9)."""
    theta_e = np.array([[30.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    est = make_rls(np.zeros(8), 1000.0)
    printed = np.zeros((2, 4))
    P = 1000.0 * np.eye(4)
    for _ in range(300):
        chi = RNG.normal(0, 0.1, 4)
        f = theta_e @ chi
        rls_update(est, np.kron(np.eye(2), chi[None, :]), f)
        P = P - np.outer(P @ chi, chi @ P) / (1 + chi @ P @ chi)          # (37)
        printed = printed - np.outer(f - printed @ chi, P @ chi)           # (36) as printed
    np.testing.assert_allclose(est.theta.reshape(2, 4), theta_e, atol=0.05)
    assert np.linalg.norm(printed - theta_e) > np.linalg.norm(theta_e)


def test_the_master_predicts_the_contact_force_it_reflects(paper_runs):
    tr = paper_runs[("paper-fig3", "adaptive")].trace
    last = tr["t"] > 19.0
    # the estimate at the predicted state matches the measured force at steady contact
    np.testing.assert_allclose(np.mean(tr["fe_hat_x"][last]), np.mean(tr["fex"][last]), rtol=0.02)
    np.testing.assert_allclose(np.mean(tr["xs_pred"][last]), np.mean(tr["xs"][last]), atol=1e-3)


def test_without_the_environment_estimate_the_operator_feels_almost_nothing():
    # a vanishing initial covariance freezes Theta_e_hat at zero
    res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 12.0,
                                                      "controller.environment_covariance": 1e-12})
    m = res.metrics
    assert m["steady_fex"] > 0.1               # the slave still pushes on the wall ...
    assert abs(m["steady_fmx"]) < 0.2 * m["steady_fex"]  # ... but it is not reflected
