"""Time-domain passivity approach (``tdpa``) on top of position-force coupling.

Passivity observers and controllers on each side of the delayed two-port, after
B. Hannaford, J.-H. Ryu, "Time-domain passivity control of haptic interfaces", IEEE T-RA
18(1) 2002, and J.-H. Ryu, J. Artigas, C. Preusche, "A passive bilateral control scheme
for a teleoperator with time-varying communication delay", Mechatronics 20 (2010)
812-823 (the energy-reference form for delayed channels).

The coupling is that of ``position-force``. The two-port between the hand and the
slave has a master port (force ``f_m`` the master applies against the hand, velocity
``xd_m``) and a slave port (force ``f_s`` applied to the slave, velocity ``xd_s``); the
power entering it is ``f_m . xd_m`` at the master and ``-f_s . xd_s`` at the slave. Each
side observes, sample by sample, the energy that has entered (``E_in``) and left
(``E_out``) through its port, and sends its ``E_in`` along with its packet. The
two-port is passive if no side ever lets out more than the other side has put in::

    E_out,s(k) <= E_in,m(k - d1)        E_out,m(k) <= E_in,s(k - d2)

Each side's passivity controller enforces its inequality with a variable damper along
its velocity: when the force would let out more than the energy received, the force
is changed along ``xd`` by just enough (``f <- f -/+ alpha xd``, ``alpha >= 0``).
The damper dissipates energy, so the observed energy of the two-port,
``E_in,m + E_in,s - E_out,m - E_out,s``, never becomes negative. Energies use the
velocity sampled at the start of each period, as the time-domain observers do.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..signals import Layout, SignalLayout, chi_quantities
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import end_effector_state, gravity_compensated_torque, limit_force, xd_index
from .position_force import KEYS, make_params, master_display_force, slave_pd_force

__all__ = ["SPEC", "passivity_controller", "FORWARD", "BACKWARD"]


def FORWARD(l):  # noqa: N802 - a declaration
    """Master to slave: the master's end-effector state and the energy it has taken in."""
    return Layout([("chi_m", 2 * l, chi_quantities(l)), ("E_in_m", 1, "energy")])


def BACKWARD(l):  # noqa: N802
    """Slave to master: the measured contact force and the energy the slave has taken in."""
    return Layout([("f_e", l, "force"), ("E_in_s", 1, "energy")])


TDPAMasterState = namedtuple("TDPAMasterState", ["local", "chi", "f", "energy"])
TDPASlaveState = namedtuple("TDPASlaveState", ["local", "chi", "energy"])
# energy = [E_in, E_out, dissipated] of this side's port

def port_signals(side):
    """The energies of one port's observer: ``energy = [E_in, E_out, dissipated]``."""
    x = side[0]
    return SignalLayout([("energy", (f"E_in_{x}", f"E_out_{x}", f"E_dissipated_{x}"))])


_SMALL_SPEED2 = 1e-12


@kernel
def passivity_controller(force, velocity, out_sign, energy, received_in, dt):
    """Observe one port and keep its output energy below ``received_in``, in place.

    ``out_sign * force . velocity`` is the power leaving the two-port through this port
    (``+1`` at the slave, where ``f_s . xd_s`` is delivered to the slave; ``-1`` at the
    master). Updates ``energy = [E_in, E_out, dissipated]`` and returns the damping
    ``alpha`` applied.
    """
    L = force.shape[0]
    dot = 0.0
    speed2 = 0.0
    for i in range(L):
        dot += force[i] * velocity[i]
        speed2 += velocity[i] * velocity[i]
    p_out = out_sign * dot
    alpha = 0.0
    allowed = max(received_in - energy[1], 0.0) / dt
    if p_out > allowed and speed2 > _SMALL_SPEED2:
        alpha = (p_out - allowed) / speed2
        for i in range(L):
            force[i] -= out_sign * alpha * velocity[i]
        p_out = allowed
        energy[2] += alpha * speed2 * dt
    if p_out > 0.0:
        energy[1] += p_out * dt
    else:
        energy[0] -= p_out * dt
    return alpha


@kernel
def tdpa_master_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    master_display_force(p, s.chi, rx[p.rx.f_e:p.rx.f_e + L], force)
    # the device limit first: the observer then counts the force that is applied (the
    # controller's damping only lowers |f|, so the limit still holds after it)
    limit_force(p.local, s.local, force)
    xd = s.chi[xd_index(L, 0):xd_index(L, 0) + L]  # the velocity of chi
    passivity_controller(force, xd, -1.0, s.energy, rx[p.rx.E_in_s], p.local.dt)
    for i in range(L):
        s.f[i] = -force[i]
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)
    put(tx, p.tx.chi_m, s.chi)
    tx[p.tx.E_in_m] = s.energy[0]
    put(log, p.log.energy, s.energy)


@kernel
def tdpa_slave_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    slave_pd_force(p, s.chi, rx[p.rx.chi_m:p.rx.chi_m + 2 * L], force)
    limit_force(p.local, s.local, force)  # first, as on the master
    xd = s.chi[xd_index(L, 0):xd_index(L, 0) + L]  # the velocity of chi
    passivity_controller(force, xd, 1.0, s.energy, rx[p.rx.E_in_m], p.local.dt)
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, force, tau)
    put(tx, p.tx.f_e, meas.force)
    tx[p.tx.E_in_s] = s.energy[0]
    put(log, p.log.energy, s.energy)


register_half(TDPAMasterState, tdpa_master_step)
register_half(TDPASlaveState, tdpa_slave_step)


def build(setup):
    l = setup.l
    mp, mls = make_params(setup, "master", BACKWARD(l), FORWARD(l), port_signals("master"))
    sp, sls = make_params(setup, "slave", FORWARD(l), BACKWARD(l), port_signals("slave"))
    master = ControllerHalf("master", mp, TDPAMasterState(mls, np.zeros(2 * l), np.zeros(l),
                                                          np.zeros(3)),
                            sends=FORWARD(l), receives=BACKWARD(l), n=setup.master.n, l=l,
                            signals=port_signals("master"), local=mls)
    slave = ControllerHalf("slave", sp, TDPASlaveState(sls, np.zeros(2 * l), np.zeros(3)),
                           sends=BACKWARD(l), receives=FORWARD(l), n=setup.slave.n, l=l,
                           signals=port_signals("slave"), local=sls)
    return master, slave


SPEC = ControllerSpec(
    name="tdpa",
    description="time-domain passivity: position-force coupling with passivity observers "
                "and controllers on both ports of the delayed two-port",
    keys=KEYS,
    build=build,
    reference="Hannaford & Ryu, IEEE T-RA 18(1) 2002; Ryu, Artigas & Preusche, "
              "Mechatronics 20 (2010)",
)
