"""The plant protocol: one side's arm and what it touches, behind three calls.

A *plant* is one side of the loop as the sample schedule (:mod:`teledelay.schedule`)
sees it: the master arm with the operator's hand on it, or the slave arm with its
environment. Whatever simulates it (the package's own RK4 arm, MuJoCo, a device
driven from Python), the schedule makes the same three calls per control sample, in
this order::

    plant_sense(plant, t, meas, x, xd)   # sensors at t_k under the torque held
    ...                                  # both halves step, the channels, the record
    plant_command(plant, tau, meas)      # hold tau from t_k; the accelerometer at t_k+
    plant_advance(plant, t)              # [t_k, t_k+1] under the held torque

``plant_sense`` writes the joint sensors ``meas.q``, ``meas.qd`` and the force sensor
``meas.force`` (the hand force on the master, the contact force on the slave), and the
end effector's displacement from its start pose ``x`` and velocity ``xd`` (l,).
``plant_command`` writes the accelerometer ``meas.qdd`` (read right after the torque
update, which the halves get with the next sample's measurements). A plant whose
accelerometer is read with the sensors (a device) writes ``meas.qdd`` in
``plant_sense`` instead; the schedule cannot tell the difference.

A back-end registers its three kernels against its plant's type with
:func:`register_plant`; the three functions below then call the right ones, in a
compiled schedule (resolved when it is compiled, like the controller halves of
:func:`teledelay.controllers.half_step`) and from Python alike.

A back-end that simulates the slave in place of the built-in plant is an *engine*
(``[slave] engine = NAME``): it registers, with :func:`register_engine`, how to make its
plant and its device from a wired loop, and :func:`teledelay.simulation.make_plant` and
:func:`teledelay.devices.make_device` find it by the scenario's name (:func:`engine`).
"""

from collections import namedtuple

from numba.core import types
from numba.extending import overload

__all__ = ["register_plant", "plant_sense", "plant_command", "plant_advance",
           "is_plant", "register_engine", "engine", "Engine"]

_BACKENDS = {}
_ENGINES = {}

Engine = namedtuple("Engine", ["plant", "device"])
Engine.__doc__ = """An engine of the slave: ``plant(loop, integrator=None)`` gives ``(plant,
owner)`` (the owner keeps the plant's memory alive), ``device(loop)`` a
:class:`~teledelay.devices.Device` at the loop's start state."""


def register_engine(name, plant, device):
    """Declare the engine ``name`` (``[slave] engine = name``): how to make its plant
    and its device from a wired loop (see :data:`Engine`)."""
    _ENGINES[name] = Engine(plant, device)


def engine(name):
    """The :data:`Engine` registered as ``name``; KeyError naming the known ones."""
    try:
        return _ENGINES[name]
    except KeyError:
        raise KeyError(f"no slave engine {name!r} (registered: "
                       f"{', '.join(sorted(_ENGINES)) or 'none'})") from None


def register_plant(plant_type, sense, command, advance):
    """Declare the three kernels of the plants of type ``plant_type``."""
    _BACKENDS[plant_type] = (sense, command, advance)


def is_plant(obj):
    """Whether ``obj`` is of a registered plant type."""
    return type(obj) in _BACKENDS


def _backend(plant_type, which):
    if not isinstance(plant_type, types.BaseNamedTuple):
        return None
    found = _BACKENDS.get(plant_type.instance_class)
    return None if found is None else found[which]


def plant_sense(plant, t, meas, x, xd):
    """The sensors at ``t_k`` (see the module docstring)."""
    _BACKENDS[type(plant)][0](plant, t, meas, x, xd)


def plant_command(plant, tau, meas):
    """Hold ``tau`` (n,) from now; the accelerometer into ``meas.qdd``."""
    _BACKENDS[type(plant)][1](plant, tau, meas)


def plant_advance(plant, t):
    """Integrate (or let pass) one control period from ``t``."""
    _BACKENDS[type(plant)][2](plant, t)


@overload(plant_sense)
def _plant_sense_compiled(plant, t, meas, x, xd):
    impl = _backend(plant, 0)
    if impl is None:
        return None
    return lambda plant, t, meas, x, xd: impl(plant, t, meas, x, xd)


@overload(plant_command)
def _plant_command_compiled(plant, tau, meas):
    impl = _backend(plant, 1)
    if impl is None:
        return None
    return lambda plant, tau, meas: impl(plant, tau, meas)


@overload(plant_advance)
def _plant_advance_compiled(plant, t):
    impl = _backend(plant, 2)
    if impl is None:
        return None
    return lambda plant, t: impl(plant, t)
