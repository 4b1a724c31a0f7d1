"""The loop, wired in one place, and the simulator that only advances time.

Blocks (each with declared inputs, outputs and state; see their modules)::

             f_h                         chi_m (+ ...)                 f_s
   operator -----> master arm  <-- master half ---> channel fwd ---> slave half --> slave arm <-- environment
     (hand)  <---- (plant)     -->   (ctrl)     <--- channel bwd <---   (ctrl)   <--  (plant)  --> (wall)
             x_m                 tau_m      chi_s, f_e (+ ...)     tau_s        x_s         f_e

:func:`build_loop` wires a scenario into a :class:`Loop`: the two controller halves,
the two channels with their precomputed schedules, the models of both plants and the
envelope of the record. :class:`Simulator` gives each side its plant (the built-in
RK4 arm of :mod:`teledelay.plants.rigid`, or the MuJoCo slave of
:mod:`teledelay.plants.mujoco` for ``[slave] engine = "mujoco"``) and advances them with
the one sample schedule of :mod:`teledelay.schedule`; it does nothing else.

The trace records the state at ``t_k`` and the forces of sample ``k``, one row laid out
by :class:`~teledelay.signals.TraceLayout`. The run stops early when the state leaves
the envelope the scenario allows (non-finite numbers, an end-effector faster than
``simulation.max_speed``, a force of the declared force groups beyond
``simulation.max_force``); what was recorded up to then is kept.

Any arm (:mod:`teledelay.models.arms`) with ``n`` joints and an ``l``-coordinate task:
both arms share the task (``l``) and may differ in their joints.
"""

import os
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ._jit import announce_compilation
from .channel import delay_samples, make_channel
from .channel.models import make_schedules
from .controllers import CONTROLLERS, LoopSetup
from .controllers.base import check_packets
from .controllers.bounds import input_bounds
from .models.arm_setup import arm_setup, plant_parameters
from .models.environment import make_environment
from .models.operator import operator_from_section
from .plants.rigid import RigidArmModel, make_rigid_arm
from .scenario import sample_count
from .schedule import STATUS, Envelope, make_wires, run_samples
from .signals import TraceLayout

__all__ = ["TRACE_COLUMNS", "Loop", "Simulator", "build_loop", "run_loop", "simulate", "STATUS",
           "trace_columns", "make_plant", "controller_halves", "slow_run_note"]

TRACE_COLUMNS = TraceLayout(2, 2, 2).contract
"""The contract's columns of a planar run (``t,xm,ym,xs,ys,fhx,...,fey``)."""


def trace_columns(l, n_master, n_slave):
    """The recorded columns of a run (before the controllers' signals)."""
    return TraceLayout(l, n_master, n_slave).columns


# --------------------------------------------------------------------------- wiring

def _oldest(held, nominal):
    k = np.arange(held.size)
    got = held >= 0
    return int(np.max(k[got] - held[got])) if np.any(got) else int(nominal)


@dataclass
class Loop:
    """Everything one run needs, wired: blocks, channels, plant models, records.

    ``master_model``, ``slave_model``: the built-in plants' models
    (:data:`~teledelay.plants.rigid.RigidArmModel`: the arm, its true parameters, its
    start tip and the hand or the wall on it); ``envelope``: the record's layout and
    bounds (:data:`~teledelay.schedule.Envelope`). The controller halves and the
    channels hold the run's state and change as it runs: a Loop runs once (``used``
    says whether it has), and a second :class:`Simulator` on it is refused.
    """

    scenario: dict
    setup: LoopSetup
    master: object
    slave: object
    forward: object
    backward: object
    master_model: RigidArmModel
    slave_model: RigidArmModel
    envelope: Envelope
    trace_layout: TraceLayout = None
    warnings: list = field(default_factory=list)
    used: bool = False

    def claim(self):
        """Mark the loop as running; refuse it when it has run already."""
        if self.used:
            raise RuntimeError("this Loop has run already (its halves and channels hold "
                               "that run's state): wire a fresh one with build_loop")
        self.used = True

    def side(self, name):
        """``(plant model, arm setup)`` of the ``"master"`` or the ``"slave"``."""
        if name == "master":
            return self.master_model, self.setup.master
        if name == "slave":
            return self.slave_model, self.setup.slave
        raise ValueError(f"side must be master or slave, not {name!r}")

    @property
    def engine(self):
        """What simulates the slave: ``"builtin"`` or ``"mujoco"`` (``slave.engine``)."""
        return self.scenario["slave"].get("engine", "builtin")


def build_loop(scenario):
    """Wire a validated scenario (see :func:`teledelay.scenario.load_scenario`) into a Loop."""
    sim = scenario["simulation"]
    dt = sim["dt"]
    n_steps = sample_count(sim)
    operator = operator_from_section(scenario["operator"])
    env = scenario["environment"]
    environment = make_environment(env["model"], env["wall_x"], env["ke"], env["be"],
                                   env["normal"])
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
    for half, other in ((master_half, slave_half), (slave_half, master_half)):
        half.bound_inputs(input_bounds(half, other.sends, setup, sim["max_speed"],
                                       sim["max_force"], sim["duration"]))
    notes = list(spec.check(setup)) if spec.check else []
    forward = make_channel(forward_held, master_half.rest_packet)
    backward = make_channel(backward_held, slave_half.rest_packet)
    trace = TraceLayout(master.l, master.n, slave.n)
    substeps = sim["substeps"]
    master_model = RigidArmModel(master.model, plant_parameters(master),
                                 tuple(float(v) for v in master.x0), operator, 1.0, dt,
                                 substeps)
    slave_model = RigidArmModel(slave.model, plant_parameters(slave),
                                tuple(float(v) for v in slave.x0), environment, -1.0, dt,
                                substeps)
    envelope = Envelope(dt, trace.offsets(), sim["max_speed"], sim["max_force"],
                        tuple(trace.layout.offset(g) for g in TraceLayout.FORCES))
    return Loop(scenario, setup, master_half, slave_half, forward, backward, master_model,
                slave_model, envelope, trace, notes)


def make_plant(loop, side, integrator=None):
    """A fresh plant for ``side`` of a wired loop, at its start state: ``(plant, owner)``.

    The built-in rigid arm (:mod:`teledelay.plants.rigid`) for the master, and for the
    slave with ``[slave] engine = "builtin"``; for another engine the plant that engine
    registered (:func:`teledelay.plants.base.register_engine`: ``"mujoco"``, the MuJoCo
    slave of :mod:`teledelay.plants.mujoco`), integrated by the engine's
    ``integrator`` (MuJoCo's: default
    :data:`teledelay.plants.mujoco.INTEGRATOR`). ``owner`` is what the plant's memory
    belongs to and must be kept alive with it (the MuJoCo model and data), or None.
    """
    model, arm = loop.side(side)
    if side == "slave" and loop.engine != "builtin":
        from .plants.base import engine

        return engine(loop.engine).plant(loop, integrator)
    return make_rigid_arm(model, arm.q0), None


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
    """A run advanced in time, a few samples at a time or all at once.

    Parameters
    ----------
    scenario : str, path, mapping, or Loop
        What :func:`simulate` takes (a built-in name, a TOML file, a mapping of
        sections), or a loop already wired by :func:`build_loop`.
    controller : str, optional
        Run this controller instead of the scenario's ``controller.name``.
    overrides : mapping, optional
        Dotted keys to values, validated like a file.

    Each side's plant (the scenario's ``slave.engine`` honoured), the wires between the
    blocks and the records live here; the compiled schedule of
    :mod:`teledelay.schedule` advances them. Advancing in pieces gives exactly the
    trace of one :func:`simulate` call, for every engine.

    Examples
    --------
    >>> import teledelay
    >>> sim = teledelay.Simulator("paper-fig3", overrides={"simulation.duration": 1.0})
    >>> _ = sim.advance(400)
    >>> sim.k, sim.done
    (400, False)
    >>> sim.advance().done, sim.result().metrics["status"]
    (True, 'completed')
    """

    def __init__(self, scenario, controller=None, overrides=None):
        if isinstance(scenario, Loop):
            if controller is not None or overrides is not None:
                raise TypeError("a wired Loop takes no controller or overrides: wire it "
                                "from the scenario with them")
            loop = scenario
        else:
            from .scenario import load_scenario

            loop = build_loop(load_scenario(scenario, controller=controller,
                                            overrides=overrides))
        loop.claim()
        self.loop = loop
        self.note = slow_run_note(loop.scenario)
        if self.note is not None:  # said before the run starts, and kept in metrics
            _warn(self.note)
        self._result = None
        n = loop.setup.n_steps
        self.trace = np.zeros((n, loop.trace_layout.width))
        self.master_log = np.zeros((n, max(len(loop.master.signals), 1)))
        self.slave_log = np.zeros((n, max(len(loop.slave.signals), 1)))
        self.wires = make_wires(loop.master, loop.slave)
        self.master_plant, master_owner = make_plant(loop, "master")
        self.slave_plant, slave_owner = make_plant(loop, "slave")
        self.owners = [master_owner, slave_owner]  # what the plants' memory belongs to
        self.k = 0
        self.status = 0
        self.wall_time = 0.0
        self.compile_time = 0.0

    @property
    def done(self):
        """Whether the run has ended: every sample run, or the envelope left."""
        return self.status != 0 or self.k >= self.loop.setup.n_steps

    def advance(self, samples=None):
        """Run ``samples`` more control samples (all that remain by default); returns self."""
        lp = self.loop
        if samples is not None and (isinstance(samples, (bool, np.bool_)) or not isinstance(
                samples, (int, np.integer)) or samples < 0):
            raise ValueError(f"samples: expected a whole number >= 0 of samples to run, "
                             f"got {samples!r}")
        end = lp.setup.n_steps if samples is None else min(self.k + int(samples), lp.setup.n_steps)
        if self.done or end <= self.k:
            return self
        args = self._arguments(end)
        start = time.perf_counter()
        if self.k == 0:  # the first call in a process may compile: say so
            what = ("the MuJoCo-slave loop" if lp.engine == "mujoco"
                    else "the simulation loop")
            (k, status), compile_time = announce_compilation(
                run_samples, args, f"{what} for {lp.scenario['controller']['name']}")
        else:
            (k, status), compile_time = run_samples(*args), 0.0
        self.compile_time += compile_time
        self.wall_time += time.perf_counter() - start - compile_time
        self.k = int(k)
        self.status = int(status)
        return self

    def _arguments(self, end):
        """What the compiled schedule is handed to run from the present sample to ``end``."""
        lp = self.loop
        return (lp.envelope, self.master_plant, self.slave_plant, lp.master.params,
                lp.master.state, lp.slave.params, lp.slave.state, lp.forward, lp.backward,
                self.wires, self.k, end, self.trace, self.master_log, self.slave_log)

    def raw(self):
        """The records of the samples run so far (:class:`RawRun`)."""
        n = self.k
        return RawRun(self.trace[:n], self.master_log[:n, :len(self.loop.master.signals)],
                      self.slave_log[:n, :len(self.loop.slave.signals)], n, self.status,
                      self.wall_time, self.compile_time)

    def result(self):
        """The :class:`~teledelay.result.Result` of the run, once it is :attr:`done`.

        What :func:`simulate` returns: the trace (every column, the halves' signals,
        ``z_m``, ``z_s``), the metrics and the warnings (also issued here).
        """
        if not self.done:
            raise RuntimeError(f"the run is at sample {self.k} of {self.loop.setup.n_steps}: "
                               "advance it to its end first")
        if self._result is None:  # made (and its warnings issued) once
            self._result = _result(self.loop, self.raw(), self.note)
        return self._result


def _result(loop, raw, note):
    from .metrics import compute_metrics, impedance_errors
    from .result import Result

    resolved = loop.scenario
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
        _warn(text)
    metrics["warnings"] = ([note] if note is not None else []) + notes
    return Result(resolved, trace, metrics)


_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep


def _warn(text):
    """A RuntimeWarning said from the first line outside the package that led here (the
    user's call of simulate, Simulator or result), whatever the calls in between."""
    frame, level = sys._getframe(1), 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(
            _PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    warnings.warn(text, RuntimeWarning, stacklevel=level)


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

    See Also
    --------
    Simulator : the same run, advanced a few samples at a time.
    """
    return Simulator(scenario, controller=controller, overrides=overrides).advance().result()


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
