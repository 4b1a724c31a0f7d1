"""What an arm type declares, and the arm of a loop built from it.

An arm type (the two-link arm of eq. (59), a URDF chain, ...) is one module that makes
an :class:`ArmType`: its immutable kernel model and how to make one user's data from
it, the kernels of the arm protocol (:mod:`teledelay.models.arms`), its dimensions,
how it reads its scenario keys and checks its reach, and how it builds the
:class:`ArmSetup` of a run. The table of types is :data:`teledelay.models.arms.ARM_TYPES`;
the keys themselves are declared in the scenario schema.

The model is shared by every user and never written; each user (the plant, each
controller half, a device) makes its own data with ``make_data(model)``, the scratch
the kernels write (pinocchio's ``Model``/``Data``, MuJoCo's ``MjModel``/``MjData``).
"""

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["ArmType", "ArmSetup", "KERNELS"]

KERNELS = ("hand", "kinematics", "drift", "regressor", "mass_matrix", "plant_accel")
"""The kernels of the arm protocol every type implements (:mod:`teledelay.models.arms`)."""


@dataclass(frozen=True)
class ArmType:
    """One arm type.

    Attributes
    ----------
    name : the scenario's ``[master]`` / ``[slave]`` ``model``
    model_class : the named tuple of its kernel model (its data's: what ``make_data`` makes)
    kernels : ``{name: kernel}`` for every name of :data:`KERNELS`, each taking
        ``(model, data, ...)`` as the protocol's function of that name
    make_data : ``model -> data``, a user's fresh scratch
    dimensions : ``model -> (n, l, p)``: joints, task coordinates, controller parameters
    joint_positions : ``(model, data, q) -> (k, 3)``: the base, the joints and the tip
    plant_parameters : ``theta_true -> what the plant integrates with``
    planar : whether the type works in the x-y plane (gravity then has two components)
    task_dimension : ``section -> l``
    resolve : ``(section, where, gravity, folder)``: fill the section's defaults that
        depend on the arm and refuse what it cannot be, naming ``<where>.<key>``
    check_reach : ``(section, where, gravity, points, key)``: refuse a start pose or a
        hand reference point the arm cannot reach
    setup : ``(section, mass_scale, gravity) -> ArmSetup``
    """

    name: str
    model_class: type
    kernels: dict
    make_data: Callable
    dimensions: Callable
    joint_positions: Callable
    plant_parameters: Callable
    planar: bool
    task_dimension: Callable
    resolve: Callable
    check_reach: Callable
    setup: Callable

    def __post_init__(self):
        missing = set(KERNELS) - set(self.kernels)
        if missing:
            raise ValueError(f"arm type {self.name!r} lacks the kernels {sorted(missing)}")


@dataclass
class ArmSetup:
    """An arm of the loop, as its type built it from the scenario.

    Attributes
    ----------
    kind : the arm type's name (``[master] model``)
    model : the kernel-side model (immutable; each user makes its data)
    n, l, p : joints, task coordinates, controller parameters
    theta_true : the plant's parameters (the five of eq. (59), or ten per body)
    theta_base : the true parameters in the controllers' parametrisation (p,)
    theta_model : the controllers' starting model, ``theta_base`` with every mass and
        rotational inertia scaled by ``uncertainty.mass_scale`` (p,)
    x0 : (l,) end-effector start position in the base frame, m
    q0 : (n,) the joint angles of the start pose
    posture : (n,) the joint angles the redundant motion of the controllers is pulled to
    max_force : the device limit on the commanded end-effector force, N (inf: none)
    """

    kind: str
    model: object
    n: int
    l: int
    p: int
    theta_true: np.ndarray
    theta_base: np.ndarray
    theta_model: np.ndarray
    x0: np.ndarray
    q0: np.ndarray
    posture: np.ndarray
    max_force: float = math.inf
