"""The MuJoCo slave of a URDF arm (``[slave] model = "urdf"``, ``engine = "mujoco"``):
its model is the package's chain of the URDF, its wall renders ``ke`` and ``be`` along
any unit normal, its contact force is MuJoCo's, the device and the compiled plant agree,
and panda-wall runs on it as on the built-in plant."""

import functools
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo slave needs the mujoco extra")
pytest.importorskip("pinocchio", reason="a URDF arm is read with pinocchio: the robots extra")

from teledelay.models.urdf import robot_path  # noqa: E402

try:
    robot_path("panda")
except ValueError as exc:  # example-robot-data is not installed
    pytest.skip(f"needs example-robot-data's Panda ({exc})", allow_module_level=True)

import teledelay  # noqa: E402
from teledelay.cli import main  # noqa: E402
from teledelay.devices import SimulatedArm, make_device  # noqa: E402
from teledelay.keys import ScenarioError  # noqa: E402
from teledelay.models.environment import contact_force, make_environment  # noqa: E402
from teledelay.models.urdf import SerialArm, collision_shapes  # noqa: E402
from teledelay.plants.mujoco import (IMPEDANCE, MujocoPlant, MujocoURDFArm,  # noqa: E402
                                     rendered_wall)
from teledelay.scenario import load_scenario  # noqa: E402
from teledelay.schedule import run_devices  # noqa: E402
from teledelay.simulation import Simulator, build_loop  # noqa: E402

GRAVITY = [0.0, 0.0, -9.81]
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])  # panda-wall's posture
JOINTS6 = [f"panda_joint{i}" for i in range(1, 7)]
X, UP, DOWN = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0)


@functools.lru_cache(maxsize=4)
def _panda(lock7=None):
    """The Panda to its hand's TCP (fingers locked), or with joint 7 locked too."""
    if lock7 is None:
        return SerialArm.from_urdf("panda", "panda_hand_tcp", task="xyz", gravity=GRAVITY)
    return SerialArm.from_urdf("panda", "panda_hand_tcp", joints=JOINTS6, task="xyz",
                               gravity=GRAVITY, lock={"panda_joint7": lock7})


def _device(arm, env, normal=None, q0=None, shapes=(), dt=0.001, substeps=1):
    q0 = READY[:arm.n_joints] if q0 is None else q0
    return MujocoURDFArm(arm, arm.full_parameters(), q0, arm.forward_kinematics(q0), GRAVITY,
                         dt, substeps, env, shapes, normal=normal)


def _free():
    return make_environment("free")


@pytest.mark.parametrize("lock7", [None, 0.6], ids=["seven-joints", "joint7-locked"])
def test_the_mujoco_model_is_the_package_chain_of_the_urdf(lock7):
    """Inertias, joints, locked joints, tip: MuJoCo's inverse dynamics and tip are the
    package chain's; nothing of MuJoCo's own is added (damping, armature, friction,
    limits, geom inertia)."""
    arm = _panda(lock7)
    lock = None if lock7 is None else {"panda_joint7": lock7}
    joints = None if lock7 is None else JOINTS6
    shapes = collision_shapes("panda", "panda_hand_tcp", joints=joints, lock=lock)
    dev = _device(arm, _free(), shapes=shapes)
    m, d = dev.model, dev.data
    n = arm.n_joints
    assert m.nv == n and m.nbody == n + 1
    assert not (m.dof_damping.any() or m.dof_armature.any() or m.dof_frictionloss.any())
    assert not m.jnt_limited.any()
    np.testing.assert_array_equal(m.opt.gravity, GRAVITY)
    assert m.body_mass.sum() == pytest.approx(arm.full_parameters()[::10].sum(), rel=1e-12)
    # the collision meshes are there (links 0 to 7 and the hand; a locked link rides on
    # the body it is locked to), and none of them collides
    assert m.nmesh == 9 and m.ngeom == len(shapes) + 1  # and the tip sphere
    assert {s.link: s.body for s in shapes}["panda_link7"] == n - 1
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(100):
        q, qd, qdd = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-10, 10, n)
        d.qpos[:], d.qvel[:], d.qacc[:] = q, qd, qdd
        mujoco.mj_inverse(m, d)
        worst = max(worst, np.abs(d.qfrc_inverse - arm.inverse_dynamics(q, qd, qdd)).max())
        np.testing.assert_allclose(dev.tip(), arm.forward_kinematics(q), rtol=0, atol=1e-12)
    assert worst < 1e-10  # N m, on torques of up to ~30 N m
    if lock7 is not None:  # the locked links ride on link 6 where pinocchio puts them
        import pinocchio as pin

        full = pin.buildModelFromUrdf(str(robot_path("panda")))
        geometry = pin.buildGeomFromUrdf(full, str(robot_path("panda")),
                                         pin.GeometryType.COLLISION,
                                         package_dirs=[str(robot_path("panda").parents[4])])
        data, placements = full.createData(), geometry.createData()
        q = np.zeros(full.nq)
        q[:6], q[6] = d.qpos, lock7
        pin.updateGeometryPlacements(full, data, geometry, placements, q)
        boxes = [i for i, s in enumerate(shapes) if s.kind == "box"]  # the fingers'
        assert len(boxes) == 8
        for i in boxes:  # (a mesh geom's frame is its mesh's centroid in MuJoCo)
            g = geometry.getGeometryId(geometry.geometryObjects[i].name)
            np.testing.assert_allclose(d.geom_xpos[i], placements.oMg[g].translation,
                                       atol=1e-12)
            np.testing.assert_allclose(d.geom_xmat[i].reshape(3, 3),
                                       placements.oMg[g].rotation, atol=1e-12)


def _pose(arm, displacement, q0=READY):
    """The joint angles that put the tip at ``x0 + displacement``."""
    x0 = arm.forward_kinematics(q0)
    return arm.inverse_kinematics(x0 + np.asarray(displacement), q0=q0, posture=q0)


@pytest.mark.parametrize("normal", [X, UP, DOWN], ids=["x", "ceiling", "table"])
def test_the_wall_plane_is_where_its_normal_says(normal):
    """The sphere's signed distance to the plane is ``-p``, ``p = n . x_s - wall_x``,
    for a normal along x, up (a ceiling the tip pushes up into) and down (a table it
    pushes down on); no contact before the plane."""
    arm = _panda()
    env = make_environment("wall", 0.05, 30.0, 1.0)
    dev = _device(arm, env, normal=normal)
    n = np.array(normal)
    tangent = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.5 else [1.0, 0.0, 0.0])
    tangent /= np.linalg.norm(tangent)
    for p, side in ((-0.01, 0.0), (0.002, 0.03), (0.01, -0.02)):
        q = _pose(arm, (0.05 + p) * n + side * tangent)
        dev.set_state(q, np.zeros(7))
        x_s = dev.read(0.0).x
        assert n @ x_s - 0.05 == pytest.approx(p, abs=1e-9)
        if p < 0:
            assert dev.data.ncon == 0
            continue
        assert dev.data.ncon == 1
        assert dev.data.contact[0].dist == pytest.approx(-p, abs=1e-9)


@pytest.mark.parametrize("normal", [X, UP, DOWN], ids=["x", "ceiling", "table"])
@pytest.mark.parametrize("ke,be", [(30.0, 1.0), (1000.0, 5.0)])
def test_the_wall_renders_ke_be_and_adds_m_a_along_any_normal(normal, ke, be):
    """MuJoCo's soft contact at a state (inverse dynamics: the force of a given
    acceleration): ``f_e = (K_e p + B_e pd + m_a pdd) n`` with ``K_e``, ``B_e`` exactly
    ``ke``, ``be`` and ``m_a = d / ((1 - d) Ahat)`` (MuJoCo's constraint acceleration has
    no ``Jdot qd`` term: ``pdd = n . J qdd``), in the task frame, the builtin sign; for
    n = x, the builtin wall's force on the same state when ``pdd = 0``."""
    arm = _panda()
    env = make_environment("wall", 0.05, ke, be)
    dev = _device(arm, env, normal=normal)
    k_e, b_e, m_a = rendered_wall(dev.model)
    assert (k_e, b_e) == (pytest.approx(ke, rel=1e-12), pytest.approx(be, rel=1e-12))
    ahat = dev.model.body_invweight0[dev.tip_body, 0]
    assert m_a == pytest.approx(IMPEDANCE / ((1 - IMPEDANCE) * ahat), rel=1e-12)
    n = np.array(normal)
    rng = np.random.default_rng(5)
    q = _pose(arm, 0.058 * n)  # 8 mm into the wall
    J = arm.jacobian(q)
    for qd, qdd in ((np.zeros(7), np.zeros(7)), (rng.uniform(-0.2, 0.2, 7), np.zeros(7)),
                    (np.zeros(7), rng.uniform(-2, 2, 7))):
        d = dev.data
        d.qpos[:], d.qvel[:], d.qacc[:] = q, qd, qdd
        mujoco.mj_inverse(dev.model, d)
        x_s = arm.forward_kinematics(q) - arm.forward_kinematics(READY)
        p, pd, pdd = n @ x_s - 0.05, n @ J @ qd, n @ J @ qdd
        expected = max(0.0, ke * p + be * pd + m_a * pdd) * n
        fe = dev.contact_force_now()
        np.testing.assert_allclose(fe, expected, rtol=1e-9, atol=1e-12 * ke)
        if normal == X and not qdd.any():
            builtin = np.zeros(3)
            contact_force(env, x_s, J @ qd, builtin)
            np.testing.assert_allclose(fe, builtin, rtol=1e-9, atol=1e-12)


def _press(normal, ke=300.0, force=3.0, seconds=4.0):
    """Push the tip into the wall along ``normal`` with ``force`` through the device
    (gravity compensated with the URDF's own model, the tip held on the normal's line
    by a tangential PD, a little joint damping); the rest penetration and f_e."""
    arm = _panda()
    env = make_environment("wall", 0.05, ke, 1.0)
    n = np.array(normal)
    q = _pose(arm, 0.05 * n)  # at the surface
    dev = _device(arm, env, normal=normal, q0=READY)
    dev.set_state(q, np.zeros(7))
    line = arm.forward_kinematics(q)
    tangential = np.eye(3) - np.outer(n, n)
    for k in range(int(seconds / dev.dt)):
        s = dev.read(k * dev.dt)
        x = arm.forward_kinematics(s.q)
        J = arm.jacobian(s.q)
        v = J @ s.qd
        f = force * n + tangential @ (400.0 * (line - x) - 20.0 * v) - 30.0 * n * (n @ v)
        dev.command(arm.gravity_torque(s.q) + J.T @ f - 2.0 * s.qd)
        dev.advance(dev.dt)
    s = dev.read(int(seconds / dev.dt) * dev.dt)
    return n @ s.x - 0.05, s.force, float(np.abs(s.qd).max())


@pytest.mark.parametrize("normal", [X, DOWN], ids=["wall", "table"])
def test_pressing_the_panda_into_the_wall_renders_its_stiffness(normal):
    p, fe, speed = _press(normal)
    assert speed < 1e-6  # rad/s: at rest
    assert 3.0 / p == pytest.approx(300.0, rel=1e-4)
    np.testing.assert_allclose(fe, 3.0 * np.array(normal), rtol=0, atol=1e-4)  # 3 N along n


def _panda_wall(**overrides):
    return load_scenario("panda-wall", overrides={"slave.engine": "mujoco", **overrides})


def test_a_urdf_slave_with_mujoco_is_the_engine_s_plant_and_device():
    loop = build_loop(_panda_wall(**{"simulation.duration": 0.1}))
    assert isinstance(make_device(loop, "slave"), MujocoURDFArm)
    sim = Simulator(build_loop(_panda_wall(**{"simulation.duration": 0.1})))
    assert isinstance(sim.slave_plant, MujocoPlant) and sim.slave_plant.amap.shape == (7, 7)
    np.testing.assert_array_equal(sim.slave_plant.amap, np.eye(7))


@pytest.mark.parametrize("scenario, normal", [("panda-wall", "x"), ("panda-table", "z")])
def test_the_compiled_plant_is_the_device_driven_from_python(scenario, normal):
    """The schedule run as Python over the device and the compiled run agree. Each reads
    MuJoCo's contact force its own way (``mj_contactForce``, and the least-squares solve
    of ``qfrc_constraint``: 2e-16 N apart at a contact state), and the adaptive loop
    carries the difference: over these 1.5 s the traces were 8e-13 apart at most (in
    ``f_m``, of up to 50 N), 2e-14 N in ``f_e``, 1e-15 m in ``x_s``. The tolerances are
    the two-link test's, a thousand times above that."""
    sc = load_scenario(scenario, overrides={"slave.engine": "mujoco", "simulation.duration": 1.5,
                                            "environment.wall_x": 0.02})
    loop = build_loop(sc)
    n, status, trace, mlog, slog = run_devices(loop, SimulatedArm(loop, "master"),
                                               MujocoURDFArm.from_loop(loop))
    fast = Simulator(build_loop(sc)).advance().raw()
    columns = loop.trace_layout.columns
    assert n == fast.n == 1500 and status == fast.status == 0
    touched = trace[:, columns.index("fex")] if normal == "x" else -trace[:, columns.index("fez")]
    assert touched.max() > 0.05  # the wall was touched
    np.testing.assert_allclose(fast.trace, trace, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(fast.master_log, mlog, rtol=1e-9, atol=1e-10)


@functools.lru_cache(maxsize=1)
def _panda_runs():
    return (teledelay.simulate("panda-wall", overrides={"slave.engine": "mujoco"}),
            teledelay.simulate("panda-wall"))


def test_panda_wall_with_a_mujoco_slave_settles_where_the_builtin_one_does():
    res, builtin = _panda_runs()
    m, b = res.metrics, builtin.metrics
    assert res.stable and m["settled"] and m["status"] == "completed"
    assert res.scenario["slave"]["engine"] == "mujoco"
    assert m["steady_fex"] > 0.3
    assert abs(m["steady_fex"] - m["steady_fmx"]) <= 0.01 * m["steady_fex"]
    for key in ("steady_xs", "steady_ys", "steady_zs"):
        assert abs(m[key] - b[key]) < 1e-3  # m
    assert m["steady_fex"] == pytest.approx(b["steady_fex"], rel=1e-3)


def test_panda_table_with_a_mujoco_slave_rests_where_the_builtin_one_does():
    """The table under the tip (normal -z) as a MuJoCo plane: the same steady state."""
    res = teledelay.simulate("panda-table", overrides={"slave.engine": "mujoco"})
    builtin = teledelay.simulate("panda-table")
    m, b = res.metrics, builtin.metrics
    assert res.stable and m["settled"] and m["status"] == "completed"
    assert m["steady_fe_normal"] > 0.3 and np.max(np.abs(res.trace["fex"])) < 1e-12  # N
    assert abs(m["steady_fe_normal"] - m["steady_fm_normal"]) <= 0.01 * m["steady_fe_normal"]
    for key in ("steady_xs", "steady_ys", "steady_zs"):
        assert abs(m[key] - b[key]) < 1e-3  # m
    assert m["steady_zs"] == pytest.approx(-(0.1 + m["steady_penetration"]), abs=1e-9)


def test_the_soft_contact_adds_a_few_percent_of_the_panda_tips_inertia():
    """``m_a`` against the tip's inertia along the normal, ``1 / (n^T J M^-1 J^T n)``,
    where panda-wall's MuJoCo slave rests on the wall (docs: the module docstring)."""
    res, _ = _panda_runs()
    arm = _panda()
    q = np.array([res.trace[f"qs{i}"][-1] for i in range(1, 8)])
    J = arm.jacobian(q)
    along_x = 1.0 / (J @ np.linalg.solve(arm.mass_matrix(q), J.T))[0, 0]
    loop = build_loop(_panda_wall(**{"simulation.duration": 0.1}))
    dev = MujocoURDFArm.from_loop(loop)
    _, _, m_a = rendered_wall(dev.model)
    assert m_a == pytest.approx(0.0439, abs=1e-4)  # kg
    assert along_x == pytest.approx(1.028, abs=0.001)  # kg
    assert m_a / along_x == pytest.approx(0.0427, abs=0.0005)  # 4.3 %
    # 1 % of MuJoCo's body-level 1 / Ahat (4.3 kg), not of the tip's inertia
    assert m_a * dev.model.body_invweight0[dev.tip_body, 0] == pytest.approx(0.0101, abs=1e-4)


def _dae_urdf(tmp_path):
    """The Panda's URDF with link 7's collision mesh the COLLADA file of its visual mesh,
    which pinocchio reads and MuJoCo does not."""
    urdf = robot_path("panda")
    dae = urdf.parents[1] / "meshes" / "visual" / "link7.dae"
    text = urdf.read_text()
    stl = "package://example-robot-data/robots/panda_description/meshes/collision/link7.stl"
    assert stl in text
    path = tmp_path / "panda_dae.urdf"
    path.write_text(text.replace(stl, str(dae)))
    return path


def urdf_dae(path):
    return robot_path("panda").parents[1] / "meshes" / "visual" / "link7.dae"


def test_a_urdf_mujoco_cannot_build_is_refused_in_one_line(tmp_path, capfd):
    path = _dae_urdf(tmp_path)
    load_scenario("panda-wall", overrides={"slave.urdf": str(path)})  # builtin: fine
    with pytest.raises(ScenarioError, match=r"^slave\.urdf: MuJoCo cannot build the arm: "):
        _panda_wall(**{"slave.urdf": str(path)})
    capfd.readouterr()
    status = main(["run", "panda-wall", "--set", "slave.engine=mujoco", "--set",
                   f'slave.urdf="{path}"', "--out", str(tmp_path / "out")])
    err = capfd.readouterr().err.strip()
    assert status == 2
    assert err.count("\n") == 0
    assert err.endswith("slave.urdf: MuJoCo cannot build the arm: no decoder found for mesh "
                        f"file '{urdf_dae(path)}'")
    assert not (tmp_path / "out").exists()


def test_a_missing_collision_mesh_is_refused_naming_the_urdf(tmp_path):
    path = _dae_urdf(tmp_path)
    path.write_text(path.read_text().replace("link7.dae", "no-such-mesh.stl"))
    with pytest.raises(ScenarioError, match=r"^slave\.urdf: .*no-such-mesh"):
        _panda_wall(**{"slave.urdf": str(path)})


def test_the_normal_must_be_a_unit_vector_of_the_task():
    arm = _panda()
    env = make_environment("wall", 0.05, 30.0, 1.0)
    for bad in ((1.0, 1.0, 0.0), (1.0, 0.0), (math.nan, 0.0, 1.0)):
        with pytest.raises(ValueError, match="^the wall normal "):
            _device(arm, env, normal=bad)
