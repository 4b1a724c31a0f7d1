"""The plants of the loop: each side's arm and what it touches, one back-end per module.

==========================  ==========================================================
:mod:`.rigid`               the package's own arm, RK4, with the hand or the wall
:mod:`.mujoco`              the slave's two-link arm and its wall in MuJoCo, compiled
:mod:`.device`              any :class:`~teledelay.devices.Device`, driven from Python
==========================  ==========================================================

Every back-end gives the three calls of :mod:`.base` (``plant_sense``,
``plant_command``, ``plant_advance``); the one sample schedule of
:mod:`teledelay.schedule` drives any pair of them. A new back-end is one module that
registers its plant type (:func:`.base.register_plant`) and one line here.
"""

from . import device, mujoco, rigid
from .base import is_plant, plant_advance, plant_command, plant_sense, register_plant

__all__ = ["plant_sense", "plant_command", "plant_advance", "register_plant", "is_plant",
           "rigid", "mujoco", "device"]
