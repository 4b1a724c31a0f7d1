"""Position-position (position-error) coupling (``position-position``).

The oldest bilateral architecture (Goertz's mechanical master-slave manipulators; as a
two-channel scheme in Lawrence, IEEE T-RA 9(5) 1993, "position-position"): each side
sends its end-effector state and a PD pulls each end effector towards the other's
delayed state. The operator feels the contact only through the position error it
causes::

    master:  f_m = K_s (x_m - x_s(t - T_2)) + B_s (xd_m - xd_s(t - T_2)) + B_m xd_m
    slave:   f_s = K_s (x_m(t - T_1) - x_s) + B_s (xd_m(t - T_1) - xd_s)
    tau = g(q) -/+ J^T f   (master: the force is applied against the hand)

with gravity compensation and the same coupling gains on both sides. ``B_m``
(``master_damping``) is local damping on the master, as in ``position-force``. Nothing is
done about the delay.

This module is the worked example of ``docs/controllers.md`` (adding a controller).
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..signals import Layout, chi_quantities
from . import gains
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import (end_effector_state, gravity_compensated_torque, gravity_parameters,
                    make_kinematics, limit_force, xd_index)

__all__ = ["SPEC", "FORWARD", "BACKWARD"]

KEYS = (gains.SLAVE_STIFFNESS, gains.SLAVE_DAMPING, gains.MASTER_DAMPING, gains.GRAVITY,
        *gains.CLASSICAL_POSTURE)


def FORWARD(l):  # noqa: N802 - a declaration
    """Master to slave: the master's end-effector state."""
    return Layout([("chi_m", 2 * l, chi_quantities(l))])


def BACKWARD(l):  # noqa: N802
    """Slave to master: the slave's end-effector state."""
    return Layout([("chi_s", 2 * l, chi_quantities(l))])


CouplingParams = namedtuple("CouplingParams", ["local", "theta_g", "stiffness", "damping",
                                               "local_damping", "sign", "rx", "tx"])
CouplingParams.__doc__ = """local: kinematics; theta_g: gravity parameters; stiffness,
damping: the coupling PD; local_damping: B_m on the master, 0 on the slave; sign: +1 on the
master (the force acts against the hand), -1 on the slave; rx, tx: offsets of the packets
it receives and sends (their one field as ``chi``, whichever side it is on)."""
CouplingState = namedtuple("CouplingState", ["local", "chi", "f"])


@kernel
def coupling_step(p, s, io):
    """One side of the coupling: the same law on both, signs and offsets from ``p``."""
    meas, rx, tau, force, tx = io.meas, io.rx, io.tau, io.force, io.tx
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    other = p.rx.chi
    for i in range(L):
        # f = K (x_this - x_other,delayed) + B (xd_this - xd_other,delayed): the pull
        # towards the other side, applied as -f
        v = xd_index(L, i)
        pull = (p.stiffness * (s.chi[i] - rx[other + i])
                + p.damping * (s.chi[v] - rx[other + v]))
        force[i] = p.sign * pull + p.local_damping * s.chi[v]
    limit_force(p.local, s.local, force)
    for i in range(L):
        s.f[i] = -p.sign * force[i]  # tau = g + J^T (-f_m) on the master, + J^T f_s on the slave
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)
    put(tx, p.tx.chi, s.chi)


register_half(CouplingState, coupling_step)


def _half(setup, side):
    g = setup.gains
    l = setup.l
    arm = setup.master if side == "master" else setup.slave
    sends, receives = ((FORWARD(l), BACKWARD(l)) if side == "master"
                       else (BACKWARD(l), FORWARD(l)))
    lp, ls = make_kinematics(arm, setup.dt, g["posture_stiffness"], g["posture_damping"],
                             posture_law=g["posture_law"], posture_energy=g["posture_energy"])
    # both packets hold one field; the kernel reads it as "chi" whichever side it is on
    rx = receives.single_field_offsets("CouplingOffsets", "chi")
    tx = sends.single_field_offsets("CouplingOffsets", "chi")
    params = CouplingParams(lp, gravity_parameters(arm, g["gravity"]),
                            float(g["slave_stiffness"]), float(g["slave_damping"]),
                            float(g["master_damping"]) if side == "master" else 0.0,
                            1.0 if side == "master" else -1.0, rx, tx)
    state = CouplingState(ls, np.zeros(2 * l), np.zeros(l))
    return ControllerHalf(side, params, state, sends=sends, receives=receives, n=arm.n, l=l,
                          local=ls)


def build(setup):
    return _half(setup, "master"), _half(setup, "slave")


SPEC = ControllerSpec(
    name="position-position",
    description="position-position coupling: a PD between the two end effectors, each on "
                "the other's delayed state, with gravity compensation; no delay compensation",
    keys=KEYS,
    build=build,
    reference="Lawrence, IEEE T-RA 9(5) 1993 (position-position)",
)
