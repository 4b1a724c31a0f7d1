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
