"""A controller added as ``docs/controllers.md`` says: one module and one registry line.

The module below is the whole controller (a slave PD on the master's delayed position,
a damped master that reflects the contact force it receives: position-force in a dozen
lines). Registering it is the one line ``CONTROLLERS[SPEC.name] = SPEC`` (done here with
``monkeypatch``); nothing else in the package is touched, and ``simulate``, the
scenario keys, ``Simulator`` and ``controller_halves`` take it from there.
"""

from collections import namedtuple

import numba
import numpy as np
import pytest

import teledelay
from teledelay import simulation
from teledelay._jit import kernel
from teledelay.controllers import CONTROLLERS, ControllerHalf, ControllerSpec
from teledelay.controllers.base import register_half
from teledelay.controllers.local import (end_effector_state, gravity_compensated_torque,
                                         gravity_parameters, make_kinematics)
from teledelay.keys import Key
from teledelay.signals import Layout

# ----------------------------------------------------------------- the controller's module

KEYS = (Key("stiffness", "float", 20.0, "slave PD stiffness, N/m"),
        Key("damping", "float", 4.0, "master and slave damping, N s/m"))

Params = namedtuple("Params", ["local", "theta_g", "K", "B", "master", "rx"])
State = namedtuple("State", ["local", "chi", "f"])


@kernel
def example_step(p, s, k, meas, rx, rx_step, tau, force, tx, log):
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    for i in range(L):
        if p.master:  # f_m: the delayed contact force, and damping
            force[i] = rx[p.rx + i] + p.B * s.chi[L + i]
            s.f[i] = -force[i]
            tx[i] = s.chi[i]
        else:  # f_s: a PD towards the master's delayed position
            force[i] = p.K * (rx[p.rx + i] - s.chi[i]) - p.B * s.chi[L + i]
            s.f[i] = force[i]
            tx[i] = meas.force[i]
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)
    log[0] = s.chi[0]


register_half(State, example_step)


def build(setup):
    halves = []
    for side, arm in (("master", setup.master), ("slave", setup.slave)):
        l = setup.l
        sends = Layout([("x_m", l)]) if side == "master" else Layout([("f_e", l)])
        receives = Layout([("f_e", l)]) if side == "master" else Layout([("x_m", l)])
        lp, ls = make_kinematics(arm, setup.dt)
        g = setup.gains
        params = Params(lp, gravity_parameters(arm, "exact"), float(g["stiffness"]),
                        float(g["damping"]), side == "master", 0)
        halves.append(ControllerHalf(side, params, State(ls, np.zeros(2 * l), np.zeros(l)),
                                     sends=sends, receives=receives, n=arm.n, l=l,
                                     signals=(f"x_{side}",)))
    return tuple(halves)


SPEC = ControllerSpec(name="example", description="a test's own position-force", keys=KEYS,
                      build=build)

# ----------------------------------------------------------------- the tests


_UNCACHED = {}


@pytest.fixture
def registered(monkeypatch):
    """The one registry line, and the schedule compiled for this process only: a cached
    loop would keep this module's types in the package's compile cache, where a process
    that cannot import this test module would meet them."""
    monkeypatch.setitem(CONTROLLERS, SPEC.name, SPEC)
    if "run_samples" not in _UNCACHED:
        from teledelay import _jit, schedule

        options = {k: v for k, v in _jit.options("kernel").items() if k != "cache"}
        _UNCACHED["run_samples"] = numba.njit(**options)(schedule.run_samples.py_func)
    monkeypatch.setattr(simulation, "run_samples", _UNCACHED["run_samples"])


def test_a_new_controller_runs_from_its_module_and_one_registry_line(registered):
    res = teledelay.simulate("paper-fig3", controller="example",
                             overrides={"simulation.duration": 6.0, "delay.forward": 0.05,
                                        "delay.backward": 0.05})
    assert res.stable and res.metrics["controller"] == "example"
    # the slave stops at the wall (0.14 m) and the master feels what it pushes with
    assert res.metrics["max_penetration"] > 0.0
    assert res.metrics["steady_fex"] == pytest.approx(res.metrics["steady_fmx"], rel=0.02)
    np.testing.assert_array_equal(res.trace["x_master"], res.trace["xm"])  # its own signal
    # its keys are the scenario's, refused by name like every other
    with pytest.raises(teledelay.ScenarioError, match=r"^controller\.stiffness: "):
        teledelay.simulate("paper-fig3", controller="example",
                           overrides={"controller.stiffness": "stiff"})


def test_the_new_controller_advances_in_pieces_as_in_one_call(registered):
    overrides = {"simulation.duration": 1.0}
    whole = teledelay.simulate("paper-fig3", controller="example", overrides=overrides)
    sim = teledelay.Simulator("paper-fig3", controller="example", overrides=overrides)
    for _ in range(7):
        sim.advance(143)
    pieces = sim.advance().result()
    for name in ("xs", "fmx", "fex", "x_slave"):
        np.testing.assert_array_equal(pieces.trace[name], whole.trace[name])
