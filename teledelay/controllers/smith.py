"""Smith-predictor position-force teleoperation (``smith``) with a fixed model.

O. J. M. Smith, "A controller to overcome dead time", ISA J. 6(2) 1959; in
teleoperation e.g. the predictive display of the slave and its environment (Hokayem &
Spong, Automatica 42 (2006), section 4.3; the paper's refs. [3], [5], [14]).

The slave is that of ``position-force``: a PD on the delayed master state. The master
runs, without delay, a fixed model of the slave and its environment: a point mass
``m`` with damping ``c`` per axis, driven by the same PD towards the master's current
state, against a model wall (``model_wall_x``, ``model_ke``, ``model_be``; by default the
scenario's wall, i.e. the best case). The operator is shown the model's contact force,
corrected by what the real one was a round trip ago::

    f_m(k) = f_e_model(k) + [ f_e(k - d2) - f_e_model(k - d) ],   d = d1 + d2

(``correction = false`` drops the bracket). With an exact model and delay the bracket
vanishes and the operator feels the contact a forward delay before the slave makes it.
The model does not adapt: a wrong mass, wall or delay leaves the bracket to carry the
error, a round trip late, which is the scheme's known fragility (paper, section 1).

``model_mass = 0`` (the default) takes the slave arm's end-effector mass along each
axis at its start pose, from the controllers' (uncertain) model.
"""

from collections import namedtuple

import numpy as np

from .._jit import kernel
from ..keys import Key
from ..models.environment import MODELS, contact_force, make_environment
from ..signals import SignalLayout, task_axes
from . import gains
from .base import ControllerHalf, ControllerSpec, put, register_half
from .local import end_effector_state, gravity_compensated_torque, limit_force, xd_index
from .position_force import (BACKWARD, FORWARD, SLAVE_KEYS, PositionForceSlaveState, make_params,
                             master_display_force)

__all__ = ["SPEC", "model_step", "end_effector_mass"]

KEYS = SLAVE_KEYS + (
    gains.MASTER_DAMPING,
    gains.FORCE_SCALE,
    Key("model_mass", "float", 0.0,
        "mass of the slave model per axis, kg (0: the arm's at its start pose)", low=0.0),
    Key("model_damping", "float", 0.0, "damping of the slave model, N s/m", low=0.0),
    Key("model_wall_x", "float", None, "wall position in the model, m",
        default_doc="environment.wall_x"),
    Key("model_ke", "float", None, "wall stiffness in the model, N/m", low=0.0,
        default_doc="environment.ke"),
    Key("model_be", "float", None, "wall damping in the model, N s/m", low=0.0,
        default_doc="environment.be"),
    Key("correction", "bool", True, "add the delayed measured-minus-model force"),
) + gains.ASSUMED_DELAYS

SmithMasterParams = namedtuple("SmithMasterParams", ["display", "model_stiffness",
                                                     "model_pd_damping", "mass", "damping",
                                                     "wall", "correction"])
SmithMasterParams.__doc__ = """display: the position-force master (local damping, R);
model_stiffness, model_pd_damping: the slave PD the model runs; mass (l,), damping: the
slave model; wall: the model environment; correction: 1 to add the delayed correction."""
SmithMasterState = namedtuple("SmithMasterState", ["local", "chi", "f", "model", "model_fe",
                                                   "f_model"])


def master_signals(l):
    """The model's contact force and the model slave's position, per axis."""
    axes = task_axes(l)
    return SignalLayout([("fe_model", tuple(f"fe_model_{a}" for a in axes)),
                         ("xs_model", tuple(f"{a}s_model" for a in axes))])


@kernel
def model_step(p, model, chi_m, dt, f_e_out):
    """One sample of the slave model: PD towards ``chi_m``, the model wall, the mass.

    ``model = [x, xd]`` (2 l) advances in place (semi-implicit Euler); ``f_e_out``
    receives the model's contact force at the start of the sample.
    """
    L = f_e_out.shape[0]
    contact_force(p.wall, model[:L], model[xd_index(L, 0):], f_e_out)  # along its normal
    for i in range(L):
        v = xd_index(L, i)
        f = (p.model_stiffness * (chi_m[i] - model[i])
             + p.model_pd_damping * (chi_m[v] - model[v])
             - f_e_out[i] - p.damping * model[v])
        model[v] += dt * f / p.mass[i]
        model[i] += dt * model[v]


@kernel
def smith_master_step(p, s, io):
    k, meas, rx, tau, force, tx, log = io.k, io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    local = p.display.local
    end_effector_state(local, s.local, meas.q, meas.qd, s.chi)
    d = s.model_fe.shape[0]
    row = k % d
    model_step(p, s.model, s.chi, local.dt, s.f_model)
    # f = f_e_model(k) + [f_e(k - d2) - f_e_model(k - d)]; model_fe[row] holds k - d
    fe_rx = p.display.rx.f_e
    for i in range(L):
        s.f[i] = s.f_model[i]
        if p.correction:
            s.f[i] += rx[fe_rx + i] - s.model_fe[row, i]
        s.model_fe[row, i] = s.f_model[i]
    master_display_force(p.display, s.chi, s.f, force)
    limit_force(local, s.local, force)
    for i in range(L):
        s.f[i] = -force[i]
    gravity_compensated_torque(local, s.local, p.display.theta_g, meas.q, meas.qd, s.f, tau)
    put(tx, p.display.tx.chi_m, s.chi)
    put(log, p.display.log.fe_model, s.f_model)
    for i in range(L):
        log[p.display.log.xs_model + i] = s.model[i]   # the model's position


register_half(SmithMasterState, smith_master_step)


def end_effector_mass(arm):
    """Diagonal of ``(J M^-1 J^T)^-1`` at the start pose, with the controllers' model."""
    from ..models.arms import arm_hand, arm_regressor, make_arm_data

    model, data = arm.model, make_arm_data(arm.model)
    n, l = arm.n, arm.l
    J = np.zeros((l, n))
    arm_hand(model, data, arm.x0, arm.q0, np.zeros(n), np.zeros(l), np.zeros(l), J)
    Y = np.zeros((n, arm.p))
    M = np.zeros((n, n))
    zero = np.zeros(n)
    arm_regressor(model, data, arm.q0, zero, zero, Y)
    gravity = Y @ arm.theta_model
    for j in range(n):  # the columns of M(q0): M e_j = Y(q0, 0, e_j) theta - g(q0)
        e = np.zeros(n)
        e[j] = 1.0
        arm_regressor(model, data, arm.q0, zero, e, Y)
        M[:, j] = Y @ arm.theta_model - gravity
    return np.diag(np.linalg.inv(J @ np.linalg.solve(M, J.T))).copy()


def build(setup):
    g = setup.gains
    l = setup.l
    display, mls = make_params(setup, "master", BACKWARD(l), FORWARD(l), master_signals(l))
    mass = (np.full(l, g["model_mass"]) if g["model_mass"] > 0
            else end_effector_mass(setup.slave))
    wall = make_environment(MODELS[setup.environment.model], g["model_wall_x"], g["model_ke"],
                            g["model_be"], setup.environment.normal)
    params = SmithMasterParams(display, float(g["slave_stiffness"]), float(g["slave_damping"]),
                               mass, float(g["model_damping"]), wall, int(bool(g["correction"])))
    d = setup.forward_delay_steps + setup.backward_delay_steps
    state = SmithMasterState(mls, np.zeros(2 * l), np.zeros(l), np.zeros(2 * l),
                             np.zeros((d, l)), np.zeros(l))
    master = ControllerHalf("master", params, state, sends=FORWARD(l), receives=BACKWARD(l),
                            n=setup.master.n, l=l, signals=master_signals(l), local=mls)
    sp, sls = make_params(setup, "slave", FORWARD(l), BACKWARD(l))
    slave = ControllerHalf("slave", sp, PositionForceSlaveState(sls, np.zeros(2 * l), np.zeros(l)),
                           sends=BACKWARD(l), receives=FORWARD(l), n=setup.slave.n, l=l,
                           local=sls)
    return master, slave


SPEC = ControllerSpec(
    name="smith",
    description="Smith predictor: position-force with a fixed local model of the slave and "
                "its environment, corrected by the delayed measured force",
    keys=KEYS,
    build=build,
    reference="Smith, ISA J. 6(2) 1959; Hokayem & Spong, Automatica 42 (2006)",
)
