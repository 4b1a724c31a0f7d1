"""A device that misbehaves (issue 19, parts 4, 5 and 7): limits that cannot be limits
are refused before anything moves; a call that raises, a reading of the wrong kind, a
call that does not return or a signal while the station waits on one ends the station
with its safe state tried, its files written, one line and no traceback."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from teledelay.devices import DeviceLimits, SimulatedArm, checked_limits
from teledelay.live.loopback import free_ports
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

TIMEOUT = 180  # s: a bound on any one station here, far above what one takes
AT = 100  # the sample a faulty device fails at

_ADAPTER = f'''
import math
import os
import signal
import time

import numpy as np

from teledelay.devices import DeviceLimits, DeviceState, SimulatedArm

AT = {AT}


def _mark(name):
    open(name, "w").write("now")


class Faulty(SimulatedArm):
    """The simulated arm, failing in one way from sample AT on."""

    def __init__(self, loop, side, mode):
        super().__init__(loop, side)
        self.mode = mode

    def _due(self, t):
        return t >= AT * self.dt - 1e-12

    def read(self, t):
        state = super().read(t)
        mode = self.mode
        if mode == "first_read_nan" and t == 0.0:
            return state._replace(q=np.full_like(state.q, math.nan))
        if mode == "first_read_text" and t == 0.0:
            return state._replace(q=np.array(["a"] * state.q.size))
        if not self._due(t):
            return state
        if mode == "read_raises":
            raise OSError("encoder lost")
        if mode == "read_none":
            return None
        if mode == "read_wrong_shape":
            return state._replace(q=np.zeros(3))
        if mode == "read_blocks":
            _mark("blocked")
            time.sleep(600)
        if mode == "nan_velocity":
            return state._replace(xd=np.full_like(state.xd, math.nan))
        if mode == "nan_position":
            return state._replace(x=np.full_like(state.x, math.nan))
        if mode == "read_complex":
            return state._replace(q=state.q + 1j)
        if mode == "read_keyboard":
            raise KeyboardInterrupt()
        if mode == "read_exits":
            raise SystemExit(7)
        if mode == "read_lines":
            raise RuntimeError("line one\\nline two")
        if mode == "read_races":  # raises just before the sample's deadline fires
            while signal.getitimer(signal.ITIMER_REAL)[0] > 3e-5:
                pass
            raise TimeoutError("the bus timed out")
        return state

    def command(self, tau):
        if self.mode == "command_raises" and self._due(self.time):
            raise RuntimeError("amplifier tripped")
        if self.mode == "command_keyboard" and self._due(self.time):
            raise KeyboardInterrupt()
        super().command(tau)

    def prepare(self):
        if self.mode == "prepare_raises":
            raise OSError("no answer on the bus")
        if self.mode == "prepare_blocks":
            _mark("blocked")
            time.sleep(600)
        super().prepare()

    def close(self):
        _mark("closed-" + str(len([n for n in os.listdir(".") if n.startswith("closed-")])))
        if self.mode == "close_raises":
            raise OSError("port already gone")
        super().close()


def _factory(mode):
    def make(loop, side):
        return Faulty(loop, side, mode)
    make.__qualname__ = mode
    return make


for _mode in ("read_raises", "read_none", "read_wrong_shape", "read_blocks", "nan_velocity",
              "nan_position", "command_raises", "prepare_raises", "prepare_blocks",
              "close_raises", "first_read_nan", "first_read_text", "read_complex",
              "read_keyboard", "read_exits", "read_lines", "read_races", "command_keyboard",
              "plain"):
    globals()[_mode] = _factory(_mode)


def factory_keyboard(loop, side):
    raise KeyboardInterrupt()


def refused_limits(loop, side):
    arm = Faulty(loop, side, "plain")
    arm.limits = arm.limits._replace(max_force=-1.0)
    return arm


def factory_blocks(loop, side):
    _mark("blocked")
    time.sleep(600)


def nan_torque_limit(loop, side):
    arm = SimulatedArm(loop, side)
    arm.limits = arm.limits._replace(max_torque=np.full(arm.n_joints, math.nan))
    return arm
'''


def _args(tmp_path, spec, *more):
    (tmp_path / "lab_faults.py").write_text(_ADAPTER)
    listen, peer = free_ports(2)
    return [sys.executable, "-m", "teledelay.cli", "station", "master", "paper-fig3",
            "--listen", f"127.0.0.1:{listen}", "--peer", f"127.0.0.1:{peer}",
            "--out", str(tmp_path / "out"), "--device", f"lab_faults:{spec}",
            "--sync-timeout", "0.3", "--set", "simulation.duration=0.3", *more]


def _station(tmp_path, spec, *more):
    return subprocess.run(_args(tmp_path, spec, *more), capture_output=True, text=True,
                          timeout=TIMEOUT, cwd=tmp_path)


def _loop_json(tmp_path):
    return json.loads((tmp_path / "out" / "loop.json").read_text())


def _said(proc):
    """The station's complaint: its lines on stderr (none a traceback)."""
    assert "Traceback" not in proc.stderr, proc.stderr
    return [line for line in proc.stderr.splitlines() if line.strip()]


# ----------------------------------------------------------------- part 4: limits

def _limits_of(**fields):
    loop = build_loop(load_scenario("paper-fig3"))
    arm = SimulatedArm(loop, "slave")
    arm.limits = arm.limits._replace(**fields)
    return arm


@pytest.mark.parametrize("field, value, says", [
    ("max_torque", np.full(2, np.nan), "max_torque"),
    ("max_torque", np.full(2, -1.0), "positive"),
    ("max_torque", np.zeros(2), "positive"),
    ("max_torque", np.ones(3), "2 numbers"),
    ("max_torque", None, "max_torque"),
    ("max_torque", "strong", "max_torque"),
    ("max_force", np.nan, "max_force"),
    ("max_force", -5.0, "positive"),
    ("max_force", [1.0, 2.0], "one number"),
    ("max_speed", np.nan, "max_speed"),
    ("max_speed", 0.0, "positive"),
    ("max_speed", None, "max_speed"),
    ("max_force", "5", "one number"),  # a string is no number (NumPy would parse it)
    ("max_force", b"5", "one number"),
    ("max_force", True, "one number"),  # nor a bool
    ("max_torque", ["1", "2"], "2 numbers"),
    ("max_torque", [1.0, [2.0]], "2 numbers"),  # ragged
    ("max_force", -np.inf, "positive"),
])
def test_a_limit_that_is_no_limit_is_refused_naming_the_device_and_field(field, value, says):
    arm = _limits_of(**{field: value})
    with pytest.raises(ValueError) as caught:
        checked_limits(arm, "slave")
    line = str(caught.value)
    assert "\n" not in line and "slave device (SimulatedArm)" in line and field in line
    assert says in line, line


def test_inf_means_no_limit_and_the_checked_limits_are_plain_floats():
    arm = _limits_of(max_torque=[np.inf, 3], max_force=np.inf, max_speed=2)
    got = checked_limits(arm, "slave")
    assert got.max_torque.dtype == np.float64 and got.max_torque.tolist() == [np.inf, 3.0]
    assert got.max_force == np.inf and got.max_speed == 2.0
    arm.limits = "none"
    with pytest.raises(ValueError, match="not a teledelay.devices.DeviceLimits"):
        checked_limits(arm, "slave")


def test_a_station_with_a_nan_torque_limit_is_refused_before_anything_moves(tmp_path):
    # before: the safe state commanded [nan, nan] (np.clip with a NaN bound)
    proc = _station(tmp_path, "nan_torque_limit")
    assert proc.returncode == 2, proc.stderr
    lines = _said(proc)
    assert len(lines) == 1 and "max_torque" in lines[0] and "master device" in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_the_safe_state_never_exceeds_a_declared_torque_limit():
    from teledelay.live import Station

    sc = load_scenario("paper-fig3")
    arm = SimulatedArm(build_loop(sc), "master")
    arm.limits = DeviceLimits(np.array([0.05, 0.02]), arm.limits.max_force,
                              arm.limits.max_speed)
    st = Station("master", sc, ("127.0.0.1", 0), ("127.0.0.1", 9), device=arm)
    try:
        hold = st._gravity(np.array([0.3, 1.2]), np.zeros(2))
        assert np.all(np.abs(hold) <= [0.05, 0.02]) and np.all(np.isfinite(hold))
    finally:
        st.close()


# ----------------------------------------------------------------- part 7: device faults

@pytest.mark.parametrize("spec, says, samples", [
    ("read_raises", "read raised OSError: encoder lost", AT),
    ("read_none", "read returned NoneType, not a teledelay.devices.DeviceState", AT),
    ("read_wrong_shape", "q of shape (3,), expected (2,)", AT),
    ("command_raises", "command raised RuntimeError: amplifier tripped", AT + 1),
    ("prepare_raises", "prepare raised OSError: no answer on the bus", 0),
    # found by review: a bad first reading had been a traceback and "completed"
    ("first_read_nan", "first read: q: non-finite value", 0),
    ("first_read_text", "q of <U1 values, expected real numbers", 0),
    ("read_complex", "q of complex128 values, expected real numbers", AT),
    # what the device raises, whatever it is (a KeyboardInterrupt, SystemExit of its own)
    ("read_keyboard", "read raised KeyboardInterrupt", AT),
    ("read_exits", "read raised SystemExit: 7", AT),
    ("command_keyboard", "command raised KeyboardInterrupt", AT + 1),
    ("read_lines", "read raised RuntimeError: line one / line two", AT),
    # raised while the deadline's timer is about to fire: the fault, not a traceback
    # (or, preempted there, the deadline first: "read did not return")
    ("read_races", "the master device's read", AT),
])
def test_a_device_call_that_fails_is_a_fault_with_files_and_no_traceback(tmp_path, spec, says,
                                                                        samples):
    # before: a traceback, and loop.json said "completed" after 101 of 300 samples
    proc = _station(tmp_path, spec)
    assert proc.returncode == 1, proc.stderr
    lines = _said(proc)
    assert any(says in line for line in lines), lines
    loop = _loop_json(tmp_path)
    assert loop["status"] == "device fault" and says in loop["message"]
    assert loop["master"]["samples"] == samples
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["status"] == "device fault" and metrics["stable"] is False


def test_a_factory_that_raises_keyboardinterrupt_is_refused_in_one_line(tmp_path):
    proc = _station(tmp_path, "factory_keyboard")
    assert proc.returncode == 2, proc.stderr
    lines = _said(proc)
    assert len(lines) == 1 and "could not open the master device (KeyboardInterrupt)" in \
        lines[0], lines


def test_a_device_refused_for_its_limits_is_closed(tmp_path):
    # before: refused, but never closed (a real device would have stayed connected)
    proc = _station(tmp_path, "refused_limits")
    assert proc.returncode == 2 and "limits.max_force" in _said(proc)[0]
    assert sorted(n for n in os.listdir(tmp_path) if n.startswith("closed-")) == ["closed-0"]


def test_a_station_refused_at_pairing_closes_its_device_once(tmp_path):
    # before: closed by run() and again by the command line: an adapter whose close
    # raised the second time gave a traceback instead of the pairing's line
    (tmp_path / "lab_faults.py").write_text(_ADAPTER)
    a, b = free_ports(2)
    slave = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "station", "slave",
                              "paper-fig4", "--listen", f"127.0.0.1:{b}", "--peer",
                              f"127.0.0.1:{a}", "--out", str(tmp_path / "slave"),
                              "--sync-timeout", "30"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        master = subprocess.run([sys.executable, "-m", "teledelay.cli", "station", "master",
                                 "paper-fig3", "--listen", f"127.0.0.1:{a}", "--peer",
                                 f"127.0.0.1:{b}", "--out", str(tmp_path / "out"),
                                 "--sync-timeout", "30", "--device", "lab_faults:plain"],
                                capture_output=True, text=True, timeout=TIMEOUT, cwd=tmp_path)
        slave.communicate(timeout=TIMEOUT)
    finally:
        if slave.poll() is None:
            slave.kill()
            slave.wait()
    assert master.returncode == 2, master.stderr
    lines = _said(master)
    assert len(lines) == 1 and "station master:" in lines[0], lines
    assert sorted(n for n in os.listdir(tmp_path) if n.startswith("closed-")) == ["closed-0"]
    assert not (tmp_path / "out").exists()


def test_a_device_whose_close_raises_is_a_fault_after_a_complete_run(tmp_path):
    proc = _station(tmp_path, "close_raises")
    assert proc.returncode == 1, proc.stderr
    assert any("close raised OSError: port already gone" in line for line in _said(proc))
    loop = _loop_json(tmp_path)
    assert loop["status"] == "device fault" and loop["master"]["samples"] == 300


@pytest.mark.parametrize("spec, field", [("nan_velocity", "xd"), ("nan_position", "x")])
def test_a_non_finite_reading_of_the_tip_is_the_non_finite_fault(tmp_path, spec, field):
    # before: a NaN velocity was "left the envelope" (exit 0), a NaN position recorded
    # silently
    proc = _station(tmp_path, spec)
    assert proc.returncode == 1, proc.stderr
    loop = _loop_json(tmp_path)
    assert loop["status"] == "non-finite state", loop["message"]
    assert f"{field}: non-finite value read from the device" in loop["message"]
    assert loop["master"]["samples"] == AT + 1  # the faulty sample is recorded


def test_a_device_call_that_does_not_return_is_a_fault_within_the_lateness_bound(tmp_path):
    proc = _station(tmp_path, "read_blocks", "--set", "live.max_lateness=0.2")
    assert proc.returncode == 1, proc.stderr
    loop = _loop_json(tmp_path)
    assert loop["status"] == "device fault"
    assert "read did not return within 0.2 s" in loop["message"]
    assert loop["master"]["samples"] == AT


# ----------------------------------------------------------------- part 5: signals

@pytest.mark.parametrize("spec, wrote", [("prepare_blocks", True), ("factory_blocks", False)])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_a_station_blocked_in_its_device(tmp_path, spec, wrote, signum):
    # before: SIGINT and SIGTERM were ignored for as long as the call blocked
    proc = subprocess.Popen(_args(tmp_path, spec), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        marker = tmp_path / "blocked"
        give_up = time.monotonic() + TIMEOUT
        while not marker.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < give_up, "the device was never called"
            time.sleep(0.05)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)  # the call itself sleeps 600 s
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"interrupted by signal {int(signum)}" in err, err
    assert (tmp_path / "out").exists() == wrote
    if wrote:
        loop = _loop_json(tmp_path)
        assert loop["status"] == "interrupted" and loop["master"]["samples"] == 0


# ----------------------------------------------------------------- part 8: overrun

def test_a_station_fallen_behind_real_time_stops_in_its_safe_state(monkeypatch):
    """The station's clock jumps 0.5 s ahead at sample 200, as if the machine had not run
    it for that long: it stops there, ``overrun``, exit 1, not called real time (before:
    it ran the samples back to back to catch up and reported ``completed``)."""
    from teledelay.live import Station, station as station_module
    from teledelay.live.guard import StopFlag

    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 0.5})
    listen, peer = free_ports(2)
    st = Station("master", sc, ("127.0.0.1", listen), ("127.0.0.1", peer), sync_timeout=0.2,
                 stop=StopFlag())
    held = []

    class Watched(type(st.device)):
        def hold(self, tau):
            held.append(np.array(tau))
            super().hold(tau)

    st.device.__class__ = Watched
    real = station_module.now
    state = {"jump": 0.0}

    def jumping():
        if st.k >= 200:
            state["jump"] = 0.5
        return real() + state["jump"]

    monkeypatch.setattr(station_module, "now", jumping)
    assert st.run() == 1
    figures = st.loop_figures()
    assert st.status == "overrun" and "behind real time at sample 20" in st.message
    assert 200 <= st.k <= 201
    assert figures["master"]["realtime"] is False and held  # the safe state was commanded
    assert st.metrics()["stable"] is False


def test_a_signal_stops_a_station_waiting_for_a_far_start(monkeypatch):
    """A start instant 600 s ahead (within what a clock exchange with a long
    ``--sync-timeout`` may agree): SIGTERM ends the wait at once (before: the station
    slept until the start, deaf to it)."""
    import threading

    from teledelay.live import Station, station as station_module
    from teledelay.live.clock import ClockSync
    from teledelay.live.guard import StopFlag

    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 0.2})
    listen, peer = free_ports(2)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    stop = StopFlag().install()
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
    try:
        # the signal is sent once the station has said it starts: while it waits
        st = Station("master", sc, ("127.0.0.1", listen), ("127.0.0.1", peer), stop=stop,
                     announce=lambda line: timer.start())
        monkeypatch.setattr(station_module, "master_sync", lambda *a, **k: ClockSync(
            0.0, None, station_module.now() + 600.0, 1, True))
        code = st.run()
        ended = station_module.now()
        timer.join()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    assert code == 130 and st.status == "interrupted", st.message
    assert st.k == 0 and "signal 15" in st.message
    assert ended < st.start  # ended by the signal, before the start it was waiting for
