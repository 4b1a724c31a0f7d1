"""The continuous plant and its fixed-step RK4 integration."""

import numpy as np

from teledelay.models.arm import base_parameters, mechanical_energy
from teledelay.models.two_link_type import make_two_link
from teledelay.models.environment import make_environment
from teledelay.models.operator import make_operator
from teledelay.plants.rigid import RigidArmModel, make_rigid_arm, rigid_advance


def free_world(g, substeps=4, dt=1e-3, kh=0.0, bh=0.0):
    """The two rigid-arm plants of a loop, the hand (of stiffness ``kh``, damping ``bh``,
    holding still at the start) on the master, free space around the slave."""
    theta = tuple(base_parameters(0.2, 0.2, 0.2, 0.2, g))
    x0 = (0.0, 0.0)
    op = make_operator(kh, bh, [0.0, 0.0], "none")
    master = RigidArmModel(make_two_link(0.2, 0.2), theta, x0, op, 1.0, dt, substeps)
    slave = RigidArmModel(make_two_link(0.2, 0.2), theta, x0, make_environment("free"), -1.0,
                          dt, substeps)
    return (master, slave), theta


def energy(theta, y):
    theta = np.array(theta)
    return (mechanical_energy(theta, y[0:2], y[2:4]), mechanical_energy(theta, y[4:6], y[6:8]))


def run(world, y, seconds):
    """Both arms from ``y = [q_m, qd_m, q_s, qd_s]`` for ``seconds`` at zero torque."""
    plants = [make_rigid_arm(model, y[4 * i:4 * i + 2], y[4 * i + 2:4 * i + 4])
              for i, model in enumerate(world)]
    dt = world[0].dt
    for k in range(int(round(seconds / dt))):
        for p in plants:
            rigid_advance(p, k * dt)
    y[:] = np.concatenate([p.data.y for p in plants])
    return y


def test_free_arm_without_gravity_conserves_energy():
    world, theta = free_world(g=0.0)
    y = np.array([0.3, 1.9, 4.0, -3.0, -0.5, 0.7, -2.0, 5.0])
    e0 = np.array(energy(theta, y))
    run(world, y, 5.0)
    e1 = np.array(energy(theta, y))
    np.testing.assert_allclose(e1, e0, rtol=1e-8)


def test_swinging_arm_with_gravity_conserves_total_energy():
    world, theta = free_world(g=9.81)
    y = np.array([0.0, 0.5, 0.0, 0.0, 1.0, 2.5, 0.0, 0.0])
    e0 = np.array(energy(theta, y))
    run(world, y, 3.0)
    np.testing.assert_allclose(np.array(energy(theta, y)), e0, rtol=1e-7)


def test_integration_converges_at_fourth_order_or_better():
    ref_world, _ = free_world(g=9.81, substeps=64)
    y0 = np.array([0.2, 1.4, 3.0, -2.0, 0.9, 2.2, -1.0, 1.5])
    ref = run(ref_world, y0.copy(), 0.5)
    errs = []
    for substeps in (2, 4):
        w, _ = free_world(g=9.81, substeps=substeps, dt=4e-3)
        errs.append(np.max(np.abs(run(w, y0.copy(), 0.5) - ref)))
    assert errs[0] / errs[1] > 14  # halving the step: 2^4 = 16 for a fourth-order method


def test_hand_damping_dissipates_energy():
    world, theta = free_world(g=0.0, kh=0.0, bh=2.0)
    y = np.array([0.3, 1.9, 4.0, -3.0, -0.5, 0.7, -2.0, 5.0])
    e0 = energy(theta, y)[0]
    run(world, y, 1.0)
    assert energy(theta, y)[0] < 0.5 * e0
