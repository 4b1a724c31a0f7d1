"""One console session: the two live stations of ``teledelay live``, a person's hand.

A :class:`Session` starts the master and the slave station as processes on loopback,
exactly as ``teledelay live`` does (:func:`teledelay.live.loopback.station_command`),
with two pipes more: the master reads the person's hand positions from one
(``--hand-fd``), and each station streams its samples into another (``--monitor-fd``),
read here by a thread each. :meth:`Session.hand` passes a position on; :meth:`state`
is the newest sample of both stations, keyed by the trace's column names.

:meth:`Session.stop` stops both stations (SIGTERM, as ``live`` stops them on Ctrl-C) and
:meth:`finish` writes the session's run folder: what ``teledelay live`` writes
(``trace.csv``, ``metrics.json``, ``scenario.toml``, ``loop.json``, ``plot.png``), and
``operator.csv``, the positions the master applied. The folder's ``scenario.toml`` is
the session's scenario with ``operator.reference = "recorded"``, ``operator.file =
"operator.csv"`` and the duration the session ran: ``teledelay run`` of it replays the
session, and its ``loop.json`` ``vs_simulation`` says how close that replay is.
"""

import copy
import json
import os
import pathlib
import signal
import subprocess
import threading
import time
from types import SimpleNamespace

import numpy as np

from ..live.loopback import STOP_GRACE

__all__ = ["Session", "SESSION_FILES", "hand_columns"]

SESSION_FILES = ("trace.csv", "metrics.json", "scenario.toml", "loop.json", "operator.csv")


def hand_columns(l):
    """The names of the hand reference's coordinates in the state: ``xh``, ``yh``(, ``zh``)."""
    return [f"{c}h" for c in "xyz"[:l]]


class Session:
    """The two stations of one session, started at once.

    Parameters
    ----------
    scenario : the resolved scenario of the session (its duration is the longest the
        session may run)
    overrides : list of ``"key=value"`` strings that give ``scenario`` from ``source``
    source : the scenario's name or file, as the stations are given it
    controller : the controller's name
    folder : the session's run folder (made here)
    watchdog, sync_timeout, realtime : as ``teledelay live`` takes them
    """

    def __init__(self, scenario, source, controller, overrides, folder, watchdog=None,
                 sync_timeout=60.0, realtime=False):
        from ..live.loopback import RunKey, free_ports, station_command, station_env

        self.scenario = scenario
        self.folder = pathlib.Path(folder)
        self.dt = float(scenario["simulation"]["dt"])
        self.l = len(scenario["operator"]["target"])
        self.states = {"master": None, "slave": None}
        self.columns = {"master": None, "slave": None}
        self.ended = {"master": None, "slave": None}
        self.lock = threading.Lock()
        self.last_hand = np.zeros(self.l)
        self.on_sample = None  # called (from a reader thread) at each master sample
        stations = self.folder / "stations"
        stations.mkdir(parents=True, exist_ok=False)
        args = SimpleNamespace(scenario=source, controller=controller, set=list(overrides),
                               realtime=realtime)
        ports = free_ports(2)
        # a station never outlives its console, however the console ends (Linux)
        env = station_env()
        hand_r, hand_w = os.pipe()
        self.procs, self.logs, readers = {}, {}, {}
        self.key = RunKey()  # a fresh key for this session's pair, gone when it stops
        try:
            for side in ("master", "slave"):
                mon_r, mon_w = os.pipe()
                extra = ["--monitor-fd", str(mon_w)]
                fds = [mon_w]
                if side == "master":
                    extra += ["--hand-fd", str(hand_r)]
                    fds.append(hand_r)
                self.logs[side] = open(stations / f"{side}.log", "w")
                self.procs[side] = subprocess.Popen(
                    station_command(side, args, ports, stations / side, watchdog,
                                    sync_timeout, extra, key=self.key.path),
                    stdout=self.logs[side], stderr=subprocess.STDOUT, env=env,
                    pass_fds=fds, start_new_session=True)
                os.close(mon_w)
                readers[side] = mon_r
        finally:
            os.close(hand_r)
        self.hand_fd = hand_w
        os.set_blocking(hand_w, False)
        self.threads = [threading.Thread(target=self._read, args=(side, fd), daemon=True)
                        for side, fd in readers.items()]
        for t in self.threads:
            t.start()
        self.started = time.monotonic()

    # ------------------------------------------------------------------ the streams

    def _read(self, side, fd):
        with os.fdopen(fd, "rb") as fh:
            for line in fh:
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                with self.lock:
                    if "columns" in msg:
                        self.columns[side] = msg["columns"]
                    elif "k" in msg:
                        self.states[side] = msg
                    elif "end" in msg:
                        self.ended[side] = msg
                if self.on_sample is not None and side == "master":
                    self.on_sample()

    @property
    def running(self):
        """Whether both stations' loops are on (each has streamed a sample, none ended)."""
        with self.lock:
            return all(self.states[s] is not None and self.ended[s] is None
                       for s in self.states)

    def newest(self):
        """The newest sample the master has streamed, or None."""
        with self.lock:
            m = self.states["master"]
            return None if m is None else m["k"]

    @property
    def all_alive(self):
        """Whether both station processes still run (when one has ended, the session is
        over: the other is stopped)."""
        return all(p.poll() is None for p in self.procs.values())

    def state(self):
        """The newest sample of both stations as one mapping: the trace's columns, the
        hand reference (``xh``, ``yh``(, ``zh``)), the packets' ages (``delay_forward``,
        ``delay_backward``, s), the sample ``k`` and the station's ``t_wall`` (s); None
        before both have streamed."""
        with self.lock:
            m, s = self.states["master"], self.states["slave"]
            cm, cs = self.columns["master"], self.columns["slave"]
            if m is None or s is None or cm is None or cs is None:
                return None
            out = {}
            for cols, msg in ((cs, s), (cm, m)):  # the master's t and k win
                for c, v in zip(cols, msg["row"]):
                    out[c] = v
            rx_m = m["row"][cm.index("rx_step")]
            rx_s = s["row"][cs.index("rx_step")]
            out.pop("rx_step", None)
            out.pop("watchdog", None)
            out["watchdog_master"] = m["row"][cm.index("watchdog")]
            out["watchdog_slave"] = s["row"][cs.index("watchdog")]
            out["delay_backward"] = (m["k"] - rx_m) * self.dt if rx_m is not None else None
            out["delay_forward"] = (s["k"] - rx_s) * self.dt if rx_s is not None else None
            out["k"] = m["k"]
            out["t_wall"] = m["t_wall"]
            for c, v in zip(hand_columns(self.l), self.last_hand):
                out[c] = float(v)
            return out

    def hand(self, x):
        """Pass the position ``x`` (l,) on to the master station; never waits (a
        position the pipe has no room for is dropped: the next one supersedes it)."""
        x = np.asarray(x, dtype=np.float64)
        line = (",".join(repr(float(v)) for v in x) + "\n").encode()
        try:
            os.write(self.hand_fd, line)
        except OSError:  # no room (BlockingIOError), or the station has gone
            return
        self.last_hand = x

    # ------------------------------------------------------------------ the end

    def stop(self):
        """Stop both stations after their sample in progress, and wait for them (a
        station that does not stop within ``STOP_GRACE``, as ``teledelay live`` gives,
        is killed). SIGTERM, which a station handles as Ctrl-C once it runs, and which
        ends it at once before that (SIGINT may be ignored in a console started in the
        background)."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        until = time.monotonic() + STOP_GRACE
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, until - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        try:
            os.close(self.hand_fd)
        except OSError:
            pass
        for t in self.threads:
            t.join(timeout=5.0)
        for log in self.logs.values():
            log.close()
        self.key.remove()

    def finish(self, stream):
        """Write the session's run folder (the module's docstring); returns the folder,
        or None when a station wrote nothing (its log says why)."""
        from ..live.loopback import finish_live, read_station_csv
        from ..result import atomic_write
        from ..scenario import load_scenario, to_toml

        codes = {side: p.returncode for side, p in self.procs.items()}
        stations = self.folder / "stations"
        recorded = stations / "master" / "operator.csv"
        if not recorded.is_file() or not all((stations / side / "trace.csv").is_file()
                                             for side in ("master", "slave")):
            return None
        samples = min(read_station_csv(stations / side / "trace.csv")["t"].size
                      for side in ("master", "slave"))
        if samples == 0:
            return None
        (self.folder / "operator.csv").write_bytes(recorded.read_bytes())
        replay = load_scenario(self.scenario, overrides={
            "operator.reference": "recorded",
            "operator.file": str(self.folder / "operator.csv"),
            "simulation.duration": samples * self.dt})
        if finish_live(replay, self.folder, codes, stream, replay=replay) != 0:
            return None
        beside = copy.deepcopy(replay)  # the recording named beside the scenario file
        beside["operator"]["file"] = "operator.csv"
        atomic_write(self.folder / "scenario.toml", lambda fh: fh.write(to_toml(beside)))
        return self.folder
