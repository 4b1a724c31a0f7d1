"""Both stations on loopback, in real time: ``teledelay live``.

The two stations run as separate processes (``python -m teledelay.cli station ...``),
each on its own free UDP port of 127.0.0.1, each writing its own folder
(``OUT/stations/master``, ``OUT/stations/slave``, with its log). When both are done
their traces are merged by sample index on the master's time base into the columns of
``run``, and the folder gets what ``run`` writes (``trace.csv``, ``metrics.json`` by the
program's metrics code, ``scenario.toml``, ``plot.png``) and ``loop.json``.
``vs_simulation`` compares the live trace with :func:`teledelay.simulate` of the same
scenario, run here after the live run: the RMS over the samples of the difference in
``xs`` (m) and ``fex`` (N), and of the distance between the slave positions
(``rms_slave_position``, m) and the contact forces (``rms_contact_force``, N) as vectors,
which see a wall of any normal (a table's force is along z).

SIGINT (Ctrl-C) or SIGTERM stops both stations after their sample in progress; what
they recorded is merged and written, and the exit status is 130. A station that does
not stop within a bounded time is killed.
"""

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
import warnings

import numpy as np

from .station import (EXIT_INTERRUPTED, REALTIME_RULE, STATION_FILES, late_words,
                      rms_distance, timing_line)

__all__ = ["LIVE_FILES", "run_live", "free_ports", "merge_traces", "station_command",
           "station_env", "finish_live", "read_station_csv", "RunKey", "STOP_WITH_PARENT"]

LIVE_FILES = ("trace.csv", "metrics.json", "scenario.toml", "plot.png", "loop.json")
STOP_GRACE = 10.0  # s a station gets to stop after SIGINT before it is killed
# set in a station's environment by the process that starts it: the station asks to be
# stopped (SIGTERM) when that process ends, however it ends
STOP_WITH_PARENT = "TELEDELAY_STOP_WITH_PARENT"


def station_env(**extra):
    """The environment of a station started by ``live`` or the console.

    Its output unbuffered (its log is read as it runs), and :data:`STOP_WITH_PARENT`
    set, so that it never outlives its parent. The station is also started in a
    session of its own (``start_new_session``): on Linux each session is a group of its
    own for the fair scheduler (autogroups), so the two stations are weighed as two
    light groups rather than one with their parent, and on waking they are run before
    a busy group's tasks (a browser's, on the console: on two cores, 16-51 deadline
    misses per station in 20000 instead of 440-960, ``benchmarks/console.py``). The
    parent passes Ctrl-C on to them itself.
    """
    return dict(os.environ, PYTHONUNBUFFERED="1", **{STOP_WITH_PARENT: "1"}, **extra)


def free_ports(count, host="127.0.0.1"):
    """``count`` distinct UDP ports free on ``host`` now."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def read_station_csv(path):
    """A station's ``trace.csv`` as ``{column: array}``; a station that stopped before its
    first sample wrote the header alone, which gives empty columns (and no warning)."""
    with open(path) as fh:
        header = fh.readline().strip().split(",")
        rows = fh.read()
    if not rows.strip():
        data = np.zeros((0, len(header)))
    else:
        data = np.loadtxt(rows.splitlines(), delimiter=",", ndmin=2)
    return {c: data[:, i] for i, c in enumerate(header)}


def merge_traces(columns, master, slave):
    """The run's columns from the two stations' traces, by sample index, over the
    samples both recorded (``t`` from the master)."""
    n = min(master["t"].size, slave["t"].size)
    out = {}
    for c in columns:
        source = master if c in master else slave
        out[c] = source[c][:n].copy()
    return out


def station_command(side, args, ports, folder, watchdog, sync_timeout, extra=(), key=None):
    """The command line of one station of a loopback pair (``extra``: more options;
    ``key``: the pair's key file)."""
    listen, peer = (ports[0], ports[1]) if side == "master" else (ports[1], ports[0])
    cmd = [sys.executable, "-m", "teledelay.cli", "station", side, args.scenario,
           "--listen", f"127.0.0.1:{listen}", "--peer", f"127.0.0.1:{peer}",
           "--out", str(folder), "--sync-timeout", repr(float(sync_timeout)),
           "--no-simulation"]  # the merged run is compared, once
    if args.controller:
        cmd += ["--controller", args.controller]
    for item in args.set:
        cmd += ["--set", item]
    if watchdog is not None:
        cmd += ["--watchdog", repr(float(watchdog))]
    if getattr(args, "realtime", False):
        cmd += ["--realtime"]
    if getattr(args, "fault_at", None) is not None:
        cmd += ["--fault-at", str(args.fault_at)]
    if key is not None:
        cmd += ["--key", str(key)]
    return cmd + list(extra)


class RunKey:
    """A fresh key for one run's station pair (:attr:`path`), in a folder of its own
    readable by its owner only; :meth:`remove` when the run ends."""

    def __init__(self):
        import tempfile

        from .auth import write_key_file

        self.folder = pathlib.Path(tempfile.mkdtemp(prefix="teledelay-key-"))
        self.path = self.folder / "pair.key"
        write_key_file(self.path)

    def remove(self):
        import shutil

        shutil.rmtree(self.folder, ignore_errors=True)


def run_live(args, scenario, out, watchdog=None, sync_timeout=60.0, stream=None):
    """Run both stations and write the results into ``out``; returns the exit status.

    SIGINT and SIGTERM are held for the whole call: they stop the stations, and the
    merge and the files still happen. ``out`` is held for the whole call too
    (:func:`teledelay.result.hold_folder`): a second run into it is refused at once.
    """
    from ..result import hold_folder

    lock = hold_folder(out, "live run")  # one run per folder, refused at once
    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run_live(args, scenario, out, watchdog, sync_timeout, stream or sys.stdout,
                         stop)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if lock is not None:
            lock.close()


def _run_live(args, scenario, out, watchdog, sync_timeout, stream, stop):
    out = pathlib.Path(out)
    stations = out / "stations"
    # an earlier run's files are not this run's: gone before the stations start, so that
    # a station that writes nothing is said, never merged from before
    for name in LIVE_FILES:
        (out / name).unlink(missing_ok=True)
    for side in ("master", "slave"):
        for name in STATION_FILES + ("operator.csv",):
            (stations / side / name).unlink(missing_ok=True)
        (stations / f"{side}.log").unlink(missing_ok=True)
    ports = free_ports(2)
    procs = {}
    run_key = RunKey()  # a fresh key for this pair, gone when the run ends
    try:
        stations.mkdir(parents=True, exist_ok=True)
        env = station_env()
        for side in ("master", "slave"):
            folder = stations / side
            log = open(stations / f"{side}.log", "w")
            procs[side] = (subprocess.Popen(
                station_command(side, args, ports, folder, watchdog, sync_timeout,
                                key=run_key.path),
                stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True), log)
        duration = scenario["simulation"]["duration"]
        deadline = time.monotonic() + 2 * sync_timeout + 2.0 * duration + 60.0
        signalled = killed_at = None
        while any(p.poll() is None for p, _ in procs.values()):
            if stop["signal"] is not None and signalled is None:
                for p, _ in procs.values():
                    if p.poll() is None:
                        p.send_signal(signal.SIGINT)
                signalled = time.monotonic()
            if time.monotonic() > deadline and signalled is None:
                stop["signal"] = signal.SIGALRM
                continue
            if signalled is not None and killed_at is None and \
                    time.monotonic() > signalled + STOP_GRACE:
                for p, _ in procs.values():
                    if p.poll() is None:
                        p.kill()
                killed_at = time.monotonic()
            time.sleep(0.05)
    finally:
        for p, log in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
            log.close()
        run_key.remove()
    codes = {side: p.returncode for side, (p, _) in procs.items()}
    code = finish_live(scenario, out, codes, stream)
    if code is not None and code != 0:
        return code
    if stop["signal"] == signal.SIGALRM:
        print("teledelay: error: the stations did not finish in the time allowed "
              f"({2 * sync_timeout + 2.0 * duration + 60.0:.0f} s); stopped, what they "
              "recorded is kept", file=sys.stderr)
        return 1
    if stop["signal"] is not None or EXIT_INTERRUPTED in codes.values():
        return EXIT_INTERRUPTED
    return 0 if all(c == 0 for c in codes.values()) else 1


def finish_live(scenario, out, codes, stream, replay=None):
    """Merge what the two stations under ``out/stations`` wrote into the run folder
    ``out`` (the files of ``run`` and ``loop.json``) and say the summary on ``stream``.

    ``codes``: each station's exit status; ``replay``: the scenario ``vs_simulation``
    simulates (default ``scenario`` itself). Returns 1 when a station wrote nothing (said
    on the standard error), else 0.
    """
    from ..metrics import compute_metrics, impedance_errors
    from ..result import Result, atomic_write, write_run
    from ..schedule import is_stable
    from ..simulation import build_loop, simulate

    out = pathlib.Path(out)
    stations = out / "stations"
    parts, traces = {}, {}
    for side in ("master", "slave"):
        folder = stations / side
        if all((folder / f).is_file() for f in STATION_FILES):
            parts[side] = json.loads((folder / "loop.json").read_text())
            traces[side] = read_station_csv(folder / "trace.csv")
    missing = [side for side in ("master", "slave") if side not in parts]
    if missing:
        for side in missing:
            tail = (stations / f"{side}.log").read_text().strip().splitlines()[-1:] or ["?"]
            print(f"teledelay: error: the {side} station wrote nothing (exit status "
                  f"{codes[side]}): {tail[0]}", file=sys.stderr)
        return 1
    for side in ("master", "slave"):
        if parts[side].get("message"):
            print(f"teledelay: {side} station: {parts[side]['message']}", file=sys.stderr)
    loop = build_loop(scenario)
    columns = list(loop.trace_layout.columns) + list(loop.master.signals) + list(
        loop.slave.signals)
    trace = merge_traces(columns, traces["master"], traces["slave"])
    trace.update(impedance_errors(trace, scenario))  # the columns run derives too
    statuses = {side: parts[side]["status"] for side in parts}
    stable = all(is_stable(s) for s in statuses.values())
    status = ("completed" if all(s == "completed" for s in statuses.values()) else
              ", ".join(f"{side} {s}" for side, s in statuses.items() if s != "completed"))
    metrics = compute_metrics(trace, scenario, loop.setup.channel_forward_steps,
                              loop.setup.channel_backward_steps, stable, status)
    notes = [f"{side} station: {parts[side]['message']}" for side in parts
             if parts[side].get("message")]
    for side in ("master", "slave"):  # the device limits, counted by each station
        alone = json.loads((stations / side / "metrics.json").read_text())
        metrics[f"saturated_samples_{side}"] = int(alone.get(f"saturated_samples_{side}", 0))
        if side == "master":
            metrics["predictor_dropped_maps"] = int(alone.get("predictor_dropped_maps", 0))
    metrics["warnings"] = notes
    result = Result(scenario, trace, metrics)
    # the same scenario simulated, for vs_simulation: what it warns of (an unstable
    # scenario goes unstable in both) is the live run's own warning already
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sim = simulate(scenario if replay is None else replay)
    n = min(trace["t"].size, sim.trace["t"].size)

    def rms(*columns):
        return rms_distance(trace, sim.trace, columns)

    axes = "xyz" if "zs" in trace else "xy"

    m, s = parts["master"], parts["slave"]
    report = {
        "master": _timing(m["master"], m),
        "slave": _timing(s["slave"], s),
        "forward": _direction(m["send"], s["receive"], s.get("dropped")),
        "backward": _direction(s["send"], m["receive"], m.get("dropped")),
        "clock_offset": s["clock_offset"],
        "watchdog_trips": int(m["watchdog_trips"] + s["watchdog_trips"]),
        "vs_simulation": {"rms_xs": rms("xs"), "rms_fex": rms("fex"),
                          # the vectors, whatever the wall's normal (a table: f_e along z)
                          "rms_slave_position": rms(*(f"{c}s" for c in axes)),
                          "rms_contact_force": rms(*(f"fe{c}" for c in axes)),
                          "samples": int(n)},
        "watchdog_trips_master": int(m["watchdog_trips"]),
        "watchdog_trips_slave": int(s["watchdog_trips"]),
        "watchdog": m["watchdog"],
        "clock": s["clock"],
        "status": {"master": m["status"], "slave": s["status"]},
        "exit_status": codes,
    }
    write_run(result, out)
    atomic_write(out / "loop.json", lambda fh: fh.write(json.dumps(report, indent=2) + "\n"))
    _summary(report, stream)
    return 0


def _timing(part, station):
    keys = ("samples", "period_mean", "period_p50", "period_p99", "period_max",
            "deadline_misses")
    out = {k: part[k] for k in keys}
    out.update({k: part[k] for k in part if k not in keys})
    out.update({k: station.get(k) for k in ("warm_up_time", "sync_time", "tripped_samples",
                                            "scheduling", "work")})
    return out


def _direction(send, receive, dropped):
    return {"sent": int(send["sent"]), "received": int(receive["received"]),
            "lost": int(send["sent"] - receive["received"]),
            "reordered": int(receive["reordered"]),
            "network_latency_mean": receive["network_latency_mean"],
            "network_latency_p99": receive["network_latency_p99"],
            "network_latency_max": receive["network_latency_max"],
            "duplicates": int(receive["duplicates"]), "malformed": int(receive["malformed"]),
            "send_errors": int(send["send_errors"]),
            # what the scenario's channel drops on purpose (loss, bursts), not the wire
            "emulated_lost": int(receive.get("emulated_lost", 0)),
            # what the receiving station refused, by cause (teledelay.live.link)
            "dropped": dict(dropped or {})}


def _ms(v):
    return "n/a" if v is None else f"{v * 1e3:.3f} ms"


def _summary(report, stream):
    late = []
    for side in ("master", "slave"):
        t = report[side]
        stream.write(f"{side:<8} {timing_line(t)}\n")
        if not t.get("realtime", True):
            late.append(f"the {side} {late_words(t)}")
    if late:
        stream.write("not a real-time run: " + "; ".join(late) + f" ({REALTIME_RULE}; a "
                     "late station runs samples back to back to catch up, which a real "
                     "device cannot: see vs simulation)\n")
    for d in ("forward", "backward"):
        x = report[d]
        stream.write(f"{d:<8} sent {x['sent']}, received {x['received']}, lost {x['lost']}, "
                     f"reordered {x['reordered']}, network latency mean "
                     f"{_ms(x['network_latency_mean'])}, p99 {_ms(x['network_latency_p99'])}\n")
        if x["emulated_lost"]:
            stream.write(f"{d:<8} the emulated channel dropped {x['emulated_lost']} of "
                         f"{x['sent']} ({100.0 * x['emulated_lost'] / max(x['sent'], 1):.1f} "
                         "%: the scenario's loss and bursts), on top of the wire's\n")
        refused = {c: v for c, v in x["dropped"].items() if v}
        if refused:
            stream.write(f"{d:<8} dropped by the receiver: "
                         + ", ".join(f"{v} {c}" for c, v in refused.items()) + "\n")
    vs = report["vs_simulation"]
    fmt = (lambda v: "n/a" if v is None else f"{v:.3g}")
    stream.write(f"clock offset {report['clock_offset'] * 1e6:.1f} us, watchdog trips "
                 f"{report['watchdog_trips']}, vs simulation rms_xs {fmt(vs['rms_xs'])} m, "
                 f"rms_fex {fmt(vs['rms_fex'])} N (vectors: "
                 f"{fmt(vs['rms_slave_position'])} m, {fmt(vs['rms_contact_force'])} N)\n")
