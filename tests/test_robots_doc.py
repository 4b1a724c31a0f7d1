"""docs/robots.md, section 4: the adaptive scheme gives the same task-space figures on
different arms (its local controllers impose the same end-effector impedance on every
arm), P+d does not (it leaves each arm's own task-space inertia in the loop)."""

import warnings

import pytest

pytest.importorskip("pinocchio")

import teledelay  # noqa: E402

# the scenario of the section's table: both sides the same arm, task xyz, the wall at
# 0.08 m and the hand target 0.15 m along x, every other key its default
ROBOTS = {
    "ur5": ("tool0", [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]),
    "xarm7": ("link_eef", [0.0, -0.3, 0.0, 1.2, 0.0, 1.5, 0.0]),
}
STEADY = ("steady_xs", "steady_xm", "steady_fex", "steady_fhx")


def scenario(name):
    tip, posture = ROBOTS[name]
    arm = {"model": "urdf", "urdf": name, "tip": tip, "task": "xyz", "posture": posture}
    return {"simulation": {"gravity": [0.0, 0.0, -9.81], "substeps": 1},
            "master": dict(arm), "slave": dict(arm),
            "operator": {"target": [0.15, 0.0, 0.0]},
            "environment": {"wall_x": 0.08}}


def run(name, controller):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = teledelay.simulate(scenario(name), controller=controller)
    assert result.stable
    return result.metrics


def test_adaptive_gives_the_same_steady_state_on_two_arms_and_pd_damping_does_not():
    ur5, xarm7 = run("ur5", "adaptive"), run("xarm7", "adaptive")
    for key in STEADY:  # measured: within 1.3e-6 (steady_fex) of each other
        assert ur5[key] == pytest.approx(xarm7[key], abs=1e-5), key
    assert ur5["steady_fex"] == pytest.approx(0.2472, abs=1e-4)
    assert abs(ur5["settling_time"] - xarm7["settling_time"]) < 0.01  # 7.358 and 7.355 s

    ur5, xarm7 = run("ur5", "pd-damping"), run("xarm7", "pd-damping")
    # P+d's equilibrium is the springs' 0.21 N on every arm; the 8.2 kg task-space
    # inertia of the UR5 (1.3 kg on the xArm7) is still swinging towards it at 20 s
    assert xarm7["steady_fex"] == pytest.approx(0.21, abs=1e-4)  # 0.20996
    assert xarm7["steady_fex"] - ur5["steady_fex"] > 2e-3  # 0.20601 on the UR5
    assert ur5["settling_time"] - xarm7["settling_time"] > 5.0  # 18.29 and 7.15 s
