"""``teledelay.Simulator``: a run advanced in pieces is the run of one ``simulate`` call,
for every engine; it honours ``slave.engine``."""

import importlib.util

import numpy as np
import pytest

import teledelay
from teledelay.plants.mujoco import MujocoTwoLink
from teledelay.plants.rigid import RigidArm
from teledelay.scenario import load_scenario
from teledelay.simulation import Simulator, build_loop

needs_mujoco = pytest.mark.skipif(importlib.util.find_spec("mujoco") is None,
                                  reason="needs the mujoco package")
needs_pinocchio = pytest.mark.skipif(importlib.util.find_spec("pinocchio") is None,
                                     reason="needs the robots extra")

CASES = [
    pytest.param("paper-fig3", "adaptive", {"simulation.duration": 1.5}, id="builtin"),
    pytest.param("paper-fig3", "position-force",
                 {"simulation.duration": 1.5, "slave.engine": "mujoco",
                  "environment.wall_x": 0.02}, id="mujoco", marks=needs_mujoco),
    pytest.param("planar-3link", "pd-damping", {"simulation.duration": 1.0}, id="chain",
                 marks=needs_pinocchio),
]


@pytest.mark.parametrize("scenario, controller, overrides", CASES)
def test_advancing_in_pieces_gives_the_trace_of_one_call(scenario, controller, overrides):
    whole = teledelay.simulate(scenario, controller=controller, overrides=overrides)
    sim = teledelay.Simulator(scenario, controller=controller, overrides=overrides)
    pieces = [1, 2, 97, 400, 3]
    for n in pieces:
        sim.advance(n)
        assert not sim.done
    assert sim.k == sum(pieces)
    got = sim.advance().result()
    assert sim.done and sim.k == whole.trace["t"].size
    assert list(got.trace) == list(whole.trace)
    for name, values in whole.trace.items():
        np.testing.assert_array_equal(got.trace[name], values, err_msg=name)
    skip = {"wall_time", "compile_time", "real_time_factor"}
    assert {k: v for k, v in got.metrics.items() if k not in skip} == \
        {k: v for k, v in whole.metrics.items() if k not in skip}


@needs_mujoco
def test_the_simulator_runs_the_engine_its_scenario_names():
    """``Simulator(build_loop(s))`` ran the built-in slave for a MuJoCo scenario."""
    sc = load_scenario("paper-fig3", overrides={"slave.engine": "mujoco",
                                                "simulation.duration": 0.5})
    for sim in (Simulator(build_loop(sc)), Simulator(sc)):
        assert isinstance(sim.slave_plant, MujocoTwoLink)
        assert isinstance(sim.master_plant, RigidArm)
    builtin = Simulator(load_scenario("paper-fig3", overrides={"simulation.duration": 0.5}))
    assert isinstance(builtin.slave_plant, RigidArm)


def test_a_result_before_the_end_is_refused_and_a_wired_loop_takes_no_overrides():
    sim = Simulator("paper-fig3", overrides={"simulation.duration": 0.2})
    sim.advance(10)
    with pytest.raises(RuntimeError, match="sample 10 of 200"):
        sim.result()
    assert sim.advance(0).k == 10 and sim.advance(1000).k == 200 and sim.done
    assert sim.advance(5).k == 200  # nothing more to run
    with pytest.raises(TypeError, match="no controller or overrides"):
        Simulator(build_loop(load_scenario("paper-fig3")), controller="fixed")


def test_an_unstable_run_stops_the_simulator_where_simulate_stops():
    overrides = {"simulation.duration": 2.0, "simulation.max_speed": 0.05}
    whole = teledelay.simulate("paper-fig3", controller="pd-damping", overrides=overrides)
    sim = Simulator("paper-fig3", controller="pd-damping", overrides=overrides)
    while not sim.done:
        sim.advance(50)
    got = sim.result()
    assert not got.stable and got.metrics["status"] == whole.metrics["status"]
    assert got.metrics["status"] == "end-effector speed beyond simulation.max_speed"
    np.testing.assert_array_equal(got.trace["xs"], whole.trace["xs"])
    assert sim.k == whole.trace["t"].size < 2000


def test_a_loop_runs_once_and_bad_sample_counts_are_refused():
    """The halves and channels of a Loop hold its run's state: a second Simulator on it
    started from the first one's end (the adaptive estimate 38 N off in 30 samples)."""
    loop = build_loop(load_scenario("paper-fig3", overrides={"simulation.duration": 0.05}))
    sim = Simulator(loop)
    with pytest.raises(RuntimeError, match="has run already"):
        Simulator(loop)
    for bad in (-5, 0.9, True, "3"):
        with pytest.raises(ValueError, match=r"^samples: "):
            sim.advance(bad)
    assert sim.k == 0 and sim.advance(np.int64(7)).k == 7


def test_the_warnings_of_simulate_point_at_the_callers_line_and_come_once():
    import warnings

    overrides = {"simulation.duration": 0.5, "simulation.max_speed": 0.05}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        teledelay.simulate("paper-fig3", controller="pd-damping", overrides=overrides)
    unstable = [w for w in caught if "went unstable" in str(w.message)]
    assert len(unstable) == 1 and unstable[0].filename == __file__
    sim = Simulator("paper-fig3", controller="pd-damping", overrides=overrides).advance()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first, again = sim.result(), sim.result()
    assert first is again and sum("went unstable" in str(w.message) for w in caught) == 1
