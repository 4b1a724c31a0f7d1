"""The arm protocol: each arm type an immutable model and per-user data.

For every type of the table, on a shipped scenario's arm: the model is never written by
any kernel of the protocol, and two users' data do not disturb each other (what one
user's ``arm_hand`` leaves for its ``arm_plant_accel`` is its own).
"""

import copy

import numpy as np
import pytest

import teledelay
from teledelay.models.arm_setup import arm_setup, plant_parameters, start_dynamics
from teledelay.models.arm_type import KERNELS
from teledelay.models.arms import (ARM_TYPES, arm_dimensions, arm_hand, arm_kinematics,
                                   arm_mass_matrix, arm_plant_accel, arm_regressor,
                                   arm_type, joint_positions, make_arm_data)

SCENARIO = {"two-link": "paper-fig3", "urdf": "planar-3link"}


def test_every_type_has_a_scenario_here_and_every_kernel():
    assert set(ARM_TYPES) == set(SCENARIO)
    for kind in ARM_TYPES.values():
        assert set(kind.kernels) == set(KERNELS)


def _arrays(value):
    """Every array inside a (nested) named tuple, by path."""
    out = {}
    if isinstance(value, np.ndarray):
        out[""] = value
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            for path, a in _arrays(v).items():
                out[f"{i}.{path}"] = a
    return out


def _arm(name):
    sc = teledelay.load_scenario(SCENARIO[name])
    return arm_setup(sc["slave"], 1.0, sc["simulation"]["gravity"])


def _evaluate(arm, data, q, qd, f):
    """Every kernel of the protocol at ``(q, qd)``: what each returns, in one dict."""
    n, l, p = arm.n, arm.l, arm.p
    x, xd, J, jd = np.zeros(l), np.zeros(l), np.zeros((l, n)), np.zeros(l)
    Y, M, qdd = np.zeros((n, p)), np.zeros((n, n)), np.zeros(n)
    arm_kinematics(arm.model, data, arm.x0, q, qd, x, xd, J, jd)
    arm_regressor(arm.model, data, q, qd, np.ones(n), Y)
    arm_mass_matrix(arm.model, data, np.ascontiguousarray(arm.theta_base), q, M)
    arm_hand(arm.model, data, arm.x0, q, qd, x, xd, J)
    return dict(x=x, xd=xd, J=J, jd=jd, Y=Y, M=M, data=data, qdd=qdd,
                theta=plant_parameters(arm), tau=np.zeros(n), f=f)


@pytest.mark.parametrize("name", sorted(SCENARIO))
def test_the_model_is_never_written_and_each_users_data_is_its_own(name):
    arm = _arm(name)
    assert arm_type(arm.model) is ARM_TYPES[name] and arm.kind == name
    assert arm_dimensions(arm.model) == (arm.n, arm.l, arm.p)
    before = {k: v.copy() for k, v in _arrays(arm.model).items()}
    rng = np.random.default_rng(1)
    q1 = arm.q0 + 0.1 * rng.standard_normal(arm.n)
    q2 = arm.q0 - 0.2 * rng.standard_normal(arm.n)
    qd = rng.standard_normal(arm.n)
    f = rng.standard_normal(arm.l)

    def accel(got, q):
        arm_plant_accel(arm.model, got["data"], got["theta"], q, qd, got["tau"], -1.0,
                        got["f"], got["J"], got["qdd"])
        return got["qdd"].copy()

    alone = accel(_evaluate(arm, make_arm_data(arm.model), q1, qd, f), q1)
    first = _evaluate(arm, make_arm_data(arm.model), q1, qd, f)
    _evaluate(arm, make_arm_data(arm.model), q2, qd, f)  # another user, elsewhere
    assert np.array_equal(accel(first, q1), alone)  # what the first user left is its own
    for key, value in _arrays(arm.model).items():
        assert np.array_equal(value, before[key]), f"the model's {key} was written"
    # the drawing and the start dynamics make their own data too
    positions = joint_positions(arm.model, q1)
    assert positions.shape[1] == 3 and np.all(np.isfinite(positions))
    M, J = start_dynamics(arm)
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0) and J.shape == (arm.l,
                                                                                       arm.n)


def test_an_unknown_model_is_refused_by_name():
    with pytest.raises(ValueError, match="not an arm model of a known type"):
        arm_type(copy.copy((0.2, 0.2)))
    with pytest.raises(ValueError, match="the types: two-link, urdf"):
        arm_type("gantry")
