"""A master station's hand moved from outside, and the stations' sample streams.

Both stations run as processes on loopback, as ``teledelay live`` runs them; the test
plays the person: it writes pointer positions into the master's hand pipe at about the
rate of a page's pointer events and reads what each station streams.
"""

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import teledelay
from teledelay.live.hand import HandInput, LiveHand
from teledelay.live.loopback import free_ports
from teledelay.models.operator import hand_reference, operator_from_section
from teledelay.recording import read_recording
from teledelay.scenario import load_scenario
from teledelay.simulation import build_loop

TIMEOUT = 180


def _station(side, ports, out, duration, pass_fds=(), extra=()):
    listen, peer = (ports[0], ports[1]) if side == "master" else (ports[1], ports[0])
    return subprocess.Popen(
        [sys.executable, "-m", "teledelay.cli", "station", side, "paper-fig3",
         "--listen", f"127.0.0.1:{listen}", "--peer", f"127.0.0.1:{peer}",
         "--out", str(out / side), "--sync-timeout", "60",
         "--set", f"simulation.duration={duration}", *extra],
        pass_fds=pass_fds, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _lines(fd, into):
    with os.fdopen(fd, "rb") as fh:
        for line in fh:
            into.append(json.loads(line))


def test_the_pointer_moves_the_hand_and_the_session_replays_exactly(tmp_path):
    duration = 3.0
    ports = free_ports(2)
    hand_r, hand_w = os.pipe()
    mon = {side: os.pipe() for side in ("master", "slave")}
    master = _station("master", ports, tmp_path, duration,
                      pass_fds=(hand_r, mon["master"][1]),
                      extra=("--hand-fd", str(hand_r), "--monitor-fd", str(mon["master"][1])))
    slave = _station("slave", ports, tmp_path, duration, pass_fds=(mon["slave"][1],),
                     extra=("--monitor-fd", str(mon["slave"][1])))
    for fd in (hand_r, mon["master"][1], mon["slave"][1]):
        os.close(fd)  # the stations hold them now
    streams = {side: [] for side in mon}
    readers = [threading.Thread(target=_lines, args=(mon[side][0], streams[side]), daemon=True)
               for side in mon]
    for r in readers:
        r.start()
    # the person: a move of 0.12 m in x over 1.5 s at 60 events a second, once the
    # master streams (its loop has started); and three lines no station may take
    deadline = time.monotonic() + TIMEOUT
    while len(streams["master"]) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    sent = 0
    with os.fdopen(hand_w, "w") as hand:
        for junk in ("nan,0\n", "0.1\n", "5,5\n"):
            hand.write(junk)
        for i in range(91):
            hand.write(f"{0.12 * i / 90!r},0.0\n")
            hand.flush()
            sent += 1
            time.sleep(1 / 60)
        codes = [p.wait(timeout=TIMEOUT) for p in (master, slave)]
    assert codes == [0, 0], master.stdout.read() + slave.stdout.read()
    for r in readers:
        r.join(timeout=10)

    # the streams: a header of columns, then samples 50 times a second, then the end
    for side, lines in streams.items():
        head = lines[0]
        assert head["side"] == side and head["every"] == 20 and "t" in head["columns"]
        samples = [ln for ln in lines if "k" in ln]
        assert [s["k"] for s in samples] == list(range(0, 3000, 20))
        assert all(len(s["row"]) == len(head["columns"]) for s in samples)
        assert lines[-1] == {"end": "completed", "message": None}
    cols = streams["master"][0]["columns"]
    xm = [s["row"][cols.index("xm")] for s in streams["master"] if "k" in s]
    assert max(xm) > 0.05  # the hand pulled the master towards the pointer

    # the rows the master applied: the session's operator.csv
    rows = read_recording(tmp_path / "master" / "operator.csv", 2)
    assert np.all(np.diff(rows[:, 0]) > 0) and rows[0, 0] == 0.0
    assert rows[-1, 1] == pytest.approx(0.12) and np.all(rows[:, 2] == 0.0)
    assert 2 <= len(rows) <= sent + 1
    loop = json.loads((tmp_path / "master" / "loop.json").read_text())
    assert loop["hand"] == {"received": sent + 3, "refused": 3, "rows": len(rows)}
    assert loop["monitor"]["dropped"] == 0

    # replayed by the simulator from the recording: the master's very trace
    live = np.loadtxt(tmp_path / "master" / "trace.csv", delimiter=",", skiprows=1)
    with open(tmp_path / "master" / "trace.csv") as fh:
        header = fh.readline().strip().split(",")
    replay = load_scenario("paper-fig3", overrides={
        "simulation.duration": duration, "operator.reference": "recorded",
        "operator.file": str(tmp_path / "master" / "operator.csv")})
    sim = teledelay.simulate(replay)
    scheduled = build_loop(replay).backward.held  # the packet the simulation holds at k
    if np.array_equal(live[:, header.index("rx_step")], scheduled):
        # every packet came before its emulated delay was over: the very numbers
        for c in ("xm", "ym", "fhx", "fhy", "fmx"):
            assert np.array_equal(live[:, header.index(c)], sim.trace[c]), c
    else:  # a packet late on a loaded machine: the live loop's own tolerance
        err = live[:, header.index("xm")] - sim.trace["xm"]
        assert np.sqrt(np.mean(err ** 2)) < 1e-3


def test_a_live_hand_is_read_as_the_recording_of_its_rows():
    sc = load_scenario("paper-fig3")
    hand = LiveHand(operator_from_section(sc["operator"]), 100, 1e-3)
    for k, x in ((0, (0.01, 0.0)), (3, (0.02, 0.0)), (4, (0.02, 0.0)), (9, (0.03, 0.01))):
        hand.apply(k, k * 1e-3, x)
    # each change stamped a millionth of a period after its sample; no repeats
    after = 1e-6 * 1e-3
    assert hand.rows().tolist() == [[0.0, 0.01, 0.0], [3 * 1e-3 + after, 0.02, 0.0],
                                    [9 * 1e-3 + after, 0.03, 0.01]]
    from teledelay.models.operator import make_operator

    replay = make_operator(5.0, 0.7, [0.0, 0.0], "recorded", recording=hand.rows())
    x1, x2, xd = np.zeros(2), np.zeros(2), np.zeros(2)
    for t in np.linspace(-0.001, 0.012, 105):
        hand_reference(hand.operator, float(t), x1, xd)
        hand_reference(replay, float(t), x2, xd)
        assert np.array_equal(x1, x2), t


def test_hand_input_takes_the_newest_valid_line_and_never_blocks():
    r, w = os.pipe()
    hand = HandInput(r, 2)
    assert hand.poll() is None  # nothing yet: no wait
    os.write(w, b"0.1,0.0\n0.2,0.0\nnan,1\n0.3,")
    assert hand.poll().tolist() == [0.2, 0.0] and hand.refused == 1
    os.write(w, b"0.05\n1e300,0\n")
    assert hand.poll().tolist() == [0.3, 0.05] and hand.refused == 2
    os.close(w)
    assert hand.poll() is None and hand.closed
    os.close(r)


@pytest.mark.parametrize("args, said", [
    (["--hand-fd", "97"], "--hand-fd: 97 is not an open file descriptor"),
    (["--monitor-fd", "98"], "--monitor-fd: 98 is not an open file descriptor"),
])
def test_a_bad_descriptor_is_refused_in_one_line(tmp_path, args, said):
    proc = subprocess.run([sys.executable, "-m", "teledelay.cli", "station", "master",
                           "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9",
                           "--out", str(tmp_path / "o"), *args], capture_output=True,
                          text=True, timeout=TIMEOUT)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and lines == [f"teledelay: error: {said}"]
    assert not (tmp_path / "o").exists()


def test_only_the_master_takes_a_hand(tmp_path):
    r, w = os.pipe()
    proc = subprocess.run([sys.executable, "-m", "teledelay.cli", "station", "slave",
                           "paper-fig3", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9",
                           "--out", str(tmp_path / "o"), "--hand-fd", str(r)],
                          capture_output=True, text=True, timeout=TIMEOUT, pass_fds=(r,))
    os.close(r), os.close(w)
    assert proc.returncode == 2 and "--hand-fd: only the master" in proc.stderr
    assert not (tmp_path / "o").exists()
