"""Arms from URDF in the loop: the paper's arm written as a URDF, the scenario keys, the
spatial task."""

import warnings

import numpy as np
import pytest

pytest.importorskip("pinocchio")

import teledelay  # noqa: E402
from teledelay import ScenarioError, load_scenario  # noqa: E402
from teledelay.models.arm import inverse_kinematics  # noqa: E402

# the paper's start pose, elbow right, as relative joint angles of the URDF arm
_Q_ABS = inverse_kinematics(0.2, 0.2, [-0.1, 0.25], "right")
PAPER_POSTURE = [float(_Q_ABS[0]), float(_Q_ABS[1] - _Q_ABS[0])]


def paper_arm_as_urdf(**more):
    """Overrides of ``planar-3link`` (the paper's Figure 3 with URDF arms) that put the
    paper's two-link arm, written as a URDF, on both sides."""
    over = {"simulation.gravity": [0.0, -9.81, 0.0]}
    for side in ("master", "slave"):
        over.update({f"{side}.urdf": "paper_two_link", f"{side}.posture": PAPER_POSTURE})
    over.update(more)
    return over


def run(scenario, controller, overrides):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return teledelay.simulate(scenario, controller=controller, overrides=overrides)


def test_the_paper_arm_as_a_urdf_gives_the_two_link_trace_with_an_exact_model():
    duration = {"simulation.duration": 6.0}
    closed = run("paper-fig3", "pd-damping", duration)
    urdf = run("planar-3link", "pd-damping", paper_arm_as_urdf(**duration))
    assert urdf.stable and closed.stable
    for col in ("xm", "ym", "xs", "ys"):
        np.testing.assert_allclose(urdf.trace[col], closed.trace[col], rtol=0, atol=1e-6,
                                   err_msg=col)
    for col in ("fhx", "fmx", "fsx", "fex"):
        np.testing.assert_allclose(urdf.trace[col], closed.trace[col], rtol=0, atol=1e-5,
                                   err_msg=col)
    # relative joint angles in the URDF, absolute ones in eq. (59)
    np.testing.assert_allclose(urdf.trace["qs1"], closed.trace["qs1"], atol=1e-6)
    np.testing.assert_allclose(urdf.trace["qs1"] + urdf.trace["qs2"], closed.trace["qs2"],
                               atol=1e-6)


def _largest_difference(a, b, columns):
    return max(float(np.max(np.abs(a.trace[c] - b.trace[c]))) for c in columns)


POSITIONS = ("xm", "ym", "xs", "ys")
FORCES = ("fhx", "fhy", "fmx", "fmy", "fsx", "fsy", "fex", "fey")


def test_the_adaptive_trace_of_the_paper_arm_as_a_urdf_is_the_two_link_one_with_exact_masses():
    """With the true masses (``uncertainty.mass_scale = 1``) the adaptive estimates have
    nothing to learn in either parametrisation, and the traces agree to rounding."""
    exact = {"uncertainty.mass_scale": 1.0}
    closed = run("paper-fig3", "adaptive", exact)
    urdf = run("planar-3link", "adaptive", paper_arm_as_urdf(**exact))
    assert _largest_difference(urdf, closed, POSITIONS) < 1e-12  # 5e-15 m measured
    assert _largest_difference(urdf, closed, FORCES) < 1e-10  # 5e-13 N measured


def test_with_mass_error_the_adaptive_transient_differs_by_millimetres_and_the_rest_agrees():
    """Under the default 50 % mass error the URDF arm's estimator adapts its base
    parameters (a regressor over other coordinates than eq. (59)'s five, from the same
    scaled masses and prior): the transient differs (1.5 mm in y_s at 0.06 s, 1.3 N in
    the first samples' f_m, measured), the steady state does not (1e-6)."""
    closed = run("paper-fig3", "adaptive", {})
    urdf = run("planar-3link", "adaptive", paper_arm_as_urdf())
    assert 5e-4 < _largest_difference(urdf, closed, POSITIONS) < 3e-3
    assert 0.1 < _largest_difference(urdf, closed, FORCES) < 3.0
    late = closed.trace["t"] > 1.0
    assert max(float(np.max(np.abs(urdf.trace[c][late] - closed.trace[c][late])))
               for c in POSITIONS) < 3e-4
    for key in ("steady_xs", "steady_xm"):
        assert urdf.metrics[key] == pytest.approx(closed.metrics[key], abs=1e-6)
    assert urdf.metrics["steady_fex"] == pytest.approx(closed.metrics["steady_fex"], abs=1e-5)


@pytest.mark.parametrize("overrides, key", [
    ({"slave.model": "urdf", "slave.urdf": "no_such_robot", "slave.tip": "tip"}, "slave.urdf"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "nope", "slave.task": "xy"},
     "slave.tip"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xy",
      "slave.m1": 0.3}, "slave.m1"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xy",
      "slave.posture": [0.1, 0.2]}, "slave.posture"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xy",
      "slave.start": [0.6, 0.0]}, "slave.start"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xyz",
      "slave.start": [-0.1, 0.25, 0.0], "slave.posture": [1.2, 1.2, 0.6],
      "simulation.gravity": [0.0, -9.81, 0.0]}, "slave.task"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xy",
      "simulation.gravity": [0.0, -9.81]}, "simulation.gravity"),
    ({"slave.model": "urdf", "slave.urdf": "planar_3link", "slave.tip": "tip", "slave.task": "xy",
      "slave.joints": ["joint1", "joint9"], "simulation.gravity": [0.0, -9.81, 0.0]},
     "slave.joints"),
    ({"master.urdf": "panda"}, "master.urdf"),
    ({"simulation.gravity": [1.0, -9.81]}, "simulation.gravity"),
])
def test_urdf_arm_keys_are_refused_naming_the_key(overrides, key):
    base = "planar-3link" if overrides.get("slave.model") == "urdf" else "paper-fig3"
    overrides = {k: v for k, v in overrides.items() if k != "slave.model"}
    with pytest.raises(ScenarioError) as info:
        load_scenario(base, overrides=overrides)
    message = str(info.value)
    assert message.startswith(key + ":"), message
    assert "\n" not in message


def test_switching_a_two_link_file_to_urdf_names_the_keys_left_unused():
    """The keys of the other arm model are refused, not silently ignored: a scenario
    file written for the two-link arm cannot be switched to a URDF arm on the command
    line without its ``m1, m2, l1, l2``."""
    with pytest.raises(ScenarioError, match=r"^master\.m1: not used with master\.model"):
        load_scenario("paper-fig3", overrides={"master.model": "urdf"})


def test_a_planar_three_link_slave_resolves_its_defaults():
    sc = load_scenario("planar-3link")
    assert sc["master"]["task"] == "xy" and len(sc["master"]["posture"]) == 3
    loop = teledelay.simulation.build_loop(sc)
    assert loop.setup.master.n == 3 and loop.setup.l == 2
    assert loop.master_model.x0 == tuple(loop.setup.master.x0) and loop.slave_model.sign == -1.0
    assert loop.trace_layout.columns[:13] == teledelay.TRACE_COLUMNS
    panda = load_scenario("panda-wall")
    assert len(panda["master"]["start"]) == 3 and panda["operator"]["target"] == [0.2, 0.0, 0.0]
    spatial = teledelay.simulation.build_loop(panda).trace_layout.columns
    assert spatial[:19] == tuple(
        "t,xm,ym,zm,xs,ys,zs,fhx,fhy,fhz,fmx,fmy,fmz,fsx,fsy,fsz,fex,fey,fez".split(","))


def check_the_paper_claims(m, wall=0.14, ke=30.0):
    """Section 6's claims on a wall run: stable and settled, the slave at the wall, the
    contact force reflected to the operator and the hand force to the slave within 5 %."""
    assert m["stable"] and m["settled"]
    assert wall < m["steady_xs"] < wall + 0.02  # task positions from the start point
    assert m["steady_penetration"] == pytest.approx(m["steady_fex"] / ke, rel=0.05)
    assert m["steady_fex"] > 0.1
    assert m["steady_contact_force_mismatch"] < 0.05
    assert m["steady_slave_force_mismatch"] < 0.05


@pytest.fixture(scope="module")
def adaptive_runs():
    return {"two-link": run("paper-fig3", "adaptive", {}),
            "urdf": run("planar-3link", "adaptive", paper_arm_as_urdf()),
            "planar-3link": run("planar-3link", "adaptive", {})}


def test_the_paper_arm_as_a_urdf_keeps_the_paper_claims_with_adaptation(adaptive_runs):
    """Estimated parameters differ (a base set of the URDF's inertias against eq. 59's
    five), so the adaptation transient may differ; the claims and the steady state do
    not."""
    urdf, closed = adaptive_runs["urdf"].metrics, adaptive_runs["two-link"].metrics
    check_the_paper_claims(urdf)
    for key in ("steady_xs", "steady_xm"):
        assert urdf[key] == pytest.approx(closed[key], abs=1e-3), key
    for key in ("steady_fex", "steady_fhx"):
        assert urdf[key] == pytest.approx(closed[key], rel=0.05), key


def test_a_redundant_planar_arm_keeps_the_paper_claims(adaptive_runs):
    result = adaptive_runs["planar-3link"]
    check_the_paper_claims(result.metrics)
    # the null-space posture term holds the redundant freedom: the joints stay bounded
    # and come to rest
    q = np.column_stack([result.trace[f"qs{i}"] for i in (1, 2, 3)])
    assert np.all(np.isfinite(q)) and np.ptp(q[-1000:], axis=0).max() < 1e-3


@pytest.mark.parametrize("overrides, key", [
    # the planar arms cannot move their tips along z
    ({"master.task": "xyz", "slave.task": "xyz", "master.start": [-0.1, 0.25, 0.0],
      "slave.start": [-0.1, 0.25, 0.0], "operator.target": [0.2, 0.0, 0.0]}, "master.task"),
    # two moving joints for three task coordinates
    ({"master.task": "xyz", "master.joints": ["joint1", "joint2"],
      "master.posture": [1.2, 1.2]}, "master.joints"),
])
def test_an_arm_that_cannot_follow_its_task_is_refused(overrides, key):
    with pytest.raises(ScenarioError) as info:
        load_scenario("planar-3link", overrides=overrides)
    assert str(info.value).startswith(key + ":"), str(info.value)


def test_a_two_link_arm_beside_a_urdf_arm_gets_gravity_in_its_plane():
    import tomllib
    from importlib import resources

    text = (resources.files("teledelay") / "scenarios" / "planar-3link.toml").read_text()
    sections = tomllib.loads(text)
    sections["master"] = {}  # the paper's two-link master
    del sections["simulation"]["gravity"]
    sc = load_scenario(sections)
    assert sc["simulation"]["gravity"] == [0.0, -9.81, 0.0]


@pytest.mark.parametrize("scenario", ["planar-3link", "panda-wall"])
def test_the_posture_torque_of_the_classical_schemes_leaves_the_tip_alone(scenario):
    """``gravity_compensated_torque`` on a redundant arm: with the model right, the
    null-space posture torque gives the tip no acceleration (J M^-1 tau_posture = 0),
    however far the joints are from the posture. A torque-space projector
    ``(I - J^T J^+T) M qdd`` fails this by a factor of the order of one."""
    from teledelay.controllers.local import (end_effector_state, gravity_compensated_torque,
                                             gravity_parameters, make_kinematics)
    from teledelay.models.urdf_type import urdf_arm

    sc = load_scenario(scenario, controller="pd-damping")
    setup = teledelay.simulation.build_loop(sc).setup
    arm, robot = setup.slave, urdf_arm(sc["slave"], sc["simulation"]["gravity"], where="slave")
    lp, ls = make_kinematics(arm, setup.dt, 25.0, 10.0)
    theta = gravity_parameters(arm, "exact")
    rng = np.random.default_rng(7)
    chi, f, tau = np.zeros(2 * arm.l), np.zeros(arm.l), np.zeros(arm.n)
    worst, scale = 0.0, 0.0
    for _ in range(20):
        q = arm.posture + rng.uniform(-0.4, 0.4, arm.n)
        qd = rng.uniform(-0.5, 0.5, arm.n)
        end_effector_state(lp, ls, q, qd, chi)
        gravity_compensated_torque(lp, ls, theta, q, qd, f, tau)
        posture_torque = tau - robot.inverse_dynamics(q, np.zeros(arm.n), np.zeros(arm.n))
        qdd = np.linalg.solve(robot.mass_matrix(q), posture_torque)
        worst = max(worst, np.abs(robot.jacobian(q) @ qdd).max())
        scale = max(scale, np.abs(qdd).max())
    assert scale > 0.1  # the posture term is at work
    assert worst < 1e-9 * scale
