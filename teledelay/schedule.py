"""The sample, written once: the order of one control period over any two plants.

Per control period ``k`` (``t_k = k T``)::

    1. sense     each plant's sensors at t_k under the torque held (plant_sense):
                 joints q, qd, the force sensor (f_h on the master, f_e on the slave),
                 the tip's x, xd
    2. receive   each half takes the newest packet its channel holds (channel_receive)
    3. step      both controller halves (half_step): torque, control force, packet, log
    4. send      each packet into its channel (channel_send)
    5. record    the trace row of sample k, and the envelope on it (record_sample):
                 a row outside it ends the run, the row kept
    6. command   each plant holds its new torque; its accelerometer reads qdd(t_k+),
                 handed to the halves with the next sample (plant_command)
    7. advance   each plant over [t_k, t_k+1] (plant_advance)

A plant is any back-end of :mod:`teledelay.plants` (the built-in RK4 arm, the MuJoCo
slave, a device). :func:`run_samples` is the schedule: compiled, it is the simulation
loop of ``teledelay run`` and of :class:`teledelay.Simulator` for every engine; the
very same source run as Python (:func:`run_devices`) drives plants that live in
Python, a :class:`~teledelay.devices.Device` on either side. A live station
(:mod:`teledelay.live.station`) runs steps 1-7 of its own side, with the network for a
channel and the wall clock for ``advance``.

No packet sent at ``k`` is received at ``k`` (a channel delays by at least one sample),
so the order of the two sides within a step does not matter; the record sees both.
"""

import math
from collections import namedtuple

import numpy as np

from ._jit import inline_kernel, kernel, loop_kernel
from .channel import channel_receive, channel_send
from .controllers import half_step
from .controllers.base import Step, make_meas
from .plants import plant_advance, plant_command, plant_sense
from .plants.device import DevicePlant

__all__ = ["STATUS", "UNSTABLE", "is_stable", "Wires", "Envelope", "make_wires", "record_sample", "run_samples",
           "run_devices"]

STATUS = ("completed", "non-finite state", "end-effector speed beyond simulation.max_speed",
          "force beyond simulation.max_force", "joint torque beyond the device's max_torque",
          "interrupted", "device fault", "overrun", "network fault")
"""What ended a run, every loop's one vocabulary (``metrics.json``'s ``status``): by the
code :func:`run_samples` returns (0: it ran to its end; 1-3: it left the envelope), and
those only a live station meets (a device's declared torque limit, a signal, a device
call that raised, gave what it may not or did not return, a station fallen behind real
time by more than ``live.max_lateness``, one whose every send failed for longer than
``live.watchdog``)."""

UNSTABLE = frozenset(STATUS[1:5] + STATUS[6:9])
"""The statuses of a run not called stable (``"stable": false``): it left its envelope,
its device or its network failed, or it fell behind real time (what it recorded then
says nothing of the loop's stability)."""


def is_stable(status):
    """Whether a run that ended with ``status`` stayed within its envelope."""
    return status not in UNSTABLE

Wires = namedtuple("Wires", ["meas_m", "meas_s", "rx_m", "rx_s", "tx_m", "tx_s", "tau_m",
                             "tau_s", "f_m", "f_s", "x_m", "xd_m", "x_s", "xd_s"])
Wires.__doc__ = """The signals between the blocks, kept between samples.

``meas_m``, ``meas_s``: each half's measurements (their ``qdd`` is the accelerometer,
read right after each torque update and handed over with the next sample's
measurements); ``rx_*``, ``tx_*`` the packets held and sent; ``tau_*`` the torques held
over the current period; ``f_m``, ``f_s`` the control forces; ``x_*``, ``xd_*`` each
tip's displacement from its start pose and velocity at ``t_k``."""

Envelope = namedtuple("Envelope", ["dt", "row", "max_speed", "max_force", "force_groups"])
Envelope.__doc__ = """The record and its bounds: the control period ``dt`` (s), the trace
row's offsets (:meth:`teledelay.signals.TraceLayout.offsets`), ``simulation.max_speed``
(m/s) and ``simulation.max_force`` (N), and the offsets of the force groups the
envelope checks."""


def make_wires(master, slave):
    """Zeroed :data:`Wires` for two controller halves."""
    z = np.zeros
    l = master.l
    return Wires(make_meas(master.n, l), make_meas(slave.n, l), z(master.rx_width),
                 z(slave.rx_width), z(master.tx_width), z(slave.tx_width), z(master.n),
                 z(slave.n), z(l), z(l), z(l), z(l), z(l), z(l))


@inline_kernel
def _put(row, offset, values):
    for i in range(values.shape[0]):
        row[offset + i] = values[i]


@inline_kernel
def _norm(v):
    acc = 0.0
    for i in range(v.shape[0]):
        acc += v[i] * v[i]
    return math.sqrt(acc)


@inline_kernel
def _finite(v):
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@kernel
def record_sample(env, wires, t, row):
    """The trace row of a sample (state at ``t_k``, forces of sample ``k``, laid out as
    ``env.row``) and the envelope on it: returns the status (0: within the envelope,
    else the index in :data:`STATUS`)."""
    r = env.row
    m, s = wires.meas_m, wires.meas_s
    row[r.t] = t
    _put(row, r.xm, wires.x_m)
    _put(row, r.xs, wires.x_s)
    _put(row, r.fh, m.force)
    _put(row, r.fm, wires.f_m)
    _put(row, r.fs, wires.f_s)
    _put(row, r.fe, s.force)
    _put(row, r.vm, wires.xd_m)
    _put(row, r.vs, wires.xd_s)
    _put(row, r.qm, m.q)
    _put(row, r.qs, s.q)
    if not (_finite(m.q) and _finite(m.qd) and _finite(s.q) and _finite(s.qd)):
        return 1
    if not (_norm(wires.xd_m) <= env.max_speed and _norm(wires.xd_s) <= env.max_speed):
        return 2
    for g in env.force_groups:
        for i in range(m.force.shape[0]):
            if not abs(row[g + i]) <= env.max_force:
                return 3
    return 0


@loop_kernel(keyed_by=("teledelay.controllers", "teledelay.plants"))
def run_samples(env, pm, ps, mp, ms, sp, ss, fwd, bwd, wires, k0, k1, trace, mlog, slog):
    """Run samples ``k0 .. k1-1`` of the loop (the module docstring); returns
    ``(next sample, status)``.

    ``pm``, ``ps``: the master's and the slave's plants; ``mp, ms`` and ``sp, ss``: the
    halves' parameters and states; ``fwd``, ``bwd``: the channels; ``trace``,
    ``mlog``, ``slog``: the records, one row per sample.
    """
    meas_m, meas_s = wires.meas_m, wires.meas_s
    for k in range(k0, k1):
        t = k * env.dt
        # 1. sensors at t_k
        plant_sense(pm, t, meas_m, wires.x_m, wires.xd_m)
        plant_sense(ps, t, meas_s, wires.x_s, wires.xd_s)
        # 2. what the channel holds for each side
        rx_step_m = channel_receive(bwd, k, wires.rx_m)
        rx_step_s = channel_receive(fwd, k, wires.rx_s)
        # 3. the two controller halves
        half_step(mp, ms, Step(k, meas_m, wires.rx_m, rx_step_m, wires.tau_m, wires.f_m,
                               wires.tx_m, mlog[k]))
        half_step(sp, ss, Step(k, meas_s, wires.rx_s, rx_step_s, wires.tau_s, wires.f_s,
                               wires.tx_s, slog[k]))
        # 4. the packets
        channel_send(fwd, k, wires.tx_m)
        channel_send(bwd, k, wires.tx_s)
        # 5. the record, and the envelope on it
        status = record_sample(env, wires, t, trace[k])
        if status != 0:
            return k + 1, status
        # 6. the torques, and the accelerometers right after the update
        plant_command(pm, wires.tau_m, meas_m)
        plant_command(ps, wires.tau_s, meas_s)
        # 7. the plants over [t_k, t_k+1]
        plant_advance(pm, t)
        plant_advance(ps, t)
    return k1, 0


def run_devices(loop, master, slave):
    """The schedule of :func:`run_samples`, run as Python, on two devices.

    ``master``, ``slave``: :class:`~teledelay.devices.Device` of the two sides, at the
    loop's start state (the schedule advances them in lockstep). The channels and the
    controller halves are the loop's own, their compiled kernels as in the simulator.
    Returns ``(samples run, status, trace, master_log, slave_log)``, the records cut to
    the samples run.
    """
    loop.claim()
    n = loop.setup.n_steps
    trace = np.zeros((n, loop.trace_layout.width))
    mlog = np.zeros((n, max(len(loop.master.signals), 1)))
    slog = np.zeros((n, max(len(loop.slave.signals), 1)))
    wires = make_wires(loop.master, loop.slave)
    schedule = getattr(run_samples, "py_func", run_samples)  # the same source, as Python
    dt = loop.setup.dt
    k, status = schedule(loop.envelope, DevicePlant(master, dt), DevicePlant(slave, dt),
                         loop.master.params, loop.master.state, loop.slave.params,
                         loop.slave.state, loop.forward, loop.backward, wires, 0, n, trace,
                         mlog, slog)
    k = int(k)
    return (k, int(status), trace[:k], mlog[:k, :len(loop.master.signals)],
            slog[:k, :len(loop.slave.signals)])
