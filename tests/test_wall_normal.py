"""The wall's declared normal (``environment.normal``): a plane of any direction, the
paper's x wall its default, and a table under a Panda (``panda-table``)."""

import math

import numpy as np
import pytest

import teledelay
from teledelay.models.environment import contact_force, make_environment, unit_normal

CONTROLLERS = ("adaptive", "fixed", "pd-damping", "wave-variable", "tdpa", "smith",
               "position-force", "position-position")


def test_the_wall_pushes_along_its_normal_only_when_pressed():
    n = np.array([0.6, -0.8])
    env = make_environment("wall", 0.05, 30.0, 1.0, n)
    out = np.zeros(2)
    inside = 0.08 * n + np.array([0.8, 0.6]) * 0.3  # 0.03 m in, and slid along the plane
    contact_force(env, inside, np.zeros(2), out)
    np.testing.assert_allclose(out, 30.0 * 0.03 * n, rtol=1e-12)
    contact_force(env, inside, -2.0 * n, out)  # leaving fast (b v > k p): never pulls
    np.testing.assert_array_equal(out, [0.0, 0.0])
    contact_force(env, -inside, np.zeros(2), out)  # on the free side
    np.testing.assert_array_equal(out, [0.0, 0.0])


def test_the_default_normal_is_the_x_axis_for_a_task_of_any_size():
    env = make_environment("wall", 0.05, 30.0, 1.0)  # no normal, no task size: the x axis
    out = np.full(3, np.nan)
    contact_force(env, np.array([0.06, 0.3, -0.2]), np.zeros(3), out)
    np.testing.assert_allclose(out, [0.3, 0.0, 0.0], rtol=1e-12)


def test_the_default_normal_is_the_x_axis_and_a_declared_one_is_checked():
    np.testing.assert_array_equal(unit_normal(None, 3), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(unit_normal([0, 0, -1], 3), [0.0, 0.0, -1.0])
    for bad, match in (([0, 0, 2], "not a unit vector"), ([1, 0], "2 entries for a task of 3"),
                       ([math.nan, 0, 1], "not finite")):
        with pytest.raises(ValueError, match=match):
            unit_normal(bad, 3)


@pytest.mark.parametrize("value, match", [
    ([0.0, 2.0], r"^environment\.normal: the wall normal \[0\.0, 2\.0\] is not a unit vector"),
    ([1.0, 0.0, 0.0], r"^environment\.normal: .* has 3 entries for a task of 2"),
])
def test_a_bad_normal_is_refused_naming_the_key(value, match):
    with pytest.raises(teledelay.ScenarioError, match=match):
        teledelay.load_scenario("paper-fig3", overrides={"environment.normal": value})


@pytest.mark.parametrize("value", ["[0, 3]", "[1e308, 1e308]"])
def test_a_bad_normal_exits_2_with_one_line(tmp_path, value):
    """In a fresh process, so that a warning NumPy would print shows (as it did for an
    overflowing length)."""
    import subprocess
    import sys

    main = "import sys; from teledelay.cli import main; sys.exit(main(sys.argv[1:]))"
    run = subprocess.run([sys.executable, "-c", main, "run", "paper-fig3", "--set",
                          f"environment.normal={value}", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True)
    err = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(err) == 1, run.stderr
    assert err[0].startswith("teledelay: error: environment.normal: ")
    assert not (tmp_path / "out").exists()


def test_compare_tables_the_forces_along_the_wall_normal(tmp_path):
    from teledelay.compare import compare

    over = {"environment.normal": [0.0, -1.0], "environment.wall_x": 0.1,
            "operator.target": [0.0, -0.2], "simulation.duration": 6.0}
    results = compare("paper-fig3", ["adaptive"], tmp_path, overrides=over)
    m = results[0].metrics
    table = (tmp_path / "metrics.md").read_text()
    row = next(line for line in table.splitlines() if "steady f_e along the wall normal" in line)
    assert float(row.split("|")[3]) == pytest.approx(m["steady_fe_normal"], rel=1e-3)
    assert m["steady_fe_normal"] > 0.1 and m["steady_fex"] == 0.0
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"steady_fe_normal", "steady_fex"} <= set(header)


def test_a_wall_below_the_planar_arm_is_pressed_along_its_normal():
    """paper-fig3 turned: the hand pushes the tip down onto a floor 0.1 m under it."""
    over = {"environment.normal": [0.0, -1.0], "environment.wall_x": 0.1,
            "operator.target": [0.0, -0.2], "simulation.duration": 10.0}
    res = teledelay.simulate("paper-fig3", controller="adaptive", overrides=over)
    m, tr = res.metrics, res.trace
    assert res.stable and m["first_contact_time"] is not None
    # the contact force along -y, none along x; the slave stops at the floor
    assert np.max(np.abs(tr["fex"])) == 0.0 and np.min(tr["fey"]) < -0.3
    last = tr["t"] >= tr["t"][-1] - res.scenario["metrics"]["steady_window"]
    assert m["steady_fe_normal"] == pytest.approx(-np.mean(tr["fey"][last]), rel=1e-12)
    assert m["steady_ys"] == pytest.approx(-(0.1 + m["steady_penetration"]), abs=1e-9)
    # the static wall: f = k_e p; the master feels what the slave pushes with
    assert m["steady_fe_normal"] == pytest.approx(30.0 * m["steady_penetration"], rel=0.02)
    assert m["steady_contact_force_mismatch"] < 0.02
    assert m["max_penetration"] >= m["steady_penetration"] > 0.005


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_panda_table_is_stable_and_the_slave_stops_at_the_table(controller):
    res = teledelay.simulate("panda-table", controller=controller)
    m, tr = res.metrics, res.trace
    assert res.stable, m["status"]
    # over the last 5 s the slave rests on the table, 0.1 m under its start: in contact
    # on every sample, pressed in by at most 5 cm (1.5 N), not slid off along the table
    last = tr["t"] >= tr["t"][-1] - 5.0
    pressed = -tr["zs"][last] - 0.1
    assert np.all(tr["fez"][last] < 0.0)  # the contact force points into the table
    assert 0.0 < pressed.min() and pressed.max() < 0.05
    # the table is frictionless: wave-variable's slave drifts along it (2.9 cm, its
    # position drift, no drift correction by default), the others stay within 1 cm
    along = 0.05 if controller == "wave-variable" else 0.01
    assert abs(m["steady_xs"]) < along and abs(m["steady_ys"]) < along
    assert m["steady_zs"] == pytest.approx(-(0.1 + m["steady_penetration"]), abs=1e-9)
    assert m["steady_fe_normal"] > 0.15 and m["steady_fex"] == 0.0
    # every scheme but wave-variable has settled (its slave, as on panda-wall, still
    # moves by a few millimetres after 20 s)
    assert m["settled"] == (controller != "wave-variable")


def test_the_fixed_masters_coupled_rollout_is_its_per_axis_one_for_an_axis_normal():
    """fixed rolls its known contact law per axis when the normal is a task axis, and all
    axes together otherwise: on an axis normal the two give the same prediction."""
    over = {"environment.normal": [0.0, -1.0], "environment.wall_x": 0.02,
            "operator.target": [0.0, -0.1]}
    per_axis, slave = teledelay.controller_halves("paper-fig3", controller="fixed",
                                                  overrides=over)
    coupled, _ = teledelay.controller_halves("paper-fig3", controller="fixed", overrides=over)
    assert per_axis.params.wall_axis == 1 and per_axis.params.wall_sign == -1.0
    coupled.params = coupled.params._replace(wall_axis=-1, wall_sign=0.0)
    rng = np.random.default_rng(11)
    q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25 - 0.05])  # master: in it
    packet = slave.rest_packet.copy()
    pressed = 0
    for k in range(300):
        packet[:4] = [0.0, -0.01 - 0.0002 * k, 0.0, -0.05]  # the slave, moving into the wall
        meas = teledelay.Measurements(q0 + 0.01 * rng.standard_normal(2), np.zeros(2),
                                      np.zeros(2), np.zeros(2), packet, k - 1)
        a, b = per_axis.step(meas), coupled.step(meas)
        np.testing.assert_allclose(a.force, b.force, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(a.signals, b.signals, rtol=1e-12, atol=1e-15)
        pressed += per_axis.log.decode(a.signals)["fe_hat"][1] < 0.0
    assert pressed > 100  # the predicted slave was in the wall


def test_a_slanted_wall_pushes_along_its_normal_in_a_run():
    n = [0.6, -0.8]
    over = {"environment.normal": n, "environment.wall_x": 0.05,
            "operator.target": [0.12, -0.16], "simulation.duration": 10.0}
    for controller in ("adaptive", "fixed"):
        res = teledelay.simulate("paper-fig3", controller=controller, overrides=over)
        tr, m = res.trace, res.metrics
        assert res.stable and m["first_contact_time"] is not None, controller
        touching = (tr["fex"] != 0.0) | (tr["fey"] != 0.0)
        # f_e is parallel to n on every sample (the wall is frictionless)
        np.testing.assert_allclose(tr["fex"][touching] * n[1], tr["fey"][touching] * n[0],
                                   atol=1e-12)
        assert m["steady_fe_normal"] > 0.1 and m["steady_penetration"] > 0.0
