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
from ..models.arm import jacobian, mass_matrix
from ..models.environment import MODELS, contact_force_xy, make_environment
from .adaptive import ASSUMED_DELAY_KEYS
from .base import ControllerHalf, ControllerSpec, register_half
from .local import end_effector_state, gravity_compensated_torque
from .position_force import (SLAVE_KEYS, PositionForceSlaveState, make_params,
                             master_display_force)

__all__ = ["SPEC", "model_step"]

KEYS = SLAVE_KEYS + (
    Key("master_damping", "float", 5.0,
        "B_m, local damping on the master, N s/m (as for position-force)", low=0.0),
    Key("force_scale", "float", 1.0, "R: the master displays f / R", low=0.0, low_open=True),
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
) + ASSUMED_DELAY_KEYS

SmithMasterParams = namedtuple("SmithMasterParams", ["display", "model_stiffness",
                                                     "model_pd_damping", "mass", "damping",
                                                     "wall", "correction"])
SmithMasterParams.__doc__ = """display: the position-force master (local damping, R);
model_stiffness, model_pd_damping: the slave PD the model runs; mass (2,), damping: the
slave model; wall: the model environment; correction: 1 to add the delayed correction."""
SmithMasterState = namedtuple("SmithMasterState", ["local", "chi", "grav", "f", "model",
                                                   "model_fe", "f_model"])
SIGNALS = ("fe_model_x", "fe_model_y", "xs_model", "ys_model")


@kernel
def model_step(p, model, chi_m, dt, f_e_out):
    """One sample of the slave model: PD towards ``chi_m``, the model wall, the mass.

    ``model = [x, y, xd, yd]`` advances in place (semi-implicit Euler); ``f_e_out``
    receives the model's contact force at the start of the sample.
    """
    fx, fy = contact_force_xy(p.wall, model[0], model[2])
    f_e_out[0] = fx
    f_e_out[1] = fy
    for i in range(2):
        f = (p.model_stiffness * (chi_m[i] - model[i])
             + p.model_pd_damping * (chi_m[2 + i] - model[2 + i])
             - f_e_out[i] - p.damping * model[2 + i])
        model[2 + i] += dt * f / p.mass[i]
        model[i] += dt * model[2 + i]


@kernel
def smith_master_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    q = meas[0:2]
    local = p.display.local
    end_effector_state(local, s.local, q, meas[2:4], s.chi)
    d = s.model_fe.shape[0]
    row = k % d
    model_step(p, s.model, s.chi, local.dt, s.f_model)
    # f = f_e_model(k) + [f_e(k - d2) - f_e_model(k - d)]; model_fe[row] holds k - d
    for i in range(2):
        s.f[i] = s.f_model[i]
        if p.correction:
            s.f[i] += rx[i] - s.model_fe[row, i]
        s.model_fe[row, i] = s.f_model[i]
    master_display_force(p.display, s.chi, s.f, force)
    for i in range(2):
        s.f[i] = -force[i]
    gravity_compensated_torque(p.display.theta_g, s.local.J, q, s.f, s.grav, tau)
    for j in range(4):
        tx[j] = s.chi[j]
    log[0] = s.f_model[0]
    log[1] = s.f_model[1]
    log[2] = s.model[0]
    log[3] = s.model[1]


register_half(SmithMasterState, smith_master_step)


def end_effector_mass(arm):
    """Diagonal of ``(J M^-1 J^T)^-1`` at the start pose, with the controllers' model."""
    M = np.zeros((2, 2))
    J = np.zeros((2, 2))
    mass_matrix(np.asarray(arm["theta_model"]), arm["q0"], M)
    jacobian(arm["l1"], arm["l2"], arm["q0"], J)
    return np.diag(np.linalg.inv(J @ np.linalg.solve(M, J.T))).copy()


def build(setup):
    g = setup.gains
    display, mls = make_params(setup, "master")
    mass = (np.full(2, g["model_mass"]) if g["model_mass"] > 0
            else end_effector_mass(setup.slave))
    wall = make_environment(MODELS[setup.environment.model], g["model_wall_x"], g["model_ke"],
                            g["model_be"])
    params = SmithMasterParams(display, float(g["slave_stiffness"]), float(g["slave_damping"]),
                               mass, float(g["model_damping"]), wall, int(bool(g["correction"])))
    d = setup.forward_delay_steps + setup.backward_delay_steps
    state = SmithMasterState(mls, np.zeros(4), np.zeros(2), np.zeros(2), np.zeros(4),
                             np.zeros((d, 2)), np.zeros(2))
    master = ControllerHalf("master", params, state, tx_width=4, signals=SIGNALS)
    sp, sls = make_params(setup, "slave")
    slave = ControllerHalf("slave", sp, PositionForceSlaveState(sls, np.zeros(4), np.zeros(2),
                                                                 np.zeros(2)), tx_width=2)
    return master, slave


SPEC = ControllerSpec(
    name="smith",
    description="Smith predictor: position-force with a fixed local model of the slave and "
                "its environment, corrected by the delayed measured force",
    keys=KEYS,
    build=build,
    reference="Smith, ISA J. 6(2) 1959; Hokayem & Spong, Automatica 42 (2006)",
)
