"""One side's arm as the loop needs it, from its scenario section.

:func:`arm_setup` reads ``[master]`` or ``[slave]`` and returns the
:class:`~teledelay.models.arm_type.ArmSetup` its arm type builds
(:data:`~teledelay.models.arms.ARM_TYPES`): the arm model the plant and the controllers
share, the true parameters the plant integrates, the controllers' (uncertain) starting
model, the start pose and the posture.
"""

import numpy as np

from .arm_type import ArmSetup
from .arms import arm_hand, arm_mass_matrix, arm_type, make_arm_data

__all__ = ["ArmSetup", "arm_setup", "start_dynamics", "plant_parameters"]


def arm_setup(section, mass_scale, gravity):
    """The :class:`ArmSetup` of a validated ``[master]`` / ``[slave]`` section.

    ``gravity``: the scenario's ``simulation.gravity`` (resolved: two or three
    components). Every inertial parameter is linear in the masses when the centres of
    mass and the radii of gyration are kept, so scaling every link's mass and rotational
    inertia by ``mass_scale`` scales the whole parameter vector, in either
    parametrisation.
    """
    setup = arm_type(section["model"]).setup(section, mass_scale, gravity)
    if section.get("max_force") is not None:
        setup.max_force = float(section["max_force"])
    return setup


def plant_parameters(arm):
    """The true parameters of an :class:`ArmSetup` as its plant integrates with them (a
    tuple of floats the compiled two-link plant folds in, an array for a chain)."""
    return arm_type(arm.model).plant_parameters(arm.theta_true)


def start_dynamics(arm):
    """``(M, J)``: the true joint-space inertia (n, n) and the end-effector Jacobian
    (l, n) of an :class:`ArmSetup` at its start pose ``q0``, for checks made before a
    run (the controllers never see the true parameters): ``M`` is the mass matrix of the
    true parameters in the controllers' parametrisation, which the base parameters
    determine exactly."""
    q = np.ascontiguousarray(arm.q0, dtype=np.float64)
    data = make_arm_data(arm.model)
    M = np.zeros((arm.n, arm.n))
    J = np.zeros((arm.l, arm.n))
    arm_mass_matrix(arm.model, data, np.ascontiguousarray(arm.theta_base, dtype=np.float64),
                    q, M)
    arm_hand(arm.model, data, np.zeros(arm.l), q, np.zeros(arm.n), np.zeros(arm.l),
             np.zeros(arm.l), J)
    return M, J
