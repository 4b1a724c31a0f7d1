"""Regressions of the adversarial review (issue: nothing lost, nothing unsafe).

Each test fails on the code before the fix: a packet of the wrong length read past its
end, a NaN that poisoned the adaptive master for good, folders that could not be
written found only after the run, control characters that broke ``scenario.toml``, ...
"""

import json
import math
import tomllib

import numpy as np
import pytest

import teledelay
from teledelay import Measurements, ScenarioError
from teledelay.cli import main
from teledelay.scenario import load_scenario, to_toml
from teledelay.simulation import slow_run_note

Q0 = teledelay.TwoLinkArm().inverse_kinematics([-0.1, 0.25])
Z = np.zeros(2)


def _state_arrays(obj, prefix=""):
    """Every array of a (nested) named tuple of state, by path."""
    out = {}
    for name, value in zip(obj._fields, obj):
        if isinstance(value, np.ndarray):
            out[prefix + name] = value.copy()
        elif hasattr(value, "_fields"):
            out.update(_state_arrays(value, prefix + name + "."))
    return out


def _measurements(other, **change):
    fields = dict(q=Q0, qd=Z, qdd=np.array([0.0, -3.0]), force=np.array([0.1, 0.0]),
                  received=other.rest_packet, received_step=-1)
    fields.update(change)
    return Measurements(**fields)


# --------------------------------------------------------------------------- items 1, 2

@pytest.mark.parametrize("controller", sorted(teledelay.controllers.CONTROLLERS))
def test_a_packet_of_the_wrong_length_is_refused_naming_the_field(controller):
    master, slave = teledelay.controller_halves("paper-fig3", controller=controller)
    for half, other in ((master, slave), (slave, master)):
        for width in (other.tx_width - 1, other.tx_width + 1, 0):
            with pytest.raises(ValueError, match="^received: expected"):
                half.step(_measurements(other, received=np.zeros(width)))
        assert half.k == 0


@pytest.mark.parametrize("step, needle", [(0, "not before"), (5, "not before"),
                                          (1.0, "integer"), (True, "integer"), (None, "integer"),
                                          (-10**30, "64-bit"),  # was OverflowError
                                          (-2**63 - 1, "64-bit")])
def test_a_packet_stamp_that_is_not_a_past_sample_is_refused(step, needle):
    master, slave = teledelay.controller_halves("paper-fig3")
    with pytest.raises(ValueError, match=f"^received_step: .*{needle}"):
        master.step(_measurements(slave, received_step=step))
    master.step(_measurements(slave, received_step=np.int64(-1)))  # numpy integers are fine
    master.step(_measurements(slave, received_step=-2**63))  # any negative stamp: rest packet
    assert master.k == 2


@pytest.mark.parametrize("field, value", [
    ("q", [math.nan, 2.0]), ("qd", [0.0, math.inf]), ("qdd", [-math.inf, 0.0]),
    ("force", [math.nan, 0.0]), ("received", "packet-nan"), ("q", [1.0 + 1e-3j, 2.0]),
    ("q", [1.0, 2.0, 3.0]), ("force", [[0.0], [0.0]]), ("qd", ["a", "b"]), ("q", 1.0),
])
def test_non_finite_or_malformed_measurements_leave_the_adaptive_master_untouched(field, value):
    master, slave = teledelay.controller_halves("paper-fig3")
    good = _measurements(slave)
    master.step(good)
    before = _state_arrays(master.state)
    if value == "packet-nan":
        value = slave.rest_packet.copy()
        value[4] = math.nan
    with pytest.raises(ValueError, match=f"^{field}: "):
        master.step(good._replace(**{field: value}, received_step=0))
    after = _state_arrays(master.state)
    assert before.keys() == after.keys()
    for name in before:
        np.testing.assert_array_equal(after[name], before[name], err_msg=name)
    assert master.k == 1
    cmd = master.step(good._replace(received_step=0))  # and it goes on, finite
    assert np.all(np.isfinite(cmd.tau)) and np.all(np.isfinite(cmd.force))


# --------------------------------------------------------------------------- items 14, 16

def test_out_that_cannot_be_written_is_refused_before_running(tmp_path, capsys):
    taken = tmp_path / "taken"
    (taken / "trace.csv").mkdir(parents=True)  # a result file name taken by a folder
    assert main(["run", "paper-fig3", "--out", str(taken)]) == 2
    assert "trace.csv" in capsys.readouterr().err
    assert sorted(p.name for p in taken.iterdir()) == ["trace.csv"]
    cmp = tmp_path / "cmp"
    (cmp / "adaptive" / "plot.png").mkdir(parents=True)
    assert main(["compare", "paper-fig3", "--controllers", "pd-damping,adaptive",
                 "--out", str(cmp)]) == 2
    assert "plot.png" in capsys.readouterr().err and not (cmp / "pd-damping").exists()
    rep = tmp_path / "rep"
    (rep / "metrics.md").mkdir(parents=True)
    assert main(["reproduce", "--out", str(rep)]) == 2
    assert "metrics.md" in capsys.readouterr().err
    # a folder no process may write into (root included): the kernel's own files
    assert main(["run", "paper-fig3", "--out", "/proc/self/teledelay-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot write" in err


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for cmd in (["run", "paper-fig3"], ["reproduce"],
                ["compare", "paper-fig3", "--controllers", "adaptive"]):
        assert main(cmd + ["--out", ""]) == 2
        assert "--out" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- item 15

@pytest.mark.parametrize("description", ["tab\there", "bell\x07 and nul\x00", "line\nbreak\r",
                                         "del\x7f", 'quote " and back \\ slash', "\x1b[31mred"])
def test_a_written_scenario_reads_back_and_runs_as_it_is(tmp_path, description):
    res = teledelay.simulate({"description": description, "simulation": {"duration": 0.05}})
    assert res.scenario["description"] == description
    text = to_toml(res.scenario)
    assert tomllib.loads(text)["description"] == description
    path = tmp_path / "again.toml"
    path.write_text(text)
    again = teledelay.simulate(str(path))
    assert again.scenario["description"] == description
    np.testing.assert_array_equal(again.trace["xs"], res.trace["xs"])


def test_every_scenario_toml_written_by_run_runs_again(tmp_path):
    out = tmp_path / "r"
    src = tmp_path / "odd.toml"
    src.write_text('description = "two\\u0007lines\\nhere"\n[simulation]\nduration = 0.05\n')
    assert main(["run", str(src), "--out", str(out)]) == 0
    again = tmp_path / "r2"
    assert main(["run", str(out / "scenario.toml"), "--out", str(again)]) == 0
    assert (out / "scenario.toml").read_text() == (again / "scenario.toml").read_text()


# --------------------------------------------------------------------------- item 17

def test_a_controller_asked_for_twice_differently_is_refused(tmp_path, capsys):
    assert main(["run", "paper-fig3", "--controller", "adaptive", "--set",
                 "controller.name=pd-damping", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "controller.name" in err and "pd-damping" in err and "adaptive" in err
    with pytest.raises(ScenarioError, match="^controller.name"):
        load_scenario("paper-fig3", controller="smith", overrides={"controller.name": "tdpa"})
    # the same name twice is no contradiction
    sc = load_scenario("paper-fig3", controller="tdpa", overrides=["controller.name=tdpa"])
    assert sc["controller"]["name"] == "tdpa"


# --------------------------------------------------------------------------- item 18

@pytest.mark.parametrize("workers", [0, -1, 1.5, True, "2"])
def test_simulate_many_refuses_a_bad_worker_count(workers):
    with pytest.raises(ValueError, match="^workers"):
        teledelay.simulate_many([{"scenario": "paper-fig3"}], workers=workers)


@pytest.mark.parametrize("overrides", [42, "delay.forward=0.1", 3.5, [1, 2], {1: 2},
                                       {("delay", "forward"): 0.1}])
def test_overrides_that_are_not_a_mapping_are_refused_naming_overrides(overrides):
    with pytest.raises(ScenarioError, match="^overrides: "):
        teledelay.simulate("paper-fig3", overrides=overrides)


# --------------------------------------------------------------------------- item 19

@pytest.mark.parametrize("kwargs", [dict(m1=math.inf), dict(m2=math.nan), dict(l1=-0.2),
                                    dict(g=math.nan), dict(g=math.inf), dict(m1=1 + 2j),
                                    dict(l2=np.array([0.2, 0.2, 0.2])), dict(m1="0.2"),
                                    dict(m1=True)])
def test_two_link_arm_refuses_what_is_not_a_finite_real_parameter(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=f"^{name} must be"):
        teledelay.TwoLinkArm(**kwargs)


@pytest.mark.parametrize("q", [[1.0, 2.0, 3.0], [1.0 + 1j, 2.0], [math.nan, 1.0], [[1.0, 2.0]]])
def test_two_link_arm_methods_refuse_malformed_joint_vectors(q):
    arm = teledelay.TwoLinkArm()
    with pytest.raises(ValueError, match="^q: "):
        arm.forward_kinematics(q)
    with pytest.raises(ValueError, match="^q: "):
        arm.inverse_dynamics(q, Z, Z)


# --------------------------------------------------------------------------- item 20

@pytest.mark.parametrize("overrides, key", [
    ({"delay.model": "jitter", "delay.jitter": 1e17}, "delay.jitter"),
    ({"delay.seed": 2**64}, "delay.seed"),
    ({"delay.model": "varying", "delay.min": 0.1, "delay.max": 0.6, "delay.period": 1e-300},
     "delay.period"),
    ({"delay.loss": 0.9, "delay.burst": 1.0}, "delay.loss"),
    ({"delay.burst": 1e300}, "delay.burst"),
    ({"delay.min": 1e200}, "delay.min"),
])
def test_channel_keys_are_bounded_so_that_they_mean_what_they_say(overrides, key):
    with pytest.raises(ScenarioError, match=f"^{key}: "):
        load_scenario("paper-fig3", overrides=overrides)


def test_a_high_loss_with_long_bursts_runs_at_the_loss_it_asks_for():
    from teledelay.channel.models import gilbert_elliott_losses

    lost = gilbert_elliott_losses(400_000, 0.9, 20.0, np.random.default_rng(3))
    assert lost.mean() == pytest.approx(0.9, abs=0.02)
    load_scenario("paper-fig3", overrides={"delay.loss": 0.9, "delay.burst": 20.0})


def test_a_transient_longer_than_the_run_is_all_transient():
    res = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 0.05,
                                                      "metrics.transient": 1e308})
    assert res.metrics["rms_position_error"] is None


# --------------------------------------------------------------------------- item 21

def test_a_long_fixed_run_is_announced_with_its_estimated_time(tmp_path, capsys):
    sc = load_scenario("paper-fig3", controller="fixed",
                       overrides={"delay.forward": 100.0, "delay.backward": 100.0,
                                  "simulation.dt": 2e-4, "simulation.duration": 200.0})
    note = slow_run_note(sc)
    assert note is not None and "min" in note and "d = 1000000" in note
    assert slow_run_note(load_scenario("paper-fig4", controller="fixed")) is None
    assert slow_run_note(load_scenario(sc, controller="adaptive")) is None
    # the note's figure is the estimate's arithmetic: samples x cost per sample (d)
    spec = teledelay.controllers.CONTROLLERS["fixed"]
    samples = round(200.0 / 2e-4)
    assert f"({samples} samples)" in note
    minutes = samples * spec.cost_per_sample(1_000_000) / 60.0
    assert f"about {minutes:.0f} min" in note
    # a cost that grows with the round trip, and none below the loop's own cost: how
    # close it is to this machine's clock is measured by benchmarks/bench.py, not here
    assert spec.cost_per_sample(2000) > spec.cost_per_sample(0) > 0.0


def test_the_note_comes_before_the_run_on_the_command_line(tmp_path, capsys, monkeypatch):
    import teledelay.cli as cli

    order = []
    monkeypatch.setattr(teledelay.simulation, "SLOW_RUN", 0.0)  # announce every fixed run
    real = teledelay.batch.simulate_many

    def spy(*args, **kwargs):
        order.append("run")
        return real(*args, **kwargs)

    monkeypatch.setattr(teledelay.batch, "simulate_many", spy)
    monkeypatch.setattr(cli.sys, "stderr", _Recorder(order))
    assert main(["run", "paper-fig3", "--controller", "fixed", "--set",
                 "simulation.duration=0.05", "--out", str(tmp_path / "f")]) == 0
    assert order[:2] == ["note", "run"]
    metrics = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert any("rolls its predictor" in w for w in metrics["warnings"])


class _Recorder:
    def __init__(self, order):
        self.order = order

    def write(self, text):
        if "note:" in text:
            self.order.append("note")

    def flush(self):
        pass
