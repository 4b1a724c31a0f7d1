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
from .base import ControllerHalf, ControllerSpec, register_half
from .local import (GRAVITY_MODELS, end_effector_state, gravity_compensated_torque,
                    gravity_parameters, make_kinematics)

__all__ = ["SPEC", "master_wave", "slave_wave"]

KEYS = (
    Key("wave_impedance", "float", 2.0, "wave impedance b, N s/m", low=0.0, low_open=True),
    Key("slave_stiffness", "float", 20.0, "K_s of the slave's tracking PD, N/m", low=0.0),
    Key("slave_damping", "float", 2.0, "B_s of the slave's tracking PD, N s/m", low=0.0),
    Key("drift_gain", "float", 0.0, "lambda of the position drift correction, 1/s (0: off)",
        low=0.0),
    Key("gravity", "str", "exact", "parameters of the gravity compensation",
        choices=GRAVITY_MODELS),
)

WaveParams = namedtuple("WaveParams", ["local", "theta_g", "b", "stiffness", "damping",
                                       "drift_gain"])
WaveMasterState = namedtuple("WaveMasterState", ["local", "chi", "grav", "f"])
WaveSlaveState = namedtuple("WaveSlaveState", ["local", "chi", "grav", "x_sd", "xd_sd"])

SIGNALS_M = ("u_mx", "u_my", "v_mx", "v_my")
SIGNALS_S = ("u_sx", "u_sy", "v_sx", "v_sy", "xd_sdx", "xd_sdy")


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
def wave_master_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    end_effector_state(p.local, s.local, q, meas[2:4], s.chi)
    for i in range(2):
        f_m, u_m = master_wave(p.b, s.chi[2 + i], rx[i])
        force[i] = f_m
        s.f[i] = -f_m
        tx[i] = u_m
        tx[2 + i] = s.chi[i]  # the position, for the drift correction only
        log[i] = u_m
        log[2 + i] = rx[i]
    gravity_compensated_torque(p.theta_g, s.local.J, q, s.f, s.grav, tau)


@kernel
def wave_slave_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    end_effector_state(p.local, s.local, q, meas[2:4], s.chi)
    b = p.b
    r = math.sqrt(2.0 * b)
    dt = p.local.dt
    for i in range(2):
        u_s = rx[i]
        # F_s = K (x_sd - x_s) + B (xd_sd - xd_s) with xd_sd = (r u_s - F_s) / b
        f_s = ((p.damping * (r * u_s / b - s.chi[2 + i]) + p.stiffness * (s.x_sd[i] - s.chi[i]))
               / (1.0 + p.damping / b))
        xd_sd, v_s = slave_wave(b, u_s, f_s)
        force[i] = f_s
        tx[i] = v_s
        s.xd_sd[i] = xd_sd
        log[i] = u_s
        log[2 + i] = v_s
        log[4 + i] = xd_sd
        # the slave's reference: integral of the commanded velocity (+ drift correction)
        s.x_sd[i] += dt * (xd_sd + p.drift_gain * (rx[2 + i] - s.x_sd[i]))
    gravity_compensated_torque(p.theta_g, s.local.J, q, force, s.grav, tau)


register_half(WaveMasterState, wave_master_step)
register_half(WaveSlaveState, wave_slave_step)


def build(setup):
    g = setup.gains
    halves = []
    for side, arm in (("master", setup.master), ("slave", setup.slave)):
        lp, ls = make_kinematics(arm, setup.dt)
        params = WaveParams(lp, gravity_parameters(arm, g["gravity"]), float(g["wave_impedance"]),
                            float(g["slave_stiffness"]), float(g["slave_damping"]),
                            float(g["drift_gain"]))
        if side == "master":
            halves.append(ControllerHalf("master", params, WaveMasterState(
                ls, np.zeros(4), np.zeros(2), np.zeros(2)), tx_width=4, signals=SIGNALS_M))
        else:
            halves.append(ControllerHalf("slave", params, WaveSlaveState(
                ls, np.zeros(4), np.zeros(2), np.zeros(2), np.zeros(2)), tx_width=2,
                signals=SIGNALS_S))
    return tuple(halves)


SPEC = ControllerSpec(
    name="wave-variable",
    description="wave variables / scattering: only waves cross the channel, which stays "
                "passive whatever the delay",
    keys=KEYS,
    build=build,
    reference="Anderson & Spong, IEEE TAC 34(5) 1989; Niemeyer & Slotine, IEEE JOE 16(1) 1991",
)
