"""The loop with a MuJoCo slave, compiled: what ``teledelay run`` uses for
``[slave] engine = "mujoco"``.

:func:`teledelay.engines.python_loop.run_python_loop` with a
:class:`~teledelay.engines.mujoco_slave.MujocoArm` is the reference: a Python loop of
``half.step`` calls and MuJoCo's Python API. It spends most of its time getting into the
compiled kernels (numba unpacks the halves' named tuples on every call: about 0.3 ms per
control sample), too slow for ten times real time. This module runs the same sample,
in the same order, in one compiled loop, and calls MuJoCo's C functions ``mj_step``,
``mj_forward`` and ``mj_implicit`` or ``mj_RungeKutta`` from it directly (the function
addresses of the ``libmujoco`` the ``mujoco`` package loaded, on the same ``mjModel`` /
``mjData``, whose arrays the loop reads and writes in place). ``tests/test_mujoco.py`` checks that both give the same
trace.

The one difference is how ``f_e`` is read: the compiled loop has no
``mj_contactForce`` (it needs the contact list), so it takes MuJoCo's constraint force
in joint space, ``qfrc_constraint`` (the wall contact is the model's only constraint),
and solves ``J^T F = qfrc_constraint`` for the world force ``F`` of the wall on the tip
(``J``: the tip Jacobian, in the absolute angles, after the relative-to-absolute map of
the torques). The frictionless contact's force passes through the tip's centre, so this
is the force :func:`mujoco.mj_contactForce` gives, rotated to the world.
"""

import ctypes
import glob
import math
import os
import time
from collections import namedtuple

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from .._jit import announce_compilation, kernel
from ..channel import channel_receive, channel_send
from ..controllers import half_step
from ..simulation import (RawRun, _accelerations, _derivative, _make_scratch, _make_wires,
                          integrate_plant, read_sensors, record_sample)

__all__ = ["run_mujoco_loop"]

MjHandles = namedtuple("MjHandles", ["step", "forward", "first_step", "rk4", "model", "data",
                                     "qpos", "qvel", "qacc",
                                     "qfrc_applied", "qfrc_constraint", "substeps", "fe"])


@intrinsic
def _mj_call(typingctx, fn, model, data):
    """``fn(model, data)`` for the address ``fn`` of a MuJoCo ``void f(const mjModel*,
    mjData*)`` and the addresses of the model and the data."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _mj_call_n(typingctx, fn, model, data, n):
    """``fn(model, data, n)`` for a MuJoCo ``void f(const mjModel*, mjData*, int)``."""
    sig = types.void(types.uint64, types.uint64, types.uint64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr, ir.IntType(32)])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr),
                         builder.trunc(args[3], ir.IntType(32))])
        return context.get_dummy_value()

    return sig, codegen


def _library(mujoco):
    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*")))
    if not found:
        raise RuntimeError("slave.engine: the mujoco package has no libmujoco beside it")
    return ctypes.CDLL(found[0])


def _handles(slave):
    lib = _library(slave.mujoco)
    address = lambda name: ctypes.cast(getattr(lib, name), ctypes.c_void_p).value  # noqa: E731
    d = slave.data
    rk4 = slave.integrator == "RK4"
    first = address("mj_RungeKutta" if rk4 else "mj_implicit")
    return MjHandles(np.uint64(address("mj_step")), np.uint64(address("mj_forward")),
                     np.uint64(first), rk4,
                     np.uint64(slave.model._address), np.uint64(d._address), d.qpos, d.qvel,
                     d.qacc, d.qfrc_applied, d.qfrc_constraint, slave.substeps,
                     np.zeros(slave.l))


@kernel
def _run_mujoco(w, mp, ms, sp, ss, fwd, bwd, y, wires, sc, k0, k1, trace, mlog, slog, mj):
    """The samples ``k0 .. k1-1`` of :func:`teledelay.simulation._run`, the slave's plant
    and wall in MuJoCo; returns ``(next sample, status)``."""
    meas_m, meas_s = wires.meas_m, wires.meas_s
    rx_m, rx_s, tx_m, tx_s = wires.rx_m, wires.rx_s, wires.tx_m, wires.tx_s
    tau_m, tau_s, f_m, f_s = wires.tau_m, wires.tau_s, wires.f_m, wires.f_s
    o = w.plant
    nm = o.qd_m - o.q_m
    fe = mj.fe
    for k in range(k0, k1):
        t = k * w.dt
        # 1. sensors at t_k: the slave's state from MuJoCo (absolute angles), then the
        # master's sensors and the slave's kinematics from the builtin kinematics
        y[o.q_s] = mj.qpos[0]
        y[o.q_s + 1] = mj.qpos[0] + mj.qpos[1]
        y[o.qd_s] = mj.qvel[0]
        y[o.qd_s + 1] = mj.qvel[0] + mj.qvel[1]
        _derivative(w, t, y, tau_m, tau_s, sc.k1, sc)
        # f_e: J^T F = tau_c (absolute angles), f_e = -F
        c0 = mj.qfrc_constraint[0] - mj.qfrc_constraint[1]
        c1 = mj.qfrc_constraint[1]
        J = sc.J_s
        det = J[0, 0] * J[1, 1] - J[1, 0] * J[0, 1]
        if det != 0.0:
            fe[0] = -(J[1, 1] * c0 - J[1, 0] * c1) / det
            fe[1] = -(J[0, 0] * c1 - J[0, 1] * c0) / det
        else:
            fe[0] = math.nan
            fe[1] = math.nan
        read_sensors(w, y, sc, fe, meas_m, meas_s)
        # 2. the channels
        rx_step_m = channel_receive(bwd, k, rx_m)
        rx_step_s = channel_receive(fwd, k, rx_s)
        # 3. the two halves
        half_step(mp, ms, k, meas_m, rx_m, rx_step_m, tau_m, f_m, tx_m, mlog[k])
        half_step(sp, ss, k, meas_s, rx_s, rx_step_s, tau_s, f_s, tx_s, slog[k])
        channel_send(fwd, k, tx_m)
        channel_send(bwd, k, tx_s)
        status = record_sample(w, y, sc, wires, fe, t, trace[k])
        if status != 0:
            return k + 1, status
        # accelerometers at t_k+ under the new torques
        _accelerations(w, y, tau_m, tau_s, sc.k2, sc)
        for i in range(nm):
            meas_m.qdd[i] = sc.k2[o.qd_m + i]
        mj.qfrc_applied[0] = tau_s[0] + tau_s[1]
        mj.qfrc_applied[1] = tau_s[1]
        _mj_call(mj.forward, mj.model, mj.data)
        meas_s.qdd[0] = mj.qacc[0]
        meas_s.qdd[1] = mj.qacc[0] + mj.qacc[1]
        # 4. the plant over [t_k, t_k+1]: the master (and an unused builtin slave) by the
        # world's RK4, the slave by MuJoCo, then MuJoCo's sensors of the next sample
        # (the first step starts from the accelerometer's mj_forward, which is the one
        # mj_step would run first: mj_RungeKutta or mj_implicit is the rest of mj_step)
        integrate_plant(w, t, y, tau_m, tau_s, sc)
        if mj.rk4:
            _mj_call_n(mj.first_step, mj.model, mj.data, 4)
        else:
            _mj_call(mj.first_step, mj.model, mj.data)
        for i in range(1, mj.substeps):
            _mj_call(mj.step, mj.model, mj.data)
        _mj_call(mj.forward, mj.model, mj.data)
    return k1, 0


def run_mujoco_loop(loop, slave):
    """Run a wired loop with the :class:`~teledelay.engines.mujoco_slave.MujocoArm`
    ``slave`` (put at the loop's start state here); the raw records of
    :func:`teledelay.simulation.run_loop`."""
    n = loop.setup.n_steps
    trace = np.zeros((n, loop.trace_layout.width))
    master_log = np.zeros((n, max(len(loop.master.signals), 1)))
    slave_log = np.zeros((n, max(len(loop.slave.signals), 1)))
    y = loop.y0.copy()
    wires = _make_wires(loop)
    sc = _make_scratch(loop.setup.l, loop.master.n, loop.slave.n)
    o = loop.world.plant
    slave.set_torque(np.zeros(2))
    slave.set_state(y[o.q_s:o.q_s + 2], y[o.qd_s:o.qd_s + 2])
    mj = _handles(slave)
    args = (loop.world, loop.master.params, loop.master.state, loop.slave.params,
            loop.slave.state, loop.forward, loop.backward, y, wires, sc, 0, n, trace,
            master_log, slave_log, mj)
    start = time.perf_counter()
    (k, status), compile_time = announce_compilation(
        _run_mujoco, args,
        f"the MuJoCo-slave loop for {loop.scenario['controller']['name']}")
    wall = time.perf_counter() - start - compile_time
    k = int(k)
    return RawRun(trace[:k], master_log[:k, :len(loop.master.signals)],
                  slave_log[:k, :len(loop.slave.signals)], k, int(status), wall, compile_time)
