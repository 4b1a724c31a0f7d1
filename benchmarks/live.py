"""Benchmarks of ``teledelay live``: the transport, and a full real-time run.

    python benchmarks/live.py                # transport figures, then live paper-fig3 (20 s),
                                             # default scheduling and --realtime (SCHED_FIFO)
    python benchmarks/live.py --transport    # only the loopback UDP / ZeroMQ figures
    python benchmarks/live.py --duration 5   # a shorter live run
    python benchmarks/live.py --security     # the authentication's cost per packet, and a
                                             # live pair under a flood from a third process
                                             # (--realtime: the stations under SCHED_FIFO)

Transport: one-way latency (half the round trip) of a 60-byte packet (the header and
four float64, the adaptive master's packet) between two processes on loopback, one
packet per millisecond as in the loop, for plain UDP and ZeroMQ (PAIR over TCP).
Jitter is the spread of the one-way figure (p99 - p50, and the standard deviation).
ZeroMQ is skipped without pyzmq. The live run is framed by two runs of a trivial pair of
1 kHz UDP loops (the stations' pacing with nothing in it): their deadline misses say
what the machine's load costs any such loop at that time.

Security: the cost of signing and checking one packet (keyed BLAKE2b, a tag of 16
bytes) and of a whole encode and decode; then a station pair (paper-fig3, loopback,
with a key) run clean, under a flood of junk from a third process's own socket, and
(as root) under a flood that forges the master's address, one after the other: each
run's deadline misses, period p99, the slave's trace against the simulation, and the
datagrams the slave dropped by cause.
"""

import argparse
import json
import multiprocessing as mp
import os
import pathlib
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

PACKETS = 3000
SIZE = 28 + 8 * 4


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_echo(port, back):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(5.0)
    try:
        while True:
            data, _ = s.recvfrom(2048)
            if data == b"stop":
                return
            s.sendto(data, ("127.0.0.1", back))
    except socket.timeout:
        return


def _udp(packets):
    port, back = _free_port(), _free_port()
    p = mp.Process(target=_udp_echo, args=(port, back))
    p.start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", back))
    s.settimeout(1.0)
    time.sleep(0.3)
    rtt = []
    payload = bytes(SIZE)
    start = time.monotonic()
    for i in range(packets):
        while time.monotonic() < start + i * 1e-3:
            pass
        t0 = time.perf_counter()
        s.sendto(payload, ("127.0.0.1", port))
        try:
            s.recvfrom(2048)
        except socket.timeout:
            continue
        rtt.append(time.perf_counter() - t0)
    s.sendto(b"stop", ("127.0.0.1", port))
    p.join()
    return np.array(rtt)


def _zmq_echo(port):
    import zmq

    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.bind(f"tcp://127.0.0.1:{port}")
    s.RCVTIMEO = 5000
    try:
        while True:
            data = s.recv()
            if data == b"stop":
                return
            s.send(data)
    except zmq.Again:
        return
    finally:
        s.close(0)
        ctx.term()


def _zmq(packets):
    import zmq

    port = _free_port()
    p = mp.Process(target=_zmq_echo, args=(port,))
    p.start()
    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.connect(f"tcp://127.0.0.1:{port}")
    s.RCVTIMEO = 1000
    time.sleep(0.3)
    payload = bytes(SIZE)
    rtt = []
    start = time.monotonic()
    for i in range(packets):
        while time.monotonic() < start + i * 1e-3:
            pass
        t0 = time.perf_counter()
        s.send(payload)
        try:
            s.recv()
        except zmq.Again:
            continue
        rtt.append(time.perf_counter() - t0)
    s.send(b"stop")
    p.join()
    s.close(0)
    ctx.term()
    return np.array(rtt)


def transport(packets=PACKETS):
    import importlib.util

    for name, fn in (("udp", _udp), ("zeromq", _zmq)):
        if name == "zeromq" and importlib.util.find_spec("zmq") is None:
            print("zeromq  skipped: pyzmq is not installed", flush=True)
            continue
        rtt = fn(packets)
        one = rtt / 2 * 1e6
        print(f"{name:<7} one-way latency over loopback ({one.size}/{packets} replies): "
              f"mean {one.mean():.1f} us, p50 {np.percentile(one, 50):.1f} us, "
              f"p99 {np.percentile(one, 99):.1f} us, max {one.max():.1f} us; "
              f"jitter p99-p50 {np.percentile(one, 99) - np.percentile(one, 50):.1f} us, "
              f"std {one.std():.1f} us", flush=True)


def _trivial_side(port, peer, n, dt, start, spin, out):
    """A 1 kHz UDP loop with nothing in it: wait for the release, send, drain, count the
    samples that ended after their deadline (the stations' pacing, without a controller)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    payload = bytes(SIZE)
    misses = 0
    for k in range(n):
        release = start + k * dt
        pause = release - time.monotonic() - spin
        if pause > 0:
            time.sleep(pause)
        while time.monotonic() < release:
            pass
        s.sendto(payload, ("127.0.0.1", peer))
        while True:
            try:
                s.recv(2048)
            except BlockingIOError:
                break
        if time.monotonic() > release + dt:
            misses += 1
    out.put(misses)


def trivial_pair(duration, dt=1e-3, spin=2e-4):
    """Deadline misses of two trivial 1 kHz UDP loops on loopback, side by side."""
    n = int(round((20.0 if duration is None else duration) / dt))
    a, b = _free_port(), _free_port()
    start = time.monotonic() + 0.5
    out = mp.Queue()
    procs = [mp.Process(target=_trivial_side, args=(a, b, n, dt, start, spin, out)),
             mp.Process(target=_trivial_side, args=(b, a, n, dt, start, spin, out))]
    for p in procs:
        p.start()
    misses = [out.get() for _ in procs]
    for p in procs:
        p.join()
    print(f"trivial 1 kHz UDP pair: {n} samples each, deadline misses {misses[0]} and "
          f"{misses[1]} ({100.0 * max(misses) / n:.2f} % at most)", flush=True)


def live(duration, realtime=False):
    out = pathlib.Path(tempfile.mkdtemp(prefix="teledelay-live-bench-"))
    cmd = [sys.executable, "-m", "teledelay.cli", "live", "paper-fig3", "--out", str(out)]
    if duration is not None:
        cmd += ["--set", f"simulation.duration={duration}"]
    if realtime:
        cmd += ["--realtime"]
    print("load before:", os.getloadavg(), flush=True)
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - start
    print("load after: ", os.getloadavg(), flush=True)
    if proc.returncode != 0:
        print(proc.stdout, proc.stderr)
        sys.exit(proc.returncode)
    loop = json.loads((out / "loop.json").read_text())
    print(f"teledelay live paper-fig3{' --realtime' if realtime else ''}: {wall:.1f} s wall "
          f"(scheduling: {loop['master'].get('scheduling')}), output {out}")
    for side in ("master", "slave"):
        s = loop[side]
        print(f"  {side:<6} samples {s['samples']}, period mean {s['period_mean'] * 1e3:.4f} ms, "
              f"p50 {s['period_p50'] * 1e3:.4f} ms, p99 {s['period_p99'] * 1e3:.4f} ms, "
              f"max {s['period_max'] * 1e3:.3f} ms, deadline misses {s['deadline_misses']}")
    for d in ("forward", "backward"):
        s = loop[d]
        lat = s["network_latency_mean"], s["network_latency_p99"]
        print(f"  {d:<8} sent {s['sent']}, received {s['received']}, lost {s['lost']}, "
              f"reordered {s['reordered']}, network latency mean "
              f"{lat[0] * 1e6:.1f} us, p99 {lat[1] * 1e6:.1f} us")
    print(f"  clock offset {loop['clock_offset'] * 1e6:.2f} us, watchdog trips "
          f"{loop['watchdog_trips']}")
    vs = loop["vs_simulation"]
    print(f"  vs simulation: rms_xs {vs['rms_xs']:.3g} m, rms_fex {vs['rms_fex']:.3g} N")


def auth_cost(n=20000):
    import timeit

    from teledelay.live.auth import check, new_key, sign
    from teledelay.live.wire import DATA, decode, encode

    key = new_key()
    payload = np.array([0.1, 0.2, 0.3, 0.4])
    packet = encode(DATA, 1234, 1.5, payload, key=key)
    body = packet[:-16]

    def us(f):
        return min(timeit.repeat(f, number=n, repeat=5)) / n * 1e6

    print(f"authentication, per packet of {len(packet)} bytes (best of 5 x {n}): sign "
          f"{us(lambda: sign(key, body)):.2f} us, check {us(lambda: check(key, packet)):.2f} us; "
          f"encode {us(lambda: encode(DATA, 1234, 1.5, payload, key=key)):.2f} us, decode "
          f"{us(lambda: decode(packet, key)):.2f} us", flush=True)


def _flooder(target, seconds, spoof_from, stop):
    junk = os.urandom(64)
    if spoof_from is None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        send = lambda: sock.sendto(junk, target)  # noqa: E731
    else:
        import struct

        sock = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        udp = struct.pack("!HHHH", spoof_from[1], target[1], 8 + len(junk), 0) + junk
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0,
                         socket.inet_aton(spoof_from[0]), socket.inet_aton(target[0]))
        datagram = ip + udp  # the kernel fills the IP checksum in
        send = lambda: sock.sendto(datagram, target)  # noqa: E731
    sent = 0
    until = time.monotonic() + seconds
    while time.monotonic() < until and not stop.is_set():
        try:
            send()
            sent += 1
        except OSError:
            pass
    sock.close()
    return sent


def flooded(duration, flood, realtime=False):
    """A station pair; ``flood``: None, "socket" or "forged" (root) at the slave;
    ``realtime``: the stations under ``SCHED_FIFO`` (``--realtime``)."""
    import threading

    from teledelay.live.loopback import RunKey, free_ports

    duration = 5.0 if duration is None else duration
    ports = free_ports(2)
    key = RunKey()
    out = pathlib.Path(tempfile.mkdtemp(prefix="teledelay-flood-bench-"))
    procs = {}
    for side, me, peer in (("master", ports[0], ports[1]), ("slave", ports[1], ports[0])):
        procs[side] = subprocess.Popen(
            [sys.executable, "-m", "teledelay.cli", "station", side, "paper-fig3",
             "--listen", f"127.0.0.1:{me}", "--peer", f"127.0.0.1:{peer}", "--key",
             str(key.path), "--set", f"simulation.duration={duration}", "--out",
             str(out / side), "--no-simulation"] + (["--realtime"] if realtime else []),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    sent = [0]
    if flood is not None:
        spoof = ("127.0.0.1", ports[0]) if flood == "forged" else None
        thread = threading.Thread(target=lambda: sent.__setitem__(0, _flooder(
            ("127.0.0.1", ports[1]), duration + 5.0, spoof, stop)), daemon=True)
        thread.start()
    for p in procs.values():
        p.communicate()
    stop.set()
    key.remove()
    import teledelay

    sim = teledelay.simulate("paper-fig3", overrides={"simulation.duration": duration}).trace
    from teledelay.live.loopback import read_station_csv

    trace = read_station_csv(out / "slave" / "trace.csv")
    rms = float(np.sqrt(np.mean((trace["xs"] - sim["xs"][:trace["xs"].size]) ** 2)))
    loops = {side: json.loads((out / side / "loop.json").read_text()) for side in procs}
    name = {None: "clean", "socket": "flood from a socket", "forged": "flood, forged source"}
    print(f"  {name[flood]:<22} junk sent {sent[0]}; " + "; ".join(
        f"{side} misses {loops[side][side]['deadline_misses']} of "
        f"{loops[side][side]['samples']}, p99 {loops[side][side]['period_p99'] * 1e3:.3f} ms"
        for side in procs) + f"; slave rms_xs {rms:.2g} m; slave dropped "
        + ", ".join(f"{c} {v}" for c, v in loops["slave"]["dropped"].items() if v), flush=True)


def security(duration, realtime=False):
    auth_cost()
    print(f"a station pair under a flood at the slave, {5.0 if duration is None else duration}"
          f" s each (paper-fig3{', --realtime' if realtime else ''}):", flush=True)
    flooded(duration, None, realtime)
    flooded(duration, "socket", realtime)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        flooded(duration, "forged", realtime)
    flooded(duration, None, realtime)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", action="store_true", help="only the transport figures")
    parser.add_argument("--duration", type=float, help="live run duration, s (default: 20)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="only the run with the default scheduling")
    parser.add_argument("--security", action="store_true",
                        help="only the authentication's cost and the flood runs")
    parser.add_argument("--realtime", action="store_true",
                        help="with --security: the stations under SCHED_FIFO")
    args = parser.parse_args()
    if args.security:
        security(args.duration, realtime=args.realtime)
        return
    transport()
    if not args.transport:
        trivial_pair(args.duration)
        live(args.duration)
        trivial_pair(args.duration)
        if not args.no_realtime:
            live(args.duration, realtime=True)


if __name__ == "__main__":
    main()
