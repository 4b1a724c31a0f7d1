"""Each departure from the printed paper, tested so that undoing it turns the test red.

Every test sets the law the package implements (its kernel) beside the law as printed
(written here from the paper's equation) on the same arm, state or data, and asserts
(a) that the implemented law meets the objective the paper states for it, to a tight
tolerance, and (b) that the printed law misses it by the amount docs/derivation.md
predicts. Undoing a departure means putting the printed law where the package's is:
set ``TELEDELAY_REVERT`` to a comma-separated list of labels (``D1``, ``D3``, ``D5``,
``D10``, ``D12``, ``D13``, ``D14``) and the tests of those labels call the printed law
where they would call the package's; each of them then fails (the check is recorded
in docs/derivation.md, "Departures and the tests that back them").
"""

import os
import warnings

import numpy as np
import pytest

import teledelay
from teledelay import TwoLinkArm
from teledelay.controllers.fictitious import (make_design, master_force, slave_model_matrix,
                                              slave_pd_force)
from teledelay.controllers.local import end_effector_state, local_adapt, local_torque, make_local
from teledelay.controllers.pd_damping import check as pd_damping_check
from teledelay.controllers.predictor import make_window, window_apply, window_fill, window_slide
from teledelay.controllers.rls import make_rls, rls_update
from teledelay.models.arm import mass_matrix
from teledelay.models.two_link_type import make_two_link
from teledelay.models.environment import make_environment, wall_force
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

REVERT = {s.strip().upper() for s in os.environ.get("TELEDELAY_REVERT", "").split(",") if s.strip()}


def reverted(label):
    """True when the departure ``label`` is to be undone (the printed law used instead)."""
    return label in REVERT


# ------------------------------------------------------------------------------------- D1

IMP_M, IMP_B = 0.1, 5.0  # the paper's end-effector impedance
X0 = np.array([-0.10, 0.25])


def printed_local_torque(arm, sign, q, qd, f_fict, f_ext, R):
    """(26) (sign +1) or (27) (sign -1) with theta_hat = theta, solved as printed.

    The bracket is evaluated at the acceleration the torque produces; with the plant
    (7)/(8) the torque is the solution of the linear equation in qdd
    ``tau = M qdd + h - J^T c (m (J qdd + Jdot qd) + b xd) - J^T (bracket force)``,
    ``M qdd + h = tau + s J^T f_ext``. Returns the torque.
    """
    J = arm.jacobian(q)
    jd = arm.jacobian_dot_qd(q, qd)
    xd = J @ qd
    c = 1.0 if sign > 0 else R        # M, B on the master; R M, R B on the slave
    if sign > 0:                      # (26): + f_m - f_h inside the bracket
        rest = c * IMP_B * xd + f_fict - f_ext
    else:                             # (27): - f_s + f_e inside the bracket
        rest = c * IMP_B * xd - f_fict + f_ext
    # M qdd + h = [M qdd + h - J^T (c m (J qdd + jd) + rest)] + s J^T f_ext
    #   =>  c m J^T J qdd = -J^T (c m jd + rest) + s J^T f_ext
    qdd = np.linalg.solve(c * IMP_M * J.T @ J, -J.T @ (c * IMP_M * jd + rest) + sign * J.T @ f_ext)
    h = arm.inverse_dynamics(q, qd, np.zeros(2))
    return arm.mass_matrix(q) @ qdd + h - J.T @ (c * IMP_M * (J @ qdd + jd) + rest)


@pytest.mark.parametrize("sign", [+1.0, -1.0], ids=["master-26", "slave-27"])
def test_d1_the_printed_local_law_imposes_the_external_force_twice(sign):
    """D1. Objective (13)/(14): m xdd + b xd = f_h - f_m (master), R m xdd + R b xd = f_s - f_e
    (slave). With theta_hat = theta the package's law leaves a residual of rounding size;
    the printed (26)/(27) leaves exactly +f_h (master) / -f_e (slave): the external force
    enters twice."""
    rng = np.random.default_rng(1)
    R = 2.0
    arm = TwoLinkArm(0.2, 0.2, 0.2, 0.2)
    lp, ls = make_local(make_two_link(0.2, 0.2), X0, sign, arm.parameters(), 1.0, adapt=False)
    c = 1.0 if sign > 0 else R
    worst_impl, worst_printed = 0.0, 0.0
    for _ in range(50):
        q = arm.inverse_kinematics(X0 + rng.uniform(-0.05, 0.05, 2))
        qd = rng.normal(0, 1, 2)
        f_ext = rng.normal(0, 1, 2)     # f_h (master) or f_e (slave)
        f_fict = rng.normal(0, 1, 2)    # f_m (master) or f_s (slave)
        chi = np.zeros(4)
        end_effector_state(lp, ls, q, qd, chi)
        xd = chi[2:4]
        # the acceleration (13)/(14) demands, and the force side of the objective
        wanted = f_ext - f_fict if sign > 0 else f_fict - f_ext
        xdd_d = (wanted - c * IMP_B * xd) / (c * IMP_M)
        if reverted("D1"):
            tau = printed_local_torque(arm, sign, q, qd, f_fict, f_ext, R)
        else:
            tau = np.zeros(2)
            local_torque(lp, ls, q, qd, xdd_d, f_ext, tau)
        tau_printed = printed_local_torque(arm, sign, q, qd, f_fict, f_ext, R)

        def residual(torque):
            J = arm.jacobian(q)
            qdd = arm.forward_dynamics(q, qd, torque + sign * J.T @ f_ext)
            xdd = J @ qdd + arm.jacobian_dot_qd(q, qd)
            return c * IMP_M * xdd + c * IMP_B * xd - wanted

        r_impl = residual(tau)
        r_printed = residual(tau_printed)
        worst_impl = max(worst_impl, float(np.max(np.abs(r_impl))))
        # the derivation: the printed law's impedance is off by exactly +f_h / -f_e
        np.testing.assert_allclose(r_printed, sign * f_ext, atol=1e-9)
        worst_printed = max(worst_printed, float(np.max(np.abs(r_printed))) / np.max(np.abs(f_ext)))
    assert worst_impl < 1e-9, f"implemented local law misses (13)/(14) by {worst_impl:.3g} N"
    assert worst_printed == pytest.approx(1.0, abs=1e-8)


# ------------------------------------------------------------------------------------- D3

def _update_printed(est, Y, Jtz, P_prev):
    """(30)/(31) with (32)/(33): theta -= P_new Y^T J^T z, P_new from ``P_prev``."""
    S = np.eye(Y.shape[0]) + Y @ P_prev @ Y.T
    P_new = P_prev - P_prev @ Y.T @ np.linalg.solve(S, Y @ P_prev)
    est.theta[:] = est.theta - P_new @ Y.T @ Jtz
    est.P[:] = P_new
    return P_new


def run_local_estimators(sign, printed, d1=0, samples=80, seed=3, drive="Jz"):
    """One arm under the package's local law (D2), its estimator updated each sample on the
    data of the previous one: the package's RLS on eps = tau + s J^T f - Y theta_hat, or
    the printed (30)-(33) on J^T z (``drive="eps"``: on -eps, to isolate the index), with
    the slave's covariance taken d1 samples back (33).

    Returns per sample V = theta_err^T P^-1 theta_err before and after the update, the
    bound -eps^T (I + Y P Y^T)^-1 eps of Theorem 1, eps and -J^T z, and the regressors.
    """
    rng = np.random.default_rng(seed)
    arm = TwoLinkArm(0.2, 0.2, 0.2, 0.2)
    theta = arm.parameters()
    lp, ls = make_local(make_two_link(0.2, 0.2), X0, sign, 0.5 * theta, 1000.0, adapt=True)
    est = ls.est
    P_hist = [est.P.copy()]  # P_0, P_1, ... (the covariance after each update)
    out = {"dV": [], "bound": [], "eps": [], "mJz": [], "Y": [], "V": []}
    for k in range(samples):
        q = arm.inverse_kinematics(X0 + rng.uniform(-0.05, 0.05, 2))
        qd = rng.normal(0, 1, 2)
        xdd_d = rng.normal(0, 5, 2)
        f = rng.normal(0, 1, 2)
        chi = np.zeros(4)
        end_effector_state(lp, ls, q, qd, chi)
        tau = np.zeros(2)
        local_torque(lp, ls, q, qd, xdd_d, f, tau)
        J = arm.jacobian(q)
        qdd = arm.forward_dynamics(q, qd, tau + sign * J.T @ f)   # the accelerometer
        Y = arm.regressor(q, qd, qdd)
        eps = tau + sign * J.T @ f - Y @ est.theta                 # = Y theta_tilde
        Mhat = np.zeros((2, 2))
        mass_matrix(est.theta, q, Mhat)
        z = IMP_M * (J @ qdd + arm.jacobian_dot_qd(q, qd) - xdd_d)  # z of (30): m (xdd - xdd_d)
        Jtz = J.T @ z
        err = theta - est.theta
        V0 = float(err @ np.linalg.solve(est.P, err))
        bound = -float(eps @ np.linalg.solve(np.eye(2) + Y @ est.P @ Y.T, eps))
        if printed:
            back = P_hist[max(len(P_hist) - 1 - d1, 0)]            # P_{k-d1} in (33)
            P_hist.append(_update_printed(est, Y, Jtz if drive == "Jz" else -eps, back).copy())
        else:
            local_adapt(lp, ls, qd, qdd)                           # the package's (30)-(33)
            P_hist.append(est.P.copy())
        err = theta - est.theta
        V1 = float(err @ np.linalg.solve(est.P, err))
        out["dV"].append(V1 - V0)
        out["V"].append(V0)
        out["bound"].append(bound)
        out["eps"].append(eps)
        out["mJz"].append(-Jtz)
        out["Y"].append(Y)
        # identity of D3: -J^T z = m J^T J Mhat^-1 eps (J^T z = J^T M J (qdd - qdd_d))
        np.testing.assert_allclose(-Jtz, IMP_M * J.T @ J @ np.linalg.solve(Mhat, eps),
                                   rtol=1e-7, atol=1e-12)
    out["P"] = est.P.copy()
    out["theta_err"] = float(np.linalg.norm(theta - est.theta) / np.linalg.norm(theta))
    return {k: (np.array(v) if isinstance(v, list) else v) for k, v in out.items()}


@pytest.mark.parametrize("sign", [+1.0, -1.0], ids=["master", "slave"])
def test_d3_only_the_prediction_error_makes_theorem_1_hold(sign):
    """D3. Same states, demands and forces for both estimators. The package's update
    satisfies V_k+1 - V_k = -eps^T (I + Y P Y^T)^-1 eps at every sample (Theorem 1 as
    re-derived); the printed one, driven by -J^T z = m J^T J Mhat^-1 eps (half of |eps|,
    median, and up to opposite to it), does not: V grows at nearly every sample and the
    estimate ends far off (81 % of |theta| against 3e-5)."""
    seed = 3 if sign > 0 else 4
    impl = run_local_estimators(sign, printed=reverted("D3"), seed=seed)
    printed = run_local_estimators(sign, printed=True, seed=seed)
    scale = np.maximum(impl["V"], 1e-300)
    assert np.max(np.abs(impl["dV"] - impl["bound"]) / scale) < 1e-6, \
        f"V_k+1 - V_k departs from -eps^T(I+YPY^T)^-1 eps by {np.max(np.abs(impl['dV'] - impl['bound']) / scale):.3g} of V"
    assert np.all(impl["dV"] <= 1e-9 * scale)
    # the printed driving signal is not eps: it is smaller and turned
    ratio = np.linalg.norm(printed["mJz"], axis=1) / np.linalg.norm(printed["eps"], axis=1)
    assert np.median(ratio) < 0.6
    grows = printed["dV"] > 1e-6 * printed["V"]
    assert grows.mean() > 0.5, f"printed (30): V grew at {grows.mean():.0%} of the samples"
    assert impl["theta_err"] < 1e-3 and printed["theta_err"] > 0.3


def test_d3_the_delayed_slave_covariance_runs_interleaved_estimators():
    """D3, (33). With P_s,k+1 built from P_s,k-d1 the covariance the slave ends with holds
    only the samples of one residue class mod d1 + 1 (P^-1 = P_0^-1 + sum over that class
    of Y^T Y, 14 % of the information here against 1/5), the package's holds them all
    (Property 2 over the whole run); and the estimate ends 45 % off against 3e-5."""
    d1 = 4
    n = 80
    impl = run_local_estimators(-1.0, printed=reverted("D3"), d1=d1, samples=n, drive="eps")
    printed = run_local_estimators(-1.0, printed=True, d1=d1, samples=n, drive="eps")
    info_all = np.eye(5) / 1000.0 + sum(Y.T @ Y for Y in impl["Y"])
    np.testing.assert_allclose(np.linalg.inv(impl["P"]), info_all, rtol=1e-6,
                               atol=1e-6 * np.max(np.abs(info_all)))
    chain = [printed["Y"][j] for j in range(n - 1, -1, -(d1 + 1))]
    info_chain = np.eye(5) / 1000.0 + sum(Y.T @ Y for Y in chain)
    np.testing.assert_allclose(np.linalg.inv(printed["P"]), info_chain, rtol=1e-6,
                               atol=1e-6 * np.max(np.abs(info_chain)))
    assert len(chain) == n // (d1 + 1)
    # on comparable data it holds about 1/(d1 + 1) of the information
    share = np.trace(info_chain) / np.trace(np.eye(5) / 1000.0 + sum(Y.T @ Y for Y in printed["Y"]))
    assert 0.5 / (d1 + 1) < share < 1.5 / (d1 + 1), share
    # and (31) mixing the d1 + 1 chains does not converge where one estimator does
    assert impl["theta_err"] < 1e-3 and printed["theta_err"] > 0.1, (impl["theta_err"],
                                                                     printed["theta_err"])


# ------------------------------------------------------------ the linear loop (D5, D10, D13)

def printed_46_d4_corrected(design, chi_m, chi_pred, f_h, theta_e):
    """(46) with the feed-through of D4 derived, the environment term as printed: + R Theta_e chi."""
    tgi, tphi, R = design.Theta_gamma_inv, design.Theta_phi, design.R
    return ((np.eye(2) - tgi * R) @ f_h + tgi @ tphi @ chi_m
            - (tgi @ tphi - R * theta_e) @ chi_pred)


def package_law(design, chi_m, chi_pred, f_h, fe_pred):
    out = np.zeros(2)
    master_force(design, chi_m, chi_pred, f_h, f_h, fe_pred, out, np.zeros(2))
    return out


def printed_estimator_step(hist_theta, hist_P, k, d2, chi, f):
    """(36) (sign of D9) and (37) as printed: Theta_e,k from Theta_e,k-d2 and P_e,k-d2."""
    th, P = hist_theta[k - d2], hist_P[k - d2]
    P_new = P - np.outer(P @ chi, chi @ P) / (1.0 + chi @ P @ chi)
    return th + np.outer(f - th @ chi, P_new @ chi), P_new


def run_linear(design, d1, d2, theta_e, f_h, law="package", estimator=None, predictor="window"):
    """Exact sampled models (15)-(16), slave PD (17), linear environment f_e = Theta_e chi_s.

    estimator None: the master knows Theta_e. "package": the package's RLS (36)-(37) on
    each packet as it arrives (D13); "printed": (36)-(37) recursing k + d2 from k.
    predictor "window": the package's window, one map per sample built from the estimate
    held then (D10); "newest": all d maps rebuilt from the newest estimate.
    """
    n = f_h.shape[0]
    d = d1 + d2
    Phi, Gamma_Rinv = design.Phi, design.Gamma_Rinv
    Bin = Gamma_Rinv @ design.Theta_s
    known = estimator is None
    th = np.array(theta_e) if known else np.zeros((2, 4))
    est = make_rls(np.zeros(8), 1000.0)
    window = make_window(d)
    window_fill(window, np.ascontiguousarray(slave_model_matrix(design, th)), np.zeros(4))
    maps_A = [slave_model_matrix(design, th)] * d  # the maps of the samples before k = 0
    maps_b = [np.zeros(4)] * d
    hist_theta = {j: th.copy() for j in range(-d2, 0)}
    hist_P = {j: 1000.0 * np.eye(4) for j in range(-d2, 0)}
    chi_m, chi_s = np.zeros(4), np.zeros(4)
    r = {k: np.zeros((n, w)) for k, w in (("chi_m", 4), ("chi_s", 4), ("f_s", 2), ("f_e", 2),
                                          ("pred", 4), ("pred_45", 4), ("pred_newest", 4))}
    r["theta"] = np.zeros((n, 2, 4))
    r["theta_ls"] = np.zeros((n, 2, 4))
    pred = np.zeros(4)
    for k in range(n):
        r["chi_m"][k], r["chi_s"][k] = chi_m, chi_s
        slave_pd_force(design, r["chi_m"][k - d1] if k >= d1 else np.zeros(4), chi_s, r["f_s"][k])
        r["f_e"][k] = theta_e @ chi_s
        rx_chi = r["chi_s"][k - d2] if k >= d2 else np.zeros(4)
        if not known:                                          # (36)-(37) on the packet
            if k >= d2:
                rx_f = r["f_e"][k - d2]
                if estimator == "printed":
                    th, hist_P[k] = printed_estimator_step(hist_theta, hist_P, k, d2, rx_chi, rx_f)
                else:
                    rls_update(est, np.kron(np.eye(2), rx_chi[None, :]), rx_f)
                    th = est.theta.reshape(2, 4).copy()
                    hist_P[k] = est.P[:4, :4].copy()  # its P_e (the block of kron(I, P_e))
            else:
                hist_P[k] = 1000.0 * np.eye(4)
            hist_theta[k] = th.copy()
            # the regularised least-squares fit of every packet received so far
            X = r["chi_s"][: max(k - d2 + 1, 0)]
            F = r["f_e"][: max(k - d2 + 1, 0)]
            r["theta_ls"][k] = np.linalg.solve(np.eye(4) / 1000.0 + X.T @ X, X.T @ F).T
        r["theta"][k] = th
        # (45) with the index explicit: maps i = k-d .. k-1, each with the estimate of sample i
        x = rx_chi.copy()
        for A, b in zip(maps_A[-d:], maps_b[-d:]):
            x = A @ x + b
        r["pred_45"][k] = x
        # the same d maps, all from the newest estimate (the index left implicit)
        A_new = slave_model_matrix(design, th)
        x = rx_chi.copy()
        for b in maps_b[-d:]:
            x = A_new @ x + b
        r["pred_newest"][k] = x
        if predictor == "newest":
            pred = r["pred_newest"][k].copy()
        else:
            window_apply(window, rx_chi, pred)
        r["pred"][k] = pred
        fe_pred = th @ pred                                     # (34)
        if law == "package":
            f_m = package_law(design, chi_m, pred, f_h[k], fe_pred)
        else:
            f_m = printed_46_d4_corrected(design, chi_m, pred, f_h[k], th)
        A_k = np.ascontiguousarray(slave_model_matrix(design, th))  # (43) with the estimate now
        window_slide(window, A_k, Bin @ chi_m)
        maps_A.append(A_k)
        maps_b.append(Bin @ chi_m)
        chi_m = Phi @ chi_m + design.Gamma @ (f_h[k] - f_m)       # (15)
        chi_s = Phi @ chi_s + Gamma_Rinv @ (r["f_s"][k] - r["f_e"][k])  # (16)
    return r


def objective_residual(r, f_h, d1, R):
    """f_s,k+1 - R f_h,k-d1 for k >= d1 (rows k = d1 .. n-2)."""
    n = f_h.shape[0]
    return r["f_s"][d1 + 1:] - R * f_h[: n - d1 - 1]


DT, D1, D2 = 0.01, 4, 7
THETA_E = np.array([[30.0, 2.0, 1.0, 0.0], [0.0, 10.0, 0.0, 0.5]])


def hand_force(n=600):
    t = np.arange(n) * DT
    return np.column_stack([0.8 * (1 - np.exp(-t / 0.7)) + 0.2 * np.sin(3 * t),
                            0.3 * np.sin(1.3 * t)])


def test_d5_the_printed_environment_term_misses_by_theta_gamma_times_r_minus_inverse_r():
    """D5, isolated from D4. Known linear environment, R = 2, exact prediction. The package's
    law meets f_s,k+1 = R f_h,k-d1 to rounding error; (46) with the D4 feed-through derived
    but + R Theta_e chi_hat_s misses it, sample by sample, by exactly
    Theta_gamma (R^-1 - R) f_e,k = -1.5 Theta_gamma f_e,k (from (20)); with R = 1 the two agree."""
    f_h = hand_force()
    design = make_design(IMP_M, IMP_B, DT, 20.0, 2.0, R=2.0)
    r = run_linear(design, D1, D2, THETA_E, f_h, law="printed" if reverted("D5") else "package")
    p = run_linear(design, D1, D2, THETA_E, f_h, law="printed")
    scale = np.max(np.abs(2.0 * f_h))
    miss = np.max(np.abs(objective_residual(r, f_h, D1, 2.0))) / scale
    assert miss < 1e-9, f"implemented master law misses f_s,k+1 = R f_h,k-d1 by {miss:.3g} of max|R f_h|"
    theta_gamma = 1.0 / design.Theta_gamma_inv[0, 0]
    predicted = theta_gamma * (1 / 2.0 - 2.0) * p["f_e"][D1:-1]
    np.testing.assert_allclose(objective_residual(p, f_h, D1, 2.0), predicted, rtol=0,
                               atol=1e-9 * scale)
    assert np.max(np.abs(predicted)) > 0.1 * scale   # and that is not small here
    # with R = 1 the printed environment term is the derived one
    d1 = make_design(IMP_M, IMP_B, DT, 20.0, 2.0, R=1.0)
    p1 = run_linear(d1, D1, D2, THETA_E, f_h, law="printed")
    assert np.max(np.abs(objective_residual(p1, f_h, D1, 1.0))) < 1e-9 * np.max(np.abs(f_h))


def test_d10_the_prediction_follows_the_estimate_sample_by_sample_in_the_transient():
    """D10. The estimator runs on the delayed packets (Theta_e,0 = 0), so the estimate moves
    in every map of the window during the transient. The package's window equals (45)
    with the index explicit (map i built with the estimate held at sample i) at every
    sample (to 1e-12 m); the newest estimate in all d maps differs from it by up to 0.5 mm
    in the first 1.5 s and by 3e-6 m over the last 1.5 s, where the estimate has settled
    and where the earlier test looked."""
    f_h = hand_force()
    design = make_design(IMP_M, IMP_B, DT, 20.0, 2.0, R=2.0)
    r = run_linear(design, D1, D2, THETA_E, f_h, estimator="package",
                   predictor="newest" if reverted("D10") else "window")
    gap = np.abs(r["pred"] - r["pred_45"])[:, 0:2].max(axis=1)
    transient = slice(D2, 150)
    assert gap[transient].max() < 1e-12, \
        f"prediction departs from (45), map i with the estimate of sample i, by {gap[transient].max():.3g} m"
    newest = np.abs(r["pred_newest"] - r["pred_45"])[:, 0:2].max(axis=1)
    assert newest[transient].max() > 4e-4             # the index matters in the transient
    assert newest[-150:].max() < 1e-2 * newest[transient].max()  # ... and hardly at the end


def test_d13_one_environment_estimator_on_every_packet():
    """D13. Exact data from the linear loop, d2 = 7. The package's estimator at master sample
    k is the regularised least-squares fit of every packet received (slave samples up to
    k - d2), at every sample; (36)-(37) as printed, Theta_e,k+d2 from Theta_e,k, is d2
    interleaved estimators, each the fit of one packet in d2, left about d2 times further
    from Theta_e."""
    f_h = hand_force()
    design = make_design(IMP_M, IMP_B, DT, 20.0, 2.0, R=2.0)
    r = run_linear(design, D1, D2, THETA_E, f_h, estimator="printed" if reverted("D13") else "package")
    p = run_linear(design, D1, D2, THETA_E, f_h, estimator="printed")
    n = f_h.shape[0]
    rows = slice(D2, n)
    scale = np.abs(r["theta_ls"][rows]).max()
    gap = np.abs(r["theta"][rows] - r["theta_ls"][rows]).max()
    assert gap < 1e-6 * scale, f"estimate departs from the fit of all packets by {gap:.3g}"
    # the printed estimate at sample k is the fit of the packets k - d2, k - 2 d2, ... only
    for k in (D2 + 5, 60, 200, n - 1):
        X = p["chi_s"][list(range(k - D2, -1, -D2))]
        F = p["f_e"][list(range(k - D2, -1, -D2))]
        np.testing.assert_allclose(p["theta"][k], np.linalg.solve(np.eye(4) / 1000.0 + X.T @ X,
                                                                  X.T @ F).T, rtol=1e-6,
                                   atol=1e-6 * scale)
    # each printed chain holds 1/d2 of the information, so once the data dominate the prior
    # its remaining error (the prior's pull, P_e,0^-1 against sum chi chi^T) is about d2 times
    # the package's: 7.6e-3 against 1.1e-3 of |Theta_e| at the last sample (ratio 6.7)
    err_impl = np.linalg.norm(r["theta"][-1] - THETA_E) / np.linalg.norm(THETA_E)
    err_printed = np.linalg.norm(p["theta"][-1] - THETA_E) / np.linalg.norm(THETA_E)
    assert 0.5 * D2 < err_printed / err_impl < 1.5 * D2, (err_printed, err_impl)


# ------------------------------------------------------------------------------------ D12

def pd_setup(**gains):
    over = {f"controller.{k}": v for k, v in gains.items()}
    return build_loop(load_scenario("paper-fig4", controller="pd-damping", overrides=over)).setup


def test_d12_the_warning_fires_exactly_when_the_delay_condition_fails():
    """D12. 4 B_m B_s <= (T_m^2 + T_s^2) K_m K_s warns, > does not, at the boundary to the
    last bit (K = 10 N/m, 0.8 s each way: the boundary is B_m B_s = 32)."""
    km = ks = 10.0
    bm = 4.0
    setup = pd_setup()
    tm = setup.max_forward_steps * setup.dt
    ts = setup.max_backward_steps * setup.dt
    assert setup.max_forward_steps == setup.max_backward_steps == 800
    rhs = (tm * tm + ts * ts) * km * ks
    b_edge = rhs / (4.0 * bm)
    assert 4.0 * bm * b_edge == rhs   # the equality itself is among the cases (it must warn)
    for bs in (np.nextafter(b_edge, 0), b_edge, np.nextafter(b_edge, 1e9), 6.0, 8.0, 9.0, 2.0):
        warned = bool(pd_damping_check(pd_setup(master_stiffness=km, slave_stiffness=ks,
                                                master_damping=bm, slave_damping=bs)))
        assert warned == (not 4.0 * bm * bs > rhs), (bs, 4.0 * bm * bs, rhs)
    with pytest.warns(RuntimeWarning, match="delay condition"):
        teledelay.simulate("paper-fig4", controller="pd-damping",
                           overrides={"controller.master_damping": bm,
                                      "controller.slave_damping": 7.9,
                                      "simulation.duration": 0.05})


def pd_run(k, b):
    over = {"simulation.duration": 25.0, "controller.master_stiffness": k,
            "controller.slave_stiffness": k, "controller.master_damping": b,
            "controller.slave_damping": b}
    if reverted("D12"):
        over["controller.space"] = "joint"      # the law as printed, same numbers
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = teledelay.simulate("paper-fig4", controller="pd-damping", overrides=over)
    t, xs = res.trace["t"], res.trace["xs"]
    swing = [float(np.ptp(xs[(t >= a) & (t < a + 5.0)])) if np.any((t >= a) & (t < a + 5.0))
             else np.nan for a in (5.0, 20.0)]
    return res, swing


@pytest.mark.parametrize("k, b, meets", [(10.0, 6.0, True), (40.0, 2.0, False), (10.0, 1.0, False)])
def test_d12_on_the_loop_gains_meeting_the_condition_settle_and_violating_ones_oscillate(k, b, meets):
    """D12, paper-fig4 (0.8 s each way), task-space P+d. Meeting gains (144 > 128): the
    slave's swing over the last 5 s of 25 s is below 0.1 mm and a tiny fraction of the one
    over 5-10 s. Violating gains chosen to show it (the condition is sufficient only:
    K = 10, B = 2 violates it and still settles): a swing of several cm that does not
    decay."""
    assert (4 * b * b > 1.28 * k * k) == meets
    res, (early, late) = pd_run(k, b)
    assert res.metrics["stable"] and res.trace["t"][-1] > 24.9, "the run was stopped"
    if meets:
        assert late < 1e-4 and late < 1e-2 * early, (early, late)
    else:
        assert late > 0.03 and late > 0.5 * early, (early, late)


# ------------------------------------------------------------------------------------ D14

def printed_4(env, x, xd):
    """(4) as printed: f_e = K_e x_s + B_e xd_s, linear in the slave state, everywhere."""
    return env.ke * x + env.be * xd


def environment_force(env, x, xd):
    return printed_4(env, x, xd) if reverted("D14") else wall_force(env, x, xd)


def test_d14_the_wall_is_one_sided_where_4_is_linear():
    """D14. The objective of section 6: the slave follows the master in free motion up to the
    obstacle at 0.14 m, which pushes back and never pulls. The package's wall: zero force
    for x_s <= 0.14 m and whenever k_e p + b_e xd < 0, k_e p + b_e xd otherwise. (4) as
    printed pushes 30 N/m x_s from the start pose (4.2 N at the wall's position in free
    motion) and pulls when the slave moves back."""
    env = make_environment("wall", 0.14, 30.0, 1.0)
    rng = np.random.default_rng(14)
    xs = rng.uniform(-0.1, 0.3, 400)
    xds = rng.normal(0, 0.5, 400)
    f = np.array([environment_force(env, x, xd) for x, xd in zip(xs, xds)])
    free = xs <= 0.14
    assert np.all(f[free] == 0.0), f"force in free space up to {np.abs(f[free]).max():.3g} N"
    assert np.all(f >= 0.0), f"the wall pulls with {-f.min():.3g} N"
    push = 30.0 * (xs - 0.14) + xds
    on = (~free) & (push > 0)
    np.testing.assert_allclose(f[on], push[on], rtol=1e-12)
    # (4) on the same states: free-motion force up to k_e x_s at the obstacle
    f4 = printed_4(env, xs, xds)
    assert np.max(np.abs(f4[free] - f[free])) > 4.0
    # the loop: the slave moves freely up to the wall (f_e = 0 while x_s < 0.14 m)
    res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 4.0})
    tr = res.trace
    before = tr["xs"] < 0.14
    assert before.sum() > 1000 and tr["xs"][before].max() > 0.13
    fe_loop = tr["fex"] if not reverted("D14") else printed_4(env, tr["xs"], np.gradient(tr["xs"], tr["t"]))
    assert np.all(fe_loop[before] == 0.0) and fe_loop.min() >= 0.0
