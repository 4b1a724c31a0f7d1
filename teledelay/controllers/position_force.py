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
from ..keys import Key
from .base import ControllerHalf, ControllerSpec, register_half
from .local import (GRAVITY_MODELS, end_effector_state, gravity_compensated_torque,
                    gravity_parameters, make_kinematics)

__all__ = ["SPEC", "KEYS", "SLAVE_KEYS", "slave_pd_force", "master_display_force"]

SLAVE_KEYS = (
    Key("slave_stiffness", "float", 20.0, "K_s of the slave PD on the delayed master, N/m",
        low=0.0, low_open=True),
    Key("slave_damping", "float", 2.0, "B_s of the slave PD, N s/m", low=0.0),
    Key("gravity", "str", "exact", "parameters of the gravity compensation",
        choices=GRAVITY_MODELS),
)
KEYS = SLAVE_KEYS + (
    Key("master_damping", "float", 5.0,
        "B_m, local damping on the master, N s/m (default: the b the proposed method imposes)",
        low=0.0),
    Key("force_scale", "float", 1.0, "R: the master displays f_e / R", low=0.0, low_open=True),
)

PositionForceParams = namedtuple("PositionForceParams",
                                 ["local", "theta_g", "stiffness", "damping", "force_scale"])
PositionForceMasterState = namedtuple("PositionForceMasterState", ["local", "chi", "grav", "f"])
PositionForceSlaveState = namedtuple("PositionForceSlaveState", ["local", "chi", "grav", "f"])


@kernel
def slave_pd_force(p, chi_s, chi_m_received, out):
    """``f_s = K_s (x_m,delayed - x_s) + B_s (xd_m,delayed - xd_s)``."""
    for i in range(2):
        out[i] = (p.stiffness * (chi_m_received[i] - chi_s[i])
                  + p.damping * (chi_m_received[2 + i] - chi_s[2 + i]))


@kernel
def master_display_force(p, chi_m, f_e_received, out):
    """``f_m = f_e,delayed / R + B_m xd_m``: the force the master applies against the hand."""
    for i in range(2):
        out[i] = f_e_received[i] / p.force_scale + p.damping * chi_m[2 + i]


@kernel
def position_force_master_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    end_effector_state(p.local, s.local, q, meas[2:4], s.chi)
    master_display_force(p, s.chi, rx[0:2], force)
    for i in range(2):
        s.f[i] = -force[i]
    gravity_compensated_torque(p.theta_g, s.local.J, q, s.f, s.grav, tau)
    for j in range(4):
        tx[j] = s.chi[j]


@kernel
def position_force_slave_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    end_effector_state(p.local, s.local, q, meas[2:4], s.chi)
    slave_pd_force(p, s.chi, rx[0:4], force)
    gravity_compensated_torque(p.theta_g, s.local.J, q, force, s.grav, tau)
    tx[0] = meas[6]
    tx[1] = meas[7]


register_half(PositionForceMasterState, position_force_master_step)
register_half(PositionForceSlaveState, position_force_slave_step)


def make_params(setup, side):
    """Parameters of one position-force half (used by ``tdpa`` too)."""
    g = setup.gains
    arm = setup.master if side == "master" else setup.slave
    lp, ls = make_kinematics(arm, setup.dt)
    if side == "master":
        params = PositionForceParams(lp, gravity_parameters(arm, g["gravity"]), 0.0,
                                     float(g["master_damping"]), float(g["force_scale"]))
    else:
        params = PositionForceParams(lp, gravity_parameters(arm, g["gravity"]),
                                     float(g["slave_stiffness"]), float(g["slave_damping"]), 1.0)
    return params, ls


def build(setup):
    mp, mls = make_params(setup, "master")
    sp, sls = make_params(setup, "slave")
    master = ControllerHalf("master", mp,
                            PositionForceMasterState(mls, np.zeros(4), np.zeros(2), np.zeros(2)),
                            tx_width=4)
    slave = ControllerHalf("slave", sp,
                           PositionForceSlaveState(sls, np.zeros(4), np.zeros(2), np.zeros(2)),
                           tx_width=2)
    return master, slave


SPEC = ControllerSpec(
    name="position-force",
    description="plain position-forward, force-back coupling with gravity compensation and "
                "no delay compensation",
    keys=KEYS,
    build=build,
    reference="Lawrence, IEEE T-RA 9(5) 1993; Hokayem & Spong, Automatica 42 (2006)",
)
