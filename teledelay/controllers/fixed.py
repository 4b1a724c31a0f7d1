"""The known-parameter design of section 3 (``fixed``): laws (9), (10), (17), (25).

The same three controllers as ``adaptive`` but nothing adapts: the local controllers
use the robot model they are given (the true parameters scaled by
``uncertainty.mass_scale``; set it to 1 for the ideal case of section 3), and the
master predicts the slave with the *known* contact law of the environment (section 3
assumes the contact forces known) instead of an estimate. The known wall is
unilateral, so the slave model is no longer affine and the prediction (23)-(24) is
rolled out directly over the ``d = d1 + d2`` samples of the round trip each sample
(cost grows with the delay, which is fine for a reference design).

Run it beside ``adaptive`` to see what adaptation adds under model error.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..models.environment import contact_force
from .adaptive import (SHARED_KEYS, build_slave_half, design_for, filter_coefficient,
                       master_command)
from .base import ControllerHalf, ControllerSpec, register_half
from .local import end_effector_state, make_local

__all__ = ["SPEC"]

KEYS = SHARED_KEYS

KnownModelMasterParams = namedtuple("KnownModelMasterParams", ["local", "design", "environment",
                                                     "filter_alpha"])
KnownModelMasterState = namedtuple("KnownModelMasterState",
                         ["local", "chi_m", "history", "chi_pred", "fe_hat", "fh_target",
                          "xdd", "f_s", "f_e", "nxt"])

MASTER_SIGNALS = ("fe_hat_x", "fe_hat_y", "xs_pred", "ys_pred")


@kernel
def _predict_known(p, s, k, chi_s_received):
    """Roll the slave model (22) with the known contact law over ``d`` samples, (23)-(24).

    ``s.history[i % d]`` holds ``chi_m,i``; the step from slave sample ``i + d1`` uses
    ``chi_m,i`` for ``i = k-d ... k-1``.
    """
    dsn = p.design
    hist = s.history
    d = hist.shape[0]
    x = s.chi_pred
    for j in range(4):
        x[j] = chi_s_received[j]
    for i in range(k - d, k):
        chi_m = hist[i % d]
        for c in range(2):
            acc = 0.0
            for j in range(4):
                acc += dsn.Theta_s[c, j] * (chi_m[j] - x[j])
            s.f_s[c] = acc                                         # (17)
        contact_force(p.environment, x[0:2], x[2:4], s.f_e)        # known f_e(chi_s)
        for r in range(4):
            acc = 0.0
            for j in range(4):
                acc += dsn.Phi[r, j] * x[j]
            for c in range(2):
                acc += dsn.Gamma_Rinv[r, c] * (s.f_s[c] - s.f_e[c])
            s.nxt[r] = acc                                         # (16)
        for j in range(4):
            x[j] = s.nxt[j]


@kernel
def known_model_master_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    qd = meas[2:4]
    f_h = meas[6:8]
    end_effector_state(p.local, s.local, q, qd, s.chi_m)
    _predict_known(p, s, k, rx[0:4])                              # (24)
    contact_force(p.environment, s.chi_pred[0:2], s.chi_pred[2:4], s.fe_hat)
    master_command(p, s, q, qd, f_h, tau, force, log)            # (25), (13), (9)
    d = s.history.shape[0]
    for j in range(4):
        s.history[k % d, j] = s.chi_m[j]
        tx[j] = s.chi_m[j]


register_half(KnownModelMasterState, known_model_master_step)


def build(setup):
    g = setup.gains
    design = design_for(setup)
    arm = setup.master
    lp, ls = make_local(arm["l1"], arm["l2"], arm["x0"], +1.0, arm["theta_model"], 1.0,
                        adapt=False, dt=setup.dt)
    d = setup.forward_delay_steps + setup.backward_delay_steps
    params = KnownModelMasterParams(lp, design, setup.environment,
                                    filter_coefficient(g["force_filter"], setup.dt))
    state = KnownModelMasterState(ls, np.zeros(4), np.zeros((d, 4)), np.zeros(4), np.zeros(2),
                                  np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2),
                                  np.zeros(4))
    master = ControllerHalf("master", params, state, tx_width=4, signals=MASTER_SIGNALS)
    return master, build_slave_half(setup, adapt=False)


SPEC = ControllerSpec(
    name="fixed",
    description="section 3 of the paper: the same structure with fixed robot models and "
                "the known contact law, no adaptation",
    keys=KEYS,
    build=build,
    reference="Abidi, Yildiz & Korpe (2016), section 3, eqs. (9), (10), (17), (25)",
)
