"""The known-parameter design of section 3 (``fixed``): laws (9), (10), (17), (25).

The same three controllers as ``adaptive`` but nothing adapts: the local controllers
use the robot model they are given (the true parameters scaled by
``uncertainty.mass_scale``; set it to 1 for the ideal case of section 3), and the
master predicts the slave with the *known* contact law of the environment (section 3
assumes the contact forces known) instead of an estimate. The known wall is
unilateral, so the slave model is no longer affine and the prediction (23)-(24) is
rolled out directly over the ``d = d1 + d2`` samples of the round trip each sample:
its cost grows with the delay (a long run is announced with its estimated time before
it starts, see :func:`cost_per_sample`).

Run it beside ``adaptive`` to see what adaptation adds under model error.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..models.environment import along_normal, contact_force, normal_axis, wall_force
from ..signals import SignalLayout
from .adaptive import (BACKWARD, FORWARD, SHARED_KEYS, build_slave_half, design_for,
                       filter_coefficient, local_for, master_command, predicted_signals)
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import end_effector_state, xd_index

__all__ = ["SPEC", "cost_per_sample"]

KEYS = SHARED_KEYS

KnownModelMasterParams = namedtuple("KnownModelMasterParams", ["local", "design", "environment",
                                                               "filter_alpha", "rx", "tx",
                                                               "log", "wall_axis",
                                                               "wall_sign"])
KnownModelMasterState = namedtuple("KnownModelMasterState",
                                   ["local", "chi_m", "history", "chi_pred", "fe_hat",
                                    "fh_target", "xdd", "v"])


def master_signals(l):
    """The predicted contact force and slave position, as the adaptive master logs them."""
    return SignalLayout(predicted_signals(l))


@kernel
def _predict_known(p, s, k, chi_s_received):
    """Roll the slave model (22) with the known contact law over ``d`` samples, (23)-(24).

    ``s.history[i % d]`` holds ``chi_m,i``; the step from slave sample ``i + d1`` uses
    ``chi_m,i`` for ``i = k-d ... k-1``. The design is decoupled between the axes (scalar
    impedance and gains, checked when the half is built), so each step is the two-state
    recurrence of each axis, (16) with (17)::

        f = K_s (x_m - x) + B_s (xd_m - xd) - f_e(x, xd)
        x  <- x + Phi_12 xd + (Gamma R^-1)_1 f
        xd <- Phi_22 xd + (Gamma R^-1)_2 f

    the axes coupled only by the wall's force ``f_e = f(n . x, n . xd) n`` along its
    normal ``n``. When ``n`` is a task axis (the paper's x wall, a table's -z) the other
    axes never see the wall and each axis is rolled in turn, in registers
    (:func:`_roll_axis`); another normal rolls the axes together (:func:`_roll_coupled`).
    The prediction is written to ``s.chi_pred``.
    """
    if p.wall_axis >= 0:
        L = p.design.Gamma_Rinv.shape[1]
        for a in range(L):
            _roll_axis(p, s, k, chi_s_received, a)
    else:
        _roll_coupled(p, s, k, chi_s_received)


@kernel
def _roll_axis(p, s, k, chi_s_received, a):
    """One axis of :func:`_predict_known`, the wall on it if it is the wall's normal
    (``p.wall_axis``, with the normal's sign ``p.wall_sign``)."""
    dsn = p.design
    hist = s.history
    d = hist.shape[0]
    L = dsn.Gamma_Rinv.shape[1]
    v = xd_index(L, a)  # the chi coordinate of xd_a
    pos = chi_s_received[a]
    vel = chi_s_received[v]
    p12 = dsn.Phi[a, v]
    p22 = dsn.Phi[v, v]
    g1 = dsn.Gamma_Rinv[a, a]
    g2 = dsn.Gamma_Rinv[v, a]
    ks = dsn.Theta_s[a, a]
    bs = dsn.Theta_s[a, v]
    walled = a == p.wall_axis
    for i in range(k - d, k):
        row = i % d
        fe = 0.0
        if walled:  # f_e = f(n . x, n . xd) n, n = +-e_a
            if p.wall_sign > 0.0:
                fe = wall_force(p.environment, pos, vel)
            else:
                fe = -wall_force(p.environment, -pos, -vel)
        f = ks * (hist[row, a] - pos) + bs * (hist[row, v] - vel) - fe      # (17), (16)
        pos, vel = pos + p12 * vel + g1 * f, p22 * vel + g2 * f
    s.chi_pred[a] = pos
    s.chi_pred[v] = vel


@kernel
def _roll_coupled(p, s, k, chi_s_received):
    """:func:`_predict_known` for a normal that is not a task axis: all axes each step."""
    dsn = p.design
    env = p.environment
    hist = s.history
    d = hist.shape[0]
    L = dsn.Gamma_Rinv.shape[1]
    x = s.chi_pred
    for j in range(2 * L):
        x[j] = chi_s_received[j]
    for i in range(k - d, k):
        row = i % d
        fe = wall_force(env, along_normal(env, x, 0), along_normal(env, x, xd_index(L, 0)))
        for a in range(L):
            v = xd_index(L, a)
            pos, vel = x[a], x[v]
            f = (dsn.Theta_s[a, a] * (hist[row, a] - pos) + dsn.Theta_s[a, v] * (hist[row, v] - vel)
                 - fe * env.normal[a])                                         # (17), (16)
            x[a] = pos + dsn.Phi[a, v] * vel + dsn.Gamma_Rinv[a, a] * f
            x[v] = dsn.Phi[v, v] * vel + dsn.Gamma_Rinv[v, a] * f


@kernel
def known_model_master_step(p, s, io):
    k, meas, rx, tau, force, tx, log = io.k, io.meas, io.rx, io.tau, io.force, io.tx, io.log
    q, qd, f_h = meas.q, meas.qd, meas.force
    L = f_h.shape[0]
    N = 2 * L
    end_effector_state(p.local, s.local, q, qd, s.chi_m)
    _predict_known(p, s, k, rx[p.rx.chi_s:p.rx.chi_s + N])        # (24)
    v = xd_index(L, 0)
    contact_force(p.environment, s.chi_pred[:L], s.chi_pred[v:], s.fe_hat)  # along the normal
    master_command(p, s, q, qd, f_h, tau, force, log)            # (25), (13), (9)
    d = s.history.shape[0]
    for j in range(N):
        s.history[k % d, j] = s.chi_m[j]
    put(tx, p.tx.chi_m, s.chi_m)


register_half(KnownModelMasterState, known_model_master_step)


def _check_axis_decoupled(design):
    l = design.Gamma.shape[1]
    mask = np.kron(np.ones((2, 2)), np.eye(l)) > 0
    for name in ("Phi", "Gamma_Rinv", "Theta_s"):
        m = getattr(design, name)
        rows = mask if m.shape == (2 * l, 2 * l) else (mask[:, :l] if m.shape == (2 * l, l)
                                                       else mask[:l])
        if np.any(m[~rows] != 0.0):
            raise ValueError(f"the fixed master's predictor needs an axis-decoupled {name}")


def build(setup):
    g = setup.gains
    l = setup.l
    design = design_for(setup)
    arm = setup.master
    lp, ls = local_for(setup, arm, +1.0, adapt=False)
    d = setup.forward_delay_steps + setup.backward_delay_steps
    _check_axis_decoupled(design)
    params = KnownModelMasterParams(lp, design, setup.environment,
                                    filter_coefficient(g["force_filter"], setup.dt),
                                    BACKWARD(l).offsets("BackwardOffsets"),
                                    FORWARD(l).offsets("ForwardOffsets"),
                                    master_signals(l).offsets("KnownModelMasterLog"),
                                    # the per-axis rollout's axis, or -1: the coupled one
                                    *(normal_axis(setup.environment.normal) or (-1, 0.0)))
    z = np.zeros
    state = KnownModelMasterState(ls, z(2 * l), z((d, 2 * l)), z(2 * l), z(l), z(l), z(l), z(l))
    master = ControllerHalf("master", params, state, sends=FORWARD(l), receives=BACKWARD(l),
                            n=arm.n, l=l, signals=master_signals(l), local=ls)
    return master, build_slave_half(setup, adapt=False)


def cost_per_sample(d):
    """Wall time of one sample of the whole loop with this master, s: 8 us plus 13 ns per
    map of the direct rollout (``d`` maps a sample), fitted to ``benchmarks/bench.py``'s
    fixed section on the project's 2-core machine (18.0, 58.3 and 137.3 us measured at
    d = 800, 4000 and 10000, paper-fig3; the earlier 5 us + 6 ns was 2x optimistic
    there). A loaded machine is slower: the announced time is a floor, not a promise."""
    return 8e-6 + 13e-9 * d


SPEC = ControllerSpec(
    name="fixed",
    cost_per_sample=cost_per_sample,
    description="section 3 of the paper: the same structure with fixed robot models and "
                "the known contact law, no adaptation",
    keys=KEYS,
    build=build,
    reference="Abidi, Yildiz & Korpe (2016), section 3, eqs. (9), (10), (17), (25)",
)
