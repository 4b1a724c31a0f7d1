"""Records, processes and addresses of the live stations (issue 19, part 7): a run never
reads files it did not write, one station per folder, a peer no station can be at is
refused up front, a station whose sends all fail is a fault, and the network latency
is on the monotonic clock whatever the wall clock does."""

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from teledelay.live.loopback import free_ports
from teledelay.scenario import load_scenario

TIMEOUT = 180  # s: a bound on any one command here, far above what it takes


def _cli(*args, cwd=None):
    return [sys.executable, "-m", "teledelay.cli", *args]


def _station_args(out, listen, peer, *more):
    return _cli("station", "master", "paper-fig3", "--listen", listen, "--peer", peer,
                "--out", str(out), "--sync-timeout", "0.3", *more)


def _one_line(proc):
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


# ----------------------------------------------------------------- addresses

@pytest.mark.parametrize("listen, peer, says", [
    ("127.0.0.1:{a}", "127.0.0.1:0", "port 0 is no station's port"),
    ("[::1]:{a}", "127.0.0.1:{b}", "is an IPv4 address and --listen an IPv6 one"),
    ("127.0.0.1:{a}", "[::1]:{b}", "is an IPv6 address and --listen an IPv4 one"),
    ("127.0.0.1:{a}", "255.255.255.255:{b}", "is a broadcast address"),
    ("127.0.0.1:{a}", "127.255.255.255:{b}", "is a broadcast address"),
    ("127.0.0.1:{a}", "224.0.0.1:{b}", "is a multicast address"),
    ("127.0.0.1:{a}", "0.0.0.0:{b}", "is an unspecified address"),
    # found by review: judged as they resolve, an IPv4 address mapped into IPv6 as itself
    ("127.0.0.1:{a}", "0:{b}", "(0.0.0.0) is an unspecified address"),
    ("[::]:{a}", "[::ffff:224.0.0.1]:{b}", "is a multicast address"),
    ("[::]:{a}", "[::ffff:0.0.0.0]:{b}", "is an unspecified address"),
])
def test_a_peer_no_station_can_be_at_is_refused_before_anything_runs(tmp_path, listen, peer,
                                                                     says):
    # before: accepted, every send failed (send_errors 53), "sent 50" and "completed"
    if "[" in listen + peer and not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    a, b = free_ports(2)
    proc = subprocess.run(_station_args(tmp_path / "out", listen.format(a=a),
                                        peer.format(b=b)),
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert line.count("--peer") == 1 and says in line, line
    assert not (tmp_path / "out").exists()


def test_a_station_whose_sends_all_fail_is_a_network_fault():
    from teledelay.live import Station

    sc = load_scenario("paper-fig3", overrides={"simulation.duration": 0.5})
    a, b = free_ports(2)
    st = Station("master", sc, ("127.0.0.1", a), ("127.0.0.1", b), sync_timeout=0.1)

    def refused(data):
        st.endpoint.send_errors += 1
        return False

    st.endpoint.send = refused  # every send refused, as by a route that is gone
    assert st.run() == 1
    figures = st.loop_figures()
    assert st.status == "network fault", st.message
    assert "every send to the peer" in st.message
    give_up = int(round(st.watchdog / st.dt))
    assert st.k == give_up and figures["send"]["sent"] == 0
    # the failed data packets, and the pairing's and the goodbye's datagrams
    assert figures["send"]["send_errors"] >= give_up + 1 + 3
    assert st.metrics()["stable"] is False


# ----------------------------------------------------------------- folders

def test_two_stations_with_one_out_folder_the_second_is_refused(tmp_path):
    out = tmp_path / "out"
    a, b, c, d = free_ports(4)
    first = subprocess.Popen(_station_args(out, f"127.0.0.1:{a}", f"127.0.0.1:{b}", "--set",
                                           "simulation.duration=4"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        give_up = time.monotonic() + TIMEOUT
        line = ""
        while "running" not in line:  # the first holds the folder from before it runs
            line = first.stdout.readline()
            assert line or first.poll() is None, first.communicate()
            assert time.monotonic() < give_up
        second = subprocess.run(_station_args(out, f"127.0.0.1:{c}", f"127.0.0.1:{d}"),
                                capture_output=True, text=True, timeout=TIMEOUT)
        rest, err = first.communicate(timeout=TIMEOUT)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    # before: the two overwrote each other's files
    assert second.returncode == 2, second.stderr
    said = _one_line(second)
    assert said.startswith("teledelay: error: --out:") and "in use by another station" in said
    assert first.returncode == 0, err
    loop = json.loads((out / "loop.json").read_text())
    assert loop["master"]["samples"] == 4000  # the first station's own run, whole


def _slave_pid(out):
    """The pid of the slave station writing into ``out`` (from /proc)."""
    want = str(out / "stations" / "slave")
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [c.decode(errors="replace") for c in cmd]
        if "station" in args and "slave" in args and want in args:
            return int(entry.name)
    return None


@pytest.mark.skipif(not pathlib.Path("/proc/self/cmdline").exists(), reason="needs /proc")
def test_live_over_an_earlier_run_never_merges_the_earlier_slave(tmp_path):
    out = tmp_path / "live"
    base = _cli("live", "paper-fig3", "--out", str(out), "--set", "simulation.duration=0.5")
    first = subprocess.run(base, capture_output=True, text=True, timeout=TIMEOUT)
    assert first.returncode == 0, first.stderr
    old = (out / "stations" / "slave" / "trace.csv").read_text()
    second = subprocess.Popen(_cli("live", "paper-fig3", "--out", str(out), "--set",
                                   "simulation.duration=3"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        give_up = time.monotonic() + TIMEOUT
        log = out / "stations" / "slave.log"
        pid = None
        while pid is None or not (log.exists() and "running" in log.read_text()):
            assert second.poll() is None, second.communicate()
            assert time.monotonic() < give_up
            time.sleep(0.05)
            pid = _slave_pid(out)  # the new run's slave (the earlier log is gone by then)
        os.kill(pid, signal.SIGKILL)  # the new slave dies before it writes anything
        _, err = second.communicate(timeout=TIMEOUT)
    finally:
        if second.poll() is None:
            second.kill()
            second.wait()
    # before: the earlier slave's samples were merged into trace.csv and loop.json
    assert second.returncode == 1
    assert "the slave station wrote nothing" in err, err
    assert not (out / "stations" / "slave" / "trace.csv").exists() and old
    for name in ("trace.csv", "metrics.json", "loop.json"):
        assert not (out / name).exists(), name  # the earlier run's are gone, none merged
    assert (out / "stations" / "master" / "loop.json").is_file()  # the master's own, kept


# ----------------------------------------------------------------- clocks

def test_the_network_latency_is_on_the_monotonic_clock_whatever_the_wall_clock_does(
        monkeypatch):
    """The kernel stamps a datagram on the wall clock; the wall clock stepped by an hour
    between the arrival and the read gives the read's own instant, never an arrival an
    hour off (before: a mean network latency of -2871 s after a +3600 s step)."""
    from teledelay.live import wire

    a, b = free_ports(2)
    receiver = wire.Endpoint(("127.0.0.1", a), ("127.0.0.1", b))
    sender = wire.Endpoint(("127.0.0.1", b), ("127.0.0.1", a))
    try:
        for step in (0.0, 3600.0, -3600.0):
            real = time.time
            monkeypatch.setattr(wire.time, "time", lambda: real() + step)
            before = time.monotonic()
            assert sender.send(b"x" * 36)
            got = None
            while got is None:
                got = receiver.receive_stamped()
            after = time.monotonic()
            monkeypatch.setattr(wire.time, "time", real)
            _, arrival, _ = got
            assert before - 1e-3 <= arrival <= after + 1e-3, (step, before, arrival, after)
    finally:
        receiver.close()
        sender.close()
    assert not np.isnan(arrival)
