"""The MuJoCo slave (``[slave] engine = "mujoco"``): its arm, its wall and its loop."""

import types

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import teledelay  # noqa: E402
from teledelay.devices import SimulatedArm  # noqa: E402
from teledelay.plants.mujoco import (INTEGRATOR, MujocoArm, rendered_wall,  # noqa: E402
                                     slave_mjcf, to_relative)
from teledelay.keys import ScenarioError  # noqa: E402
from teledelay.models import arm as two_link  # noqa: E402
from teledelay.models.environment import contact_force, make_environment  # noqa: E402
from teledelay.scenario import load_scenario  # noqa: E402
from teledelay.schedule import run_devices  # noqa: E402
from teledelay.simulation import Simulator, build_loop, make_plant, run_loop  # noqa: E402

X0 = np.array([-0.1, 0.25])


@pytest.mark.parametrize("m1,m2,l1,l2", [(0.2, 0.2, 0.2, 0.2), (0.5, 0.15, 0.3, 0.22)])
def test_mj_inverse_of_the_generated_arm_is_eq_59(m1, m2, l1, l2):
    dt, substeps = 0.001, 4
    model = mujoco.MjModel.from_xml_string(slave_mjcf(m1, m2, l1, l2, [0.0, -9.81],
                                                      dt / substeps))
    assert model.opt.timestep == dt / substeps
    assert model.opt.integrator == {"RK4": mujoco.mjtIntegrator.mjINT_RK4,
                                    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                                    }[INTEGRATOR]
    assert not model.dof_damping.any() and not model.dof_armature.any()
    data = mujoco.MjData(model)
    arm = teledelay.TwoLinkArm(m1=m1, m2=m2, l1=l1, l2=l2)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        q, qd, qdd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-5, 5, 2), rng.uniform(-50, 50, 2)
        data.qpos[:], data.qvel[:], data.qacc[:] = to_relative(q), to_relative(qd), to_relative(qdd)
        mujoco.mj_inverse(model, data)
        r = data.qfrc_inverse
        tau = np.array([r[0] - r[1], r[1]])  # hinge torques -> absolute-angle torques
        worst = max(worst, np.abs(tau - arm.inverse_dynamics(q, qd, qdd)).max())
    assert worst < 1e-8


def _press(ke, be, force, seconds=3.0):
    """Push the tip into the wall along +x with ``force`` (y held by a PD, no gravity);
    return (penetration, MuJoCo's f_e, the builtin f_e at the same state)."""
    env = make_environment("wall", 0.14, ke, be)
    dt, substeps = 0.001, 4
    slave = MujocoArm(0.2, 0.2, 0.2, 0.2, [0.0, 0.0], dt, substeps, env, X0)
    k_e, b_e, _ = rendered_wall(slave.model)
    assert k_e == pytest.approx(ke, rel=1e-12) and b_e == pytest.approx(be, rel=1e-12)
    q = two_link.inverse_kinematics(0.2, 0.2, X0 + [0.14, 0.0])
    slave.set_state(q, np.zeros(2))
    J, x, v = np.zeros((2, 2)), np.zeros(2), np.zeros(2)
    for _ in range(int(seconds / dt)):
        q, qd = slave.state()
        two_link.forward_kinematics(0.2, 0.2, q, x)
        two_link.jacobian(0.2, 0.2, q, J)
        v[:] = J @ qd
        f = np.array([force - 10.0 * v[0], -400.0 * (x[1] - X0[1]) - 10.0 * v[1]])
        slave.set_torque(J.T @ f)
        mujoco.mj_step(slave.model, slave.data, substeps)
    mujoco.mj_forward(slave.model, slave.data)
    q, qd = slave.state()
    two_link.forward_kinematics(0.2, 0.2, q, x)
    np.testing.assert_allclose(slave.tip()[:2], x, atol=1e-12)
    two_link.jacobian(0.2, 0.2, q, J)
    builtin = np.zeros(2)
    contact_force(env, x - X0, J @ qd, builtin)
    return x[0] - X0[0] - 0.14, slave.contact_force_now().copy(), builtin


def _tip_mass_along_x(q):
    """The two-link tip's inertia along the wall normal, ``1 / (J M^-1 J^T)_xx`` (kg)."""
    arm, z = teledelay.TwoLinkArm(), np.zeros(2)
    M = np.column_stack([arm.inverse_dynamics(q, z, e) - arm.inverse_dynamics(q, z, z)
                         for e in np.eye(2)])
    J = arm.jacobian(q)
    return 1.0 / (J @ np.linalg.solve(M, J.T))[0, 0]


def test_the_soft_contact_adds_7_6_percent_of_the_tips_inertia():
    """What the module docstring says of ``m_a``: 7.6 % of the tip's inertia along the
    normal where paper-fig3's slave rests on the wall (0.147 m from the start), 3.7 %
    at the start pose; not the 1 % that comparing with ``1 / Ahat`` suggested
    (``Ahat`` is MuJoCo's body-level approximation, not the tip's inertia)."""
    env = make_environment("wall", 0.14, 30.0, 1.0)
    slave = MujocoArm(0.2, 0.2, 0.2, 0.2, [0.0, 0.0], 0.001, 4, env, X0)
    _, _, m_a = rendered_wall(slave.model)
    at = {name: m_a / _tip_mass_along_x(two_link.inverse_kinematics(0.2, 0.2, X0 + [dx, 0.0]))
          for name, dx in (("start", 0.0), ("wall", 0.14), ("rest", 0.147))}
    assert at["rest"] == pytest.approx(0.076, abs=0.001)
    assert at["wall"] == pytest.approx(0.0735, abs=0.001)
    assert at["start"] == pytest.approx(0.037, abs=0.001)
    ahat = slave.model.body_invweight0[slave.model.body("link2").id, 0]
    assert m_a * ahat == pytest.approx(0.0101, abs=1e-4)  # the "1 %" of before


@pytest.mark.parametrize("ke,be", [(30.0, 1.0), (300.0, 5.0)])
def test_press_test_renders_the_wall_stiffness(ke, be):
    force = 1.0
    p, fe, builtin = _press(ke, be, force)
    stiffness = force / p
    assert stiffness == pytest.approx(ke, rel=0.2)
    assert stiffness == pytest.approx(ke, rel=1e-3)  # it is exact at rest
    # MuJoCo's f_e has the builtin wall's sign and size on the same state
    assert fe[0] > 0 and abs(fe[1]) < 1e-9
    np.testing.assert_allclose(fe, builtin, rtol=1e-3, atol=1e-9)
    assert fe[0] == pytest.approx(force, rel=1e-3)


def test_the_schedule_run_as_python_on_two_simulated_arms_is_run_loop():
    """The one schedule, run as Python over two devices, gives the compiled run's
    records bit for bit."""
    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 1.5})
    expected = run_loop(build_loop(sc))
    loop = build_loop(sc)
    n, status, trace, mlog, slog = run_devices(loop, SimulatedArm(loop, "master"),
                                               SimulatedArm(loop, "slave"))
    assert n == expected.n == 1500 and status == expected.status == 0
    np.testing.assert_array_equal(trace, expected.trace)
    np.testing.assert_array_equal(mlog, expected.master_log)
    np.testing.assert_array_equal(slog, expected.slave_log)


@pytest.mark.parametrize("integrator", ["implicitfast", "RK4"])
def test_a_period_of_the_slave_is_mj_step(integrator):
    """advance() starts the first step from the command's mj_forward: it is mj_step."""
    env = make_environment("wall", 0.14, 30.0, 1.0)
    a, b = (MujocoArm(0.2, 0.2, 0.2, 0.2, [0.0, -9.81], 0.001, 4, env, X0, 2, integrator)
            for _ in range(2))
    q = two_link.inverse_kinematics(0.2, 0.2, X0 + [0.145, 0.01])
    tau = np.array([0.3, -0.2])
    for s in (a, b):
        s.set_state(q, np.array([0.4, -0.7]))
        s.set_torque(tau)
    assert a.data.ncon == 1
    a.command(tau)
    a.advance(0.001)
    mujoco.mj_step(b.model, b.data, 4)
    mujoco.mj_forward(b.model, b.data)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.data.qvel, b.data.qvel)


@pytest.mark.parametrize("integrator", ["implicitfast", "RK4"])
def test_the_compiled_mujoco_loop_is_the_python_loop_of_step_calls(integrator):
    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 1.5,
                                                "environment.wall_x": 0.02,
                                                "slave.engine": "mujoco"})
    loop = build_loop(sc)
    n, status, trace, mlog, slog = run_devices(loop, SimulatedArm(loop, "master"),
                                               MujocoArm.from_loop(loop, integrator))
    fast = _mujoco_run(sc, integrator)
    fe = loop.trace_layout.columns.index("fex")
    assert n == fast.n == 1500 and status == fast.status == 0
    assert trace[:, fe].max() > 0.05  # the wall was touched
    np.testing.assert_allclose(fast.trace, trace, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(fast.slave_log, slog, rtol=1e-9, atol=1e-10)


def _mujoco_run(sc, integrator):
    """The compiled run of ``sc`` with a MuJoCo slave of ``integrator``."""
    sc = dict(sc, slave=dict(sc["slave"], engine="mujoco"))
    sim = Simulator(build_loop(sc))
    if integrator != INTEGRATOR:  # the scenario has no key for it: a plant of the other
        sim.slave_plant, owner = make_plant(sim.loop, "slave", integrator)
        sim.owners.append(owner)
    return sim.advance().raw()


def test_a_free_motion_with_mujoco_rk4_is_the_builtin_plant():
    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 3.0,
                                                "environment.model": "free"})
    expected = run_loop(build_loop(sc))
    got = _mujoco_run(sc, "RK4")
    np.testing.assert_allclose(got.trace, expected.trace, rtol=0, atol=1e-10)


def test_paper_fig3_with_a_mujoco_slave_stops_at_the_wall_and_reflects_the_force():
    builtin = teledelay.simulate("paper-fig3")
    res = teledelay.simulate("paper-fig3", overrides={"slave.engine": "mujoco"})
    assert res.stable and res.metrics["settled"]
    m = res.metrics
    wall = 0.14
    assert wall < m["steady_xs"] < wall + 0.02
    assert m["steady_fex"] > 0.1
    assert abs(m["steady_fex"] - m["steady_fmx"]) <= 0.1 * m["steady_fex"]
    for key in ("steady_xs", "steady_fex", "steady_fmx"):
        assert m[key] == pytest.approx(builtin.metrics[key], rel=0.02)
    assert res.scenario["slave"]["engine"] == "mujoco"


def test_a_urdf_slave_is_refused_in_one_line():
    loop = types.SimpleNamespace(scenario={"slave": {"model": "urdf", "engine": "mujoco"}})
    with pytest.raises(ScenarioError, match=r"^slave\.engine: "):
        MujocoArm.from_loop(loop)
