"""A hostile third process against a live station pair (issue 19).

Two stations run paper-fig3 on loopback with a pre-shared key while a third process
sends what an attacker would: the other station's packets with its own payload (a
hijack of the slave, a fake force at the master), NaN and 1e308, a goodbye, clock
replies (far in the future, NaN, in the past), a clock request, garbage, and a flood.
From a socket of its own, everything is dropped by the kernel (the stations' sockets are
connected to their peers); where this process may forge the peer's source address (a raw
socket: root), the forged datagrams reach the station and are refused by cause, and
authentic packets captured on the loopback and sent again are refused as replays. Each
time both stations end ``completed`` and their traces are the simulation's within the
live loop's own tolerance (``tests/test_live.py``). No assertion here reads the clock.
"""

import json
import math
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import teledelay
from teledelay.live.auth import NO_KEY, REPLAY_WINDOW, ReplayWindow, new_key, write_key_file
from teledelay.live.link import Link
from teledelay.live.loopback import RunKey, free_ports, read_station_csv
from teledelay.live.wire import (BYE, DATA, HEADER, HELLO, SYNC_REPLY, SYNC_REQUEST, Endpoint,
                                 encode)

TIMEOUT = 180  # s: a bound on any one command here, far above what they take
DURATION = 3.0
ROOT = hasattr(os, "geteuid") and os.geteuid() == 0 and sys.platform.startswith("linux")


def _station(side, ports, key, out, *extra, scenario="paper-fig3", duration=DURATION):
    me, peer = (ports[0], ports[1]) if side == "master" else (ports[1], ports[0])
    cmd = [sys.executable, "-m", "teledelay.cli", "station", side, scenario,
           "--listen", f"127.0.0.1:{me}", "--peer", f"127.0.0.1:{peer}",
           "--set", f"simulation.duration={duration}", "--out", str(out / side),
           "--sync-timeout", "60"]
    if key is not None:
        cmd += ["--key", str(key)]
    return subprocess.Popen(cmd + list(extra), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


class Pair:
    """Two stations on loopback, started; :meth:`wait_running`, :meth:`finish`."""

    def __init__(self, tmp_path, key=True):
        self.ports = free_ports(2)
        self.out = tmp_path / "pair"
        self.key = RunKey() if key else None
        path = None if self.key is None else self.key.path
        self.procs = {side: _station(side, self.ports, path, self.out)
                      for side in ("master", "slave")}
        self.lines = {side: [] for side in self.procs}
        self.readers = [threading.Thread(target=self._read, args=(side,), daemon=True)
                        for side in self.procs]
        for t in self.readers:
            t.start()

    def _read(self, side):
        for line in self.procs[side].stdout:
            self.lines[side].append(line)

    def address(self, side):
        return ("127.0.0.1", self.ports[0] if side == "master" else self.ports[1])

    def wait_running(self):
        until = time.monotonic() + TIMEOUT
        while time.monotonic() < until:
            if all(any("running" in line for line in self.lines[s]) for s in self.procs):
                return
            if any(p.poll() is not None for p in self.procs.values()):
                break
            time.sleep(0.02)
        raise AssertionError(f"the stations did not start: {self.lines}")

    def finish(self):
        codes = {}
        for side, p in self.procs.items():
            try:
                p.wait(timeout=TIMEOUT)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            codes[side] = p.returncode
        for t in self.readers:
            t.join(timeout=10)
        if self.key is not None:
            self.key.remove()
        errors = {side: p.stderr.read() for side, p in self.procs.items()}
        for p in self.procs.values():
            p.stdout.close()
            p.stderr.close()
        return codes, errors

    def loop(self, side):
        return json.loads((self.out / side / "loop.json").read_text())

    def trace(self, side):
        return read_station_csv(self.out / side / "trace.csv")


@pytest.fixture(scope="module")
def simulated():
    return teledelay.simulate("paper-fig3", overrides={"simulation.duration": DURATION}).trace


def _as_simulated(pair, simulated):
    """Both stations completed, every sample recorded, their traces the simulation's
    within the live loop's own tolerance (1 mm and 0.05 N RMS; tests/test_live.py)."""
    for side, cols in (("master", ("xm", "fhx")), ("slave", ("xs", "fex"))):
        loop = pair.loop(side)
        assert loop["status"] == "completed", (side, loop["message"])
        trace = pair.trace(side)
        assert trace["t"].size == round(DURATION * 1000)
        pos, force = cols
        rms_x = math.sqrt(np.mean((trace[pos] - simulated[pos]) ** 2))
        rms_f = math.sqrt(np.mean((trace[force] - simulated[force]) ** 2))
        assert rms_x < 1e-3 and rms_f < 0.05, (side, rms_x, rms_f)


# --------------------------------------------------------------------------- pieces

def test_the_replay_window_takes_each_index_once_and_none_too_old():
    w = ReplayWindow(8)
    for i in (0, 1, 2, 5):
        assert w.fresh(i)
        w.mark(i)
    assert not w.fresh(2) and not w.fresh(5)      # seen
    assert w.fresh(3) and w.fresh(4)               # reordered within the window
    w.mark(20)
    assert not w.fresh(12) and not w.fresh(5)      # older than the window behind 20
    assert w.fresh(13) and w.fresh(21)
    w.mark(13)
    assert not w.fresh(13)
    # an index that aliases a seen one in the ring (13 + 8) is still fresh
    assert w.fresh(21)
    assert REPLAY_WINDOW >= 256


def test_keygen_writes_a_key_only_its_owner_reads_and_never_overwrites(tmp_path):
    path = tmp_path / "pair.key"
    done = subprocess.run([sys.executable, "-m", "teledelay.cli", "keygen", str(path)],
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr
    assert (path.stat().st_mode & 0o777) == 0o600
    text = path.read_text().strip()
    assert len(text) == 64 and len(bytes.fromhex(text)) == 32
    again = subprocess.run([sys.executable, "-m", "teledelay.cli", "keygen", str(path)],
                           capture_output=True, text=True, timeout=TIMEOUT)
    lines = again.stderr.strip().splitlines()
    assert again.returncode == 2 and len(lines) == 1 and "exists" in lines[0]
    assert path.read_text().strip() == text


@pytest.mark.parametrize("case", ["no key off loopback", "key readable by others",
                                  "not a key", "the zero key", "peer is listen"])
def test_a_station_refuses_what_cannot_be_trusted_in_one_line(tmp_path, case):
    key = tmp_path / "pair.key"
    write_key_file(key)
    port = free_ports(1)[0]
    listen, peer, extra, names = "127.0.0.1:%d" % port, "127.0.0.1:%d" % (port + 1), [], "--key"
    if case == "no key off loopback":
        listen = "0.0.0.0:%d" % port
    elif case == "key readable by others":
        os.chmod(key, 0o644)
        extra = ["--key", str(key)]
    elif case in ("not a key", "the zero key"):
        bad = tmp_path / "bad.key"
        bad.write_text("not hex\n" if case == "not a key" else "0" * 64 + "\n")
        os.chmod(bad, 0o600)
        extra = ["--key", str(bad)]
    else:
        peer, names = listen, "--peer"
    done = subprocess.run([sys.executable, "-m", "teledelay.cli", "station", "slave",
                           "paper-fig3", "--listen", listen, "--peer", peer,
                           "--out", str(tmp_path / "out")] + extra,
                          capture_output=True, text=True, timeout=TIMEOUT)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1 and names in lines[0], done.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", ["delays differ", "two masters"])
def test_stations_that_do_not_make_one_loop_refuse_each_other(tmp_path, case):
    ports = free_ports(2)
    key = tmp_path / "pair.key"
    write_key_file(key)
    if case == "delays differ":
        a = _station("master", ports, key, tmp_path, "--set", "delay.forward=0.2")
        b = _station("slave", ports, key, tmp_path)
        want = "delay.forward"
    else:  # position-position: both halves send the same packet width
        a = _station("master", ports, key, tmp_path, "--controller", "position-position")
        me, peer = ports[1], ports[0]
        b = subprocess.Popen([sys.executable, "-m", "teledelay.cli", "station", "master",
                              "paper-fig3", "--controller", "position-position",
                              "--listen", f"127.0.0.1:{me}", "--peer", f"127.0.0.1:{peer}",
                              "--key", str(key), "--out", str(tmp_path / "other")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        want = "both stations are the master"
    for p in (a, b):
        out, err = p.communicate(timeout=TIMEOUT)
        lines = [line for line in err.splitlines() if line.strip()]
        assert p.returncode == 2 and len(lines) == 1, err
        assert "does not make one loop" in lines[0] and want in lines[0], lines[0]
        if case == "delays differ":  # this side's value, then the peer's
            assert ("0.2 here, 0.4 at the peer" in lines[0]) != (
                "0.4 here, 0.2 at the peer" in lines[0]), lines[0]
    assert not (tmp_path / "master" / "trace.csv").exists()


def test_a_clock_reply_that_cannot_be_one_is_refused_not_obeyed():
    from teledelay.live.clock import _clock_reply
    from teledelay.live.wire import Packet

    asked = {3: 100.0}

    def reply(*values, index=3, again=False):
        if not again:  # a fresh exchange: request 3 sent at 100.0, not answered yet
            asked.clear()
            asked[3] = 100.0
        return _clock_reply(Packet(SYNC_REPLY, 0, 1, index, 0.0, np.array(values, float)),
                            asked, 100.001, 10.0)

    assert reply(100.0, 200.0, 200.0001, 200.3) is not None          # a plausible answer
    assert reply(100.0, 200.0, 200.0001, 1e7) is None                # start far ahead
    assert reply(100.0, 200.0, 200.0001, 150.0) is None              # start in the past
    assert reply(100.0, 200.0, 200.0001, float("nan")) is None       # not finite
    assert reply(100.0, 200.0, 200.0001, 200.3, index=4) is None     # not a request of ours
    assert reply(99.0, 200.0, 200.0001, 200.3) is None               # another send time
    assert reply(100.0, 200.0, 199.0, 200.3) is None                 # answered before asked
    assert reply(100.0, 200.0, 200.0001, 200.3) is not None
    assert reply(100.0, 200.0, 200.0001, 200.3, again=True) is None  # answered already


def _master_alone(key, ports, peer_does, timeout=0.6):
    """``master_sync`` in this process, its peer a socket that ``peer_does(peer, link)``
    drives from the slave's address: what the exchange returned, and the master's link."""
    from teledelay.live.clock import master_sync
    from teledelay.live.pairing import announcement

    loop = teledelay.simulation.build_loop(teledelay.scenario.load_scenario("paper-fig3"))
    sc = teledelay.scenario.load_scenario("paper-fig3")
    link = Link(Endpoint(("127.0.0.1", ports[0]), ("127.0.0.1", ports[1])), key, "master")
    peer = Endpoint(("127.0.0.1", ports[1]), ("127.0.0.1", ports[0]))
    stop = threading.Event()
    thread = threading.Thread(target=peer_does, args=(peer, stop), daemon=True)
    thread.start()
    try:
        got = master_sync(link, announcement("master", sc, loop.master, 1e-3), timeout)
    finally:
        stop.set()
        thread.join(timeout=5)
        peer.close()
        link.endpoint.close()
    return got, link


def _reflect(peer, stop):
    while not stop.is_set():
        data = peer.receive() if peer.wait_readable(0.01) else None
        if data is not None:
            peer.send(data)


def test_a_stations_own_hello_sent_back_or_an_old_one_replayed_ends_nothing():
    """A HELLO that cannot be shown fresh (echoing none of this station's nonces) is
    answered, never compared: reflected or replayed, it cannot end an honest run."""
    from teledelay.live.pairing import announcement, encode_announcement, new_nonce

    key = new_key()
    got, link = _master_alone(key, free_ports(2), _reflect)
    assert got.synced is False and link.dropped["session"] > 0  # its own nonce, dropped
    # an old slave's HELLO whose scenario differs (delay 0.2), replayed: answered only
    sc = teledelay.scenario.load_scenario("paper-fig3", overrides={"delay.forward": 0.2})
    half = teledelay.simulation.build_loop(sc).slave
    nonce = new_nonce()
    old = encode(HELLO, 0, 0.0, encode_announcement(announcement("slave", sc, half, 1e-3),
                                                    nonce), key=key, role=1, session=nonce)

    def replay(peer, stop):
        while not stop.is_set():
            peer.send(old)
            time.sleep(0.01)

    got, link = _master_alone(key, free_ports(2), replay)
    assert got.synced is False


@pytest.mark.parametrize("body", [b"[" * 60000, b'{"a":' * 990 + b"1" + b"}" * 990,
                                  b"types", b"\xff\xfe"])
def test_a_malformed_hello_with_the_right_key_is_dropped(body):
    """What a buggy peer could send: deep nesting, wrong types, not text; dropped as
    malformed, never a traceback."""
    from teledelay.live.pairing import announcement, new_nonce

    key = new_key()
    nonce = new_nonce()
    if body == b"types":
        sc = teledelay.scenario.load_scenario("paper-fig3")
        ann = announcement("slave", sc, teledelay.simulation.build_loop(sc).slave, 1e-3)
        body = json.dumps(dict(ann, sends=5, receives=5, nonce=nonce)).encode()
    bad = encode(HELLO, 0, 0.0, body, key=key, role=1, session=nonce)

    def send(peer, stop):
        while not stop.is_set():
            peer.send(bad)
            time.sleep(0.01)

    got, link = _master_alone(key, free_ports(2), send)
    assert got.synced is False and link.dropped["malformed"] > 0


def test_a_slave_paired_by_nobody_never_starts_and_says_so(tmp_path):
    """Forged HELLO answers and clock replies (no key, or echoing nothing of ours) are
    dropped; the slave gives the exchange up and runs alone (synced false)."""
    ports = free_ports(2)
    key = tmp_path / "pair.key"
    write_key_file(key)
    slave = _station("slave", ports, key, tmp_path, "--sync-timeout", "1.5")
    fake = Endpoint(("127.0.0.1", ports[0]), ("127.0.0.1", ports[1]))
    try:
        until = time.monotonic() + 30
        start_far, nan = time.monotonic() + 1e7, float("nan")
        while slave.poll() is None and time.monotonic() < until:
            for start in (start_far, nan, time.monotonic() - 100):
                fake.send(encode(SYNC_REPLY, 0, 0.0, np.array([0.0, 1.0, 1.0, start]),
                                 key=NO_KEY, role=0, session=1))
            fake.send(encode(HELLO, 0, 0.0, b'{"echo": 1}', key=new_key(), role=0))
            time.sleep(0.01)
        slave.communicate(timeout=TIMEOUT)
    finally:
        fake.close()
        if slave.poll() is None:
            slave.kill()
            slave.wait()
    loop = json.loads((tmp_path / "slave" / "loop.json").read_text())
    assert loop["clock"]["synced"] is False and loop["status"] == "completed"
    assert loop["dropped"]["auth"] > 0


# --------------------------------------------------------------------------- attacks

def _hostile(payloads, target, duration, stop):
    """Send each of ``payloads`` (bytes) to ``target`` in turn, from a socket of its own,
    until ``stop`` is set or ``duration`` s have passed."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    until = time.monotonic() + duration
    try:
        while not stop.is_set() and time.monotonic() < until:
            for p in payloads:
                try:
                    sock.sendto(p, target)
                    sent += 1
                except OSError:
                    pass
    finally:
        sock.close()
    return sent


def _attack_packets(role, width, index_range, start_far):
    """What an attacker without the key sends as the peer: its packets signed with the
    zero key and with a key of its own, and the version 1 packets of the repro."""
    v1 = struct.Struct("<4sBBxxqdI")
    out = []
    for j in index_range:
        for values in ([0.1] * width, [float("nan")] * width, [1e308] * width):
            out.append(encode(DATA, j, 0.0, np.array(values), key=NO_KEY, role=role))
            out.append(encode(DATA, j, 0.0, np.array(values), key=new_key(), role=role))
            out.append(v1.pack(b"TDLV", 1, 1, j, 0.0, width) + struct.pack(f"<{width}d",
                                                                              *values))
    out.append(encode(BYE, 3, 0.0, np.zeros(0), key=NO_KEY, role=role))
    out.append(encode(SYNC_REPLY, 0, 0.0, np.array([0.0, 1.0, 1.0, start_far]), role=role))
    out.append(encode(SYNC_REQUEST, 0, 0.0, np.array([0.0]), role=role))
    out.append(os.urandom(HEADER.size + 40))
    out.append(b"")
    return out


def test_a_third_socket_steers_nothing_and_a_clean_run_is_kept(tmp_path, simulated):
    pair = Pair(tmp_path)
    loop = teledelay.simulation.build_loop(
        teledelay.scenario.load_scenario("paper-fig3"))
    stop = threading.Event()
    far = time.monotonic() + 1e7
    to_slave = _attack_packets(0, loop.master.tx_width, range(0, 3000, 37), far)
    to_master = _attack_packets(1, loop.slave.tx_width, range(0, 3000, 37), far)
    sent = {}
    # from before the clock exchange to the end: the exchange and the loop are attacked
    threads = [threading.Thread(target=lambda k, p, a: sent.__setitem__(k, _hostile(p, a, 60, stop)),
                                args=(side, p, pair.address(side)), daemon=True)
               for side, p in (("slave", to_slave), ("master", to_master))]
    for t in threads:
        t.start()
    try:
        pair.wait_running()
        codes, errors = pair.finish()
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
    assert codes == {"master": 0, "slave": 0}, errors
    assert sent["slave"] > 1000 and sent["master"] > 1000  # the attack did run
    _as_simulated(pair, simulated)
    for side in ("master", "slave"):
        # the kernel dropped them all: a connected socket is handed its peer's only
        loop_json = pair.loop(side)
        assert loop_json["clock"]["synced"] is True
        assert sum(loop_json["dropped"].values()) == 0, loop_json["dropped"]


# ---- the same from the peer's own address: a raw socket forges the source (root)

def _checksum(data):
    if len(data) % 2:
        data += b"\0"
    s = sum(struct.unpack(f"!{len(data) // 2}H", data))
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def _forged(src, dst, payload):
    """An IPv4 datagram from ``src`` to ``dst`` carrying ``payload`` over UDP."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP,
                     0, socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
    ip = ip[:10] + struct.pack("!H", _checksum(ip)) + ip[12:]
    return ip + udp


class Sniffer:
    """The datagrams sent to ``port`` on the loopback, captured as they pass (root)."""

    def __init__(self, port):
        self.port = port
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.2)
        self.captured = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                frame = self.sock.recv(70000)
            except OSError:
                continue
            if len(frame) < 28 or frame[9] != socket.IPPROTO_UDP:
                continue
            ihl = (frame[0] & 0x0F) * 4
            dport = struct.unpack_from("!H", frame, ihl + 2)[0]
            if dport == self.port:
                self.captured.append(bytes(frame[ihl + 8:]))

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.sock.close()


@pytest.mark.skipif(not ROOT, reason="forging a source address takes a raw socket (root)")
def test_forged_and_replayed_datagrams_from_the_peers_address_are_refused_by_cause(
        tmp_path, simulated):
    pair = Pair(tmp_path)
    sniff = Sniffer(pair.ports[1])  # what comes to the slave
    raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    try:
        pair.wait_running()
        master, slave = pair.address("master"), pair.address("slave")
        width = teledelay.simulation.build_loop(
            teledelay.scenario.load_scenario("paper-fig3")).master.tx_width
        time.sleep(0.5)  # half a second of the master's authentic packets
        captured = [d for d in sniff.captured if d[:4] == b"TDLV" and d[5] == DATA]
        assert len(captured) > 100
        # forged: the master's address, the repro's payload, without the key
        forged = [encode(DATA, j, 0.0, np.array([0.1] + [0.0] * (width - 1)), key=NO_KEY,
                         role=0) for j in range(0, 3000, 3)]
        for d in forged:
            raw.sendto(_forged(master, slave, d), slave)
        # replayed: authentic packets of this session, sent again
        for d in captured:
            raw.sendto(_forged(master, slave, d), slave)
        # garbage from the master's address, then a second-long flood of it
        junk = os.urandom(64)
        raw.sendto(_forged(master, slave, junk[:10]), slave)
        flooded = 0
        until = time.monotonic() + 1.0
        while time.monotonic() < until:
            raw.sendto(_forged(master, slave, junk), slave)
            flooded += 1
        codes, errors = pair.finish()
    finally:
        sniff.close()
        raw.close()
    assert codes == {"master": 0, "slave": 0}, errors
    _as_simulated(pair, simulated)
    dropped = pair.loop("slave")["dropped"]
    assert dropped["replay"] == len(captured), dropped
    assert dropped["malformed"] >= 1
    # every forged and flooded datagram the station read was refused for its tag; the
    # rest the kernel dropped, its buffer full
    assert dropped["auth"] + dropped["flood"] >= len(forged) + flooded - 100, (dropped, flooded)
    assert dropped["auth"] >= len(forged) // 2
    assert pair.loop("master")["dropped"] == dict.fromkeys(dropped, 0)
