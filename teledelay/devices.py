"""The one interface between a station (or a loop) and its arm: :class:`Device`.

A device is one side's arm and what it touches: the master with the operator's hand
on it, or the slave with its environment. Whatever stands behind it (the package's own
plant, MuJoCo, a real haptic device through its SDK), the loop sees the same five
calls per control sample, in this order (``docs/devices.md``)::

    s = device.read(t)        # sensors at t_k: q, qd, the last qdd, the hand, the force
    ...                       # the controller half steps on s; the limits are checked
    device.command(tau)       # the torque to hold from t_k on (or device.hold(tau_g))
    device.advance(dt)        # a simulated device integrates [t_k, t_k+1]; a real one
                              # does nothing: its time is real

Shipped devices: :class:`SimulatedArm` (the package's plant, one side) and
:class:`~teledelay.engines.mujoco_slave.MujocoArm` (the slave arm and wall in MuJoCo,
``[slave] engine = "mujoco"``). :func:`make_device` picks one from a scenario.

Who computes the gravity torque of the safe state
    The station does, with the controller's own model of the arm (the parameters its
    local law uses now, the adaptive estimate included), and hands it to
    :meth:`Device.hold`. The controller's model is the only model of the arm the loop
    is entitled to: a simulated device knows the *true* parameters, which no controller
    is given (a safe state computed from them would hold better in simulation than it
    can on hardware), and a real device's adapter knows only its SDK. A device whose
    SDK has its own gravity compensation (Force Dimension's ``dhdSetGravityCompensation``)
    may use it in :meth:`~Device.hold` instead of the torque it is given; the shipped
    devices apply the torque given, which keeps the live numbers those of ``run``.
"""

from abc import ABC, abstractmethod
from typing import NamedTuple, Optional

import numpy as np

__all__ = ["Device", "DeviceState", "DeviceLimits", "SimulatedArm", "make_device",
           "device_factory"]


class DeviceState(NamedTuple):
    """One reading of a device (:meth:`Device.read`), SI units, the task's frame.

    Attributes
    ----------
    q : ndarray, shape (n_joints,)
        Joint positions, rad (or m for a prismatic joint).
    qd : ndarray, shape (n_joints,)
        Joint velocities.
    qdd : ndarray, shape (n_joints,), or None
        The accelerometer: the joint accelerations measured right after the last
        :meth:`Device.command` (``t_k+`` of the previous sample, the simulator's
        convention, see :class:`teledelay.controllers.Measurements`); zeros before the
        first command; None for a device that has no such measurement (the station
        then hands the controller a backward difference of ``qd``).
    x : ndarray, shape (task_dim,)
        End-effector position, m, from the start pose (``x - x0``).
    xd : ndarray, shape (task_dim,)
        End-effector velocity, m/s.
    force : ndarray, shape (task_dim,)
        The force sensor, N: the operator's hand force on the master, the contact force
        on the slave (positive when the wall pushes back: the sign of
        :func:`teledelay.models.environment.contact_force`).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: Optional[np.ndarray]
    x: np.ndarray
    xd: np.ndarray
    force: np.ndarray


class DeviceLimits(NamedTuple):
    """What a device declares it can take; the station checks every sample against it
    before anything reaches the device.

    Attributes
    ----------
    max_torque : ndarray, shape (n_joints,)
        Largest joint torque magnitude, per joint, N m (``inf``: no limit declared).
    max_force : float
        Largest end-effector force component, N, commanded or sensed.
    max_speed : float
        Largest end-effector speed, m/s.
    """

    max_torque: np.ndarray
    max_force: float
    max_speed: float


class Device(ABC):
    """One side's arm, as the station and the loops see it.

    Attributes
    ----------
    n_joints : int
        Joints (the width of ``q``, ``qd``, ``tau``).
    task_dim : int
        Task-space dimension (the width of ``x``, ``xd``, ``force``).
    limits : DeviceLimits
        What the device declares (checked by the station, never by the device alone).
    """

    n_joints: int
    task_dim: int
    limits: DeviceLimits

    @abstractmethod
    def read(self, t: float) -> DeviceState:
        """The sensors at the sample time ``t`` (s, the loop's clock ``k T``).

        Under the torque held since the last :meth:`command`. The arrays are the
        caller's (copies). A simulated device is at ``t`` because it has been advanced in
        lockstep (it raises ``RuntimeError`` if not); a real device reads now.
        """

    @abstractmethod
    def command(self, tau: np.ndarray) -> None:
        """Hold the joint torques ``tau`` (n_joints,), N m, from now until the next call.

        The station calls it at most once per sample, after the limits are checked. A
        device with an accelerometer reads it right after the torque update (the next
        :meth:`read`'s ``qdd``).
        """

    @abstractmethod
    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass: a simulated device integrates its arm (and what it
        touches) over ``[t, t + dt]`` under the held torque; a real device does nothing.
        """

    def hold(self, tau_gravity: np.ndarray) -> None:
        """Enter the safe state: zero force at the end effector, the arm held against
        gravity by ``tau_gravity`` (the station's gravity torque, see the module
        docstring). By default :meth:`command` of it; a device with its own gravity
        compensation may use that instead."""
        self.command(tau_gravity)

    def prepare(self) -> None:
        """Load whatever the first sample needs (compiled kernels, a connection's first
        exchange) without moving the arm; called once before the clocks are aligned."""

    def close(self) -> None:
        """Release the device (a real one: leave it in its safe state and disconnect)."""


class SimulatedArm(Device):
    """One side of the package's own plant: the simulator's arm, hand and wall.

    It integrates the simulator's plant (:func:`teledelay.simulation.integrate_plant`,
    RK4, ``simulation.substeps`` steps per period) on the whole joint state
    ``y = [q_m, qd_m, q_s, qd_s]`` with the other side frozen: put back to its start pose
    at rest after every period, its torque zero. The two arms are not coupled in the
    plant (the master's derivative reads only the master's state and the hand, the
    slave's only the slave's state and the wall), so this side's numbers are exactly
    those of the simulation, bit for bit, with no second copy of the arm, hand and wall
    models to keep in step; the frozen side costs one more arm evaluation per RK4 stage.

    Parameters
    ----------
    loop : teledelay.simulation.Loop
        The wired loop (:func:`teledelay.simulation.build_loop`).
    side : {"master", "slave"}
    """

    def __init__(self, loop, side):
        from .simulation import _make_scratch

        if side not in ("master", "slave"):
            raise ValueError(f"side must be master or slave, not {side!r}")
        self.side = side
        w = loop.world
        self.world = w
        self.dt = float(w.dt)
        o = w.plant
        nm, ns = o.qd_m - o.q_m, o.qd_s - o.q_s
        master = side == "master"
        if master:
            iq, iqd, nj = o.q_m, o.qd_m, nm
            other = np.r_[o.q_s:o.q_s + ns, o.qd_s:o.qd_s + ns]
        else:
            iq, iqd, nj = o.q_s, o.qd_s, ns
            other = np.r_[o.q_m:o.q_m + nm, o.qd_m:o.qd_m + nm]
        self._q, self._qd = slice(iq, iq + nj), slice(iqd, iqd + nj)
        self.n_joints = int(nj)
        self.task_dim = int(loop.setup.l)
        self.y = loop.y0.copy()
        self._other = other
        self._y_other = self.y[other].copy()
        self._tau_m, self._tau_s = np.zeros(nm), np.zeros(ns)
        self._tau = self._tau_m if master else self._tau_s
        self._dy = np.zeros(self.y.size)
        self._sc = sc = _make_scratch(loop.setup.l, nm, ns)
        self._x, self._xd = (sc.x_m, sc.xd_m) if master else (sc.x_s, sc.xd_s)
        self._force = sc.f_h if master else sc.f_e
        self._qdd = np.zeros(nj)
        self._k = 0
        self.limits = DeviceLimits(np.full(nj, np.inf), float(w.max_force),
                                   float(w.max_speed))

    @property
    def time(self):
        """The device's own time, s: ``k dt`` after ``k`` calls of :meth:`advance`."""
        return self._k * self.dt

    def _check_time(self, t):
        if abs(t - self.time) > 0.5 * self.dt:
            raise RuntimeError(f"read at t = {t!r} s, but the simulated arm is at "
                               f"{self.time!r} s (advance it in lockstep)")

    def read(self, t):
        from .simulation import _derivative

        self._check_time(t)
        y = self.y
        _derivative(self.world, self.time, y, self._tau_m, self._tau_s, self._dy, self._sc)
        return DeviceState(y[self._q].copy(), y[self._qd].copy(), self._qdd.copy(),
                           self._x.copy(), self._xd.copy(), self._force.copy())

    def command(self, tau):
        from .simulation import _derivative

        self._tau[:] = tau
        # the accelerometer right after the torque update, at this state
        _derivative(self.world, self.time, self.y, self._tau_m, self._tau_s, self._dy,
                    self._sc)
        self._qdd[:] = self._dy[self._qd]

    def advance(self, dt):
        from .simulation import integrate_plant

        if abs(dt - self.dt) > 1e-12 * self.dt:
            raise ValueError(f"a simulated arm advances by its period {self.dt!r} s, "
                             f"not {dt!r}")
        integrate_plant(self.world, self.time, self.y, self._tau_m, self._tau_s, self._sc)
        self.y[self._other] = self._y_other  # the other side stays frozen
        self._k += 1

    def prepare(self):
        """Compile (or load) the plant's kernels on a copy of the state."""
        from .simulation import _derivative, _make_scratch, integrate_plant

        y = self.y.copy()
        o = self.world.plant
        sc = _make_scratch(self.task_dim, o.qd_m - o.q_m, o.qd_s - o.q_s)
        dy = np.zeros(y.size)
        _derivative(self.world, 0.0, y, self._tau_m, self._tau_s, dy, sc)
        integrate_plant(self.world, 0.0, y, self._tau_m, self._tau_s, sc)


def make_device(loop, side):
    """The device of ``side`` a wired loop's scenario names: a
    :class:`~teledelay.engines.mujoco_slave.MujocoArm` for the slave with
    ``[slave] engine = "mujoco"``, else a :class:`SimulatedArm`."""
    if side == "slave" and loop.scenario["slave"].get("engine", "builtin") == "mujoco":
        from .engines.mujoco_slave import MujocoArm

        return MujocoArm.from_loop(loop)
    return SimulatedArm(loop, side)


def device_factory(spec):
    """The factory ``MODULE:CALLABLE`` names (``teledelay station --device``).

    The callable is called as ``factory(loop, side)`` with the wired
    :class:`~teledelay.simulation.Loop` and ``"master"`` or ``"slave"``, and must return
    a :class:`Device`. A :class:`Device` subclass whose constructor takes
    ``(loop, side)`` is such a callable (:class:`SimulatedArm` is one:
    ``teledelay.devices:SimulatedArm``). Raises ValueError, naming what is wrong, when
    the module cannot be imported or has no such callable.
    """
    import importlib

    module, sep, name = str(spec).partition(":")
    if not sep or not module or not name:
        raise ValueError(f"{spec!r} is not MODULE:CALLABLE (e.g. mylab.devices:Phantom)")
    try:
        found = importlib.import_module(module)
    except Exception as exc:  # an adapter's own import error is the user's to see
        raise ValueError(f"cannot import {module!r} ({type(exc).__name__}: {exc})") from None
    factory = found
    for part in name.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise ValueError(f"module {module!r} has no {name!r}")
    if not callable(factory):
        raise ValueError(f"{spec!r} is not callable")
    return factory


def open_device(device, loop, side):
    """A :class:`Device` for ``side``: ``device`` itself when it is one, the result of
    ``device(loop, side)`` when it is a factory, else the scenario's own
    (:func:`make_device`). Raises ValueError when a factory fails or gives something
    else, or a device whose joints or task dimension are not the scenario's arm's."""
    if device is None:
        device = make_device(loop, side)
    elif not isinstance(device, Device):
        name = getattr(device, "__qualname__", device)
        try:
            made = device(loop, side)
        except Exception as exc:  # a device not connected, a wrong argument: said in one line
            raise ValueError(f"{name!r} could not open the {side} device "
                             f"({type(exc).__name__}: {exc})") from None
        if not isinstance(made, Device):
            raise ValueError(f"{name!r} returned a {type(made).__name__}, not a "
                             f"teledelay.devices.Device")
        device = made
    arm = loop.setup.master if side == "master" else loop.setup.slave
    if (device.n_joints, device.task_dim) != (arm.n, loop.setup.l):
        raise ValueError(f"the device has {device.n_joints} joints and task dimension "
                         f"{device.task_dim}; the scenario's {side} arm {arm.n} and "
                         f"{loop.setup.l}")
    return device
