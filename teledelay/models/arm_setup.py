"""One side's arm as the loop needs it, from its scenario section.

:func:`arm_setup` reads ``[master]`` or ``[slave]`` and returns an :class:`ArmSetup`: the
arm model the plant and the controllers share (:mod:`teledelay.models.arms`), the true
parameters the plant integrates, the controllers' (uncertain) starting model, the
start pose and the posture.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import arm as two_link
from .arms import arm_dimensions, make_chain_arm, make_two_link

__all__ = ["ArmSetup", "arm_setup", "start_dynamics"]


@dataclass
class ArmSetup:
    """An arm of the loop.

    Attributes
    ----------
    kind : {"two-link", "urdf"}
    model : the kernel-side arm model (``PlanarTwoLink`` or ``Chain``)
    n, l, p : joints, task coordinates, controller parameters
    theta_true : the plant's parameters (the five of eq. (59), or ten per body)
    theta_base : the true parameters in the controllers' parametrisation (p,)
    theta_model : the controllers' starting model, ``theta_base`` with every mass and
        rotational inertia scaled by ``uncertainty.mass_scale`` (p,)
    x0 : (l,) end-effector start position in the base frame, m
    q0 : (n,) the joint angles of the start pose
    posture : (n,) the joint angles the redundant motion of the controllers is pulled to
    l1, l2 : link lengths of the two-link arm (None for a URDF arm)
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
    l1: float = None
    l2: float = None
    max_force: float = math.inf


def arm_setup(section, mass_scale, gravity):
    """The :class:`ArmSetup` of a validated ``[master]`` / ``[slave]`` section.

    ``gravity``: the scenario's ``simulation.gravity`` (resolved: two or three
    components). Every inertial parameter is linear in the masses when the centres of
    mass and the radii of gyration are kept, so scaling every link's mass and rotational
    inertia by ``mass_scale`` scales the whole parameter vector, in either
    parametrisation.
    """
    if section["model"] == "two-link":
        setup = _two_link(section, mass_scale, -float(gravity[1]))
    else:
        setup = _urdf(section, mass_scale, gravity)
    if section.get("max_force") is not None:
        setup.max_force = float(section["max_force"])
    return setup


def _two_link(section, mass_scale, g):
    l1, l2 = section["l1"], section["l2"]
    theta_true = two_link.base_parameters(section["m1"], section["m2"], l1, l2, g)
    theta_model = two_link.base_parameters(section["m1"] * mass_scale,
                                           section["m2"] * mass_scale, l1, l2, g)
    q0 = two_link.inverse_kinematics(l1, l2, section["start"], section["elbow"])
    model = make_two_link(l1, l2)
    n, l, p = arm_dimensions(model)
    return ArmSetup("two-link", model, n, l, p, theta_true, theta_true.copy(), theta_model,
                    np.array(section["start"], dtype=np.float64), q0, q0.copy(), l1, l2)


def _urdf(section, mass_scale, gravity):
    from ..scenario.arms import start_joints, urdf_arm

    robot = urdf_arm(section, gravity)
    model = make_chain_arm(robot.model, robot.base_columns)
    n, l, p = arm_dimensions(model)
    theta_base = robot.parameters()
    q0 = start_joints(robot, section)
    return ArmSetup("urdf", model, n, l, p, robot.full_parameters(), theta_base,
                    mass_scale * theta_base, np.array(section["start"], dtype=np.float64),
                    q0, np.array(section["posture"], dtype=np.float64))


def start_dynamics(arm):
    """``(M, J)``: the true joint-space inertia (n, n) and the end-effector Jacobian
    (l, n) of an :class:`ArmSetup` at its start pose ``q0``, for checks made before a
    run (the controllers never see the true parameters)."""
    q = np.ascontiguousarray(arm.q0, dtype=np.float64)
    M = np.zeros((arm.n, arm.n))
    J = np.zeros((arm.l, arm.n))
    if arm.kind == "two-link":
        two_link.mass_matrix(np.asarray(arm.theta_true, dtype=np.float64), q, M)
        two_link.jacobian(arm.l1, arm.l2, q, J)
    else:
        from . import chain

        model = arm.model.model
        work = chain.make_work(model)
        chain.chain_mass_matrix(model, work, np.ascontiguousarray(arm.theta_true), q, M)
        chain.chain_jacobian(model, work, q, J)
    return M, J
