"""The loop, wired in one place, and the simulator that only advances time.

Blocks (each with declared inputs, outputs and state; see their modules)::

             f_h                         chi_m (+ ...)                 f_s
   operator -----> master arm  <-- master half ---> channel fwd ---> slave half --> slave arm <-- environment
     (hand)  <---- (plant)     -->   (ctrl)     <--- channel bwd <---   (ctrl)   <--  (plant)  --> (wall)
             x_m                 tau_m      chi_s, f_e (+ ...)     tau_s        x_s         f_e

Per control period ``k`` (``t_k = k T``):

1. sensors: joint positions and velocities of both arms, the hand force ``f_h`` and
   the contact force ``f_e`` at ``t_k``, and each arm's accelerometer reading taken
   right after the previous torque update (each half's :data:`~teledelay.signals.
   MEASUREMENTS`);
2. each half receives the newest packet the channel holds for it;
3. each half computes its torque (held over the period) and sends its packet, laid out
   as it declares (``sends``; the other half ``receives`` the same layout, checked when
   the loop is built);
4. the plant (both arms, the hand and the wall, all continuous) is integrated over
   ``[t_k, t_k+1]`` with ``substeps`` RK4 steps.

The trace records the state at ``t_k`` and the forces of sample ``k``, one row laid out
by :class:`~teledelay.signals.TraceLayout`. The run stops early when the state leaves
the envelope the scenario allows (non-finite numbers, an end-effector faster than
``simulation.max_speed``, a force of the declared force groups beyond
``simulation.max_force``); what was recorded up to then is kept.

Any arm (:mod:`teledelay.models.arms`) with ``n`` joints and an ``l``-coordinate task:
both arms share the task (``l``) and may differ in their joints.
"""

import math
import time
import warnings
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from ._jit import announce_compilation, inline_kernel, kernel
from .channel import channel_receive, channel_send, delay_samples, make_channel
from .channel.models import make_schedules
from .controllers import CONTROLLERS, LoopSetup, half_step
from .controllers.base import check_packets, make_meas
from .models.arm_setup import arm_setup
from .models.arms import arm_hand, arm_plant_accel, copy_arm
from .models.environment import contact_force, make_environment
from .models.operator import hand_force, operator_from_section
from .scenario import sample_count
from .signals import Layout, TraceLayout

__all__ = ["TRACE_COLUMNS", "Loop", "Simulator", "build_loop", "run_loop", "simulate", "STATUS",
           "trace_columns"]

TRACE_COLUMNS = TraceLayout(2, 2, 2).contract
"""The contract's columns of a planar run (``t,xm,ym,xs,ys,fhx,...,fey``)."""

STATUS = ("completed", "non-finite state", "end-effector speed beyond simulation.max_speed",
          "force beyond simulation.max_force")

World = namedtuple("World", ["master", "master_theta", "master_x0", "slave", "slave_theta",
                             "slave_x0", "operator", "environment", "dt", "substeps",
                             "max_speed", "max_force", "plant", "row", "force_groups"])
World.__doc__ = """The physical part of the loop: both arms (their models, true parameters
``theta`` and start positions ``x0``), the hand and the environment, the plant
integration settings and the declared layouts (``plant``: offsets of ``q_m, qd_m, q_s,
qd_s`` in the plant state; ``row``: offsets of the trace row; ``force_groups``: the
offsets of the force groups the envelope checks)."""


def trace_columns(l, n_master, n_slave):
    """The recorded columns of a run (before the controllers' signals)."""
    return TraceLayout(l, n_master, n_slave).columns


def plant_layout(n_master, n_slave):
    """The plant state ``y``: both arms' joint positions and velocities."""
    return Layout([("q_m", n_master), ("qd_m", n_master), ("q_s", n_slave), ("qd_s", n_slave)])


# --------------------------------------------------------------------------- plant

@inline_kernel
def _derivative(w, t, y, tau_m, tau_s, dy, sc):
    """``dy = f(t, y)`` for the plant ``y = [q_m, qd_m, q_s, qd_s]`` with the torques held.

    The hand force acts on the master (``+J^T f_h``), the contact force on the slave
    (``-J^T f_e``), each from its hand's displacement from the start pose. Leaves each
    hand's position, velocity, Jacobian and force in the scratch (``sc.x_m``, ...).
    """
    o = w.plant
    nm = o.qd_m - o.q_m
    ns = o.qd_s - o.q_s
    q_m = y[o.q_m:o.q_m + nm]
    qd_m = y[o.qd_m:o.qd_m + nm]
    arm_hand(w.master, w.master_x0, q_m, qd_m, sc.x_m, sc.xd_m, sc.J_m)
    hand_force(w.operator, t, sc.x_m, sc.xd_m, sc.f_h)
    for i in range(nm):
        dy[o.q_m + i] = qd_m[i]
    arm_plant_accel(w.master, w.master_theta, q_m, qd_m, tau_m, 1.0, sc.f_h, sc.J_m,
                    dy[o.qd_m:o.qd_m + nm])
    q_s = y[o.q_s:o.q_s + ns]
    qd_s = y[o.qd_s:o.qd_s + ns]
    arm_hand(w.slave, w.slave_x0, q_s, qd_s, sc.x_s, sc.xd_s, sc.J_s)
    contact_force(w.environment, sc.x_s, sc.xd_s, sc.f_e)
    for i in range(ns):
        dy[o.q_s + i] = qd_s[i]
    arm_plant_accel(w.slave, w.slave_theta, q_s, qd_s, tau_s, -1.0, sc.f_e, sc.J_s,
                    dy[o.qd_s:o.qd_s + ns])


@inline_kernel
def _accelerations(w, y, tau_m, tau_s, dy, sc):
    """The joint accelerations of :func:`_derivative` under other torques, at the state
    (and so the hand states and forces) the last ``_derivative`` call left in ``sc``."""
    o = w.plant
    nm = o.qd_m - o.q_m
    ns = o.qd_s - o.q_s
    arm_plant_accel(w.master, w.master_theta, y[o.q_m:o.q_m + nm], y[o.qd_m:o.qd_m + nm], tau_m,
                    1.0, sc.f_h, sc.J_m, dy[o.qd_m:o.qd_m + nm])
    arm_plant_accel(w.slave, w.slave_theta, y[o.q_s:o.q_s + ns], y[o.qd_s:o.qd_s + ns], tau_s,
                    -1.0, sc.f_e, sc.J_s, dy[o.qd_s:o.qd_s + ns])


Scratch = namedtuple("Scratch", ["x_m", "xd_m", "J_m", "f_h", "x_s", "xd_s", "J_s", "f_e",
                                 "k1", "k2", "k3", "k4", "ytmp"])


def _make_scratch(l, n_master, n_slave):
    z = np.zeros
    size = 2 * (n_master + n_slave)
    return Scratch(z(l), z(l), z((l, n_master)), z(l), z(l), z(l), z((l, n_slave)), z(l),
                   z(size), z(size), z(size), z(size), z(size))


@kernel
def _rk4(w, t, y, h, tau_m, tau_s, sc):
    """One classical Runge-Kutta step of length ``h`` in place."""
    size = y.shape[0]
    _derivative(w, t, y, tau_m, tau_s, sc.k1, sc)
    for i in range(size):
        sc.ytmp[i] = y[i] + 0.5 * h * sc.k1[i]
    _derivative(w, t + 0.5 * h, sc.ytmp, tau_m, tau_s, sc.k2, sc)
    for i in range(size):
        sc.ytmp[i] = y[i] + 0.5 * h * sc.k2[i]
    _derivative(w, t + 0.5 * h, sc.ytmp, tau_m, tau_s, sc.k3, sc)
    for i in range(size):
        sc.ytmp[i] = y[i] + h * sc.k3[i]
    _derivative(w, t + h, sc.ytmp, tau_m, tau_s, sc.k4, sc)
    for i in range(size):
        y[i] += h / 6.0 * (sc.k1[i] + 2.0 * sc.k2[i] + 2.0 * sc.k3[i] + sc.k4[i])


@kernel
def integrate_plant(w, t, y, tau_m, tau_s, sc):
    """Advance the plant over one control period with ``w.substeps`` RK4 steps."""
    h = w.dt / w.substeps
    for i in range(w.substeps):
        _rk4(w, t + i * h, y, h, tau_m, tau_s, sc)


# --------------------------------------------------------------------------- loop

Wires = namedtuple("Wires", ["meas_m", "meas_s", "rx_m", "rx_s", "tx_m", "tx_s", "tau_m",
                             "tau_s", "f_m", "f_s"])
Wires.__doc__ = """The signals between the blocks, kept between samples.

``meas_m``, ``meas_s``: each half's measurements (their ``qdd`` is the accelerometer,
read right after each torque update and handed over with the next sample's
measurements); ``tau_m``, ``tau_s`` are the torques held over the current period."""


def _make_wires(loop):
    z = np.zeros
    m, s = loop.master, loop.slave
    return Wires(make_meas(m.n, m.l), make_meas(s.n, s.l), z(m.rx_width), z(s.rx_width),
                 z(m.tx_width), z(s.tx_width), z(m.n), z(s.n), z(m.l), z(s.l))


@inline_kernel
def _put(row, offset, values):
    for i in range(values.shape[0]):
        row[offset + i] = values[i]


@inline_kernel
def _norm(v):
    acc = 0.0
    for i in range(v.shape[0]):
        acc += v[i] * v[i]
    return math.sqrt(acc)


@kernel
def read_sensors(w, y, sc, f_e, meas_m, meas_s):
    """Step 1 of a sample, once the plant has been evaluated at ``t_k`` (the hand states
    and ``f_h`` in ``sc``, the contact force in ``f_e``): each half's joint sensors and
    force. (The accelerometers are read after the torque update.)"""
    o = w.plant
    for i in range(o.qd_m - o.q_m):
        meas_m.q[i] = y[o.q_m + i]
        meas_m.qd[i] = y[o.qd_m + i]
    for i in range(o.qd_s - o.q_s):
        meas_s.q[i] = y[o.q_s + i]
        meas_s.qd[i] = y[o.qd_s + i]
    for i in range(f_e.shape[0]):
        meas_m.force[i] = sc.f_h[i]
        meas_s.force[i] = f_e[i]


@kernel
def record_sample(w, y, sc, wires, f_e, t, row):
    """The trace row of a sample (state at ``t_k``, forces of sample ``k``, laid out as
    ``w.row``) and the envelope on it: returns the status (0: within the envelope)."""
    r = w.row
    row[r.t] = t
    _put(row, r.xm, sc.x_m)
    _put(row, r.xs, sc.x_s)
    _put(row, r.fh, sc.f_h)
    _put(row, r.fm, wires.f_m)
    _put(row, r.fs, wires.f_s)
    _put(row, r.fe, f_e)
    _put(row, r.vm, sc.xd_m)
    _put(row, r.vs, sc.xd_s)
    _put(row, r.qm, wires.meas_m.q)
    _put(row, r.qs, wires.meas_s.q)
    for i in range(y.shape[0]):
        if not math.isfinite(y[i]):
            return 1
    if not (_norm(sc.xd_m) <= w.max_speed and _norm(sc.xd_s) <= w.max_speed):
        return 2
    for g in w.force_groups:
        for i in range(f_e.shape[0]):
            if not abs(row[g + i]) <= w.max_force:
                return 3
    return 0


@kernel
def _run(w, mp, ms, sp, ss, fwd, bwd, y, wires, sc, k0, k1, trace, mlog, slog):
    """Run samples ``k0 .. k1-1``; returns ``(next sample, status)``."""
    meas_m, meas_s = wires.meas_m, wires.meas_s
    rx_m, rx_s, tx_m, tx_s = wires.rx_m, wires.rx_s, wires.tx_m, wires.tx_s
    tau_m, tau_s, f_m, f_s = wires.tau_m, wires.tau_s, wires.f_m, wires.f_s
    o = w.plant
    for k in range(k0, k1):
        t = k * w.dt
        # 1. sensors at t_k (one plant evaluation gives the hand states and forces)
        _derivative(w, t, y, tau_m, tau_s, sc.k1, sc)
        read_sensors(w, y, sc, sc.f_e, meas_m, meas_s)
        # 2. what the channel holds for each side
        rx_step_m = channel_receive(bwd, k, rx_m)
        rx_step_s = channel_receive(fwd, k, rx_s)
        # 3. the two controller halves
        half_step(mp, ms, k, meas_m, rx_m, rx_step_m, tau_m, f_m, tx_m, mlog[k])
        half_step(sp, ss, k, meas_s, rx_s, rx_step_s, tau_s, f_s, tx_s, slog[k])
        channel_send(fwd, k, tx_m)
        channel_send(bwd, k, tx_s)
        # the record, and the envelope on it
        status = record_sample(w, y, sc, wires, sc.f_e, t, trace[k])
        if status != 0:
            return k + 1, status
        # accelerometers, read right after the torque update: qdd(t_k+) under tau_k, at
        # the state and forces of the sensors above
        _accelerations(w, y, tau_m, tau_s, sc.k2, sc)
        for i in range(o.qd_m - o.q_m):
            meas_m.qdd[i] = sc.k2[o.qd_m + i]
        for i in range(o.qd_s - o.q_s):
            meas_s.qdd[i] = sc.k2[o.qd_s + i]
        # 4. the plant over [t_k, t_k+1]
        integrate_plant(w, t, y, tau_m, tau_s, sc)
    return k1, 0


# --------------------------------------------------------------------------- wiring

def _oldest(held, nominal):
    k = np.arange(held.size)
    got = held >= 0
    return int(np.max(k[got] - held[got])) if np.any(got) else int(nominal)


def _plant_parameters(arm):
    """The plant's true parameters: a tuple of floats for the closed-form two-link arm,
    the array of ten per body for a chain."""
    if arm.kind == "two-link":
        return tuple(float(v) for v in arm.theta_true)
    return np.ascontiguousarray(arm.theta_true, dtype=np.float64)


@dataclass
class Loop:
    """Everything one run needs, wired: blocks, channels, initial state, records."""

    scenario: dict
    setup: LoopSetup
    world: World
    master: object
    slave: object
    forward: object
    backward: object
    y0: np.ndarray
    trace_layout: TraceLayout = None
    warnings: list = field(default_factory=list)


def build_loop(scenario):
    """Wire a validated scenario (see :func:`teledelay.scenario.load_scenario`) into a Loop."""
    sim = scenario["simulation"]
    dt = sim["dt"]
    n_steps = sample_count(sim)
    operator = operator_from_section(scenario["operator"])
    env = scenario["environment"]
    environment = make_environment(env["model"], env["wall_x"], env["ke"], env["be"])
    scale = scenario["uncertainty"]["mass_scale"]
    gravity = sim["gravity"]
    master = arm_setup(scenario["master"], scale, gravity)
    slave = arm_setup(scenario["slave"], scale, gravity)
    gains = {k: v for k, v in scenario["controller"].items() if k != "name"}
    forward_held, backward_held = make_schedules(scenario["delay"], n_steps, dt)
    d1 = delay_samples(scenario["delay"]["forward"], dt)
    d2 = delay_samples(scenario["delay"]["backward"], dt)
    setup = LoopSetup(dt=dt, n_steps=n_steps,
                      forward_delay_steps=delay_samples(gains.get("assumed_forward",
                                                                  scenario["delay"]["forward"]), dt),
                      backward_delay_steps=delay_samples(gains.get("assumed_backward",
                                                                   scenario["delay"]["backward"]), dt),
                      impedance_m=scenario["impedance"]["m"],
                      impedance_b=scenario["impedance"]["b"], master=master, slave=slave,
                      environment=environment, l=master.l, gains=gains,
                      channel_forward_steps=d1, channel_backward_steps=d2,
                      max_forward_steps=_oldest(forward_held, d1),
                      max_backward_steps=_oldest(backward_held, d2))
    spec = CONTROLLERS[scenario["controller"]["name"]]
    master_half, slave_half = spec.build(setup)
    check_packets(master_half, slave_half)
    notes = list(spec.check(setup)) if spec.check else []
    forward = make_channel(forward_held, master_half.rest_packet)
    backward = make_channel(backward_held, slave_half.rest_packet)
    trace = TraceLayout(master.l, master.n, slave.n)
    plant = plant_layout(master.n, slave.n)
    world = World(copy_arm(master.model), _plant_parameters(master),
                  tuple(float(v) for v in master.x0), copy_arm(slave.model),
                  _plant_parameters(slave), tuple(float(v) for v in slave.x0), operator,
                  environment, dt, sim["substeps"], sim["max_speed"], sim["max_force"],
                  plant.offsets("PlantOffsets"), trace.offsets(),
                  tuple(trace.layout.offset(g) for g in TraceLayout.FORCES))
    y0 = plant.encode({"q_m": master.q0, "qd_m": np.zeros(master.n), "q_s": slave.q0,
                       "qd_s": np.zeros(slave.n)})
    return Loop(scenario, setup, world, master_half, slave_half, forward, backward, y0, trace,
                notes)


@dataclass
class RawRun:
    trace: np.ndarray
    master_log: np.ndarray
    slave_log: np.ndarray
    n: int
    status: int
    wall_time: float  # s: the compiled loop's own run, without its compilation
    compile_time: float = 0.0  # s: compiling, or loading from the cache, the loop's code


class Simulator:
    """Advances a wired :class:`Loop` in time; it does nothing else.

    The plant state, the wires between the blocks and the records live here, so a run
    can be advanced a few samples at a time (to watch a controller's state between
    samples) and gives exactly what one call for the whole run gives.
    """

    def __init__(self, loop):
        self.loop = loop
        n = loop.setup.n_steps
        self.trace = np.zeros((n, loop.trace_layout.width))
        self.master_log = np.zeros((n, max(len(loop.master.signals), 1)))
        self.slave_log = np.zeros((n, max(len(loop.slave.signals), 1)))
        self.y = loop.y0.copy()
        self.wires = _make_wires(loop)
        self.scratch = _make_scratch(loop.setup.l, loop.master.n, loop.slave.n)
        self.k = 0
        self.status = 0
        self.wall_time = 0.0
        self.compile_time = 0.0

    @property
    def done(self):
        return self.status != 0 or self.k >= self.loop.setup.n_steps

    def advance(self, samples=None):
        """Run ``samples`` more control samples (all that remain by default)."""
        lp = self.loop
        end = lp.setup.n_steps if samples is None else min(self.k + int(samples), lp.setup.n_steps)
        if self.done or end <= self.k:
            return self
        args = self._arguments(end)
        start = time.perf_counter()
        if self.k == 0:  # the first call in a process may compile: say so
            (k, status), compile_time = announce_compilation(
                _run, args, f"the simulation loop for {lp.scenario['controller']['name']}")
        else:
            (k, status), compile_time = _run(*args), 0.0
        self.compile_time += compile_time
        self.wall_time += time.perf_counter() - start - compile_time
        self.k = int(k)
        self.status = int(status)
        return self

    def _arguments(self, end):
        """What the compiled loop is handed to run from the present sample to ``end``."""
        lp = self.loop
        return (lp.world, lp.master.params, lp.master.state, lp.slave.params, lp.slave.state,
                lp.forward, lp.backward, self.y, self.wires, self.scratch, self.k, end,
                self.trace, self.master_log, self.slave_log)

    def raw(self):
        n = self.k
        return RawRun(self.trace[:n], self.master_log[:n, :len(self.loop.master.signals)],
                      self.slave_log[:n, :len(self.loop.slave.signals)], n, self.status,
                      self.wall_time, self.compile_time)


SLOW_RUN = 60.0  # s: runs estimated to take longer are announced before they start


def slow_run_note(scenario):
    """A note with the estimated wall time when a run will take over :data:`SLOW_RUN`.

    Only controllers whose cost per sample grows with the delay declare a cost
    (``ControllerSpec.cost_per_sample``); for the others ``None``.
    """
    spec = CONTROLLERS[scenario["controller"]["name"]]
    if spec.cost_per_sample is None:
        return None
    sim = scenario["simulation"]
    gains = scenario["controller"]
    d = (delay_samples(gains.get("assumed_forward", scenario["delay"]["forward"]), sim["dt"])
         + delay_samples(gains.get("assumed_backward", scenario["delay"]["backward"]), sim["dt"]))
    seconds = sample_count(sim) * spec.cost_per_sample(d)
    if seconds <= SLOW_RUN:
        return None
    return (f"controller {spec.name} rolls its predictor over the whole round trip "
            f"(d = {d} samples) every sample: this run will take about "
            f"{seconds / 60.0:.0f} min ({sample_count(sim)} samples)")


def run_loop(loop):
    """Run a wired loop from its initial state to the end; returns the raw records."""
    return Simulator(loop).advance().raw()


# --------------------------------------------------------------------------- public entry

def simulate(scenario, controller=None, overrides=None):
    """Run one simulation and return its :class:`~teledelay.result.Result`.

    Parameters
    ----------
    scenario : str, path or mapping
        A built-in scenario name (``"paper-fig3"``, ...), a TOML file, or a mapping of
        sections (as in a TOML file).
    controller : str, optional
        Run this controller instead of the scenario's ``controller.name``.
    overrides : mapping, optional
        Dotted keys to values, ``{"delay.forward": 0.3}``, validated like a file.

    Returns
    -------
    Result
        ``.trace`` (column -> 1-D array), ``.metrics`` (the dict of ``metrics.json``),
        ``.stable``. Nothing is written to disk.

    Raises
    ------
    teledelay.ScenarioError
        If the scenario or an override is not valid (the message names the key).
    """
    from .metrics import compute_metrics, impedance_errors
    from .result import Result
    from .scenario import load_scenario

    resolved = load_scenario(scenario, controller=controller, overrides=overrides)
    note = slow_run_note(resolved)
    if note is not None:  # said before the run starts, and kept with its warnings
        warnings.warn(note, RuntimeWarning, stacklevel=2)
    loop = build_loop(resolved)
    if resolved["slave"].get("engine", "builtin") == "mujoco":
        from .engines import run_engine_loop
        raw = run_engine_loop(loop)
    else:
        raw = run_loop(loop)
    trace = {name: raw.trace[:, i].copy() for i, name in enumerate(loop.trace_layout.columns)}
    for i, name in enumerate(loop.master.signals):
        trace[name] = raw.master_log[:, i].copy()
    for i, name in enumerate(loop.slave.signals):
        trace[name] = raw.slave_log[:, i].copy()
    stable = raw.status == 0
    trace.update(impedance_errors(trace, resolved))  # z_m, z_s of Theorem 1
    metrics = compute_metrics(trace, resolved, loop.setup.channel_forward_steps,
                              loop.setup.channel_backward_steps, stable, STATUS[raw.status])
    metrics["saturated_samples_master"] = loop.master.saturated_samples
    metrics["saturated_samples_slave"] = loop.slave.saturated_samples
    metrics["predictor_dropped_maps"] = loop.master.dropped_predictor_maps
    metrics["wall_time"] = raw.wall_time
    metrics["compile_time"] = raw.compile_time
    metrics["real_time_factor"] = (raw.n * loop.setup.dt / raw.wall_time
                                   if raw.wall_time > 0 else None)
    notes = list(loop.warnings)
    if metrics["predictor_dropped_maps"]:
        notes.append(f"the predictor's queue dropped {metrics['predictor_dropped_maps']} maps: "
                     f"no newer packet came for longer than its capacity, so the prediction "
                     f"started later than the held packet's stamp")
    if not stable:
        notes.append(f"the run went unstable at t = {raw.n * loop.setup.dt:.3f} s "
                     f"({STATUS[raw.status]}); stopped early, {raw.n} samples kept")
    for text in notes:
        warnings.warn(text, RuntimeWarning, stacklevel=2)
    metrics["warnings"] = ([note] if note is not None else []) + notes
    return Result(resolved, trace, metrics)


def controller_halves(scenario, controller=None, overrides=None):
    """The two halves of a scenario's controller, ready to be stepped from Python.

    Returns ``(master, slave)``, each a :class:`~teledelay.controllers.ControllerHalf`
    whose :meth:`~teledelay.controllers.ControllerHalf.step` runs one sample of the very
    kernel the simulator runs. The arguments are those of :func:`simulate`.

    Examples
    --------
    >>> import numpy as np, teledelay
    >>> master, slave = teledelay.controller_halves("paper-fig3")
    >>> q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
    >>> cmd = master.step(teledelay.Measurements(q=q0, qd=np.zeros(2), qdd=np.zeros(2),
    ...                   force=np.zeros(2), received=slave.rest_packet, received_step=-1))
    >>> cmd.tau.shape, cmd.packet.shape
    ((2,), (4,))
    """
    from .scenario import load_scenario

    loop = build_loop(load_scenario(scenario, controller=controller, overrides=overrides))
    return loop.master, loop.slave
