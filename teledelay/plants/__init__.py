"""The plants of the loop: each side's arm and what it touches, one back-end per module.

==========================  ==========================================================
:mod:`.rigid`               the package's own arm, RK4, with the hand or the wall
:mod:`.mujoco`              the slave (two-link or any URDF arm) and its wall in MuJoCo
:mod:`.device`              any :class:`~teledelay.devices.Device`, driven from Python
==========================  ==========================================================

Every back-end gives the three calls of :mod:`.base` (``plant_sense``,
``plant_command``, ``plant_advance``); the one sample schedule of
:mod:`teledelay.schedule` drives any pair of them. A new back-end is one module that
registers its plant type (:func:`.base.register_plant`) and one line here; a back-end
that stands in for the built-in slave (an engine, ``[slave] engine = NAME``) registers
its plant and device factories too (:func:`.base.register_engine`), and its name is a
choice of the ``slave.engine`` key.
"""

from . import device, mujoco, rigid
from .base import (engine, is_plant, plant_advance, plant_command, plant_sense,
                   register_engine, register_plant)

__all__ = ["plant_sense", "plant_command", "plant_advance", "register_plant", "is_plant",
           "register_engine", "engine", "rigid", "mujoco", "device"]
