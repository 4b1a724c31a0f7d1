"""One side of the loop alone, in real time: ``teledelay station master|slave``.

A station runs its controller half (the very compiled kernel the simulator runs,
through :meth:`~teledelay.controllers.ControllerHalf.step`, which checks every input)
and its own plant, and talks to the other station over UDP (:mod:`.wire`).

The arm of one side
    The station drives its arm through the device interface of :mod:`teledelay.devices`
    (``docs/devices.md``): :func:`teledelay.devices.make_device` gives the simulator's
    own plant for that side (:class:`~teledelay.devices.SimulatedArm`, the very numbers
    of ``run``) or, for the slave with ``[slave] engine = "mujoco"``, the MuJoCo arm and
    wall (:class:`~teledelay.plants.mujoco.MujocoArm` for the two-link slave,
    :class:`~teledelay.plants.mujoco.MujocoURDFArm` for a URDF one). Each sample: ``read`` at
    ``t_k``, the half's step, the checks (finite values, the envelope and the device's
    declared limits), then ``command`` (or ``hold``, the safe state) and ``advance``
    over the period.

Timing
    Sample ``k`` is released at ``start + k T`` on the monotonic clock (sleep until
    shortly before, then a short busy wait); its deadline is the next release. A late
    sample is not skipped (the plant is integrated in lockstep with the sample index):
    the next ones run at once until the station has caught up, and each sample whose
    computation ended after its deadline is counted (``deadline_misses``).

Channel
    Applied at this station on what it receives (:class:`.channel.EmulatedChannel`),
    with the scenario's own schedule for this direction.

Watchdog
    When the packet the half gets lags the one the scenario's channel would deliver by
    more than ``watchdog`` s (no packet has come for longer than the watchdog time
    beyond the expected delay), the station commands zero force: the torque that holds
    the arm against gravity with the controller's own model of the arm
    (:func:`~teledelay.controllers.local.gravity_compensated_torque`, ``f = 0``, with the
    parameters the half's local law uses now, the adaptive estimate included), and the
    recorded control force is zero. The half keeps stepping (its sample clock, queues
    and predictors stay consistent), and its local law is told the torque that was
    applied, so that its adaptation is not fed a torque the arm never got. It holds
    until packets return; each trip is counted.

Faults
    A non-finite measurement or command puts the station in its safe state (zero
    force, gravity held), stops it with one line naming the field, keeps what was
    recorded, and exits with status 1. Leaving the scenario's envelope
    (``simulation.max_speed``, ``simulation.max_force``) or the device's declared limits
    (:class:`~teledelay.devices.DeviceLimits`: the smaller of the two counts; a joint
    torque beyond ``max_torque``) is an unstable run: the same safe stop, before the
    command reaches the device, recorded with ``"stable": false``, exit status 0, as
    ``run`` does. A device call that raises, or a reading that is not a
    :class:`~teledelay.devices.DeviceState` of its shapes, is a ``"device fault"``; a
    sample not ended ``live.max_lateness`` after its deadline is a device fault when a
    device call was running and an ``"overrun"`` otherwise, as is a release that late;
    sends that all fail for longer than the watchdog time are a ``"network fault"``:
    each the same safe stop, exit status 1. Whatever the ending, the safe state is
    commanded right after the last sample, and the device is left in it and closed.
    SIGINT or SIGTERM stop the station after the sample in progress, or at once while
    it waits on its device or its clock (:mod:`.guard`); it writes what it recorded and
    exits with status 130.
"""

import copy
import json
import math
import os
import pathlib
import numpy as np

from ..schedule import STATUS, is_stable
from ..recording import write_rows
from ..devices.base import DeviceFault, check_reading, one_line
from .channel import EmulatedChannel
from .guard import Deadline, Interrupted, Late, StopFlag, waiting
from .clock import master_sync, now, request_slice, slave_sync, slice_now, wait_until
from .hand import HandInput, LiveHand
from .monitor import Monitor
from .auth import NO_KEY, ReplayWindow
from .link import MAX_PER_SAMPLE, Link
from .pairing import announcement
from .wire import BYE, DATA, Endpoint

__all__ = ["Station", "STATION_FILES", "EXIT_FAULT", "EXIT_INTERRUPTED", "DEFAULT_WATCHDOG",
           "DEFAULT_MAX_LATENESS", "side_columns", "rms_distance", "timing_line",
           "REALTIME_RULE", "late_words"]

STATION_FILES = ("trace.csv", "metrics.json", "scenario.toml", "loop.json")
EXIT_FAULT = 1
EXIT_INTERRUPTED = 130
DEFAULT_WATCHDOG = 0.1  # s beyond the expected delay (the default of live.watchdog)
DEFAULT_MAX_LATENESS = 0.1  # s behind real time (the default of live.max_lateness)
# a run is said to have kept real time (loop.json's "realtime") when no sample was
# released more than this many periods late and at most this share missed its deadline
REALTIME_LATENESS = 5
REALTIME_SHARE = 0.01
SAFE_STOP = "safe state (zero force, gravity held), stopped"  # how each ending says it
(COMPLETED, NON_FINITE, SPEED, FORCE, TORQUE, INTERRUPTED, DEVICE_FAULT, OVERRUN,
 NETWORK_FAULT) = STATUS

# the trace groups each side records, in the order of the run's trace
_GROUPS = {"master": ("t", "xm", "fh", "fm", "vm", "qm"),
           "slave": ("t", "xs", "fs", "fe", "vs", "qs")}
_FORCE_GROUPS = {"master": ("fh", "fm"), "slave": ("fs", "fe")}
# the phases of a sample, in order (``loop.json``'s ``work``: each one's duration)
PHASES = ("receive", "sense", "channel", "step", "send", "record", "checks", "command")


def side_columns(trace_layout, side):
    """``{group: [column names]}`` of the trace groups one side records."""
    cols = trace_layout.columns
    return {g: list(cols[trace_layout.group(g)]) for g in _GROUPS[side]}


def rms_distance(trace, other, columns):
    """RMS over the samples both hold of the distance between two traces over
    ``columns`` (one: a coordinate; a task's axes: a vector); None with no sample."""
    n = min(trace["t"].size, other["t"].size)
    if n == 0:
        return None
    sq = sum((trace[c][:n] - other[c][:n]) ** 2 for c in columns)
    return float(np.sqrt(np.mean(sq)))


def timing_line(t):
    """A station's timing (its part of ``loop.json``) in one line: the period's p50 and
    p99, the worst lateness of a release, the deadline misses and their share."""
    def ms(v):
        return "n/a" if v is None else f"{v * 1e3:.3f} ms"

    share = t.get("late_share")
    return (f"{t['samples']} samples, period p50 {ms(t.get('period_p50'))}, p99 "
            f"{ms(t.get('period_p99'))}, max {ms(t.get('period_max'))}; worst lateness "
            f"{ms(t.get('start_lateness_max'))}, {t['deadline_misses']} deadline misses"
            + ("" if share is None else f" ({100.0 * share:.2f} %)"))


REALTIME_RULE = (f"real time: at most {REALTIME_LATENESS} periods late, at most "
                 f"{100 * REALTIME_SHARE:g} % of the deadlines missed")


def late_words(t):
    """What kept a station from real time, from its timing (its part of ``loop.json``):
    ``"started a sample 1.463 ms late and missed 0.2 % of its deadlines"``."""
    return (f"started a sample {t['start_lateness_max'] * 1e3:.3f} ms late and missed "
            f"{100.0 * (t['late_share'] or 0.0):.1f} % of its deadlines")


class Station:
    """One side of a live loop, wired from a validated scenario.

    Parameters
    ----------
    side : {"master", "slave"}
    scenario : the resolved scenario (:func:`teledelay.scenario.load_scenario`)
    listen, peer : ``(host, port)``
    watchdog : float, s beyond the expected delay
    sync_timeout : float, s: the longest the clock exchange waits for the peer
    spin : float, s of busy wait before each release
    fault_at : int, optional: a test hook, a NaN in the force sensor at this sample
    stop : a callable flag (default: SIGINT / SIGTERM handlers installed by :meth:`run`)
    announce : optional callable taking one line, said when sample 0 is about to start
    realtime : bool: run the loop under the real-time policy ``SCHED_FIFO`` where the
        system allows it (opt-in: it takes the core from everything else while it runs)
    device : :class:`teledelay.devices.Device`, or a factory ``(loop, side) -> Device``,
        optional: the arm to drive (default: the one the scenario names,
        :func:`teledelay.devices.make_device`); its joints and task dimension must be the
        scenario's arm's (ValueError otherwise)
    hand_fd : int, optional
        The master only, on its simulated arm: a file descriptor the operator's hand
        reference is read from, a line ``x,y`` (or ``x,y,z``) per position
        (:class:`.hand.HandInput`); it replaces the scenario's ``operator.reference``,
        each position held from the sample it is read at (:class:`.hand.LiveHand`), and
        the rows are written as ``operator.csv``.
    monitor_fd : int, optional
        A file descriptor the station's newest samples are streamed to as it runs
        (:class:`.monitor.Monitor`).
    """

    def __init__(self, side, scenario, listen, peer, watchdog=DEFAULT_WATCHDOG,
                 sync_timeout=10.0, spin=3e-4, fault_at=None, stop=None, lead=0.3,
                 announce=None, realtime=False, device=None, hand_fd=None, monitor_fd=None,
                 key=NO_KEY, max_lateness=None):
        from ..devices import checked_limits, open_device
        from ..simulation import build_loop

        if side not in ("master", "slave"):
            raise ValueError(f"side must be master or slave, not {side!r}")
        self.side = side
        self.scenario = scenario
        self.watchdog = float(watchdog)
        self.sync_timeout = float(sync_timeout)
        self.spin = float(spin)
        self.fault_at = fault_at
        self.lead = float(lead)
        self._stop = stop
        self._announce = announce
        self.realtime = bool(realtime)
        self.linger = 2.0  # s: the longest wait for the peer's last packets after the run
        live = scenario.get("live") or {}
        self.max_lateness = float(max_lateness if max_lateness is not None else
                                  live.get("max_lateness") or DEFAULT_MAX_LATENESS)
        self._deadline = Deadline()  # each sample's, installed by run()
        self._unsafe = None  # what kept the safe state from the device, if anything
        self._vs = None  # vs_simulation(), once computed
        self.scheduling = "default"
        # bound first: an address that cannot be had is bad input, before anything runs
        self.endpoint = Endpoint(listen, peer)
        self.link = Link(self.endpoint, key, side)
        try:
            with waiting(stop):  # its first build may compile for minutes: a signal ends it
                loop = build_loop(scenario)
        except BaseException:
            self.endpoint.close()
            raise
        self.loop = loop
        self.hand = self.hand_input = None
        if hand_fd is not None:
            if side != "master":
                raise ValueError("hand input: only the master station holds the operator's "
                                 "hand")
            if device is not None:
                raise ValueError("hand input: it moves the simulated master's hand; a device "
                                 "has a hand of its own")
            self.hand = LiveHand(loop.master_model.load, loop.setup.n_steps, loop.setup.dt)
            loop.master_model = loop.master_model._replace(load=self.hand.operator)
            self.hand_input = HandInput(hand_fd, loop.setup.l)
        self.dt = loop.setup.dt
        self.n = loop.setup.n_steps
        self.half = loop.master if side == "master" else loop.slave
        other = loop.slave if side == "master" else loop.master
        held = (loop.backward if side == "master" else loop.forward).held
        self.channel = EmulatedChannel(held, other.rest_packet)
        self.window = ReplayWindow()
        self.announcement = announcement(side, scenario, self.half, loop.setup.dt)
        self.arm = loop.setup.master if side == "master" else loop.setup.slave
        self.envelope = loop.envelope
        try:
            with waiting(stop):  # a factory that blocks: a signal ends it
                self.device = open_device(device, loop, side)
        except (ValueError, Interrupted):
            self.endpoint.close()
            raise
        self.limits = checked_limits(self.device, side)  # open_device checked them
        self._closed = False  # the device (closed once, by run() or close())
        self.nj = self.arm.n
        # gravity hold: the controller's own arm model, the half's current parameters
        from ..controllers.local import make_kinematics

        self.grav_params, self.grav_state = make_kinematics(self.arm, self.dt)
        estimate = self.half.robot_parameters()
        self.theta_g = (estimate if estimate is not None
                        else np.array(self.arm.theta_model, dtype=np.float64))
        self.chi = np.zeros(2 * loop.setup.l)
        self.zero_force = np.zeros(loop.setup.l)
        self.hold = np.zeros(self.nj)
        self.last_q = self.last_qd = None  # the last reading (for the final safe state)
        # records
        self.layout = loop.trace_layout
        self.groups = side_columns(self.layout, side)
        self.signals = tuple(self.half.signals)
        self.columns = ([c for g in self.groups.values() for c in g] + list(self.signals)
                        + ["rx_step", "watchdog"])
        self.rows = np.zeros((self.n, len(self.columns)))
        self.monitor = (None if monitor_fd is None else
                        Monitor(monitor_fd, side, self.columns, self.dt))
        self.starts = np.zeros(self.n)
        self.ends = np.zeros(self.n)
        # when each phase of a sample ended (monotonic clock): the station's own work
        self.marks = np.zeros((self.n, len(PHASES)))
        self.latency = np.zeros(self.n + 16)
        self.k = 0
        self.sent = 0
        self.peer_sent = None
        self.trips = 0
        self.tripped_samples = 0
        self.status = COMPLETED
        self.message = None
        self.sync = None
        self.offset = 0.0
        self.start = 0.0
        self.warm_up_time = self.sync_time = None
        self.slack = 0.005
        self.started = False  # the loop's start instant is known
        self.start_common = 0.0

    # ------------------------------------------------------------------ pieces

    def _gravity(self, q, qd):
        """The torque that holds the arm against gravity with no force at the tip."""
        from ..controllers.local import end_effector_state, gravity_compensated_torque

        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self.hold[:] = 0.0  # nothing sound to hold with: no torque at all
            return self.hold
        end_effector_state(self.grav_params, self.grav_state, q, qd, self.chi)
        gravity_compensated_torque(self.grav_params, self.grav_state, self.theta_g, q, qd,
                                   self.zero_force, self.hold)
        if not np.all(np.isfinite(self.hold)):
            self.hold[:] = 0.0
        lim = self.limits.max_torque  # never beyond what the device declares
        np.clip(self.hold, -lim, lim, out=self.hold)
        return self.hold

    def _on_packet(self, packet, t_arrival):
        """A packet of the session: a data packet to the channel if it is fresh and
        plausible (see :mod:`.link` for what is dropped, and why), the peer's goodbye."""
        kind, index = packet.kind, packet.index
        if kind == DATA:
            link = self.link
            if not 0 <= index < self.n:
                link.drop("malformed")
                return
            if not self.window.fresh(index):
                link.drop("replay")
                return
            clock = t_arrival + self.offset  # when it came, on the common time base
            if packet.sent > clock + self.slack or (
                    self.started and index > (clock - self.start_common) / self.dt
                    + self.slack / self.dt + 2):
                link.drop("stale")
                return
            payload = packet.payload
            if payload.size != self.channel.rest.size or \
                    self.half.refusal(payload) is not None:  # finite, within the envelope
                link.drop("malformed")
                return
            self.window.mark(index)
            if self.channel.put(index, payload):
                i = self.channel.received - 1
                if i < self.latency.size:
                    self.latency[i] = clock - packet.sent
        elif kind == BYE:
            if 0 <= index <= self.n and index >= self.channel.received:
                self.peer_sent = int(index)
            else:
                self.link.drop("malformed")
        # a clock exchange's straggler of this session, after the start: nothing to do

    def _on_sync_data(self, packet, t_arrival):
        if packet.kind == DATA:
            self._on_packet(packet, t_arrival)

    def _warm_up(self):
        """Load (or compile) every kernel the loop calls, before the clocks are aligned."""
        from ..controllers.base import Measurements

        self._device("prepare", self.device.prepare)
        state = self._device("read", self.device.read, 0.0)
        who = f"the {self.side} device"
        check_reading(state, self.nj, len(self.zero_force), who)
        q, qd = np.array(state.q, dtype=np.float64), np.array(state.qd, dtype=np.float64)
        for name in ("q", "qd", "x", "xd", "force"):  # the first reading is a reading
            if not np.all(np.isfinite(getattr(state, name))):
                raise DeviceFault(f"{who}'s first read: {name}: non-finite value")
        self._gravity(q.copy(), qd.copy())
        spare = copy.deepcopy(self.half)
        spare.step(Measurements(q.copy(), qd.copy(), np.zeros(self.nj), self.zero_force,
                                self.channel.rest, -1))

    def _device(self, call, fn, *args):
        """``fn(*args)``, a call of the device: whatever it raises (a KeyboardInterrupt or
        SystemExit of its own too) is a :class:`DeviceFault` naming the call."""
        try:
            return fn(*args)
        except (DeviceFault, Interrupted, Late):
            raise
        except BaseException as exc:  # the device's own error, said in one line
            raise DeviceFault(f"the {self.side} device's {call} raised "
                              f"{one_line(exc)}") from None

    # ------------------------------------------------------------------ the loop

    def run(self):
        """Align the clocks, run every sample in real time; returns the exit status.

        Whatever happens, what was recorded stays in the station (:meth:`write`), the
        device is left in its safe state and closed, and the status and message say
        what ended the run (a device's error is a ``"device fault"``, exit 1)."""
        stop = self._stop if self._stop is not None else StopFlag().install()
        flag = stop if isinstance(stop, StopFlag) else StopFlag()  # never installed
        deadline = self._deadline
        restore = slice_before = None
        began = now()
        try:
            with flag.waiting():
                self._warm_up()
            self.warm_up_time = now() - began
            ep = self.endpoint
            while ep.receive() is not None:  # what came before this station was ready
                pass
            with flag.waiting():
                if self.side == "master":
                    self.sync = master_sync(self.link, self.announcement, self.sync_timeout,
                                            self.lead, self._on_sync_data, stop)
                else:
                    self.sync = slave_sync(self.link, self.announcement, self.sync_timeout,
                                           on_data=self._on_sync_data, stop=stop)
            self.sync_time = now() - began - self.warm_up_time
            restore = self._enter_realtime() if self.realtime else None
            if restore is None:
                try:
                    slice_before = slice_now()
                    self.scheduling = request_slice()
                except OSError as exc:
                    self.scheduling = f"{self.scheduling} (no short slice: {exc})"
            deadline.install()
            self._loop(ep, stop, flag)
        except Interrupted as exc:
            self.status, self.message = INTERRUPTED, (
                f"{exc} while " + ("the device prepared" if self.warm_up_time is None else
                                   "the clocks were aligned" if self.sync is None else
                                   "it waited") + "; nothing ran after it")
        except DeviceFault as exc:
            self.status, self.message = DEVICE_FAULT, f"{exc}; stopped before sample 0"
        finally:
            try:
                self._park()
            finally:
                deadline.uninstall()
                if slice_before is not None:  # the thread's slice as it was (in-process use)
                    try:
                        request_slice(slice_before * 1e-9)
                    except OSError:
                        pass
                if restore is not None:
                    try:
                        os.sched_setscheduler(0, restore[0], os.sched_param(restore[1]))
                    except OSError:
                        pass
        return self.exit_status

    @property
    def exit_status(self):
        """0 for a run that ended (completed, or stopped unstable as ``run`` stops), 1 for
        a fault (non-finite values, the device, fallen behind real time, a peer that
        cannot be reached), 130 for a signal."""
        if self.status in (NON_FINITE, DEVICE_FAULT, OVERRUN, NETWORK_FAULT):
            return EXIT_FAULT
        return EXIT_INTERRUPTED if self.status == INTERRUPTED else 0

    def close(self):
        """Let the socket go, and the device if :meth:`run` has not closed it already (a
        station that will not run: refused at pairing)."""
        self.endpoint.close()
        if not self._closed:
            self._closed = True
            self.device.close()

    def _bounded(self, call, fn, *args):
        """``fn(*args)``, a device call of the ending (``hold``, ``close``), within
        ``max_lateness``: None, or what kept it from the device (said in the message)."""
        deadline = self._deadline
        deadline.arm(self.max_lateness)
        try:
            try:
                fn(*args)
            finally:
                deadline.disarm()
        except Late:
            return f"{call} did not return within {self.max_lateness:g} s"
        except BaseException as exc:  # the device's own, whatever it is
            return f"{call} raised {one_line(exc)}"
        return None

    def _safe(self, q, qd):
        """``device.hold`` of the gravity torque at ``(q, qd)`` (:meth:`_bounded`)."""
        return self._bounded("hold", self.device.hold, self._gravity(q, qd))

    def _park(self):
        """Leave the device in its safe state (gravity held at the last reading) and
        close it, each within ``max_lateness``; a failure of either is a device fault."""
        failed = []
        if self.last_q is not None and self._unsafe is None:  # not again if it failed
            failed.append(self._safe(self.last_q, self.last_qd))
        self._closed = True
        failed.append(self._bounded("close", self.device.close))
        failed = [f for f in failed if f]
        if failed:
            said = f"the {self.side} device's " + " and ".join(failed)
            if self.status == COMPLETED:
                self.status, self.message = DEVICE_FAULT, said
            else:
                self.message = f"{self.message}; {said}"

    def _enter_realtime(self):
        """``SCHED_FIFO`` for this process if allowed; the policy to restore, or None."""
        try:
            before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            priority = min(10, os.sched_get_priority_max(os.SCHED_FIFO))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError) as exc:
            self.scheduling = f"default (SCHED_FIFO refused: {exc})"
            return None
        self.scheduling = f"SCHED_FIFO {priority}"
        return before

    def _loop(self, ep, stop, flag):
        from ..controllers.base import Measurements

        self.offset = self.sync.offset  # this clock + offset = the common time base
        start = self.sync.start
        self.start = start
        self.start_common = start + self.offset
        # how far ahead of this clock a peer's stamp may be: the exchange's uncertainty
        # (half its best round trip) and a margin for the clocks' drift over the run
        rt = self.sync.round_trip
        self.slack = 0.005 + (0.0 if rt is None else 0.5 * rt)
        self.started = True
        if self._announce is not None:
            self._announce(f"station {self.side}: "
                           + (f"clocks aligned (offset {self.offset * 1e6:.1f} us, round trip "
                              f"{self.sync.round_trip * 1e6:.1f} us), " if self.sync.round_trip
                              is not None else "clocks aligned, " if self.sync.synced else
                              "no peer answered the clock exchange, on its own clock, ")
                           + f"running {self.n} samples")
        from ..controllers.base import make_meas
        from ..plants import plant_sense
        from ..plants.device import DevicePlant

        dev, dt, nj = self.device, self.dt, self.nj
        master = self.side == "master"
        plant = DevicePlant(dev, dt, f"the {self.side} device")
        meas = make_meas(nj, len(self.zero_force))
        x_now, xd_now = np.zeros(len(self.zero_force)), np.zeros(len(self.zero_force))
        tau = np.zeros(nj)
        g = {name: self.layout.group(name) for name in self.groups}
        width = {name: len(cols) for name, cols in self.groups.items()}
        off, col = {}, 0
        for name in self.groups:
            off[name] = col
            col += width[name]
        nsig = len(self.signals)
        c_sig, c_rx, c_wd = col, col + nsig, col + nsig + 1
        # the envelope: the scenario's and the device's declared limits, the smaller
        lim = self.limits
        max_speed = min(self.envelope.max_speed, float(lim.max_speed))
        max_force = min(self.envelope.max_force, float(lim.max_force))
        max_torque = lim.max_torque
        bound = self.max_lateness
        deadline = self._deadline
        tripped = False
        failing = 0  # sends failed in a row
        give_up = max(10, int(round(self.watchdog / dt)))  # the peer's watchdog's time
        calling = None  # the device call in progress (a wait: "wait")
        k = 0
        try:
            for k in range(self.n):
                if stop:
                    self.status = INTERRUPTED
                    self.message = f"interrupted by signal {int(stop.signal)}"
                    break
                calling, flag.wait_depth = "wait", 1
                wait_until(start + k * dt, self.spin)
                calling, flag.wait_depth = None, 0
                t0 = now()
                self.starts[k] = t0
                late = t0 - (start + k * dt)
                if late > bound:
                    self.status = OVERRUN
                    self.message = (f"the {self.side} fell {late:.3f} s behind real time at "
                                    f"sample {k} (t = {k * dt:.3f} s; live.max_lateness "
                                    f"{bound:g} s): not a real-time run; {SAFE_STOP}")
                    break
                deadline.arm(start + (k + 1) * dt + bound - t0)
                mark = self.marks[k]
                for _ in range(MAX_PER_SAMPLE):  # bounded: a flood waits in the kernel
                    got = self.link.receive()
                    if got is None:
                        break
                    if got:
                        self._on_packet(*got)
                t = k * dt
                if self.hand_input is not None:  # the person's newest position, from t_k on
                    x_h = self.hand_input.poll()
                    if x_h is not None:
                        self.hand.apply(k, t, x_h)
                mark[0] = now()
                # 1. sensors at t_k: the device as the schedule's plant (its accelerometer,
                # or a backward difference of qd where it has none)
                calling, flag.wait_depth = "read", 1
                plant_sense(plant, t, meas, x_now, xd_now)
                calling, flag.wait_depth = None, 0
                q, qd, qdd, force = meas.q.copy(), meas.qd.copy(), meas.qdd, meas.force
                self.last_q, self.last_qd = q, qd
                if self.fault_at is not None and k == self.fault_at:
                    force[0] = math.nan
                mark[1] = now()
                # 2. what the emulated channel releases, and the watchdog
                rx, stamp, scheduled = self.channel.receive(k)
                lag = (scheduled - stamp) * dt if scheduled >= 0 else 0.0
                now_tripped = lag > self.watchdog
                if now_tripped and not tripped:
                    self.trips += 1
                tripped = now_tripped
                mark[2] = now()
                # 3. the half
                row = self.rows[k]
                if not np.all(np.abs(force) <= max_force) and all(
                        map(math.isfinite, force.tolist())):  # before the half refuses it
                    self._record(row, t, x_now, xd_now, force, None, g, off, q, c_sig, nsig,
                                 None, c_rx, stamp, c_wd, 1.0, master)
                    self._watched(k, row)
                    self.k = k + 1
                    self.status = FORCE
                    self.message = (f"the {self.side} left the envelope at t = {t:.3f} s "
                                    f"({FORCE}, or beyond the device's declared limits: its "
                                    f"force sensor); {SAFE_STOP}")
                    break
                try:
                    for name, v in (("x", x_now), ("xd", xd_now)):  # the device's own
                        if not all(map(math.isfinite, v.tolist())):
                            raise ValueError(f"{name}: non-finite value read from the "
                                             "device")
                    cmd = self.half.step(Measurements(q, qd, qdd, force, rx, stamp))
                    bad = [name for name, v in (("tau", cmd.tau), ("force", cmd.force),
                                                ("packet", cmd.packet))
                           if not np.all(np.isfinite(v))]
                    if bad:
                        raise ValueError(f"command {bad[0]}: non-finite value")
                except ValueError as exc:
                    self._record(row, t, x_now, xd_now, force, None, g, off, q, c_sig, nsig,
                                 None, c_rx, stamp, c_wd, 1.0, master)
                    self._watched(k, row)
                    self.k = k + 1
                    self.ends[k] = now()
                    self.status = NON_FINITE
                    self.message = (f"non-finite measurement or command at sample {k} "
                                    f"(t = {t:.3f} s): {exc}; {SAFE_STOP}")
                    break
                mark[3] = now()
                if tripped:
                    self.tripped_samples += 1
                    tau[:] = self._gravity(q, qd)
                    self.half.torque_applied(tau)  # its local law adapts on what was applied
                    f_out = None
                else:
                    tau[:] = cmd.tau
                    f_out = cmd.force
                if self.link.send(DATA, k, now() + self.offset, cmd.packet):
                    self.sent += 1
                    failing = 0
                else:  # counted by the endpoint (send_errors)
                    failing += 1
                    if failing > give_up:
                        self.k = k  # this sample is not recorded: nothing reached the peer
                        self.status = NETWORK_FAULT
                        self.message = (f"every send to the peer {self.endpoint.peer_address}"
                                        f" failed for {failing} samples ({failing * dt:.3f} s,"
                                        f" more than live.watchdog) until t = {k * dt:.3f} s:"
                                        f" the peer cannot be reached; {SAFE_STOP}")
                        break
                mark[4] = now()
                self._record(row, t, x_now, xd_now, force, f_out, g, off, q, c_sig, nsig,
                             cmd.signals, c_rx, stamp, c_wd, 1.0 if tripped else 0.0, master)
                self._watched(k, row)
                self.k = k + 1
                mark[5] = now()
                # the envelope and the device's limits, on the sample just recorded, before
                # the torque reaches the device
                ended = None
                if not (math.sqrt(float(xd_now @ xd_now)) <= max_speed):
                    ended = SPEED
                elif not all(np.all(np.abs(row[off[name]:off[name] + width[name]]) <= max_force)
                             for name in _FORCE_GROUPS[self.side]):
                    ended = FORCE
                elif not np.all(np.abs(tau) <= max_torque):
                    ended = TORQUE
                if ended is not None:
                    self.ends[k] = now()
                    self.status = ended
                    self.message = (f"the {self.side} left the envelope at t = {t:.3f} s "
                                    f"({ended}" + ("" if ended == TORQUE else
                                                   ", or beyond the device's declared limits")
                                    + f"); {SAFE_STOP}")
                    break
                mark[6] = now()
                # the torque over the period (a tripped watchdog: the safe state), then the
                # period itself
                calling, flag.wait_depth = ("hold" if tripped else "command"), 1
                if tripped:
                    dev.hold(tau)
                else:
                    dev.command(tau)
                calling = "advance"
                dev.advance(dt)
                calling, flag.wait_depth = None, 0
                self.ends[k] = mark[7] = now()
        except BaseException as exc:  # one funnel: whatever ended the samples early
            cause = exc
        else:
            cause = None
        flag.wait_depth = 0
        while True:  # from here the deadline cannot cut in: a Late still pending is
            try:     # delivered at the first call, inside this try
                deadline.disarm()
                break
            except Late:
                if cause is None:
                    cause = Late()
        self._conclude(k, calling, cause)
        # the safe state right away, whatever the ending, before the goodbye and the wait
        # for the peer's last packets (bounded by max_lateness; _park holds it again)
        self._hold_after(min(k, self.n - 1))
        if self.monitor is not None:
            self.monitor.end(self.status, self.message)
        for _ in range(3):  # a datagram may be lost: said three times
            self.link.send(BYE, self.sent, now() + self.offset, np.zeros(0))
        # the peer's last packets, until it says it is done (a peer that never answered
        # or that is far behind is not waited for long)
        heard = self.sync is not None and self.sync.synced or self.channel.received > 0
        until = now() + (self.linger if heard else 0.05)
        while now() < until and self.peer_sent is None:
            if ep.wait_readable(until - now()):
                got = self.link.receive()
                if got:
                    self._on_packet(*got)
        ep.kernel_drops()  # read while the socket is open: the count is kept
        ep.close()

    def _conclude(self, k, calling, cause):
        """The status and message of samples that ended at ``k`` by ``cause`` (None: they
        ran to their end, or a check of the loop ended them and said so): the first cause
        is kept. ``calling``: the device call (or ``"wait"``) in progress when it came."""
        if cause is None:
            return
        in_device = calling not in (None, "wait")
        if self.status != COMPLETED:  # a check had ended the run: what came after is its
            return                    # consequence
        if isinstance(cause, Late):
            status, said = ((DEVICE_FAULT, f"the {self.side} device's {calling} did not "
                             f"return within {self.max_lateness:g} s of the sample's deadline "
                             "(live.max_lateness)") if in_device else
                            (OVERRUN, f"the {self.side} was {self.max_lateness:g} s past the "
                             f"deadline of sample {k} (live.max_lateness): not a real-time run"))
        elif isinstance(cause, Interrupted):
            status, said = INTERRUPTED, f"{cause}" + (
                f" during the device's {calling}" if in_device else "")
        elif isinstance(cause, DeviceFault):
            status, said = DEVICE_FAULT, str(cause)
        elif in_device:  # whatever the device raised (KeyboardInterrupt, SystemExit too)
            status, said = DEVICE_FAULT, f"the {self.side} device's {calling} raised " \
                                         f"{one_line(cause)}"
        else:
            raise cause  # the station's own error: a bug, with its traceback
        self.status = status
        self.message = f"{said} at sample {k} (t = {k * self.dt:.3f} s); {SAFE_STOP}"
        if self.ends[k] == 0.0:
            self.ends[k] = now()

    def _hold_after(self, k):
        """The samples ended at ``k``: the safe state now, at the last reading, within
        ``max_lateness``; what kept it from the device, if anything, is added to the
        message (a run that had completed becomes a device fault)."""
        if self.status != COMPLETED and self.ends[k] == 0.0:
            self.ends[k] = now()
        if self.last_q is not None:
            failed = self._safe(self.last_q, self.last_qd)
            if failed:
                self._unsafe = f"the {self.side} device's {failed}"
                if self.status == COMPLETED:
                    self.status, self.message = DEVICE_FAULT, self._unsafe
                else:
                    self.message = f"{self.message}; {self._unsafe}"

    def _watched(self, k, row):
        """Sample ``k`` to the monitor, if one watches."""
        if self.monitor is not None:
            self.monitor.sample(k, now() + self.offset, row)

    def _record(self, row, t, x, xd, force, f_out, g, off, q, c_sig, nsig, signals, c_rx,
                stamp, c_wd, tripped, master):
        l = x.shape[0]
        row[0] = t
        pos, sens, ctrl, vel, joints = (("xm", "fh", "fm", "vm", "qm") if master else
                                        ("xs", "fe", "fs", "vs", "qs"))
        row[off[pos]:off[pos] + l] = x
        row[off[sens]:off[sens] + l] = force
        row[off[ctrl]:off[ctrl] + l] = 0.0 if f_out is None else f_out
        row[off[vel]:off[vel] + l] = xd
        row[off[joints]:off[joints] + q.size] = q
        if signals is not None and nsig:
            row[c_sig:c_sig + nsig] = signals[:nsig]
        row[c_rx] = stamp
        row[c_wd] = tripped

    # ------------------------------------------------------------------ results

    def loop_figures(self):
        """This station's part of ``loop.json``."""
        n = self.k
        starts, ends = self.starts[:n], self.ends[:n]
        periods = np.diff(starts)
        deadlines = self.start + (np.arange(n) + 1) * self.dt

        def stat(v, f):
            return float(f(v)) if v.size else None

        lateness = starts - (self.start + np.arange(n) * self.dt)
        misses = int(np.count_nonzero(ends > deadlines))

        timing = {"samples": int(n),
                  "period_mean": stat(periods, np.mean),
                  "period_p50": stat(periods, lambda v: np.percentile(v, 50)),
                  "period_p99": stat(periods, lambda v: np.percentile(v, 99)),
                  "period_max": stat(periods, np.max),
                  "deadline_misses": misses,
                  "compute_mean": stat(ends - starts, np.mean),
                  "compute_p99": stat(ends - starts, lambda v: np.percentile(v, 99)),
                  "start_lateness_max": stat(lateness, np.max),
                  "start_lateness_p99": stat(lateness, lambda v: np.percentile(v, 99)),
                  "late_share": float(misses / n) if n else None,
                  # kept real time: no release later than a few periods, few deadlines
                  # missed (a real device cannot be caught up by samples run back to back)
                  "realtime": bool(self.status != OVERRUN and (not n or (
                      float(lateness.max()) <= REALTIME_LATENESS * self.dt
                      and misses <= REALTIME_SHARE * n)))}
        # each phase's duration over the samples that ran every phase
        marks = self.marks[:n]
        full = marks[:, -1] > 0
        spans = np.diff(np.column_stack([starts[full], marks[full]]), axis=1)
        work = {name: {"p50": stat(spans[:, i], np.median),
                       "p99": stat(spans[:, i], lambda v: np.percentile(v, 99))}
                for i, name in enumerate(PHASES)}
        ch = self.channel
        dropped = self.link.dropped  # the kernel's count read once
        lat = self.latency[:min(ch.received, self.latency.size)]
        gaps = (ch.newest + 1 - ch.received) if ch.newest >= 0 else 0
        # the peer's packets the scenario's channel drops (its loss and bursts): never
        # released, though sent before the newest it does release (those after it were
        # still on their way when the run ended); on top of what the network lost
        told = self.peer_sent if self.peer_sent is not None else ch.newest + 1
        horizon = int(ch.releasable[-1]) + 1 if ch.releasable.size else 0
        emulated = int(np.count_nonzero(~ch.is_releasable[:max(0, min(told, horizon))]))
        receive = {"direction": "backward" if self.side == "master" else "forward",
                   "received": int(ch.received), "emulated_lost": emulated,
                   "peer_sent": self.peer_sent,
                   "lost": int(self.peer_sent - ch.received) if self.peer_sent is not None
                   else int(gaps),
                   "reordered": int(ch.reordered), "duplicates": int(ch.duplicates),
                   "malformed": int(ch.malformed + dropped["malformed"]),
                   "network_latency_mean": stat(lat, np.mean),
                   "network_latency_p99": stat(lat, lambda v: np.percentile(v, 99)),
                   "network_latency_max": stat(lat, np.max)}
        send = {"direction": "forward" if self.side == "master" else "backward",
                "sent": int(self.sent), "send_errors": int(self.endpoint.send_errors)}
        return {"side": self.side, "status": self.status, "message": self.message,
                self.side: timing, "work": work, "receive": receive, "send": send,
                "clock_offset": self.sync.offset if self.sync else 0.0,
                "clock": self.sync.as_dict() if self.sync else None,
                "warm_up_time": self.warm_up_time, "sync_time": self.sync_time,
                "scheduling": self.scheduling,
                "dropped": dropped,
                "watchdog": self.watchdog, "watchdog_trips": int(self.trips),
                "tripped_samples": int(self.tripped_samples),
                **({} if self._vs is None else {"vs_simulation": self._vs}),
                **({} if self.hand is None else {"hand": {
                    "received": int(self.hand_input.received),
                    "refused": int(self.hand_input.refused),
                    "rows": int(self.hand.count)}}),
                **({} if self.monitor is None else {"monitor": self.monitor.figures()})}

    def vs_simulation(self):
        """How far this side's record is from ``run`` of the same scenario: RMS over the
        samples recorded of the distance to the simulation's tip position (m) and the
        force the side is about (N: the master's reflected ``f_m``, the slave's contact
        ``f_e``), first coordinate and vector (as ``live``'s ``vs_simulation``); None for
        a master driven by a person's hand (the simulation has the scenario's reference
        instead). Computed once, and written into ``loop.json`` from then on."""
        if self.hand is not None or self._vs is not None:
            return self._vs
        import warnings

        from ..simulation import simulate

        with warnings.catch_warnings():  # an unstable scenario is so in both
            warnings.simplefilter("ignore", RuntimeWarning)
            sim = simulate(self.scenario)
        mine = self.trace()
        pos, force = ("xm", "fm") if self.side == "master" else ("xs", "fe")
        axes = self.groups[pos]
        forces = self.groups[force]
        self._vs = {f"rms_{axes[0]}": rms_distance(mine, sim.trace, axes[:1]),
                    f"rms_{forces[0]}": rms_distance(mine, sim.trace, forces[:1]),
                    "rms_position": rms_distance(mine, sim.trace, axes),
                    "rms_force": rms_distance(mine, sim.trace, forces),
                    "samples": int(min(self.k, sim.trace["t"].size))}
        return self._vs

    def trace(self):
        """``{column: array}`` of what was recorded."""
        return {c: self.rows[:self.k, i].copy() for i, c in enumerate(self.columns)}

    def metrics(self):
        """``metrics.json``: :func:`teledelay.metrics.compute_metrics` on this side's
        trace (the names and windows of ``run``; what needs the other side's columns is
        left out), with the half's saturation count (and the master's predictor drops)."""
        from ..metrics import compute_metrics

        setup = self.loop.setup
        out = compute_metrics(self.trace(), self.scenario, setup.channel_forward_steps,
                              setup.channel_backward_steps, is_stable(self.status),
                              self.status)
        out[f"saturated_samples_{self.side}"] = self.half.saturated_samples
        if self.side == "master":
            out["predictor_dropped_maps"] = self.half.dropped_predictor_maps
        return out

    def write(self, out, loop_only=False):
        """``trace.csv``, ``metrics.json``, ``scenario.toml`` and ``loop.json`` into ``out``
        (``loop_only``: ``loop.json`` alone, written again)."""
        from ..result import atomic_write
        from ..scenario import to_toml

        out = pathlib.Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if loop_only:
            atomic_write(out / "loop.json",
                         lambda fh: fh.write(json.dumps(self.loop_figures(), indent=2) + "\n"))
            return out
        data = self.rows[:self.k]

        def trace_writer(fh):
            fh.write(",".join(self.columns) + "\n")
            np.savetxt(fh, data, delimiter=",", fmt="%.17g")

        atomic_write(out / "trace.csv", trace_writer)
        atomic_write(out / "metrics.json",
                      lambda fh: fh.write(json.dumps(self.metrics(), indent=2) + "\n"))
        atomic_write(out / "scenario.toml", lambda fh: fh.write(to_toml(self.scenario)))
        atomic_write(out / "loop.json",
                      lambda fh: fh.write(json.dumps(self.loop_figures(), indent=2) + "\n"))
        if self.hand is not None:
            rows = self.hand.rows()
            atomic_write(out / "operator.csv", lambda fh: write_rows(fh, rows))
        return out
