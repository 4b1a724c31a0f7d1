"""The proposed controller (``adaptive``): sections 3 and 4 of Abidi, Yildiz & Korpe (2016).

Three controllers work together:

1. local adaptive controllers on both arms that impose the end-effector impedance
   ``M xdd + B xd = f`` (eqs. 26-33, :mod:`.local`);
2. a PD on the slave, acting on the delayed master state (eq. 17);
3. on the master, the force ``f_m`` that makes the slave force track the scaled hand
   force, ``f_s,k+1 = R f_h,k-d1`` (eq. 46), with an explicit predictor of the slave
   state over the round trip (eqs. 43-45, :mod:`.predictor`) and an adaptive
   estimate of the environment (eqs. 34-37).

What crosses the channel is what the paper sends (:data:`FORWARD`, :data:`BACKWARD`):
the master's end-effector state ``chi_m`` to the slave; the slave's state ``chi_s`` and
the measured contact force ``f_e`` to the master, where the environment estimator runs.

Every law is derived from its stated objective in ``docs/derivation.md``; the
equation numbers in the comments are the paper's, the ``D`` labels the departures
from its printed text.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..keys import Key
from ..models.environment import along_normal
from ..signals import Layout, SignalLayout, chi_quantities, task_axes
from . import gains
from .base import ControllerHalf, ControllerSpec, put, register_half
from .fictitious import (LOCAL_LAWS, make_design, master_force, master_impedance_acceleration,
                         slave_impedance_acceleration, slave_model_matrix, slave_pd_force)
from .local import (ACCELERATION_SOURCES, end_effector_state, local_adapt, local_torque,
                    make_local, limit_force, xd_index)
from .predictor import (dropped_maps, make_queue, make_window, queue_fill, queue_length, queue_pop_to,
                        queue_push, window_apply, window_fill, window_newest, window_recompose,
                        window_slide, window_slot)
from .contact_estimator import (ESTIMATORS, FORCE_SCALE, contact_force, contact_point,
                                contact_update, make_contact_estimate, used_damping,
                                used_stiffness)
from .rls import make_rls, rls_update

__all__ = ["SPEC", "KEYS", "SHARED_KEYS", "FORWARD", "BACKWARD", "build_slave_half",
           "design_for", "filter_coefficient", "parameter_signals", "predicted_signals",
           "master_signals", "slave_signals"]

# --------------------------------------------------------------------------- keys

SHARED_KEYS = (gains.SLAVE_STIFFNESS, gains.SLAVE_DAMPING, gains.FORCE_SCALE, gains.FORCE_FILTER,
               *gains.ASSUMED_DELAYS, *gains.POSTURE,
               Key("local_law", "str", "paper",
                   "the acceleration the local laws demand: the impedance (13)-(14) at the "
                   "sampling instant (the paper), or the one that makes the sampled arm "
                   "follow the zero-order-hold discretisation of the impedance over the "
                   "period", choices=LOCAL_LAWS))
"""The gains of the structure ``adaptive`` and ``fixed`` share."""

KEYS = SHARED_KEYS + (
    Key("covariance", "float", 1000.0,
        "initial covariance P_0 = value * I of the robot-parameter estimators (32)-(33)",
        low=0.0, low_open=True),
    Key("environment_covariance", "float", 1000.0,
        "initial covariance P_e,0 = value * I of the environment estimator (37); the "
        "\"contact\" estimator's is value * I on its regressor in units of 0.1 mm and "
        "0.1 mm/s from the first contact (in m and m/s from x = 0 it biased walls of "
        "100 N/m and stiffer for tens of seconds: docs/derivation.md, section 5)",
        low=0.0, low_open=True),
    Key("acceleration", "str", "sensor",
        "acceleration used by the adaptation: an ideal accelerometer, or the difference "
        "of sampled velocities", choices=ACCELERATION_SOURCES),
    Key("estimator", "str", "paper",
        "the master's environment estimate: the paper's linear f_e = Theta_e chi_s "
        "(34)-(37), or an affine wall along x learnt in contact only (contact point, "
        "stiffness and damping, k, b >= 0)", choices=ESTIMATORS),
    Key("environment_forgetting", "float", 0.999,
        "forgetting factor per contact sample of the \"contact\" estimator (1: none)",
        low=0.9, high=1.0),
    Key("use_stamps", "bool", False,
        "roll the predictor (45) forward from the sample the held packet was sent at (its "
        "stamp), not from assumed_backward samples ago: the window follows the backward "
        "delay's real age; the forward delay stays assumed_forward (false: the paper's "
        "fixed window of d1 + d2 maps)"),
)

MAX_LOGGED_PARAMETERS = 12  # robot-parameter estimates are logged when there are at most this many

REBUILD_FRACTION = 0.05
"""The change of the ``"contact"`` estimate that makes the master re-roll its predictor's
window (``docs/derivation.md``, section 4): a relative change of ``k_hat`` (or of ``b_hat``,
on the scale of ``max(b_hat, k_hat dt)``) since the window was last built, or a move of the
contact point that changes the estimated force at a position by this fraction of
``contact_estimator.FORCE_SCALE``. In contact the force the master renders is the learnt
stiffness on the penetration the window's maps predict, which they predict with the
stiffness they were built with: maps a fraction ``f`` stiffer or softer than the estimate
render a force off by about ``f``, so the window is kept within 5 % of the estimate (at
most about twice that between rebuilds, the maps pushed since carrying estimates in
between). Each rebuild costs ``d`` map evaluations and products; the estimate settles, so
they are rare (counted in the master's ``predictor_rebuilds``)."""


def FORWARD(l):  # noqa: N802 - a declaration, named like the constant it stands for
    """Master to slave: the master's end-effector state."""
    return Layout([("chi_m", 2 * l, chi_quantities(l))])


def BACKWARD(l):  # noqa: N802
    """Slave to master: the slave's end-effector state and the measured contact force."""
    return Layout([("chi_s", 2 * l, chi_quantities(l)), ("f_e", l, "force")])


def design_for(setup):
    """The fictitious-controller design of a run (shared by both halves, and ``fixed``)."""
    g = setup.gains
    return make_design(setup.impedance_m, setup.impedance_b, setup.dt, g["slave_stiffness"],
                       g["slave_damping"], g["force_scale"], setup.l,
                       g.get("local_law", "paper"))


def filter_coefficient(time_constant, dt):
    """Gain ``alpha`` of the discrete low-pass ``y += alpha (u - y)``; 1 when off."""
    return 1.0 if time_constant <= 0.0 else 1.0 - math.exp(-dt / time_constant)


def parameter_signals(prefix, p):
    """Log names of ``p`` robot-parameter estimates (none beyond MAX_LOGGED_PARAMETERS)."""
    return tuple(f"{prefix}{j + 1}" for j in range(p)) if p <= MAX_LOGGED_PARAMETERS else ()


def local_for(setup, arm, ext_sign, adapt):
    """The local controller of one arm with this run's gains."""
    g = setup.gains
    return make_local(arm.model, arm.x0, ext_sign, arm.theta_model, g.get("covariance", 1.0),
                      adapt=adapt, acceleration=g.get("acceleration", "sensor"), dt=setup.dt,
                      posture=arm.posture, posture_stiffness=g["posture_stiffness"],
                      posture_damping=g["posture_damping"], max_force=arm.max_force)


# --------------------------------------------------------------------------- master half

AdaptiveMasterParams = namedtuple("AdaptiveMasterParams", ["local", "design", "filter_alpha",
                                                           "rx", "tx", "log", "logged",
                                                           "use_stamps", "forward_steps",
                                                           "contact", "forgetting", "normal"])
AdaptiveMasterState = namedtuple(
    "AdaptiveMasterState",
    ["local", "env", "window", "chi_m", "chi_pred", "fe_hat", "fh_target", "xdd", "A", "b",
     "Y_env", "last_rx", "v", "wall", "th_env", "offset", "inputs", "built", "rebuilds",
     "stale", "roll", "roll_next", "jump", "fade"],
)
AdaptiveMasterState.__doc__ = """The master's state. For the ``"contact"`` estimator only:
inputs (capacity, 2l): the ``chi_m`` each map held was built from, in the window's ring
slots (one row for the paper's estimator, never used); built (3,): ``[k, b, -k x_c]`` (as
used) the window was last re-rolled with; rebuilds (1,) int: the re-rolls so far; stale
(1,) int: the estimate moved materially since; roll, roll_next (2l,): workspace; jump
(2l,): the prediction before the last re-roll minus after it, faded out of the master
law's state over fade = [samples left, samples in all] (the window's length)."""


def predicted_signals(l):
    """What every predicting master logs: the predicted contact force ``fe_hat`` and the
    predicted slave position ``xs_pred`` (the position of ``chi_pred``), per axis."""
    axes = task_axes(l)
    return [("fe_hat", tuple(f"fe_hat_{a}" for a in axes)),
            ("xs_pred", tuple(f"{a}s_pred" for a in axes))]


def master_signals(l, p, estimator="paper"):
    """The adaptive master's :class:`~teledelay.signals.SignalLayout`: every field it can
    write, those of the options it does not run empty (one offsets type for all runs)."""
    contact = estimator == "contact"
    return SignalLayout(predicted_signals(l) + [
        ("ke_hat", ("ke_hat",)), ("be_hat", ("be_hat",)),
        ("xc_hat", ("xc_hat",) if contact else ()),
        ("predictor_rebuilds", ("predictor_rebuilds",) if contact else ()),
        ("theta_m", parameter_signals("theta_m", p))])


def slave_signals(p, adapt=True):
    """The adaptive slave's signals: its robot-parameter estimates (if adapting)."""
    return SignalLayout([("theta_s", parameter_signals("theta_s", p) if adapt else ())])


@kernel
def _environment_model_map(p, chi_m, th, offset, A, b):
    """``A = Phi - Gamma R^-1 (Theta_s + Theta_e_hat)``,
    ``b = Gamma R^-1 (Theta_s chi_m - f_offset)`` (43); ``th`` is vec(Theta_e_hat),
    row-major l x 2l, and ``offset`` the estimate's force offset (zero for the
    paper's linear estimate)."""
    d = p.design
    N = d.Phi.shape[0]
    L = d.Gamma_Rinv.shape[1]
    for i in range(N):
        bi = 0.0
        for j in range(N):
            acc = d.Phi[i, j]
            for c in range(L):
                acc -= d.Gamma_Rinv[i, c] * (d.Theta_s[c, j] + th[N * c + j])
            A[i, j] = acc
            for c in range(L):
                bi += d.Gamma_Rinv[i, c] * d.Theta_s[c, j] * chi_m[j]
        if p.contact:
            for c in range(L):
                bi -= d.Gamma_Rinv[i, c] * offset[c]
        b[i] = bi


@kernel
def _relative_change(now, then, floor):
    """``|now - then| / max(|now|, |then|, floor)`` (0 when all three are 0)."""
    scale = max(abs(now), abs(then), floor)
    return abs(now - then) / scale if scale > 0.0 else 0.0


@kernel
def _estimate_moved(p, s):
    """Whether the contact estimate moved by more than REBUILD_FRACTION since the window
    was last built (``s.built``)."""
    k = used_stiffness(s.wall)
    k0 = s.built[0]
    if _relative_change(k, k0, 0.0) > REBUILD_FRACTION:
        return True
    if k == 0.0:  # no wall, then or now: nothing else is rendered
        return False
    if _relative_change(used_damping(s.wall), s.built[1], k * p.design.dt) > REBUILD_FRACTION:
        return True
    # the contact point: the estimated force at a position moves by k (x_c - x_c,built)
    return abs((s.wall.theta[2] / k - s.built[2] / k0) * k) > REBUILD_FRACTION * FORCE_SCALE


@kernel
def _along_normal_block(p, th, block):
    """``n^T T n`` of the ``l x l`` block of ``Theta_e`` (row-major ``l x 2l`` in ``th``)
    from column ``block``: the stiffness (``block = 0``) or the damping (``l``) that the
    estimate has along the wall's normal."""
    n = p.normal
    L = n.shape[0]
    acc = 0.0
    for c in range(L):
        for j in range(L):
            if n[c] != 0.0 and n[j] != 0.0:  # exact for an axis normal
                acc += n[c] * th[2 * L * c + block + j] * n[j]
    return acc


@kernel
def _contact_choice(p, s, x, xd):
    """The map's environment at the slave state ``(x, xd)``: the wall where the estimate
    has it in contact, free space elsewhere (into ``s.th_env``, ``s.offset``)."""
    L = s.offset.shape[0]
    N = 2 * L
    n = p.normal
    inside = contact_force(s.wall, x, xd) > 0.0
    k = used_stiffness(s.wall) if inside else 0.0
    b = used_damping(s.wall) if inside else 0.0
    offset = s.wall.theta[2] if inside else 0.0
    # Theta_e = [k n n^T, b n n^T] (row-major l x 2l), the force offset along n
    for c in range(L):
        if n[c] == 0.0:  # rows of the other axes stay zero (as made)
            continue
        for j in range(L):
            if n[j] != 0.0:
                s.th_env[N * c + j] = k * n[c] * n[j]
                s.th_env[N * c + xd_index(L, j)] = b * n[c] * n[j]
        s.offset[c] = offset * n[c]
    return inside


@kernel
def _reroll_window(p, s, chi_s):
    """Rebuild every map held with the current contact estimate, from its stored input
    ``chi_m``, along the prediction from the held packet ``chi_s`` (each map with the
    estimate's contact choice at the state it is applied to), and recompose the window."""
    w = s.window
    L = s.offset.shape[0]
    N = 2 * L
    x, nxt = s.roll, s.roll_next
    # the prediction the master law would have used this sample, before the re-roll
    window_apply(w, chi_s, nxt)
    r = s.fade[0] / s.fade[1] if s.fade[0] > 0 else 0.0
    for j in range(N):
        s.jump[j] = nxt[j] + r * s.jump[j]
        x[j] = chi_s[j]
    held = queue_length(w)
    for off in range(held):
        pos = window_slot(w, off)
        _contact_choice(p, s, along_normal(p, x, 0), along_normal(p, x, xd_index(L, 0)))
        _environment_model_map(p, s.inputs[pos], s.th_env, s.offset, w.A[pos], w.b[pos])
        for i in range(N):
            acc = w.b[pos, i]
            for j in range(N):
                acc += w.A[pos, i, j] * x[j]
            nxt[i] = acc
        for i in range(N):
            x[i] = nxt[i]
    window_recompose(w)
    window_apply(w, chi_s, nxt)
    for j in range(N):
        s.jump[j] -= nxt[j]
    s.fade[0] = held
    s.fade[1] = held
    s.built[0] = used_stiffness(s.wall)
    s.built[1] = used_damping(s.wall)
    s.built[2] = s.wall.theta[2] if s.built[0] > 0.0 else 0.0
    s.stale[0] = 0
    s.rebuilds[0] += 1


@kernel
def master_command(p, s, q, qd, f_h, tau, force, log):
    """From the prediction to the torque, shared by the ``adaptive`` and ``fixed`` masters.

    Needs ``s.chi_m``, the predicted ``s.chi_pred`` and ``s.fe_hat``; writes the master
    force (46) (derived, D4-D5) into ``force``, the torque of the local controller into
    ``tau`` and the predicted contact force and slave position into the log's ``fe_hat`` and
    ``xs_pred``.
    """
    a = p.filter_alpha
    L = f_h.shape[0]
    for i in range(L):
        s.fh_target[i] += a * (f_h[i] - s.fh_target[i])
    master_force(p.design, s.chi_m, s.chi_pred, f_h, s.fh_target, s.fe_hat, force, s.v)  # (46)
    limit_force(p.local, s.local, force)                       # the device limit, if any
    master_impedance_acceleration(p.design, s.chi_m, f_h, force, s.xdd)            # (13)
    local_torque(p.local, s.local, q, qd, s.xdd, f_h, tau)      # (26), D1-D2
    put(log, p.log.fe_hat, s.fe_hat)
    for i in range(L):
        log[p.log.xs_pred + i] = s.chi_pred[i]    # the position of chi_pred


@kernel
def adaptive_master_step(p, s, io):
    meas, rx, rx_step, tau = io.meas, io.rx, io.rx_step, io.tau
    force, tx, log = io.force, io.tx, io.log
    q, qd, f_h = meas.q, meas.qd, meas.force
    L = f_h.shape[0]
    N = 2 * L
    local_adapt(p.local, s.local, qd, meas.qdd)                  # (30), (32), D3
    end_effector_state(p.local, s.local, q, qd, s.chi_m)
    chi_s = rx[p.rx.chi_s:p.rx.chi_s + N]
    # environment estimator on the newest packet from the slave  (35)-(37), D9
    if rx_step > s.last_rx[0]:
        s.last_rx[0] = rx_step
        if p.contact:  # the affine wall, on contact samples only
            f_normal = along_normal(p, rx, p.rx.f_e)
            if f_normal > 0.0:
                contact_update(s.wall, along_normal(p, chi_s, 0),
                               along_normal(p, chi_s, xd_index(L, 0)), f_normal, p.forgetting)
                if _estimate_moved(p, s):
                    s.stale[0] = 1
        else:
            Y = s.Y_env
            for c in range(L):                                   # Y = kron(I_l, chi_s,k-d2^T)
                for j in range(N):
                    Y[c, N * c + j] = chi_s[j]
            rls_update(s.env, Y, rx[p.rx.f_e:p.rx.f_e + L])      # (36), (37)
    if p.use_stamps:  # the maps from the one the slave used at the packet's stamp on
        queue_pop_to(s.window, rx_step - p.forward_steps)
    if p.contact and s.stale[0] != 0:  # one model over the horizon (section 4)
        _reroll_window(p, s, chi_s)
    window_apply(s.window, chi_s, s.chi_pred)                    # (45), D6-D8
    if p.contact:
        # f_e_hat = k (x - x_c) + b xd on the predicted state when it is in contact,
        # else nothing; the newest map carries the same choice (Theta_e, offset)
        th = s.th_env
        x = along_normal(p, s.chi_pred, 0)
        xd = along_normal(p, s.chi_pred, xd_index(L, 0))
        f = contact_force(s.wall, x, xd)
        for i in range(L):
            s.fe_hat[i] = f * p.normal[i]
        _contact_choice(p, s, x, xd)
        if s.fade[0] > 0:  # a re-roll's jump, faded out of the master law (section 4)
            r = s.fade[0] / s.fade[1]
            for j in range(N):
                s.chi_pred[j] += r * s.jump[j]
            s.fade[0] -= 1
    else:
        th = s.env.theta
        for i in range(L):                                       # (34)
            acc = 0.0
            for j in range(N):
                acc += th[N * i + j] * s.chi_pred[j]
            s.fe_hat[i] = acc
    master_command(p, s, q, qd, f_h, tau, force, log)            # (46), (13), (26)
    _environment_model_map(p, s.chi_m, th, s.offset, s.A, s.b)   # (43)
    if p.use_stamps:
        queue_push(s.window, s.A, s.b)
    else:
        window_slide(s.window, s.A, s.b)
    if p.contact:  # the map's input, for a re-roll
        newest = window_newest(s.window)
        for j in range(N):
            s.inputs[newest, j] = s.chi_m[j]
    put(tx, p.tx.chi_m, s.chi_m)
    if p.contact:
        log[p.log.ke_hat] = s.wall.theta[0]      # k_e, b_e and the contact point along x
        log[p.log.be_hat] = s.wall.theta[1]
        log[p.log.xc_hat] = contact_point(s.wall)
        log[p.log.predictor_rebuilds] = s.rebuilds[0]
    else:  # k_e and b_e along the normal: n^T Theta_e n of the two blocks
        log[p.log.ke_hat] = _along_normal_block(p, th, 0)
        log[p.log.be_hat] = _along_normal_block(p, th, L)
    if p.logged:
        put(log, p.log.theta_m, s.local.est.theta)


register_half(AdaptiveMasterState, adaptive_master_step)


def build_master_half(setup):
    g = setup.gains
    l = setup.l
    arm = setup.master
    design = design_for(setup)
    lp, ls = local_for(setup, arm, +1.0, adapt=True)
    env = make_rls(np.zeros(2 * l * l), g["environment_covariance"], outputs=l)
    d = setup.forward_delay_steps + setup.backward_delay_steps
    # before the run both arms rest at their start pose: the maps of the samples before
    # k = 0 carry chi_m = 0 and the initial environment estimate
    rest_map = np.ascontiguousarray(slave_model_matrix(design, np.zeros((l, 2 * l))))
    use_stamps = bool(g.get("use_stamps", False))
    if use_stamps:
        # room for the oldest packet the channel can leave the master holding, and more
        # for a live network; a queue that fills drops its oldest map
        capacity = (setup.forward_delay_steps + max(setup.max_backward_steps,
                                                    setup.backward_delay_steps) + 1000)
        window = make_queue(capacity, 2 * l)
        queue_fill(window, rest_map, np.zeros(2 * l), d, -d)
    else:
        window = make_window(d, 2 * l)
        window_fill(window, rest_map, np.zeros(2 * l))
    estimator = g.get("estimator", "paper")
    signals = master_signals(l, arm.p, estimator)
    params = AdaptiveMasterParams(lp, design, filter_coefficient(g["force_filter"], setup.dt),
                                  BACKWARD(l).offsets("BackwardOffsets"),
                                  FORWARD(l).offsets("ForwardOffsets"),
                                  signals.offsets("AdaptiveMasterLog"),
                                  int(signals["theta_m"] > 0),
                                  int(use_stamps), int(setup.forward_delay_steps),
                                  int(estimator == "contact"),
                                  float(g.get("environment_forgetting", 1.0)),
                                  np.array(setup.environment.normal, dtype=np.float64))
    z = np.zeros
    # the maps' inputs for a re-roll of the window: the contact estimator's only (before
    # the run they are the rest maps' chi_m = 0)
    slots = window.A.shape[0] if estimator == "contact" else 1
    state = AdaptiveMasterState(ls, env, window, z(2 * l), z(2 * l), z(l), z(l), z(l),
                                z((2 * l, 2 * l)), z(2 * l), z((l, 2 * l * l)),
                                np.full(1, -1, dtype=np.int64), z(l),
                                make_contact_estimate(g["environment_covariance"]),
                                z(2 * l * l), z(l), z((slots, 2 * l)), z(3),
                                np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64),
                                z(2 * l), z(2 * l), z(2 * l), np.zeros(2, dtype=np.int64))
    return ControllerHalf("master", params, state, sends=FORWARD(l), receives=BACKWARD(l),
                          n=arm.n, l=l, signals=signals, local=ls,
                          diagnostics={"predictor_dropped_maps": lambda: dropped_maps(window)})


# --------------------------------------------------------------------------- slave half

ImpedanceSlaveParams = namedtuple("ImpedanceSlaveParams", ["local", "design", "rx", "tx",
                                                           "log", "logged"])
ImpedanceSlaveState = namedtuple("ImpedanceSlaveState", ["local", "chi_s", "xdd"])


@kernel
def impedance_slave_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    q, qd, f_e = meas.q, meas.qd, meas.force
    L = f_e.shape[0]
    N = 2 * L
    local_adapt(p.local, s.local, qd, meas.qdd)                  # (31), (33), D3
    end_effector_state(p.local, s.local, q, qd, s.chi_s)
    slave_pd_force(p.design, rx[p.rx.chi_m:p.rx.chi_m + N], s.chi_s, force)   # (17)
    limit_force(p.local, s.local, force)                         # the device limit, if any
    slave_impedance_acceleration(p.design, s.chi_s, force, f_e, s.xdd)  # (14)
    local_torque(p.local, s.local, q, qd, s.xdd, f_e, tau)       # (27), D1-D2
    put(tx, p.tx.chi_s, s.chi_s)
    put(tx, p.tx.f_e, f_e)
    if p.logged:
        put(log, p.log.theta_s, s.local.est.theta)


register_half(ImpedanceSlaveState, impedance_slave_step)


def build_slave_half(setup, adapt=True):
    """The slave half shared by ``adaptive`` and ``fixed``: local impedance + PD (17)."""
    l = setup.l
    arm = setup.slave
    lp, ls = local_for(setup, arm, -1.0, adapt=adapt)
    signals = slave_signals(arm.p, adapt)
    params = ImpedanceSlaveParams(lp, design_for(setup), FORWARD(l).offsets("ForwardOffsets"),
                                  BACKWARD(l).offsets("BackwardOffsets"),
                                  signals.offsets("ImpedanceSlaveLog"),
                                  int(signals["theta_s"] > 0))
    state = ImpedanceSlaveState(ls, np.zeros(2 * l), np.zeros(l))
    return ControllerHalf("slave", params, state, sends=BACKWARD(l), receives=FORWARD(l),
                          n=arm.n, l=l, signals=signals, local=ls)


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
