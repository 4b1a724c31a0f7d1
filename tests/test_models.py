"""The operator's hand and the environment."""

import numpy as np
import pytest

import teledelay
from teledelay.models.environment import contact_force, make_environment
from teledelay.models.operator import hand_force, hand_reference, make_operator, waypoint_rows


def ref(op, t):
    x, xd = np.zeros(2), np.zeros(2)
    hand_reference(op, t, x, xd)
    return x, xd


@pytest.mark.parametrize("kind", ["ramp", "smooth", "sine", "waypoints"])
def test_reference_velocity_is_the_derivative_of_its_position(kind):
    op = make_operator(5.0, 0.7, [0.2, -0.1], kind, onset=0.3, rise_time=1.2, frequency=0.7,
                       waypoints=[[0.0, 0.0, 0.0], [1.0, 0.1, 0.05], [2.5, 0.15, -0.02]])
    h = 1e-6
    for t in np.linspace(0.05, 3.0, 37):
        x1, _ = ref(op, t - h)
        x2, _ = ref(op, t + h)
        _, xd = ref(op, t)
        np.testing.assert_allclose(xd, (x2 - x1) / (2 * h), atol=1e-6)


@pytest.mark.parametrize("rows", [
    [[0.5, 0.0, 0.0], [1.0, 0.1, 0.05], [2.5, 0.15, -0.02]],
    [[0.0, 0.01, 0.02, 0.03], [1.0, 0.1, 0.05, -0.1], [3.0, -0.2, 0.0, 0.4]],
])
def test_waypoints_pass_through_their_rows_and_hold_outside_them(rows):
    # the rows are kept one after the other in one flat array: each axis must read its
    # own column of its own row, in a 2-D and a 3-D task
    rows = np.array(rows)
    l = rows.shape[1] - 1
    op = make_operator(5.0, 0.7, [0.0] * l, "waypoints", waypoints=rows)
    np.testing.assert_array_equal(waypoint_rows(op), rows)

    def at(t):
        x, xd = np.zeros(l), np.zeros(l)
        hand_reference(op, t, x, xd)
        return x, xd

    for r in range(len(rows)):
        np.testing.assert_allclose(at(rows[r, 0])[0], rows[r, 1:], atol=1e-15)
    for r in range(len(rows) - 1):
        mid = 0.5 * (rows[r, 0] + rows[r + 1, 0])
        x, xd = at(mid)
        np.testing.assert_allclose(x, 0.5 * (rows[r, 1:] + rows[r + 1, 1:]), atol=1e-15)
        np.testing.assert_allclose(xd, (rows[r + 1, 1:] - rows[r, 1:])
                                   / (rows[r + 1, 0] - rows[r, 0]), atol=1e-12)
    assert np.array_equal(at(rows[0, 0] - 0.3)[0], rows[0, 1:])
    assert np.array_equal(at(rows[-1, 0] + 5.0)[0], rows[-1, 1:])
    assert not at(rows[-1, 0] + 5.0)[1].any()


def test_step_ramp_smooth_reach_the_target():
    target = [0.2, 0.05]
    step = make_operator(5, 0.7, target, "step", onset=0.5)
    assert np.all(ref(step, 0.49)[0] == 0) and np.allclose(ref(step, 0.5)[0], target)
    for kind in ("ramp", "smooth"):
        op = make_operator(5, 0.7, target, kind, rise_time=2.0)
        np.testing.assert_allclose(ref(op, 1.0)[0], np.array(target) / 2)
        np.testing.assert_allclose(ref(op, 2.5)[0], target)


def test_pd_hand_and_the_form_3_with_a_non_passive_force():
    op = make_operator(5.0, 0.7, [0.2, 0.0], "step")
    out = np.zeros(2)
    hand_force(op, 1.0, np.array([0.05, 0.01]), np.array([0.1, 0.0]), out)
    np.testing.assert_allclose(out, [5 * 0.15 - 0.7 * 0.1, -5 * 0.01])
    # eq. (3): f_h = alpha_0 - K_h x_m - B_h xd_m
    op3 = make_operator(5.0, 0.7, [0.0, 0.0], "none", alpha0=[0.3, 0.0])
    hand_force(op3, 1.0, np.array([0.05, 0.01]), np.array([0.1, 0.0]), out)
    np.testing.assert_allclose(out, [0.3 - 5 * 0.05 - 0.7 * 0.1, -5 * 0.01])


def test_form_3_drives_the_loop_to_its_equilibrium():
    # no reference, a constant push alpha_0 = 0.5 N: in free space the hand rests where
    # K_h x_m = alpha_0 (0.1 m), and the slave follows
    m = teledelay.simulate("paper-fig3", overrides={
        "operator.reference": "none", "operator.alpha0": [0.5, 0.0], "environment.model": "free",
        "simulation.duration": 30.0}).metrics
    assert m["stable"] and m["first_contact_time"] is None
    assert m["steady_xm"] == pytest.approx(0.1, abs=2e-3)
    assert m["steady_xs"] == pytest.approx(0.1, abs=2e-3)


def test_the_wall_pushes_and_never_pulls():
    env = make_environment("wall", wall_x=0.14, ke=30.0, be=1.0)
    out = np.zeros(2)
    contact_force(env, np.array([0.13, 0.0]), np.array([1.0, 0.0]), out)
    assert out.tolist() == [0.0, 0.0]  # not touching
    contact_force(env, np.array([0.15, 0.2]), np.array([0.1, 3.0]), out)
    np.testing.assert_allclose(out, [30 * 0.01 + 0.1, 0.0])  # spring-damper, along x only
    contact_force(env, np.array([0.15, 0.0]), np.array([-1.0, 0.0]), out)
    assert out.tolist() == [0.0, 0.0]  # leaving fast: would pull, so zero
    free = make_environment("free")
    contact_force(free, np.array([0.5, 0.0]), np.array([1.0, 0.0]), out)
    assert out.tolist() == [0.0, 0.0]
