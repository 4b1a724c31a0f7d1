"""The proposed controller (``adaptive``): sections 3 and 4 of Abidi, Yildiz & Korpe (2016).

Three controllers work together:

1. local adaptive controllers on both arms that impose the end-effector impedance
   ``M xdd + B xd = f`` (eqs. 26-33, :mod:`.local`);
2. a PD on the slave, acting on the delayed master state (eq. 17);
3. on the master, the force ``f_m`` that makes the slave force track the scaled hand
   force, ``f_s,k+1 = R f_h,k-d1`` (eq. 46), with an explicit predictor of the slave
   state over the round trip (eqs. 43-45, :mod:`.predictor`) and an adaptive
   estimate of the environment (eqs. 34-37).

What crosses the channel is what the paper sends: the master's end-effector state
``chi_m`` to the slave; the slave's state ``chi_s`` and the measured contact force
``f_e`` to the master, where the environment estimator runs.

Every law is derived from its stated objective in ``docs/derivation.md``; the
equation numbers in the comments are the paper's, the ``D`` labels the departures
from its printed text.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..keys import Key
from .base import ControllerHalf, ControllerSpec, register_half
from .fictitious import (make_design, master_force, master_impedance_acceleration,
                         slave_impedance_acceleration, slave_model_matrix, slave_pd_force)
from .local import (ACCELERATION_SOURCES, end_effector_state, local_adapt, local_torque,
                    make_local)
from .predictor import make_window, window_apply, window_fill, window_slide
from .rls import make_rls, rls_update

__all__ = ["SPEC", "KEYS", "SHARED_KEYS", "ASSUMED_DELAY_KEYS", "build_slave_half", "design_for",
           "filter_coefficient"]

# --------------------------------------------------------------------------- keys

SHARED_KEYS = (
    Key("slave_stiffness", "float", 20.0, "K_s of the slave PD (17), N/m", low=0.0,
        low_open=True),
    Key("slave_damping", "float", 2.0, "B_s of the slave PD (17), N s/m", low=0.0),
    Key("force_scale", "float", 1.0, "R: the slave reproduces R f_h, the master shows f_e / R",
        low=0.0, low_open=True),
    Key("force_filter", "float", 0.0,
        "time constant of a low-pass on the hand force the slave is to reproduce, s "
        "(0: the paper's one-step law)", low=0.0),
)

ASSUMED_DELAY_KEYS = (
    Key("assumed_forward", "float", None, "forward delay the controller assumes, s",
        low=0.0, high=100.0, default_doc="delay.forward"),
    Key("assumed_backward", "float", None, "backward delay the controller assumes, s",
        low=0.0, high=100.0, default_doc="delay.backward"),
)
SHARED_KEYS = SHARED_KEYS + ASSUMED_DELAY_KEYS

KEYS = SHARED_KEYS + (
    Key("covariance", "float", 1000.0,
        "initial covariance P_0 = value * I of the robot-parameter estimators (32)-(33)",
        low=0.0, low_open=True),
    Key("environment_covariance", "float", 1000.0,
        "initial covariance P_e,0 = value * I of the environment estimator (37)",
        low=0.0, low_open=True),
    Key("acceleration", "str", "sensor",
        "acceleration used by the adaptation: an ideal accelerometer, or the difference "
        "of sampled velocities", choices=ACCELERATION_SOURCES),
)


def design_for(setup):
    """The fictitious-controller design of a run (shared by both halves, and ``fixed``)."""
    g = setup.gains
    return make_design(setup.impedance_m, setup.impedance_b, setup.dt, g["slave_stiffness"],
                       g["slave_damping"], g["force_scale"])


def filter_coefficient(time_constant, dt):
    """Gain ``alpha`` of the discrete low-pass ``y += alpha (u - y)``; 1 when off."""
    return 1.0 if time_constant <= 0.0 else 1.0 - math.exp(-dt / time_constant)


# --------------------------------------------------------------------------- master half

AdaptiveMasterParams = namedtuple("AdaptiveMasterParams", ["local", "design", "filter_alpha"])
AdaptiveMasterState = namedtuple(
    "AdaptiveMasterState",
    ["local", "env", "window", "chi_m", "chi_pred", "fe_hat", "fh_target", "xdd", "A", "b",
     "Y_env", "last_rx"],
)

MASTER_SIGNALS = ("fe_hat_x", "fe_hat_y", "xs_pred", "ys_pred", "ke_hat", "be_hat",
                  "theta_m1", "theta_m2", "theta_m3", "theta_m4", "theta_m5")


@kernel
def _environment_model_map(p, s):
    """``A = Phi - Gamma R^-1 (Theta_s + Theta_e_hat)``, ``b = Gamma R^-1 Theta_s chi_m`` (43)."""
    d = p.design
    th = s.env.theta  # vec(Theta_e_hat), row-major 2 x 4
    for i in range(4):
        bi = 0.0
        for j in range(4):
            acc = d.Phi[i, j]
            for c in range(2):
                acc -= d.Gamma_Rinv[i, c] * (d.Theta_s[c, j] + th[4 * c + j])
            s.A[i, j] = acc
            for c in range(2):
                bi += d.Gamma_Rinv[i, c] * d.Theta_s[c, j] * s.chi_m[j]
        s.b[i] = bi


@kernel
def master_command(p, s, q, qd, f_h, tau, force, log):
    """From the prediction to the torque, shared by the ``adaptive`` and ``fixed`` masters.

    Needs ``s.chi_m``, the predicted ``s.chi_pred`` and ``s.fe_hat``; writes the master
    force (46) (derived, D4-D5) into ``force``, the torque of the local controller into
    ``tau`` and the prediction into ``log[0:4]``.
    """
    a = p.filter_alpha
    for i in range(2):
        s.fh_target[i] += a * (f_h[i] - s.fh_target[i])
    master_force(p.design, s.chi_m, s.chi_pred, f_h, s.fh_target, s.fe_hat, force)  # (46)
    master_impedance_acceleration(p.design, s.chi_m, f_h, force, s.xdd)            # (13)
    local_torque(p.local, s.local, q, qd, s.xdd, f_h, tau)      # (26), D1-D2
    log[0] = s.fe_hat[0]
    log[1] = s.fe_hat[1]
    log[2] = s.chi_pred[0]
    log[3] = s.chi_pred[1]


@kernel
def adaptive_master_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    qd = meas[2:4]
    f_h = meas[6:8]
    local_adapt(p.local, s.local, qd, meas[4:6])                 # (30), (32), D3
    end_effector_state(p.local, s.local, q, qd, s.chi_m)
    # environment estimator on the newest packet from the slave  (35)-(37), D9
    if rx_step > s.last_rx[0]:
        s.last_rx[0] = rx_step
        Y = s.Y_env
        for j in range(4):
            Y[0, j] = rx[j]       # Y = kron(I_2, chi_s,k-d2^T)
            Y[1, 4 + j] = rx[j]
        rls_update(s.env, Y, rx[4:6])                            # (36), (37)
    window_apply(s.window, rx[0:4], s.chi_pred)                  # (45), D6-D8
    th = s.env.theta
    for i in range(2):                                           # (34)
        acc = 0.0
        for j in range(4):
            acc += th[4 * i + j] * s.chi_pred[j]
        s.fe_hat[i] = acc
    master_command(p, s, q, qd, f_h, tau, force, log)            # (46), (13), (26)
    _environment_model_map(p, s)                                 # (43)
    window_slide(s.window, s.A, s.b)
    for j in range(4):
        tx[j] = s.chi_m[j]
    log[4] = th[0]
    log[5] = th[2]
    for j in range(5):
        log[6 + j] = s.local.est.theta[j]


register_half(AdaptiveMasterState, adaptive_master_step)


def build_master_half(setup):
    g = setup.gains
    design = design_for(setup)
    arm = setup.master
    lp, ls = make_local(arm["l1"], arm["l2"], arm["x0"], +1.0, arm["theta_model"],
                        g["covariance"], adapt=True, acceleration=g["acceleration"],
                        dt=setup.dt)
    env = make_rls(np.zeros(8), g["environment_covariance"])
    d = setup.forward_delay_steps + setup.backward_delay_steps
    window = make_window(d)
    # before the run both arms rest at their start pose: the maps of the samples before
    # k = 0 carry chi_m = 0 and the initial environment estimate
    window_fill(window, np.ascontiguousarray(slave_model_matrix(design, np.zeros((2, 4)))),
                np.zeros(4))
    params = AdaptiveMasterParams(lp, design, filter_coefficient(g["force_filter"], setup.dt))
    state = AdaptiveMasterState(ls, env, window, np.zeros(4), np.zeros(4), np.zeros(2), np.zeros(2),
                        np.zeros(2), np.zeros((4, 4)), np.zeros(4), np.zeros((2, 8)),
                        np.full(1, -1, dtype=np.int64))
    return ControllerHalf("master", params, state, tx_width=4, signals=MASTER_SIGNALS)


# --------------------------------------------------------------------------- slave half

ImpedanceSlaveParams = namedtuple("ImpedanceSlaveParams", ["local", "design"])
ImpedanceSlaveState = namedtuple("ImpedanceSlaveState", ["local", "chi_s", "xdd"])

SLAVE_SIGNALS = ("theta_s1", "theta_s2", "theta_s3", "theta_s4", "theta_s5")


@kernel
def impedance_slave_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    qd = meas[2:4]
    f_e = meas[6:8]
    local_adapt(p.local, s.local, qd, meas[4:6])                 # (31), (33), D3
    end_effector_state(p.local, s.local, q, qd, s.chi_s)
    slave_pd_force(p.design, rx[0:4], s.chi_s, force)            # (17)
    slave_impedance_acceleration(p.design, s.chi_s, force, f_e, s.xdd)  # (14)
    local_torque(p.local, s.local, q, qd, s.xdd, f_e, tau)       # (27), D1-D2
    for j in range(4):
        tx[j] = s.chi_s[j]
    tx[4] = f_e[0]
    tx[5] = f_e[1]
    for j in range(5):
        log[j] = s.local.est.theta[j]


register_half(ImpedanceSlaveState, impedance_slave_step)


def build_slave_half(setup, adapt=True):
    """The slave half shared by ``adaptive`` and ``fixed``: local impedance + PD (17)."""
    g = setup.gains
    design = design_for(setup)
    arm = setup.slave
    lp, ls = make_local(arm["l1"], arm["l2"], arm["x0"], -1.0, arm["theta_model"],
                        g.get("covariance", 1.0), adapt=adapt,
                        acceleration=g.get("acceleration", "sensor"), dt=setup.dt)
    params = ImpedanceSlaveParams(lp, design)
    state = ImpedanceSlaveState(ls, np.zeros(4), np.zeros(2))
    return ControllerHalf("slave", params, state, tx_width=6, signals=SLAVE_SIGNALS)


def build(setup):
    return build_master_half(setup), build_slave_half(setup, adapt=True)


SPEC = ControllerSpec(
    name="adaptive",
    description="the paper's method: local adaptive impedance controllers, slave PD, "
                "master force with explicit predictor and environment estimate",
    keys=KEYS,
    build=build,
    reference="Abidi, Yildiz & Korpe, IJRNC 26 (2016) 3388-3403, sections 3-4",
)
