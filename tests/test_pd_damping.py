"""The P+d baseline: its delay-dependent gain condition, and its law."""

import warnings

import numpy as np
import pytest

import teledelay
from teledelay.controllers.pd_damping import gain_condition
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop


def setup_for(**over):
    return build_loop(load_scenario("paper-fig4", controller="pd-damping", overrides=over)).setup


def test_default_gains_meet_the_condition_at_the_paper_delays():
    holds, lhs, rhs = gain_condition(setup_for())
    # 4 * 6 * 6 = 144 > (0.8^2 + 0.8^2) * 10 * 10 = 128
    assert holds and lhs == pytest.approx(144.0) and rhs == pytest.approx(128.0)


def test_violating_gains_warn():
    with pytest.warns(RuntimeWarning, match="delay condition"):
        res = teledelay.simulate("paper-fig4", controller="pd-damping",
                                 overrides={"controller.master_damping": 2.0,
                                            "simulation.duration": 0.2})
    assert any("delay condition" in w for w in res.warnings)


def test_no_warning_when_the_condition_holds():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        teledelay.simulate("paper-fig3", controller="pd-damping",
                           overrides={"simulation.duration": 0.2})


@pytest.mark.parametrize("space", ["task", "joint"])
def test_static_contact_reflects_the_contact_force(space):
    over = {"controller.space": space}
    if space == "joint":  # N m/rad: about the task gains times the squared link length
        over.update({"controller.master_stiffness": 0.4, "controller.slave_stiffness": 0.4,
                     "controller.master_damping": 0.24, "controller.slave_damping": 0.24})
    m = teledelay.simulate("paper-fig3", controller="pd-damping", overrides=over).metrics
    assert m["stable"] and m["steady_fex"] > 0.1
    np.testing.assert_allclose(m["steady_fmx"], m["steady_fex"], rtol=0.02)
    np.testing.assert_allclose(m["steady_fhx"], m["steady_fex"], rtol=0.02)


JOINT = {"controller.space": "joint"}


def _sampled_bound():
    """The damping at which T lambda_max(M^-1 B) = 2 on paper-fig4's arms (joint space)."""
    from teledelay.controllers.pd_damping import sampling_condition

    setup = setup_for(**JOINT)
    holds, rate = sampling_condition(setup, "master")
    assert not holds and rate == pytest.approx(2.265, abs=1e-3)  # default B = 6 N m s/rad
    return 2.0 * setup.gains["master_damping"] / rate


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # asserted from res.warnings
def test_a_damping_the_sample_time_cannot_hold_warns_and_goes_unstable():
    """Joint space with the default gains meets the delay condition (144 > 128) but its
    damping of 6 N m s/rad is beyond what a damper sampled every 1 ms holds on the
    paper's arm (the smallest eigenvalue of M(q0) is 2.6e-3 kg m^2): the sampled loop
    goes unstable within 40 ms. At dt = 0.2 ms the same gains are fine."""
    res = teledelay.simulate("paper-fig4", controller="pd-damping", overrides=JOINT)
    assert not res.stable and res.metrics["simulated_time"] < 0.1
    assert sum("sampled every 0.001 s" in w for w in res.warnings) == 2  # both sides
    fine = teledelay.simulate("paper-fig4", controller="pd-damping",
                              overrides=dict(JOINT, **{"simulation.dt": 2e-4,
                                                       "simulation.duration": 5.0}))
    assert fine.stable and not any("sampled" in w for w in fine.warnings)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # asserted from res.warnings
@pytest.mark.parametrize("factor, stable", [(0.97, True), (1.03, False)])
def test_the_sampled_damping_bound_is_where_the_loop_turns_unstable(factor, stable):
    """3 % on either side of the bound (with a stiffness low enough for the delay
    condition to hold either way): below it the run is stable and says nothing, above it
    warns and goes unstable. (At 0.99 of it the run goes unstable after 16 s: the
    inertia changes along the motion, and the bound is taken at the start pose.)"""
    b = factor * _sampled_bound()
    over = dict(JOINT, **{"controller.master_damping": b, "controller.slave_damping": b,
                          "controller.master_stiffness": 5.0,
                          "controller.slave_stiffness": 5.0})
    res = teledelay.simulate("paper-fig4", controller="pd-damping", overrides=over)
    assert res.stable == stable
    assert any("sampled every" in w for w in res.warnings) == (not stable)
    assert not any("delay condition" in w for w in res.warnings)
