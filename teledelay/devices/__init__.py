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

Shipped devices: :class:`SimulatedArm` (the package's plant, one side) and the slave
arm and wall in MuJoCo (``[slave] engine = "mujoco"``:
:class:`~teledelay.plants.mujoco.MujocoArm` for the two-link slave,
:class:`~teledelay.plants.mujoco.MujocoURDFArm` for a URDF one). :func:`make_device`
picks one from a scenario.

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

import numpy as np

from .base import Device, DeviceLimits, DeviceState, one_line
from .simulated import SimulatedArm

__all__ = ["Device", "DeviceState", "DeviceLimits", "SimulatedArm", "make_device",
           "device_factory", "open_device", "checked_limits"]


def make_device(loop, side):
    """The device of ``side`` a wired loop's scenario names: for the slave with another
    ``[slave] engine`` than ``"builtin"``, the device that engine registered
    (:func:`teledelay.plants.base.register_engine`; ``"mujoco"``:
    :class:`~teledelay.plants.mujoco.MujocoArm` or
    :class:`~teledelay.plants.mujoco.MujocoURDFArm`), else a :class:`SimulatedArm`."""
    if side == "slave" and loop.engine != "builtin":
        from ..plants.base import engine

        return engine(loop.engine).device(loop)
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
        except (Exception, KeyboardInterrupt, SystemExit) as exc:  # not connected, a wrong
            # argument, its own exit: said in one line (a stop signal's own passes)
            raise ValueError(f"{name!r} could not open the {side} device "
                             f"({one_line(exc)})") from None
        if not isinstance(made, Device):
            raise ValueError(f"{name!r} returned a {type(made).__name__}, not a "
                             f"teledelay.devices.Device")
        device = made
    arm = loop.setup.master if side == "master" else loop.setup.slave
    if (device.n_joints, device.task_dim) != (arm.n, loop.setup.l):
        raise ValueError(f"the device has {device.n_joints} joints and task dimension "
                         f"{device.task_dim}; the scenario's {side} arm {arm.n} and "
                         f"{loop.setup.l}")
    try:
        checked_limits(device, side)
    except ValueError:
        try:  # refused: let it go (a real device would stay connected otherwise)
            device.close()
        except BaseException:  # its close failing changes nothing of the refusal
            pass
        raise
    return device


def checked_limits(device, side):
    """The limits ``device`` declares, checked: a :class:`DeviceLimits` of float64 values.

    ``max_torque`` must be ``n_joints`` numbers, ``max_force`` and ``max_speed`` one
    number each, every one of them positive (``inf``: no limit declared). A NaN, a
    negative or zero limit, a wrong shape or something that is not a number raises
    ValueError naming the device and the field, before anything moves (a NaN limit had
    made the safe state command NaN, a negative one -1 N m on every joint).
    """
    name = f"the {side} device ({type(device).__qualname__})"
    limits = getattr(device, "limits", None)
    if not isinstance(limits, DeviceLimits):
        raise ValueError(f"{name}: limits is {type(limits).__name__}, not a "
                         "teledelay.devices.DeviceLimits")
    shapes = {"max_torque": (int(device.n_joints),), "max_force": (), "max_speed": ()}
    checked = {}
    for field, shape in shapes.items():
        value = getattr(limits, field)
        try:
            kind = np.asarray(value).dtype.kind if value is not None else "O"
        except (TypeError, ValueError):  # ragged, or no array at all
            kind = "O"
        a = np.array(value, dtype=np.float64) if kind in "iuf" else None  # not bool, str
        if a is None or a.shape != shape:
            want = (f"{shape[0]} number{'s' if shape[0] != 1 else ''} (one per joint)"
                    if shape else "one number")
            raise ValueError(f"{name}: limits.{field} = {value!r}: expected {want}")
        if not np.all(a > 0):  # NaN fails too
            raise ValueError(f"{name}: limits.{field} = {value!r}: every limit must be "
                             "positive (inf: no limit)")
        checked[field] = a if shape else float(a)
    return DeviceLimits(**checked)
