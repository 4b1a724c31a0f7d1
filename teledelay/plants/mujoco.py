"""The slave arm and its wall in MuJoCo, as a compiled plant (``[slave] engine = "mujoco"``).

The MuJoCo model and data are those of a :class:`~teledelay.engines.mujoco_slave.
MujocoArm` (the MJCF of the paper's two-link arm and the wall, rendered with the
scenario's ``ke`` and ``be``: see that module). This back-end makes the device's MuJoCo
calls from compiled code: the function addresses of ``mj_step``, ``mj_forward`` and
``mj_implicit`` or ``mj_RungeKutta`` of the ``libmujoco`` the ``mujoco`` package loaded,
called on the same ``mjModel`` / ``mjData``, whose arrays are read and written in place.
So a compiled schedule runs a MuJoCo slave at the speed of the built-in one, and the
device and this plant give the same numbers (``tests/test_mujoco.py``).

Per control period (the device's order): the sensors at ``t_k`` from ``qpos``,
``qvel`` and the constraint force; one ``mj_forward`` under the new torque (the
accelerometer ``qacc`` at ``t_k+``); ``substeps`` steps, the first from that
``mj_forward`` (``mj_implicit`` or ``mj_RungeKutta``, the rest of ``mj_step``); one
``mj_forward`` for the next sample's sensors.

The contact force is read from MuJoCo's constraint force in joint space,
``qfrc_constraint`` (the wall contact is the model's only constraint): ``J^T F =
qfrc_constraint`` solved for the world force ``F`` of the wall on the tip (``J``: the
tip Jacobian in the absolute angles, after the relative-to-absolute map of the
torques), and ``f_e = -F``. The frictionless contact's force passes through the tip's
centre, so this is the force :func:`mujoco.mj_contactForce` gives, rotated to the
world, which the device reads.
"""

import ctypes
import glob
import math
import os
from collections import namedtuple

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from .._jit import kernel
from ..models.arms import arm_hand
from .base import register_plant

__all__ = ["MujocoTwoLink", "mujoco_two_link"]

MujocoTwoLink = namedtuple("MujocoTwoLink", [
    "step", "forward", "first_step", "rk4", "model", "data", "substeps",
    "qpos", "qvel", "qacc", "qfrc_applied", "qfrc_constraint",
    "arm", "x0", "q", "qd", "J"])
MujocoTwoLink.__doc__ = """A MuJoCo two-link slave: the addresses of the MuJoCo functions,
of its ``mjModel`` and ``mjData``, the substeps and integrator (``rk4``), the data's
arrays, and the package's kinematics of the same arm (``arm``, the start tip ``x0``)
with scratch for the absolute angles and the tip Jacobian."""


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


def mujoco_two_link(device, arm, x0):
    """The compiled plant of a :class:`~teledelay.engines.mujoco_slave.MujocoArm`
    ``device`` (at its present state), with the package's kinematics ``arm`` and start
    tip ``x0`` (tuple). The device must outlive the plant: the plant holds the addresses
    of its MuJoCo model and data."""
    lib = _library(device.mujoco)

    def address(name):
        return np.uint64(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value)

    d = device.data
    rk4 = device.integrator == "RK4"
    l = len(x0)
    return MujocoTwoLink(address("mj_step"), address("mj_forward"),
                         address("mj_RungeKutta" if rk4 else "mj_implicit"), rk4,
                         np.uint64(device.model._address), np.uint64(d._address),
                         int(device.substeps), d.qpos, d.qvel, d.qacc, d.qfrc_applied,
                         d.qfrc_constraint, arm, tuple(float(v) for v in x0), np.zeros(2),
                         np.zeros(2), np.zeros((l, 2)))


@kernel
def mujoco_sense(p, t, meas, x, xd):
    """The state from MuJoCo (absolute angles), the tip by the package's kinematics, the
    contact force from ``qfrc_constraint``."""
    p.q[0] = p.qpos[0]
    p.q[1] = p.qpos[0] + p.qpos[1]
    p.qd[0] = p.qvel[0]
    p.qd[1] = p.qvel[0] + p.qvel[1]
    arm_hand(p.arm, p.x0, p.q, p.qd, x, xd, p.J)
    # f_e: J^T F = tau_c (absolute angles), f_e = -F
    c0 = p.qfrc_constraint[0] - p.qfrc_constraint[1]
    c1 = p.qfrc_constraint[1]
    J = p.J
    det = J[0, 0] * J[1, 1] - J[1, 0] * J[0, 1]
    if det != 0.0:
        meas.force[0] = -(J[1, 1] * c0 - J[1, 0] * c1) / det
        meas.force[1] = -(J[0, 0] * c1 - J[0, 1] * c0) / det
    else:
        meas.force[0] = math.nan
        meas.force[1] = math.nan
    for i in range(2, meas.force.shape[0]):
        meas.force[i] = 0.0
    for i in range(2):
        meas.q[i] = p.q[i]
        meas.qd[i] = p.qd[i]


@kernel
def mujoco_command(p, tau, meas):
    """Hold ``tau`` (hinge torques ``A^T tau``); the accelerometer from one
    ``mj_forward``."""
    p.qfrc_applied[0] = tau[0] + tau[1]
    p.qfrc_applied[1] = tau[1]
    _mj_call(p.forward, p.model, p.data)
    meas.qdd[0] = p.qacc[0]
    meas.qdd[1] = p.qacc[0] + p.qacc[1]


@kernel
def mujoco_advance(p, t):
    """``substeps`` MuJoCo steps (the first from the command's ``mj_forward``), then the
    ``mj_forward`` of the next sample's sensors."""
    if p.rk4:
        _mj_call_n(p.first_step, p.model, p.data, 4)
    else:
        _mj_call(p.first_step, p.model, p.data)
    for i in range(1, p.substeps):
        _mj_call(p.step, p.model, p.data)
    _mj_call(p.forward, p.model, p.data)


register_plant(MujocoTwoLink, mujoco_sense, mujoco_command, mujoco_advance)
