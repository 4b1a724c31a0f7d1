"""The device interface (:mod:`teledelay.devices`): every shipped device conforms, the
station drives the device the scenario names, and ``live`` runs with the MuJoCo slave."""

import importlib.util
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from teledelay.devices import Device, DeviceLimits, DeviceState, SimulatedArm, make_device
from teledelay.live.loopback import read_station_csv
from teledelay.models import arm as two_link
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
needs_mujoco = pytest.mark.skipif(not HAS_MUJOCO, reason="needs the mujoco package")
TIMEOUT = 180  # s: a bound on any one command here, far above what they take


def _loop(**overrides):
    return build_loop(load_scenario("paper-fig3", overrides=overrides))


def _simulated_master(loop):
    return SimulatedArm(loop, "master")


def _simulated_slave(loop):
    return SimulatedArm(loop, "slave")


def _mujoco_slave(loop):
    from teledelay.plants.mujoco import MujocoArm

    return MujocoArm.from_loop(loop)


DEVICES = [pytest.param("master", _simulated_master, id="SimulatedArm-master"),
           pytest.param("slave", _simulated_slave, id="SimulatedArm-slave"),
           pytest.param("slave", _mujoco_slave, id="MujocoArm", marks=needs_mujoco)]


def _true_dynamics(loop, side, q, qd=None):
    """(M(q), C(q, qd) qd + g(q), J(q)) of the side's arm with the plant's true
    parameters (at rest without ``qd``: the bias is the gravity torque)."""
    theta = np.array((loop.master_model if side == "master" else loop.slave_model).theta)
    arm = loop.setup.master if side == "master" else loop.setup.slave
    M, g, J = np.zeros((2, 2)), np.zeros(2), np.zeros((2, 2))
    two_link.mass_matrix(theta, q, M)
    two_link.bias_torque(theta, q, np.zeros(2) if qd is None else qd, g)
    two_link.jacobian(arm.model.l1, arm.model.l2, q, J)
    return M, g, J


@pytest.mark.parametrize("side, make", DEVICES)
def test_every_shipped_device_satisfies_the_interface(side, make):
    loop = _loop()
    dev = make(loop)
    arm = loop.setup.master if side == "master" else loop.setup.slave
    dt = loop.setup.dt
    assert isinstance(dev, Device)
    assert (dev.n_joints, dev.task_dim) == (arm.n, loop.setup.l) == (2, 2)
    # limits declared: the scenario's envelope, no torque limit
    lim = dev.limits
    assert isinstance(lim, DeviceLimits)
    assert lim.max_torque.shape == (2,) and np.all(lim.max_torque > 0)
    assert lim.max_force == loop.envelope.max_force and lim.max_speed == loop.envelope.max_speed
    dev.prepare()
    s = dev.read(0.0)
    assert isinstance(s, DeviceState)
    for name, width in (("q", 2), ("qd", 2), ("qdd", 2), ("x", 2), ("xd", 2), ("force", 2)):
        v = getattr(s, name)
        assert v.shape == (width,) and np.all(np.isfinite(v)), name
    np.testing.assert_allclose(s.q, arm.q0, atol=1e-12)       # the start pose, at rest
    np.testing.assert_allclose(s.x, 0.0, atol=1e-12)
    assert not s.qd.any() and not s.xd.any() and not s.qdd.any()
    spare = dev.read(0.0)
    spare.q[:] = 99.0                                         # the reading is the caller's
    assert np.all(dev.read(0.0).q != 99.0)
    # command the gravity-holding torque (true parameters): the accelerometer is the
    # arm's response to the sensed force alone, M qdd = s J^T f (s = +1 on the hand,
    # -1 on the wall), and the arm moves by it over a period
    M, g, J = _true_dynamics(loop, side, s.q)
    sign = 1.0 if side == "master" else -1.0
    dev.command(g)
    qdd = dev.read(0.0).qdd
    np.testing.assert_allclose(M @ qdd, sign * J.T @ s.force, rtol=1e-6, atol=1e-8)
    dev.advance(dt)
    s1 = dev.read(dt)
    # (about qdd dt^2 / 2: RK4 gives it, MuJoCo's semi-implicit Euler 5/8 of dt^2)
    assert np.all(np.abs(s1.q - s.q) <= 0.7 * np.abs(qdd) * dt ** 2 + 1e-12)
    # no torque: the arm falls (along -y, the task's gravity) and the accelerometer says so
    dev.command(np.zeros(2))
    M, bias, J = _true_dynamics(loop, side, s1.q, s1.qd)
    qdd0 = dev.read(dt).qdd
    np.testing.assert_allclose(M @ qdd0, -bias + sign * J.T @ s1.force, rtol=1e-6, atol=1e-8)
    for _ in range(50):
        dev.advance(dt)
    s2 = dev.read(51 * dt)
    assert s2.x[1] < s1.x[1] - 1e-4 and np.all(np.isfinite(s2.q))
    # the safe state: the gravity torque the station gives, commanded
    _, g2, _ = _true_dynamics(loop, side, s2.q)
    dev.command(g2)
    held = dev.read(51 * dt).qdd
    dev.command(np.zeros(2))
    dev.hold(g2)
    np.testing.assert_array_equal(dev.read(51 * dt).qdd, held)
    # lockstep: the wrong time or period is refused in one line
    with pytest.raises(RuntimeError, match="lockstep"):
        dev.read(0.0)
    with pytest.raises(ValueError, match="period"):
        dev.advance(2 * dt)
    dev.close()


def test_the_device_is_the_scenario_s():
    assert isinstance(make_device(_loop(), "master"), SimulatedArm)
    assert isinstance(make_device(_loop(), "slave"), SimulatedArm)
    if HAS_MUJOCO:
        from teledelay.plants.mujoco import MujocoArm

        loop = _loop(**{"slave.engine": "mujoco"})
        assert isinstance(make_device(loop, "slave"), MujocoArm)
        assert isinstance(make_device(loop, "master"), SimulatedArm)  # the master: builtin


def test_a_station_drives_the_device_it_is_given_and_checks_its_shape():
    from teledelay.live import Station

    sc = load_scenario("paper-fig3")
    loop = build_loop(sc)
    st = Station("slave", sc, ("127.0.0.1", 0), ("127.0.0.1", 9))
    assert isinstance(st.device, SimulatedArm) and st.device.side == "slave"
    st.endpoint.close()
    mine = SimulatedArm(loop, "slave")
    st = Station("slave", sc, ("127.0.0.1", 0), ("127.0.0.1", 9), device=mine)
    assert st.device is mine
    st.endpoint.close()

    wrong = SimulatedArm(loop, "slave")
    wrong.n_joints = 3
    with pytest.raises(ValueError, match="3 joints"):
        Station("slave", sc, ("127.0.0.1", 0), ("127.0.0.1", 9), device=wrong)


_ADAPTER = """
from teledelay.devices import SimulatedArm


class Marked(SimulatedArm):
    def close(self):
        super().close()
        open("closed-" + self.side, "w").write("closed")


def marked(loop, side):
    return Marked(loop, side)


def wrong_shape(loop, side):
    arm = SimulatedArm(loop, side)
    arm.n_joints = 3
    return arm


def not_a_device(loop, side):
    return object()


def unplugged(loop, side):
    raise OSError("no device on /dev/ttyUSB0")
"""


def _station(tmp_path, *args, timeout=TIMEOUT):
    from teledelay.live.loopback import free_ports

    listen, peer = free_ports(2)
    return subprocess.run([sys.executable, "-m", "teledelay.cli", "station", "master",
                           "paper-fig3", "--listen", f"127.0.0.1:{listen}", "--peer",
                           f"127.0.0.1:{peer}", "--out", str(tmp_path / "out"), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=tmp_path)


def test_the_command_line_station_drives_the_device_a_factory_makes(tmp_path):
    (tmp_path / "lab_devices.py").write_text(_ADAPTER)
    proc = _station(tmp_path, "--device", "lab_devices:marked", "--sync-timeout", "0.3",
                    "--set", "simulation.duration=0.3")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "closed-master").read_text() == "closed"  # its device, closed at the end
    assert json.loads((tmp_path / "out" / "loop.json").read_text())["master"]["samples"] == 300


@pytest.mark.parametrize("spec, says", [
    ("lab_devices:wrong_shape", "3 joints"),
    ("lab_devices:not_a_device", "not a teledelay.devices.Device"),
    ("lab_devices:unplugged", "no device on /dev/ttyUSB0"),
    ("lab_devices:nothing", "has no 'nothing'"),
    ("no_such_module_here:f", "cannot import 'no_such_module_here'"),
    ("lab_devices", "MODULE:CALLABLE"),
])
def test_a_device_that_cannot_be_had_is_refused_in_one_line(tmp_path, spec, says):
    (tmp_path / "lab_devices.py").write_text(_ADAPTER)
    proc = _station(tmp_path, "--device", spec, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].count("--device") == 1 and says in lines[0], lines
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- live

def _live(tmp_path, *sets):
    out = tmp_path / "live"
    args = [sys.executable, "-m", "teledelay.cli", "live", "paper-fig3", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    for name in ("trace.csv", "metrics.json", "scenario.toml", "plot.png", "loop.json"):
        assert (out / name).is_file(), name
    return out, json.loads((out / "loop.json").read_text())


def _complete(loop, n):
    for side in ("master", "slave"):
        s = loop[side]
        assert s["samples"] == n
        for key in ("period_mean", "period_p50", "period_p99", "period_max"):
            assert math.isfinite(s[key]) and 0.0 < s[key] < 1.0, (side, key, s[key])
    for direction in ("forward", "backward"):
        d = loop[direction]
        assert d["sent"] == n and 0 < d["received"] <= n
    assert loop["status"] == {"master": "completed", "slave": "completed"}
    assert loop["exit_status"] == {"master": 0, "slave": 0}
    vs = loop["vs_simulation"]
    assert vs["samples"] == n
    return vs


@needs_mujoco
def test_live_with_the_mujoco_slave_is_complete_and_matches_run(tmp_path):
    out, loop = _live(tmp_path, "slave.engine=mujoco", "simulation.duration=2")
    vs = _complete(loop, 2000)
    # Each station drives the very device `run` drives (the master the builtin plant,
    # the slave MuJoCo's arm and wall, the same MuJoCo calls in the same order), and the
    # channel is the simulation's schedule: a packet that comes over loopback before its
    # emulated delay of 0.4 s gives the very sample of `run` (measured: 0 here). The
    # tolerance is the builtin live test's: room for a stall of hundreds of ms on a
    # loaded machine, 1 mm and 0.05 N RMS against a motion of 0.14 m.
    assert math.isfinite(vs["rms_xs"]) and vs["rms_xs"] < 1e-3
    assert math.isfinite(vs["rms_fex"]) and vs["rms_fex"] < 0.05
    assert 'engine = "mujoco"' in (out / "scenario.toml").read_text()
    assert (out / "stations" / "slave" / "loop.json").is_file()


@needs_mujoco
def test_live_with_the_mujoco_slave_against_the_wall(tmp_path):
    # the wall 2 cm from the start: contact within the run, MuJoCo's contact force read
    # by mj_contactForce on the station (run's compiled loop solves J^T F =
    # qfrc_constraint: the two agree to 1e-13 N here, tests/test_mujoco.py)
    out, loop = _live(tmp_path, "slave.engine=mujoco", "simulation.duration=1.5",
                      "environment.wall_x=0.02")
    vs = _complete(loop, 1500)
    trace = read_station_csv(out / "trace.csv")
    assert trace["fex"].max() > 0.05  # the wall was touched
    assert vs["rms_xs"] < 1e-3 and vs["rms_fex"] < 0.05
