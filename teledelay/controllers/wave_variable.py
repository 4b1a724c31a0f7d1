"""Wave-variable (scattering) teleoperation (``wave-variable``).

R. J. Anderson, M. W. Spong, "Bilateral control of teleoperators with time delay", IEEE
TAC 34(5) 1989 (scattering); G. Niemeyer, J.-J. E. Slotine, "Stable adaptive
teleoperation", IEEE J. Oceanic Eng. 16(1) 1991 (wave variables).

Per axis, with wave impedance ``b`` (``wave_impedance``, N s/m), a port with velocity
``xd`` and force ``F`` has the waves ``u = (b xd + F)/sqrt(2b)`` and
``v = (b xd - F)/sqrt(2b)``, and carries the power ``xd F = (u^2 - v^2)/2``. Only waves
cross the channel::

    master (velocity xd_m in, force F_m out; receives v_m = v_s(t - T_2)):
        F_m = b xd_m - sqrt(2b) v_m,       u_m = sqrt(2b) xd_m - v_m        (sent)
    slave (receives u_s = u_m(t - T_1); force F_s in, velocity command out):
        xd_sd = (sqrt(2b) u_s - F_s) / b,  v_s = u_s - sqrt(2/b) F_s        (sent)

The master applies ``F_m`` against the hand. The slave tracks the commanded motion with
a PD, ``F_s = K_s (x_sd - x_s) + B_s (xd_sd - xd_s)``, ``x_sd`` the integral of
``xd_sd``; ``F_s`` and ``xd_sd`` depend on each other and are solved together. Whatever
the constant delay, the energy that has entered the channel equals the energy of the
waves in flight, ``sum (u_m^2 + v_s^2)/2 T`` over the packets on their way: the channel
is passive (it stores, never creates energy).

Position drift: waves carry velocity and force, so any loss lets the slave drift from
the master. ``drift_gain = lambda > 0`` sends the master position along and adds
``lambda (x_m(t - T_1) - x_sd)`` to the rate of the slave's reference ``x_sd`` (a
position feed outside the wave transform; it removes the drift at the price of the
strict passivity argument). Lost or repeated packets also break passivity (a held
wave is counted twice).
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..keys import Key
from ..signals import Layout, SignalLayout, task_axes
from . import gains
from .base import ControllerHalf, ControllerSpec, register_half
from .local import (end_effector_state, gravity_compensated_torque, gravity_parameters,
                    make_kinematics, limit_force, xd_index)

__all__ = ["SPEC", "master_wave", "slave_wave", "FORWARD", "BACKWARD"]

KEYS = (
    Key("wave_impedance", "float", 2.0, "wave impedance b, N s/m", low=0.0, low_open=True),
    gains.SLAVE_STIFFNESS,
    gains.SLAVE_DAMPING,
    Key("drift_gain", "float", 0.0, "lambda of the position drift correction, 1/s (0: off)",
        low=0.0),
    gains.GRAVITY,
    *gains.CLASSICAL_POSTURE,
)


def FORWARD(l):  # noqa: N802 - a declaration
    """Master to slave: the forward wave, and the master position for the drift correction."""
    return Layout([("u_m", l, "wave"), ("x_m", l, "position")])


def BACKWARD(l):  # noqa: N802
    """Slave to master: the returning wave."""
    return Layout([("v_s", l, "wave")])


WaveParams = namedtuple("WaveParams", ["local", "theta_g", "b", "stiffness", "damping",
                                       "drift_gain", "rx", "tx", "log"])
WaveMasterState = namedtuple("WaveMasterState", ["local", "chi", "f"])
WaveSlaveState = namedtuple("WaveSlaveState", ["local", "chi", "x_sd", "xd_sd"])


def master_signals(l):
    """The master port's waves: the one it sends, ``u_m``, and the one it receives."""
    axes = task_axes(l)
    return SignalLayout([("u_m", tuple(f"u_m{a}" for a in axes)),
                         ("v_m", tuple(f"v_m{a}" for a in axes))])


def slave_signals(l):
    """The slave port's waves and its reference velocity ``xd_sd``."""
    axes = task_axes(l)
    return SignalLayout([("u_s", tuple(f"u_s{a}" for a in axes)),
                         ("v_s", tuple(f"v_s{a}" for a in axes)),
                         ("xd_sd", tuple(f"xd_sd{a}" for a in axes))])


@kernel
def master_wave(b, xd_m, v_m):
    """``(F_m, u_m)`` of one axis at the master port."""
    r = math.sqrt(2.0 * b)
    return b * xd_m - r * v_m, r * xd_m - v_m


@kernel
def slave_wave(b, u_s, f_s):
    """``(xd_sd, v_s)`` of one axis at the slave port."""
    return (math.sqrt(2.0 * b) * u_s - f_s) / b, u_s - math.sqrt(2.0 / b) * f_s


@kernel
def wave_master_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    for i in range(L):
        v_m = rx[p.rx.v_s + i]
        f_m, u_m = master_wave(p.b, s.chi[xd_index(L, i)], v_m)
        force[i] = f_m
        tx[p.tx.u_m + i] = u_m
        tx[p.tx.x_m + i] = s.chi[i]  # the position, for the drift correction only
        log[p.log.u_m + i] = u_m
        log[p.log.v_m + i] = v_m
    # the device limit, on the force the wave asks for; when it acts, the wave sent is
    # that of the force applied, u_m = (b xd_m + F_m) / sqrt(2 b), as the transform needs
    if limit_force(p.local, s.local, force) < 1.0:
        r = math.sqrt(2.0 * p.b)
        for i in range(L):
            u_m = (p.b * s.chi[xd_index(L, i)] + force[i]) / r
            tx[p.tx.u_m + i] = u_m
            log[p.log.u_m + i] = u_m
    for i in range(L):
        s.f[i] = -force[i]
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)


@kernel
def wave_slave_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    b = p.b
    r = math.sqrt(2.0 * b)
    dt = p.local.dt
    for i in range(L):
        u_s = rx[p.rx.u_m + i]
        # F_s = K (x_sd - x_s) + B (xd_sd - xd_s) with xd_sd = (r u_s - F_s) / b
        force[i] = ((p.damping * (r * u_s / b - s.chi[xd_index(L, i)])
                     + p.stiffness * (s.x_sd[i] - s.chi[i])) / (1.0 + p.damping / b))
    # the device limit, before the waves: the wave returned and the reference velocity
    # are those of the force applied
    limit_force(p.local, s.local, force)
    for i in range(L):
        u_s = rx[p.rx.u_m + i]
        xd_sd, v_s = slave_wave(b, u_s, force[i])
        tx[p.tx.v_s + i] = v_s
        s.xd_sd[i] = xd_sd
        log[p.log.u_s + i] = u_s
        log[p.log.v_s + i] = v_s
        log[p.log.xd_sd + i] = xd_sd
        # the slave's reference: integral of the commanded velocity (+ drift correction)
        s.x_sd[i] += dt * (xd_sd + p.drift_gain * (rx[p.rx.x_m + i] - s.x_sd[i]))
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, force, tau)


register_half(WaveMasterState, wave_master_step)
register_half(WaveSlaveState, wave_slave_step)


def build(setup):
    g = setup.gains
    l = setup.l
    halves = []
    for side, arm in (("master", setup.master), ("slave", setup.slave)):
        lp, ls = make_kinematics(arm, setup.dt, g["posture_stiffness"], g["posture_damping"],
                                 posture_law=g["posture_law"], posture_energy=g["posture_energy"])
        receives, sends = ((BACKWARD(l), FORWARD(l)) if side == "master"
                           else (FORWARD(l), BACKWARD(l)))
        signals = master_signals(l) if side == "master" else slave_signals(l)
        params = WaveParams(lp, gravity_parameters(arm, g["gravity"]), float(g["wave_impedance"]),
                            float(g["slave_stiffness"]), float(g["slave_damping"]),
                            float(g["drift_gain"]), receives.offsets(f"Wave{side}Offsets"),
                            sends.offsets(f"Wave{side}Sends"), signals.offsets(f"Wave{side}Log"))
        if side == "master":
            halves.append(ControllerHalf("master", params, WaveMasterState(
                ls, np.zeros(2 * l), np.zeros(l)), sends=FORWARD(l), receives=BACKWARD(l),
                n=arm.n, l=l, signals=master_signals(l), local=ls))
        else:
            halves.append(ControllerHalf("slave", params, WaveSlaveState(
                ls, np.zeros(2 * l), np.zeros(l), np.zeros(l)), sends=BACKWARD(l),
                receives=FORWARD(l), n=arm.n, l=l, signals=slave_signals(l), local=ls))
    return tuple(halves)


SPEC = ControllerSpec(
    name="wave-variable",
    description="wave variables / scattering: only waves cross the channel, which stays "
                "passive whatever the delay",
    keys=KEYS,
    build=build,
    reference="Anderson & Spong, IEEE TAC 34(5) 1989; Niemeyer & Slotine, IEEE JOE 16(1) 1991",
)
