"""PD plus damping (P+d) bilateral control, the stand-in for the paper's compared method.

The paper compares against its reference [13], whose title the available text does
not give. We compare against the standard nonlinear baseline for delayed
teleoperation of Euler-Lagrange arms, the P+d scheme reviewed in

    E. Nuno, L. Basanez, R. Ortega, "Passivity-based control for bilateral
    teleoperation: A tutorial", Automatica 47 (2011) 485-495, section 6

(originally Nuno, Ortega, Barabanov, Basanez, IEEE T-RO 24(3) 2008)::

    tau_m = g_m(q_m) - K_m (q_m - q_s(t - T_s)) - B_m qd_m
    tau_s = g_s(q_s) - K_s (q_s - q_m(t - T_m)) - B_s qd_s

with gravity compensation, which keeps the loop stable for constant or bounded
variable delays ``T_m`` (master to slave) and ``T_s`` (slave to master) below
``T_bar_m``, ``T_bar_s`` if

    4 B_m B_s > (T_bar_m^2 + T_bar_s^2) K_m K_s.

``space = "task"`` (the default) puts the same law at the end effector,
``tau = g(q) - J^T (K (x - x_other(t - T)) + B xd)``: ``tau = J^T f`` keeps each arm
passive from ``f`` to ``xd``, so the passivity argument and the condition carry over
with the gains in N/m and N s/m, the units of the paper's impedance. ``space =
"joint"`` is the law exactly as printed (gains in N m/rad, N m s/rad). Gravity is
compensated with the true parameters (``gravity = "exact"``, as the scheme assumes)
or with the controllers' uncertain model (``"model"``).

The trace's ``fm`` is the force the master controller applies against the hand,
``tau_m - g = -J^T f_m``, and ``fs`` the force the slave controller applies,
``tau_s - g = J^T f_s``.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..keys import Key
from ..linalg import solve_square
from ..signals import Layout
from . import gains
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import (end_effector_state, gravity_compensated_torque, gravity_parameters,
                    make_kinematics, limit_force, xd_index)

__all__ = ["SPEC", "gain_condition", "sampling_condition", "packet"]

SPACES = ("task", "joint")
KEYS = (
    Key("master_stiffness", "float", 10.0, "K_m of the P+d coupling, N/m (task) or N m/rad (joint)",
        low=0.0),
    Key("slave_stiffness", "float", 10.0, "K_s of the P+d coupling, N/m (task) or N m/rad (joint)",
        low=0.0),
    Key("master_damping", "float", 6.0, "B_m, the P+d master's damping, N s/m (task) or N m s/rad "
        "(joint)", low=0.0),
    Key("slave_damping", "float", 6.0, "B_s, the P+d slave's damping, N s/m (task) or N m s/rad "
        "(joint)", low=0.0),
    Key("space", "str", "task", "where the coupling acts", choices=SPACES),
    gains.GRAVITY,
    *gains.CLASSICAL_POSTURE,
)

PDDampingParams = namedtuple("PDDampingParams", ["local", "theta_g", "stiffness", "damping",
                                                 "joint", "sign", "rx", "tx"])
PDDampingState = namedtuple("PDDampingState", ["local", "chi", "e", "f", "work", "no_force"])

# the coupling half is the same law on both sides; ``sign`` gives the trace convention:
# -1 on the master (tau_m - g = -J^T f_m), +1 on the slave (tau_s - g = J^T f_s)


def packet(space, n, l, side):
    """What a P+d half sends: its position (end effector, or joints in joint space)."""
    name = "x_" if space == "task" else "q_"
    return Layout([(name + side[0], l if space == "task" else n,
                     "position" if space == "task" else "joint")])


@kernel
def pd_damping_step(p, s, io):
    meas, rx, tau, force, tx = io.meas, io.rx, io.tau, io.force, io.tx
    q, qd = meas.q, meas.qd
    L = force.shape[0]
    end_effector_state(p.local, s.local, q, qd, s.chi)
    J = s.local.J
    if p.joint == 1:
        n = q.shape[0]
        # tau = g - K (q - q_other,delayed) - B qd: the gravity torque with no hand force
        for i in range(n):
            s.e[i] = p.stiffness * (q[i] - rx[p.rx.position + i]) + p.damping * qd[i]
        # end-effector equivalent: J^T f = K (..) + B qd  ->  f = J^-T e (square J)
        for i in range(L):
            for j in range(L):
                s.work[i, j] = J[j, i]
        solve_square(s.work, s.e, s.f, s.local.work)
        scale = limit_force(p.local, s.local, s.f)  # the device limit scales e with f
        gravity_compensated_torque(p.local, s.local, p.theta_g, q, qd, s.no_force, tau)
        for i in range(n):
            tau[i] -= scale * s.e[i]
        put(tx, p.tx.position, q)
        for i in range(L):
            force[i] = -p.sign * s.f[i]
    else:
        # f = K (x - x_other,delayed) + B xd;  tau = g - J^T f
        for i in range(L):
            s.f[i] = -(p.stiffness * (s.chi[i] - rx[p.rx.position + i])
                       + p.damping * s.chi[xd_index(L, i)])
        limit_force(p.local, s.local, s.f)
        gravity_compensated_torque(p.local, s.local, p.theta_g, q, qd, s.f, tau)
        for i in range(L):
            tx[p.tx.position + i] = s.chi[i]   # the position of chi
            # the force the controller applies on the end effector is -f
            force[i] = p.sign * s.f[i]


register_half(PDDampingState, pd_damping_step)


def gain_condition(setup):
    """``(holds, lhs, rhs)`` of ``4 B_m B_s > (T_m^2 + T_s^2) K_m K_s`` for this run.

    ``T_m``, ``T_s`` are the largest ages of what each receiver holds over the run
    (the bounded-delay condition; losses held over count as delay).
    """
    g = setup.gains
    tm = setup.max_forward_steps * setup.dt  # the bounds T_bar of the condition
    ts = setup.max_backward_steps * setup.dt
    lhs = 4.0 * g["master_damping"] * g["slave_damping"]
    rhs = (tm * tm + ts * ts) * g["master_stiffness"] * g["slave_stiffness"]
    return lhs > rhs, lhs, rhs


def sampling_condition(setup, side):
    """``(holds, rate)`` of the sampled damper of ``side`` at its start pose:
    ``T lambda_max(M^-1 D) < 2``.

    The damping is computed from the velocity read at ``t_k`` and held over the period
    ``T``; alone on the arm's inertia ``M`` it maps the velocity over one period as
    ``v_{k+1} = (I - T M^-1 D) v_k`` (``D = B I`` in joint space, ``B J^T J`` at the end
    effector), which grows when an eigenvalue of ``T M^-1 D`` exceeds 2. The delay
    condition is a continuous-time one and does not see this. ``rate`` is
    ``T lambda_max(M^-1 D)``, with the arm's true inertia at ``q0`` (it varies along the
    motion: a necessary condition where the run starts, not a guarantee).
    """
    from ..models.arm_setup import start_dynamics

    arm = setup.master if side == "master" else setup.slave
    M, J = start_dynamics(arm)
    b = float(setup.gains[f"{side}_damping"])
    D = b * np.eye(arm.n) if setup.gains["space"] == "joint" else b * J.T @ J
    rate = setup.dt * float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(M, D)))))
    return rate < 2.0, rate


def check(setup):
    notes = []
    holds, lhs, rhs = gain_condition(setup)
    if not holds:
        notes.append(f"pd-damping gains violate the delay condition 4 B_m B_s > "
                     f"(T_m^2 + T_s^2) K_m K_s ({lhs:.3g} <= {rhs:.3g}); stability is not "
                     f"guaranteed")
    for side in ("master", "slave"):
        holds, rate = sampling_condition(setup, side)
        if not holds:
            notes.append(f"pd-damping: controller.{side}_damping = "
                         f"{setup.gains[side + '_damping']:g} is more than a damper sampled "
                         f"every {setup.dt:g} s can hold on the {side} arm at its start pose "
                         f"(T lambda_max(M^-1 D) = {rate:.3g} > 2): the loop will go "
                         f"unstable; lower the damping or simulation.dt")
    return notes


def _half(side, setup, arm, sign):
    g = setup.gains
    joint = g["space"] == "joint"
    l = setup.l
    if joint and (setup.master.n != setup.slave.n or arm.n != l):
        raise ValueError("controller.space: \"joint\" couples the joints one to one; it needs "
                         "two arms with as many joints as task coordinates")
    lp, ls = make_kinematics(arm, setup.dt, g["posture_stiffness"], g["posture_damping"],
                             posture_law=g["posture_law"], posture_energy=g["posture_energy"])
    other = "slave" if side == "master" else "master"
    sends = packet(g["space"], arm.n, l, side)
    receives = packet(g["space"], arm.n, l, other)
    params = PDDampingParams(lp, gravity_parameters(arm, g["gravity"]),
                             float(g[f"{side}_stiffness"]), float(g[f"{side}_damping"]),
                             int(joint), float(sign),
                             # one field each (x_m, q_s ...), read and written as "position"
                             receives.single_field_offsets("PDOffsets", "position"),
                             sends.single_field_offsets("PDOffsets", "position"))
    n = arm.n
    state = PDDampingState(ls, np.zeros(2 * l), np.zeros(n), np.zeros(l), np.zeros((l, l)),
                           np.zeros(l))
    rest = np.array(arm.q0) if joint else np.zeros(l)
    return ControllerHalf(side, params, state, sends=sends, receives=receives, n=n, l=l,
                          rest_packet=rest, local=ls)


def build(setup):
    return (_half("master", setup, setup.master, -1.0),
            _half("slave", setup, setup.slave, +1.0))


SPEC = ControllerSpec(
    name="pd-damping",
    description="P+d: PD coupling on the delayed positions plus local damping and gravity "
                "compensation (Nuno, Basanez & Ortega 2011), the compared method",
    keys=KEYS,
    build=build,
    check=check,
    reference="Nuno, Basanez, Ortega, Automatica 47 (2011) 485-495",
)
