"""The device interface: what a station (or a loop) sees of one side's arm.

:class:`Device` (five calls per control sample: ``read``, ``command`` or ``hold``,
``advance``, plus ``prepare`` and ``close``), the reading it gives
(:class:`DeviceState`) and the limits it declares (:class:`DeviceLimits`). See
:mod:`teledelay.devices` and ``docs/devices.md``.
"""

from abc import ABC, abstractmethod
from typing import NamedTuple, Optional

import numpy as np

__all__ = ["Device", "DeviceState", "DeviceLimits", "DeviceFault", "check_reading",
           "one_line"]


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


class DeviceFault(Exception):
    """A device broke its side of the interface: a call raised, or :meth:`Device.read`
    gave something that is not a :class:`DeviceState` of the declared shapes. The
    message names the device's side, the call and what was wrong."""


def one_line(exc):
    """``"Type: message"`` of an exception, its lines joined by " / " (a device's error
    is said in one line, whatever its message holds)."""
    text = " / ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


_READING = ("q", "qd", "x", "xd", "force")


def _shape(value):
    return getattr(value, "shape", type(value).__name__)


def check_reading(state, n_joints, task_dim, who="the device"):
    """Refuse (:class:`DeviceFault`, its message starting with ``who``) a reading that is
    not a :class:`DeviceState` of ``n_joints`` joint values and ``task_dim`` task values
    (``qdd``: None or ``n_joints``); the values themselves are checked where they are
    used."""
    if not isinstance(state, DeviceState):
        raise DeviceFault(f"{who}'s read returned {type(state).__name__}, not a "
                          "teledelay.devices.DeviceState")
    for name in _READING + (("qdd",) if state.qdd is not None else ()):
        want = (task_dim,) if name in ("x", "xd", "force") else (n_joints,)
        value = getattr(state, name)
        if _shape(value) != want:
            raise DeviceFault(f"{who}'s read: {name} of shape {_shape(value)}, expected "
                              f"{want}")
        if getattr(value, "dtype", None) is None or value.dtype.kind not in "biuf":
            raise DeviceFault(f"{who}'s read: {name} of {value.dtype} values, expected real "
                              "numbers")
