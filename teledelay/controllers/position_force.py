"""Plain position-force coupling (``position-force``), the scheme the others exist to beat.

The textbook two-channel architecture (e.g. Lawrence, IEEE T-RA 9(5) 1993, the
"position-force" case; Hokayem & Spong, Automatica 42 (2006) 2035-2057, section 2):
the master sends its end-effector state, the slave tracks it with a PD, and the slave
sends back the measured contact force, which the master displays to the operator::

    slave:   f_s = K_s (x_m(t - T_1) - x_s) + B_s (xd_m(t - T_1) - xd_s),  tau_s = g_s + J_s^T f_s
    master:  f_m = f_e(t - T_2) / R + B_m xd_m,                              tau_m = g_m - J_m^T f_m

with gravity compensation and nothing done about the delay: the force comes back a
round trip late and the loop through the operator's hand and the wall can oscillate.
``B_m`` (``master_damping``) is local damping on the master. Its default, 5 N s/m, is the
end-effector damping ``b`` the proposed method imposes on its master, so that the
comparison is not decided by the master's own damping: without it the operator's hand
(``K_h = 5``, ``B_h = 0.7``) and the light master arm make an underdamped loop of their
own, and position-force then bounces on the wall at 0.4 s as well as at 0.8 s.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..signals import Layout, SignalLayout, chi_quantities
from . import gains
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import (end_effector_state, gravity_compensated_torque, gravity_parameters,
                    make_kinematics, limit_force, xd_index)

__all__ = ["SPEC", "KEYS", "SLAVE_KEYS", "FORWARD", "BACKWARD", "slave_pd_force",
           "master_display_force", "make_params"]

SLAVE_KEYS = (gains.SLAVE_STIFFNESS, gains.SLAVE_DAMPING, gains.GRAVITY,
              *gains.CLASSICAL_POSTURE)
KEYS = SLAVE_KEYS + (gains.MASTER_DAMPING, gains.FORCE_SCALE)


def FORWARD(l):  # noqa: N802 - a declaration
    """Master to slave: the master's end-effector state."""
    return Layout([("chi_m", 2 * l, chi_quantities(l))])


def BACKWARD(l):  # noqa: N802
    """Slave to master: the measured contact force."""
    return Layout([("f_e", l, "force")])


PositionForceParams = namedtuple("PositionForceParams",
                                 ["local", "theta_g", "stiffness", "damping", "force_scale",
                                  "rx", "tx", "log"])
PositionForceMasterState = namedtuple("PositionForceMasterState", ["local", "chi", "f"])
PositionForceSlaveState = namedtuple("PositionForceSlaveState", ["local", "chi", "f"])


@kernel
def slave_pd_force(p, chi_s, chi_m_received, out):
    """``f_s = K_s (x_m,delayed - x_s) + B_s (xd_m,delayed - xd_s)``."""
    L = out.shape[0]
    for i in range(L):
        out[i] = (p.stiffness * (chi_m_received[i] - chi_s[i])
                  + p.damping * (chi_m_received[xd_index(L, i)] - chi_s[xd_index(L, i)]))


@kernel
def master_display_force(p, chi_m, f_e_received, out):
    """``f_m = f_e,delayed / R + B_m xd_m``: the force the master applies against the hand."""
    L = out.shape[0]
    for i in range(L):
        out[i] = f_e_received[i] / p.force_scale + p.damping * chi_m[xd_index(L, i)]


@kernel
def position_force_master_step(p, s, io):
    meas, rx, tau, force, tx = io.meas, io.rx, io.tau, io.force, io.tx
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    master_display_force(p, s.chi, rx[p.rx.f_e:p.rx.f_e + L], force)
    limit_force(p.local, s.local, force)
    for i in range(L):
        s.f[i] = -force[i]
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)
    put(tx, p.tx.chi_m, s.chi)


@kernel
def position_force_slave_step(p, s, io):
    meas, rx, tau, force, tx = io.meas, io.rx, io.tau, io.force, io.tx
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    slave_pd_force(p, s.chi, rx[p.rx.chi_m:p.rx.chi_m + 2 * L], force)
    limit_force(p.local, s.local, force)
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, force, tau)
    put(tx, p.tx.f_e, meas.force)


register_half(PositionForceMasterState, position_force_master_step)
register_half(PositionForceSlaveState, position_force_slave_step)


def make_params(setup, side, receives, sends, signals=None):
    """Parameters of one position-force half (used by ``tdpa`` and ``smith`` too): the
    offsets of the packets it receives and sends, and of its ``signals`` (a
    :class:`~teledelay.signals.SignalLayout`, none by default)."""
    g = setup.gains
    arm = setup.master if side == "master" else setup.slave
    lp, ls = make_kinematics(arm, setup.dt, g["posture_stiffness"], g["posture_damping"],
                             posture_law=g["posture_law"], posture_energy=g["posture_energy"])
    rx = receives.offsets(f"{side.capitalize()}ReceivesOffsets")
    tx = sends.offsets(f"{side.capitalize()}SendsOffsets")
    log = (signals if signals is not None else SignalLayout()).offsets(
        f"{side.capitalize()}Log")
    if side == "master":
        params = PositionForceParams(lp, gravity_parameters(arm, g["gravity"]), 0.0,
                                     float(g["master_damping"]), float(g["force_scale"]), rx,
                                     tx, log)
    else:
        params = PositionForceParams(lp, gravity_parameters(arm, g["gravity"]),
                                     float(g["slave_stiffness"]), float(g["slave_damping"]), 1.0,
                                     rx, tx, log)
    return params, ls


def build(setup):
    l = setup.l
    mp, mls = make_params(setup, "master", BACKWARD(l), FORWARD(l))
    sp, sls = make_params(setup, "slave", FORWARD(l), BACKWARD(l))
    master = ControllerHalf("master", mp,
                            PositionForceMasterState(mls, np.zeros(2 * l), np.zeros(l)),
                            sends=FORWARD(l), receives=BACKWARD(l), n=setup.master.n, l=l,
                            local=mls)
    slave = ControllerHalf("slave", sp,
                           PositionForceSlaveState(sls, np.zeros(2 * l), np.zeros(l)),
                           sends=BACKWARD(l), receives=FORWARD(l), n=setup.slave.n, l=l,
                           local=sls)
    return master, slave


SPEC = ControllerSpec(
    name="position-force",
    description="plain position-forward, force-back coupling with gravity compensation and "
                "no delay compensation",
    keys=KEYS,
    build=build,
    reference="Lawrence, IEEE T-RA 9(5) 1993; Hokayem & Spong, Automatica 42 (2006)",
)
