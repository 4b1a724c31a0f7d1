"""teledelay live: stations in real time over UDP on loopback (issue 8).

The machine that runs these is small and shared: nothing here asserts tight timing,
only completeness and sanity (every sample run, every key present, finite figures).
"""

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import teledelay

from teledelay.channel.models import make_schedules
from teledelay.live.channel import EmulatedChannel
from teledelay.live.loopback import read_station_csv, free_ports
from teledelay.live.station import PHASES
from teledelay.live.auth import TAG_SIZE, sign
from teledelay.live.wire import DATA, HEADER, SLAVE, Dropped, decode, encode, parse_address
from teledelay.metrics import METRIC_NAMES
from teledelay.scenario import load_scenario

TIMEOUT = 180  # s: a bound on any one command here, far above what they take


def _cli(*args, timeout=TIMEOUT, cwd=None):
    return subprocess.run([sys.executable, "-m", "teledelay.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def _run_columns(scenario):
    """The columns of what ``run`` writes for the scenario."""
    short = teledelay.simulate(scenario, overrides={"simulation.duration": 0.01})
    return list(short.trace)


# --------------------------------------------------------------------------- pieces

def test_packets_round_trip_and_foreign_datagrams_are_dropped():
    key = bytes(range(32))
    payload = np.array([0.1, -2.0, 3.5, 1e-300])
    data = encode(DATA, 1234, 5.25, payload, key=key, role=SLAVE, session=77)
    assert len(data) == HEADER.size + 8 * payload.size + TAG_SIZE
    p = decode(data, key)
    assert (p.kind, p.role, p.session, p.index, p.sent) == (DATA, SLAVE, 77, 1234, 5.25)
    np.testing.assert_array_equal(p.payload, payload)

    def cause(datagram, k=key):
        with pytest.raises(Dropped) as err:
            decode(datagram, k)
        return err.value.cause

    assert cause(data, bytes(32)) == "auth"                         # another key
    flipped = bytearray(data)
    flipped[HEADER.size] ^= 1                                       # one bit of the payload
    assert cause(bytes(flipped)) == "auth"
    assert cause(data[:10]) == "malformed"                          # shorter than a packet
    # a well-signed datagram that is not a packet of this version
    body = b"XXXX" + data[4:-TAG_SIZE]
    assert cause(body + sign(key, body)) == "malformed"
    body = data[:-TAG_SIZE - 8]                                     # width does not match
    assert cause(body + sign(key, body)) == "malformed"
    assert parse_address("127.0.0.1:5000", "--listen") == ("127.0.0.1", 5000)
    for bad in ("127.0.0.1", ":5000", "host:port", "h:70000"):
        with pytest.raises(ValueError, match="--listen"):
            parse_address(bad, "--listen")


@pytest.mark.parametrize("model", ["constant", "jitter"])
def test_the_emulated_channel_releases_what_the_simulated_channel_holds(model):
    n, dt = 3000, 1e-3
    section = dict(load_scenario("paper-fig3")["delay"])
    section.update(model=model, jitter=0.05, loss=0.1 if model == "jitter" else 0.0,
                   burst=3.0, forward=0.2)
    held, _ = make_schedules(section, n, dt)
    ch = EmulatedChannel(held, np.array([-1.0]))
    got = np.empty(n, dtype=np.int64)
    for k in range(n):  # every packet arrives over the network 5 samples after sending
        if k >= 5:
            ch.put(k - 5, np.array([float(k - 5)]))
        packet, stamp, scheduled = ch.receive(k)
        got[k] = stamp
        assert scheduled == held[k]
        assert packet[0] == (stamp if stamp >= 0 else -1.0)
    np.testing.assert_array_equal(got, held)


def test_a_late_network_gives_the_newest_released_packet_that_came():
    held = np.arange(100, dtype=np.int64) - 10           # a constant delay of 10 samples
    ch = EmulatedChannel(held, np.zeros(1))
    for j in range(25):                                  # 0 .. 24 come in time
        ch.put(j, np.array([float(j)]))
    assert ch.receive(20)[1] == 10                       # on time: exactly the schedule
    assert ch.receive(35)[1] == 24                       # 25 is late: 24, the newest released
    assert ch.receive(36)[1] == 24                       # 26 too: still 24
    ch.put(26, np.array([26.0]))                         # they come at last, out of order
    ch.put(25, np.array([25.0]))
    packet, stamp, _ = ch.receive(37)                    # 27 is not there: 26, the newest
    assert stamp == 26 and packet[0] == 26.0
    assert ch.receive(38)[1] == 26
    ch.put(28, np.array([28.0]))
    assert ch.receive(39)[1] == 28                       # 29 due: 28 came, 29 not yet
    assert ch.reordered == 1 and ch.received == 28


# --------------------------------------------------------------------------- live

def test_live_loopback_paper_fig3_is_complete_and_matches_the_simulation(tmp_path):
    out = tmp_path / "live"
    proc = _cli("live", "paper-fig3", "--set", "simulation.duration=3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr + proc.stdout
    for name in ("trace.csv", "metrics.json", "scenario.toml", "plot.png", "loop.json"):
        assert (out / name).is_file(), name
    loop = json.loads((out / "loop.json").read_text())
    for side in ("master", "slave"):
        s = loop[side]
        assert s["samples"] == 3000
        for key in ("period_mean", "period_p50", "period_p99", "period_max"):
            assert math.isfinite(s[key]) and 0.0 < s[key] < 1.0, (side, key, s[key])
        assert s["period_p50"] <= s["period_p99"] <= s["period_max"]
        # the mean period over the run is the scenario's, whatever the load
        assert abs(s["period_mean"] - 1e-3) < 2e-4
        # the station's own work, phase by phase: each phase of every sample took a
        # positive time, and no phase took longer than the whole sample
        assert list(s["work"]) == list(PHASES)
        for phase, w in s["work"].items():
            assert 0.0 < w["p50"] <= w["p99"] <= s["compute_p99"], (side, phase, w)
    for direction in ("forward", "backward"):
        d = loop[direction]
        assert d["sent"] == 3000
        assert 0 < d["received"] <= d["sent"]
        assert d["lost"] == d["sent"] - d["received"]
        assert d["reordered"] == 0  # one socket pair on loopback delivers in order
        for key in ("network_latency_mean", "network_latency_p99"):
            assert math.isfinite(d[key]) and -0.01 < d[key] < 0.4, (direction, key, d[key])
    assert loop["clock"]["synced"] is True and loop["clock"]["exchanges"] > 0
    for side in ("master", "slave"):  # a short slice, or the reason there is none
        sched = loop[side]["scheduling"]
        assert sched == "fair, slice 0.1 ms" or "no short slice" in sched, sched
    assert math.isfinite(loop["clock_offset"]) and abs(loop["clock_offset"]) < 0.05
    # the watchdog's count is the trips its stations recorded (rising edges of their
    # watchdog column), whatever the load made them
    trips = 0
    for side in ("master", "slave"):
        held = read_station_csv(out / "stations" / side / "trace.csv")["watchdog"] > 0
        trips += int(held[0]) + int(np.count_nonzero(held[1:] & ~held[:-1]))
    assert loop["watchdog_trips"] == trips
    vs = loop["vs_simulation"]
    # The plant of each side is the simulator's own, stepped by sample index, and the
    # channel is the simulation's schedule: a packet that comes over loopback before
    # its emulated delay of 0.4 s has elapsed (all of them, unless a station stalls
    # for hundreds of ms) gives the very sample of the simulation. The tolerance only
    # leaves room for such a stall on a loaded machine: 1 mm and 0.05 N RMS, against a
    # motion of 0.14 m and a contact force of about 0.3 N.
    assert math.isfinite(vs["rms_xs"]) and vs["rms_xs"] < 1e-3
    assert math.isfinite(vs["rms_fex"]) and vs["rms_fex"] < 0.05
    # the vectors bound their x components
    assert vs["rms_xs"] <= vs["rms_slave_position"] < 1e-3
    assert vs["rms_fex"] <= vs["rms_contact_force"] < 0.05
    with open(out / "trace.csv") as fh:
        header = fh.readline().strip().split(",")
    assert header == _run_columns("paper-fig3")
    trace = read_station_csv(out / "trace.csv")
    assert trace["t"].size == 3000
    np.testing.assert_allclose(trace["t"], np.arange(3000) * 1e-3, atol=1e-12)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stable"] is True and metrics["samples"] == 3000


def test_a_master_alone_trips_the_watchdog_commands_no_force_and_exits(tmp_path):
    out = tmp_path / "master"
    listen, peer = free_ports(2)
    start = time.monotonic()
    proc = _cli("station", "master", "paper-fig3", "--set", "simulation.duration=1.5",
                "--listen", f"127.0.0.1:{listen}", "--peer", f"127.0.0.1:{peer}",
                "--sync-timeout", "1", "--out", str(out), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - start < 120
    assert "ran on its own clock" in proc.stdout
    loop = json.loads((out / "loop.json").read_text())
    assert loop["master"]["samples"] == 1500
    assert loop["watchdog_trips"] == 1
    assert loop["receive"]["received"] == 0 and loop["send"]["sent"] == 1500
    assert loop["clock"]["synced"] is False
    trace = read_station_csv(out / "trace.csv")
    tripped = np.nonzero(trace["watchdog"] > 0)[0]
    # nothing is due before the channel's 0.4 s, then the watchdog's 0.1 s beyond it
    assert tripped.size and abs(trace["t"][tripped[0]] - 0.5) < 0.0015
    assert np.all(trace["watchdog"][tripped[0]:] > 0)  # held to the end: nothing came
    assert np.all(trace["fmx"][tripped[0]:] == 0.0) and np.all(trace["fmy"][tripped[0]:] == 0.0)
    assert np.any(trace["fmx"][:tripped[0]] != 0.0)
    assert np.all(np.isfinite(trace["xm"])) and np.all(np.isfinite(trace["qm1"]))
    metrics = json.loads((out / "metrics.json").read_text())
    # run's function, names and windows on the master's columns: no metric that needs
    # the slave's, none outside the names of metrics.json
    assert metrics["samples"] == 1500 and metrics["controller"] == "adaptive"
    assert set(metrics) <= set(METRIC_NAMES) and "rms_position_error" not in metrics
    window = load_scenario("paper-fig3")["metrics"]["steady_window"]  # s, as run's
    tail = trace["t"] >= trace["t"][-1] - window
    assert metrics["steady_fmx"] == pytest.approx(np.mean(trace["fmx"][tail]), abs=1e-15)
    assert "max_penetration" not in metrics  # the slave's
    for name in ("scenario.toml", "trace.csv", "metrics.json"):
        assert (out / name).is_file()


def test_a_non_finite_measurement_stops_the_station_in_its_safe_state(tmp_path):
    out = tmp_path / "fault"
    listen, peer = free_ports(2)
    proc = _cli("station", "slave", "paper-fig3", "--set", "simulation.duration=1",
                "--listen", f"127.0.0.1:{listen}", "--peer", f"127.0.0.1:{peer}",
                "--sync-timeout", "0.5", "--fault-at", "200", "--out", str(out), timeout=120)
    assert proc.returncode == 1, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "non-finite" in lines[0] and "sample 200" in lines[0], lines
    assert "force" in lines[0] and "safe state" in lines[0]
    trace = read_station_csv(out / "trace.csv")
    assert trace["t"].size == 201  # what was recorded up to the fault is kept
    assert trace["fsx"][200] == 0.0 and trace["fsy"][200] == 0.0
    loop = json.loads((out / "loop.json").read_text())
    assert loop["status"] == "non-finite state" and loop["slave"]["samples"] == 201
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "non-finite state" and metrics["stable"] is False


@pytest.mark.parametrize("args, names", [
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1", "--peer", "127.0.0.1:1"],
     "--listen"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "x:99999"],
     "--peer"),
    (["station", "slave", "no-such-scenario", "--listen", "127.0.0.1:0", "--peer",
      "127.0.0.1:1"], "no-such-scenario"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:1",
      "--watchdog", "-1"], "--watchdog"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:1",
      "--sync-timeout", "nan"], "--sync-timeout"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:1",
      "--set", "delay.nonsense=1"], "delay.nonsense"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer",
      "no-such-host.invalid:5000"], "--peer"),
    (["station", "sideways", "paper-fig3", "--listen", "127.0.0.1:0", "--peer",
      "127.0.0.1:1"], "side"),
    (["station", "master", "paper-fig3", "--peer", "127.0.0.1:1"], "--listen"),
    (["live", "paper-fig3", "--set", "simulation.dt=-1"], "simulation.dt"),
    (["live", "paper-fig3", "--watchdog", "soon"], "--watchdog"),
    (["station", "master", "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:1",
      "--spin", "1"], "--spin"),
])
def test_bad_input_is_refused_in_one_line_and_nothing_is_written(tmp_path, args, names):
    out = tmp_path / "out"
    proc = _cli(*args, "--out", str(out), cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and names in lines[0], lines
    assert not out.exists()
    assert not (tmp_path / "runs").exists()


def test_a_port_in_use_is_refused_in_one_line(tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        proc = _cli("station", "master", "paper-fig3", "--listen", f"127.0.0.1:{port}",
                    "--peer", "127.0.0.1:1", "--out", str(tmp_path / "out"), timeout=60)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "--listen" in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's fair scheduler")
def test_a_short_slice_is_asked_for_the_calling_thread_only():
    from teledelay.live.clock import SLICE, request_slice, slice_now

    try:
        before = slice_now()
    except OSError as exc:
        pytest.skip(str(exc))
    got = {}

    def station_thread():
        try:
            got["said"] = request_slice()
        except OSError as exc:  # a kernel before 6.12: refused, in words
            got["error"] = str(exc)
        got["after"] = slice_now()

    thread = threading.Thread(target=station_thread)
    thread.start()
    thread.join()
    if "error" in got:
        assert "slice" in got["error"] and got["after"] == before
    else:
        assert got["said"] == "fair, slice 0.1 ms"
        assert got["after"] == round(SLICE * 1e9) != before
    assert slice_now() == before  # this thread's own slice is untouched


def _children(pid):
    found = []
    for task in pathlib.Path("/proc").glob("[0-9]*"):
        try:
            if int((task / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(task.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's parent-death signal")
def test_a_killed_live_takes_its_stations_with_it(tmp_path):
    out = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "live", "paper-fig3",
                             "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    stations = []
    try:
        logs = [out / "stations" / f"{side}.log" for side in ("master", "slave")]
        until = time.monotonic() + 120
        while time.monotonic() < until and not all(
                p.is_file() and "running" in p.read_text() for p in logs):
            time.sleep(0.1)
        stations = _children(proc.pid)
        assert len(stations) == 2
        proc.kill()  # SIGKILL: nothing of live runs after it
        proc.wait()
        # each station is told (SIGTERM) when its parent ends: it stops after the sample
        # in progress and writes what it recorded (the 20 s scenario is far from its end)
        until = time.monotonic() + 60
        while time.monotonic() < until and any(pathlib.Path(f"/proc/{p}").exists()
                                                and "Z" not in _state(p) for p in stations):
            time.sleep(0.1)
        assert not any(pathlib.Path(f"/proc/{p}").exists() and "Z" not in _state(p)
                       for p in stations)
        for side in ("master", "slave"):
            loop = json.loads((out / "stations" / side / "loop.json").read_text())
            assert loop["status"] == "interrupted" and 0 < loop[side]["samples"] < 20000
    finally:
        for p in stations:
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _state(pid):
    try:
        return pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def test_what_the_emulated_channel_drops_is_counted_beside_the_wire(tmp_path):
    out = tmp_path / "live"
    overrides = {"simulation.duration": 2.0, "delay.loss": 0.1, "delay.burst": 2.0}
    proc = _cli("live", "paper-fig3", *[a for k, v in overrides.items()
                                        for a in ("--set", f"{k}={v}")], "--out", str(out))
    assert proc.returncode == 0, proc.stderr + proc.stdout
    loop = json.loads((out / "loop.json").read_text())
    # the very schedule the stations compute: each direction's packets it never releases
    sc = load_scenario("paper-fig3", overrides=overrides)
    n = 2000
    for direction, held in zip(("forward", "backward"),
                               make_schedules(sc["delay"], n, sc["simulation"]["dt"])):
        released = np.zeros(n, dtype=bool)
        released[np.unique(held[held >= 0])] = True
        # lost: sent before the newest packet released (later ones were on their way)
        horizon = min(loop[direction]["sent"], int(held.max()) + 1)
        want = int(np.count_nonzero(~released[:horizon]))
        assert loop[direction]["emulated_lost"] == want, (direction, want)
        assert 0.05 * horizon < want < 0.2 * horizon  # about the 10 % asked for
    assert "the emulated channel dropped" in proc.stdout


def test_sigint_stops_both_stations_and_keeps_what_was_recorded(tmp_path):
    out = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "live", "paper-fig3",
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        logs = [out / "stations" / f"{side}.log" for side in ("master", "slave")]
        until = time.monotonic() + 120

        def running(path):
            return path.is_file() and "running" in path.read_text()

        # wait until both stations run their loops, then let them run a little
        while time.monotonic() < until and not all(running(p) for p in logs):
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    loop = json.loads((out / "loop.json").read_text())
    for side in ("master", "slave"):
        assert 0 < loop[side]["samples"] < 20000
        assert loop["status"][side] == "interrupted"
    trace = read_station_csv(out / "trace.csv")
    assert 0 < trace["t"].size < 20000
    assert (out / "plot.png").is_file() and (out / "metrics.json").is_file()
    assert math.isfinite(loop["vs_simulation"]["rms_xs"])


def test_a_device_limit_saturates_the_live_master_as_it_does_in_run(tmp_path):
    """The paper's master law answers the hand's step with a 50 N spike; a 5 N limit
    holds it at 5 N on the live master as in ``run``, and both count the same samples."""
    out = tmp_path / "live"
    over = ["--set", "simulation.duration=1", "--set", "master.max_force=5.0"]
    proc = _cli("live", "paper-fig3", *over, "--out", str(out))
    assert proc.returncode == 0, proc.stderr + proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    simulated = teledelay.simulate("paper-fig3", overrides={"simulation.duration": 1.0,
                                                            "master.max_force": 5.0})
    assert metrics["saturated_samples_master"] == simulated.metrics["saturated_samples_master"]
    assert metrics["saturated_samples_master"] > 0
    assert metrics["initial_fm_peak"] == pytest.approx(5.0)


def test_a_station_trace_with_no_sample_reads_as_empty_columns_without_a_warning(tmp_path):
    path = tmp_path / "trace.csv"
    path.write_text("t,xs,ys\n")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "input contained no data" was printed
        trace = read_station_csv(path)
    assert list(trace) == ["t", "xs", "ys"] and all(v.shape == (0,) for v in trace.values())


def test_live_on_an_unstable_scenario_says_so_in_its_own_words(tmp_path):
    """The simulation that ``vs_simulation`` compares with goes unstable too: its warning
    came out as a raw ``RuntimeWarning`` with a source path and line."""
    out = tmp_path / "unstable"
    proc = _cli("live", "paper-fig3", "--set", "impedance.m=1e-6", "--set",
                "simulation.duration=0.5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "RuntimeWarning" not in proc.stderr and ".py:" not in proc.stderr, proc.stderr
    assert json.loads((out / "metrics.json").read_text())["stable"] is False
