"""A plain NumPy reference of the whole loop, written to be read rather than to be fast.

Everything the compiled simulator does is written here again in matrix form, close to
the paper's equations: the arms (59), the hand and the wall, the channel as queues,
the local controllers (26)-(33) with the RLS in its textbook form, the environment
estimator (36)-(37) row by row with its 4 x 4 covariance, the predictor (45) as the
direct d-step rollout, the master force (46) and the slave PD (17), the ``fixed``
master, and P+d. It shares with the compiled path only the scenario wiring (start
pose, parameters, delays in samples) and the design matrices of section 3.2.

The channel delays each packet by the channel's own delay (``delay.forward``,
``delay.backward``); the controllers predict over the delays they assume
(``controller.assumed_*``, the channel's by default), as the compiled halves do. What
the reference does not model it refuses, in one line naming the key
(:func:`check_reference`): another arm than the paper's two-link, another controller
than these three, a channel that is not a constant delay without loss, a force limit,
and the options of ``adaptive`` beyond the paper (``local_law``, ``estimator``,
``use_stamps``). It stops where the compiled run stops (the same envelope).

``tests/test_reference.py`` runs both on the paper scenarios and checks that they agree
sample by sample. The reference costs O(d) per sample (the rollout) and is slow; use it
to check, not to study.
"""

import collections
import math

import numpy as np

from .controllers.adaptive import design_for, filter_coefficient
from .controllers.fictitious import slave_model_matrix
from .models.operator import REFERENCES
from .recording import load_recording
from .simulation import TRACE_COLUMNS

__all__ = ["run_reference", "check_reference", "REFERENCE_CONTROLLERS"]

REFERENCE_CONTROLLERS = ("adaptive", "fixed", "pd-damping")
"""The controllers the reference writes again."""

# keys of the controllers the reference reads (or that cannot act on the two-link arm,
# which has no null space: the posture terms); any other key must keep its default
_MODELLED = {"slave_stiffness", "slave_damping", "force_scale", "force_filter",
             "assumed_forward", "assumed_backward", "posture_stiffness", "posture_damping",
             "posture_law", "posture_energy", "covariance", "environment_covariance",
             "acceleration", "master_stiffness", "master_damping", "space", "gravity"}


def check_reference(scenario):
    """Refuse, in one line naming the key, what the reference does not model.

    Raises :class:`~teledelay.keys.ScenarioError`; returns None for a scenario the
    reference runs as the compiled loop does.
    """
    from .controllers import CONTROLLERS
    from .keys import ScenarioError

    name = scenario["controller"]["name"]
    if name not in REFERENCE_CONTROLLERS:
        raise ScenarioError(f"controller.name: the NumPy reference writes "
                            f"{', '.join(REFERENCE_CONTROLLERS)} only, not \"{name}\"")
    for side in ("master", "slave"):
        if scenario[side]["model"] != "two-link":
            raise ScenarioError(f"{side}.model: the NumPy reference models the paper's "
                                f"two-link arm only, not \"{scenario[side]['model']}\"")
        if scenario[side].get("max_force") is not None:
            raise ScenarioError(f"{side}.max_force: the NumPy reference has no force limit")
        if scenario[side].get("engine", "builtin") != "builtin":
            raise ScenarioError(f"{side}.engine: the NumPy reference is its own plant")
    delay = scenario["delay"]
    if delay["model"] != "constant":
        raise ScenarioError(f"delay.model: the NumPy reference delays by a constant, not "
                            f"\"{delay['model']}\"")
    if delay["loss"] != 0.0:
        raise ScenarioError("delay.loss: the NumPy reference loses no packet")
    for key in CONTROLLERS[name].keys:
        if key.name not in _MODELLED and scenario["controller"].get(key.name) != key.default:
            raise ScenarioError(f"controller.{key.name}: the NumPy reference models the "
                                f"paper's {key.name} = {key.default!r} only")


# --------------------------------------------------------------------------- physics

def _mass(theta, q):
    m12 = theta[1] * math.cos(q[0] - q[1])
    return np.array([[theta[0], m12], [m12, theta[2]]])


def _bias(theta, q, qd):
    s12 = math.sin(q[0] - q[1])
    return np.array([theta[1] * s12 * qd[1] ** 2 + theta[3] * math.cos(q[0]),
                     -theta[1] * s12 * qd[0] ** 2 + theta[4] * math.cos(q[1])])


def _regressor(q, qd, qdd):
    c12, s12 = math.cos(q[0] - q[1]), math.sin(q[0] - q[1])
    return np.array([[qdd[0], qdd[1] * c12 + qd[1] ** 2 * s12, 0.0, math.cos(q[0]), 0.0],
                     [0.0, qdd[0] * c12 - qd[0] ** 2 * s12, qdd[1], 0.0, math.cos(q[1])]])


def _fk(l1, l2, q):
    return np.array([l1 * math.cos(q[0]) + l2 * math.cos(q[1]),
                     l1 * math.sin(q[0]) + l2 * math.sin(q[1])])


def _jac(l1, l2, q):
    return np.array([[-l1 * math.sin(q[0]), -l2 * math.sin(q[1])],
                     [l1 * math.cos(q[0]), l2 * math.cos(q[1])]])


def _jdot_qd(l1, l2, q, qd):
    return np.array([-l1 * math.cos(q[0]) * qd[0] ** 2 - l2 * math.cos(q[1]) * qd[1] ** 2,
                     -l1 * math.sin(q[0]) * qd[0] ** 2 - l2 * math.sin(q[1]) * qd[1] ** 2])


class _Arm:
    def __init__(self, arm):
        self.l1, self.l2 = arm.model.l1, arm.model.l2
        self.x0 = np.asarray(arm.x0, dtype=float)
        self.theta = np.asarray(arm.theta_true, dtype=float)

    def chi(self, q, qd):
        """[x - x0, J qd]"""
        return np.concatenate([_fk(self.l1, self.l2, q) - self.x0, _jac(self.l1, self.l2, q) @ qd])

    def qdd(self, q, qd, tau_total):
        return np.linalg.solve(_mass(self.theta, q), tau_total - _bias(self.theta, q, qd))


def _hand_reference(op, t):
    """x_h(t), xd_h(t) (operator.py describes the shapes)."""
    kind = REFERENCES[op["reference"]]
    target = np.asarray(op["target"], dtype=float)
    tau = t - op["onset"]
    if kind == "none":
        return np.zeros(2), np.zeros(2)
    if kind == "recorded":
        w = op["rows"]
        if op["interpolation"] == "hold":  # the row in effect since its time
            r = int(np.searchsorted(w[:, 0], t, side="right")) - 1
            return w[max(r, 0), 1:].copy(), np.zeros(2)
        kind = "waypoints"  # "linear": read as waypoints are
    else:
        w = np.asarray(op["waypoints"], dtype=float)
    if kind == "waypoints":
        if t <= w[0, 0]:
            return w[0, 1:].copy(), np.zeros(2)
        for i in range(len(w) - 1):
            if t < w[i + 1, 0]:
                v = (w[i + 1, 1:] - w[i, 1:]) / (w[i + 1, 0] - w[i, 0])
                return w[i, 1:] + (t - w[i, 0]) * v, v
        return w[-1, 1:].copy(), np.zeros(2)
    if tau < 0:
        return np.zeros(2), np.zeros(2)
    if kind == "step":
        return target.copy(), np.zeros(2)
    if kind == "ramp":
        T = op["rise_time"]
        return (target * tau / T, target / T) if tau < T else (target.copy(), np.zeros(2))
    if kind == "smooth":
        T = op["rise_time"]
        if tau >= T:
            return target.copy(), np.zeros(2)
        s = tau / T
        return (target * s ** 3 * (10 - 15 * s + 6 * s * s),
                target * 30 * s * s * (1 - s) ** 2 / T)
    w = 2 * math.pi * op["frequency"]
    return target * math.sin(w * tau), target * w * math.cos(w * tau)


class _Plant:
    """Both arms, the PD hand on the master and the wall on the slave, eq. (1)-(2)."""

    def __init__(self, scenario, setup):
        self.master = _Arm(setup.master)
        self.slave = _Arm(setup.slave)
        self.op = dict(scenario["operator"])
        if self.op["reference"] == "recorded":
            self.op["rows"] = load_recording(self.op["file"], 2)
        self.op["reference"] = REFERENCES.index(self.op["reference"])
        self.env = scenario["environment"]

    def hand_force(self, t, chi_m):
        xh, xdh = _hand_reference(self.op, t)
        return (np.asarray(self.op["alpha0"], dtype=float) + self.op["kh"] * (xh - chi_m[0:2])
                + self.op["bh"] * (xdh - chi_m[2:4]))

    def contact_force(self, chi_s):
        env = self.env
        n = np.asarray(env["normal"], dtype=float)  # into the wall
        x, xd = n @ chi_s[0:2], n @ chi_s[2:4]
        if env["model"] == "wall" and x > env["wall_x"]:
            f = env["ke"] * (x - env["wall_x"]) + env["be"] * xd
            return max(f, 0.0) * n
        return np.zeros(2)

    def forces(self, t, y):
        chi_m = self.master.chi(y[0:2], y[2:4])
        chi_s = self.slave.chi(y[4:6], y[6:8])
        return chi_m, chi_s, self.hand_force(t, chi_m), self.contact_force(chi_s)

    def derivative(self, t, y, tau_m, tau_s):
        _, _, f_h, f_e = self.forces(t, y)
        Jm = _jac(self.master.l1, self.master.l2, y[0:2])
        Js = _jac(self.slave.l1, self.slave.l2, y[4:6])
        return np.concatenate([y[2:4], self.master.qdd(y[0:2], y[2:4], tau_m + Jm.T @ f_h),
                               y[6:8], self.slave.qdd(y[4:6], y[6:8], tau_s - Js.T @ f_e)])

    def step(self, t, y, tau_m, tau_s, dt, substeps):
        h = dt / substeps
        for i in range(substeps):
            ti = t + i * h
            k1 = self.derivative(ti, y, tau_m, tau_s)
            k2 = self.derivative(ti + h / 2, y + h / 2 * k1, tau_m, tau_s)
            k3 = self.derivative(ti + h / 2, y + h / 2 * k2, tau_m, tau_s)
            k4 = self.derivative(ti + h, y + h * k3, tau_m, tau_s)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y


# --------------------------------------------------------------------------- controllers

class _Local:
    """Local controller: (9)/(10) in computed-torque form, RLS (30)-(33) on Y theta_tilde."""

    textbook = False  # see adapt_on_previous

    def __init__(self, arm, sign, covariance, adapt, acceleration, dt):
        self.l1, self.l2 = arm.model.l1, arm.model.l2
        self.x0 = np.asarray(arm.x0, dtype=float)
        self.sign = sign
        self.theta = np.array(arm.theta_model, dtype=float)
        self.P = covariance * np.eye(5)
        self.adapt, self.acceleration, self.dt = adapt, acceleration, dt
        self.prev = None

    def chi(self, q, qd):
        return np.concatenate([_fk(self.l1, self.l2, q) - self.x0, _jac(self.l1, self.l2, q) @ qd])

    def adapt_on_previous(self, qd, qdd_sensor):
        if not self.adapt or self.prev is None:
            return
        q0, qd0, tau0, f0 = self.prev
        qdd = qdd_sensor if self.acceleration == "sensor" else (qd - qd0) / self.dt
        Y = _regressor(q0, qd0, qdd)
        y = tau0 + self.sign * _jac(self.l1, self.l2, q0).T @ f0
        # (30), (32) as gain, estimate, covariance: K = P Y^T (I + Y P Y^T)^-1 = P_{k+1} Y^T.
        # The order of these products is the compiled kernel's on purpose: with P_0 = 1000 I
        # and the accelerations of the first samples the update is ill-conditioned, and the
        # algebraically equal textbook order (P_{k+1} first, then P_{k+1} Y^T e) differs
        # from this one by about 1e-6 after the first sample (tests/test_reference.py).
        if self.textbook:
            S = np.eye(2) + Y @ self.P @ Y.T
            self.P = self.P - self.P @ Y.T @ np.linalg.inv(S) @ Y @ self.P         # (32)
            self.theta = self.theta + self.P @ Y.T @ (y - Y @ self.theta)          # (30)
            return
        PYt = self.P @ Y.T
        K = PYt @ np.linalg.inv(np.eye(2) + Y @ PYt)
        self.theta = self.theta + K @ (y - Y @ self.theta)                         # (30)
        self.P = self.P - K @ PYt.T                                                # (32)

    def torque(self, q, qd, xdd_des, f_ext):
        J = _jac(self.l1, self.l2, q)
        qdd_des = np.linalg.solve(J, xdd_des - _jdot_qd(self.l1, self.l2, q, qd))
        tau = _regressor(q, qd, qdd_des) @ self.theta - self.sign * J.T @ f_ext
        self.prev = (q.copy(), qd.copy(), tau.copy(), f_ext.copy())
        return tau


class _FictitiousMaster:
    """Master force (46), derived: shared by the adaptive and the fixed masters."""

    def __init__(self, design, force_filter):
        self.d = design
        self.alpha = filter_coefficient(force_filter, design.dt)
        self.fh_target = np.zeros(2)

    def force(self, chi_m, chi_pred, f_h, fe_pred):
        d = self.d
        self.fh_target = self.fh_target + self.alpha * (f_h - self.fh_target)
        return (d.Theta_gamma_inv @ (d.Theta_phi @ (chi_m - chi_pred) - d.R * self.fh_target)
                + f_h + fe_pred / d.R)

    def acceleration(self, chi_m, f_h, f_m):
        return (f_h - f_m - self.d.b * chi_m[2:4]) / self.d.m                          # (13)


class _AdaptiveMaster:
    def __init__(self, setup):
        g = setup.gains
        self.design = design_for(setup)
        self.local = _Local(setup.master, +1.0, g["covariance"], True, g["acceleration"], setup.dt)
        self.fict = _FictitiousMaster(self.design, g["force_filter"])
        self.theta_e = np.zeros((2, 4))
        self.P_e = g["environment_covariance"] * np.eye(4)
        self.d = setup.forward_delay_steps + setup.backward_delay_steps
        A0 = slave_model_matrix(self.design, self.theta_e)
        self.maps = collections.deque([(A0, np.zeros(4))] * self.d, maxlen=self.d)
        self.last_rx = -1
        self.signals = {}

    def step(self, k, q, qd, qdd, f_h, rx, rx_step):
        d = self.design
        self.local.adapt_on_previous(qd, qdd)
        chi_m = self.local.chi(q, qd)
        chi_s_rx, fe_rx = rx[0:4], rx[4:6]
        if rx_step > self.last_rx:                                                    # (36)-(37)
            self.last_rx = rx_step
            P = self.P_e
            self.P_e = P - np.outer(P @ chi_s_rx, chi_s_rx @ P) / (1 + chi_s_rx @ P @ chi_s_rx)
            self.theta_e = self.theta_e + np.outer(fe_rx - self.theta_e @ chi_s_rx,
                                                   self.P_e @ chi_s_rx)
        chi_pred = chi_s_rx.copy()                                                    # (45)
        for A, b in self.maps:
            chi_pred = A @ chi_pred + b
        fe_pred = self.theta_e @ chi_pred                                             # (34)
        f_m = self.fict.force(chi_m, chi_pred, f_h, fe_pred)                          # (46)
        tau = self.local.torque(q, qd, self.fict.acceleration(chi_m, f_h, f_m), f_h)  # (26)
        self.maps.append((slave_model_matrix(d, self.theta_e),
                          d.Gamma_Rinv @ d.Theta_s @ chi_m))                         # (43)
        self.signals = {"xs_pred": chi_pred[0], "fe_hat_x": fe_pred[0]}
        return tau, f_m, chi_m


class _KnownModelMaster:
    def __init__(self, setup, plant):
        self.design = design_for(setup)
        self.local = _Local(setup.master, +1.0, 1.0, False, "sensor", setup.dt)
        self.fict = _FictitiousMaster(self.design, setup.gains["force_filter"])
        self.plant = plant
        self.d = setup.forward_delay_steps + setup.backward_delay_steps
        self.history = collections.deque([np.zeros(4)] * self.d, maxlen=self.d)
        self.signals = {}

    def step(self, k, q, qd, qdd, f_h, rx, rx_step):
        d = self.design
        chi_m = self.local.chi(q, qd)
        x = rx[0:4].copy()                                                            # (23)-(24)
        for chi_mi in self.history:
            f_s = d.Theta_s @ (chi_mi - x)
            x = d.Phi @ x + d.Gamma_Rinv @ (f_s - self.plant.contact_force(x))
        fe_pred = self.plant.contact_force(x)
        f_m = self.fict.force(chi_m, x, f_h, fe_pred)                                 # (25)
        tau = self.local.torque(q, qd, self.fict.acceleration(chi_m, f_h, f_m), f_h)  # (9)
        self.history.append(chi_m)
        self.signals = {"xs_pred": x[0], "fe_hat_x": fe_pred[0]}
        return tau, f_m, chi_m


class _ImpedanceSlave:
    def __init__(self, setup, adapt):
        g = setup.gains
        self.design = design_for(setup)
        self.local = _Local(setup.slave, -1.0, g.get("covariance", 1.0), adapt,
                            g.get("acceleration", "sensor"), setup.dt)

    def step(self, k, q, qd, qdd, f_e, rx, rx_step):
        d = self.design
        self.local.adapt_on_previous(qd, qdd)
        chi_s = self.local.chi(q, qd)
        f_s = d.Theta_s @ (rx[0:4] - chi_s)                                           # (17)
        xdd = ((f_s - f_e) / d.R - d.b * chi_s[2:4]) / d.m                            # (14)
        tau = self.local.torque(q, qd, xdd, f_e)                                      # (27)
        return tau, f_s, np.concatenate([chi_s, f_e])


class _PDDamping:
    def __init__(self, setup, side):
        g = setup.gains
        arm = setup.master if side == "master" else setup.slave
        self.l1, self.l2 = arm.model.l1, arm.model.l2
        self.x0 = np.asarray(arm.x0, dtype=float)
        self.theta_g = np.asarray(arm.theta_true if g["gravity"] == "exact"
                                  else arm.theta_model, dtype=float)
        self.K, self.B = g[f"{side}_stiffness"], g[f"{side}_damping"]
        self.joint = g["space"] == "joint"
        self.sign = -1.0 if side == "master" else 1.0

    def step(self, k, q, qd, qdd, f, rx, rx_step):
        J = _jac(self.l1, self.l2, q)
        grav = _bias(self.theta_g, q, np.zeros(2))
        if self.joint:
            e = self.K * (q - rx[0:2]) + self.B * qd
            return grav - e, -self.sign * np.linalg.solve(J.T, e), q.copy()
        x = _fk(self.l1, self.l2, q) - self.x0
        fc = self.K * (x - rx[0:2]) + self.B * (J @ qd)
        return grav - J.T @ fc, -self.sign * fc, x


def _controllers(setup, plant, name):
    if name == "adaptive":
        return _AdaptiveMaster(setup), _ImpedanceSlave(setup, True)
    if name == "fixed":
        return _KnownModelMaster(setup, plant), _ImpedanceSlave(setup, False)
    if name == "pd-damping":
        return _PDDamping(setup, "master"), _PDDamping(setup, "slave")
    raise ValueError(f"no reference for controller {name}")


# --------------------------------------------------------------------------- the loop

def run_reference(loop, samples=None, textbook_rls=False):
    """Run a wired :class:`~teledelay.simulation.Loop` with the reference laws.

    Returns the trace (contract columns, plus ``xs_pred`` and ``fe_hat_x`` for the
    masters that predict) for the first ``samples`` samples (all by default), up to and
    including the sample where the run leaves the envelope (as the compiled loop stops).
    ``textbook_rls`` computes (32) before (30) instead of following the compiled
    kernel's order of operations (see ``_Local.adapt_on_previous``). Raises
    :class:`~teledelay.keys.ScenarioError` for what it does not model
    (:func:`check_reference`).
    """
    sc, setup = loop.scenario, loop.setup
    check_reference(sc)
    sim = sc["simulation"]
    dt, substeps = sim["dt"], sim["substeps"]
    n = setup.n_steps if samples is None else min(samples, setup.n_steps)
    plant = _Plant(sc, setup)
    master, slave = _controllers(setup, plant, sc["controller"]["name"])
    for half in (master, slave):
        if hasattr(half, "local"):
            half.local.textbook = textbook_rls
    d1, d2 = setup.channel_forward_steps, setup.channel_backward_steps  # the channel's own
    forward = collections.deque([(-1 - i, loop.master.rest_packet) for i in range(d1)][::-1])
    backward = collections.deque([(-1 - i, loop.slave.rest_packet) for i in range(d2)][::-1])
    y = np.concatenate([setup.master.q0, np.zeros(2), setup.slave.q0, np.zeros(2)])
    qdd_m = np.zeros(2)
    qdd_s = np.zeros(2)
    out = {c: np.zeros(n) for c in TRACE_COLUMNS}
    extra = collections.defaultdict(lambda: np.zeros(n))
    for k in range(n):
        t = k * dt
        chi_m, chi_s, f_h, f_e = plant.forces(t, y)
        rx_step_m, rx_m = backward.popleft()
        rx_step_s, rx_s = forward.popleft()
        tau_m, f_m, tx_m = master.step(k, y[0:2], y[2:4], qdd_m, f_h, rx_m, rx_step_m)
        tau_s, f_s, tx_s = slave.step(k, y[4:6], y[6:8], qdd_s, f_e, rx_s, rx_step_s)
        forward.append((k, tx_m))
        backward.append((k, tx_s))
        dy = plant.derivative(t, y, tau_m, tau_s)                 # accelerometers at t_k+
        qdd_m, qdd_s = dy[2:4], dy[6:8]
        for col, v in zip(TRACE_COLUMNS, (t, *chi_m[0:2], *chi_s[0:2], *f_h, *f_m, *f_s, *f_e)):
            out[col][k] = v
        for name, v in getattr(master, "signals", {}).items():
            extra[name][k] = v
        if _outside(sim, y, chi_m, chi_s, (f_h, f_m, f_s, f_e)):
            n = k + 1
            break
        y = plant.step(t, y, tau_m, tau_s, dt, substeps)
    out.update(extra)
    return {c: v[:n] for c, v in out.items()}


def _outside(sim, y, chi_m, chi_s, forces):
    """The envelope of the compiled record: a non-finite state, a tip faster than
    ``simulation.max_speed``, a force component beyond ``simulation.max_force``."""
    if not np.all(np.isfinite(y)):
        return True
    if not (np.hypot(*chi_m[2:4]) <= sim["max_speed"] and np.hypot(*chi_s[2:4]) <= sim["max_speed"]):
        return True
    return not all(np.all(np.abs(f) <= sim["max_force"]) for f in forces)
