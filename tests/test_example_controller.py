"""A controller added as ``docs/controllers.md`` says: one module and one registry line.

The module below is the whole controller (a slave PD on the master's delayed position,
a damped master that reflects the contact force it receives: position-force in a dozen
lines). Registering it is the one line ``CONTROLLERS[SPEC.name] = SPEC`` (done here with
``monkeypatch``); nothing else in the package is touched, and ``simulate``, the
scenario keys, ``Simulator`` and ``controller_halves`` take it from there.
"""

import pathlib
from collections import namedtuple

import numba
import numpy as np
import pytest

import teledelay
from teledelay._jit import kernel
from teledelay.controllers import CONTROLLERS, ControllerHalf, ControllerSpec
from teledelay.controllers.base import put, register_half
from teledelay.controllers.local import (end_effector_state, gravity_compensated_torque,
                                         gravity_parameters, make_kinematics, xd_index)
from teledelay.keys import Key
from teledelay.signals import Layout, SignalLayout

# ----------------------------------------------------------------- the controller's module

KEYS = (Key("stiffness", "float", 20.0, "slave PD stiffness, N/m"),
        Key("damping", "float", 4.0, "master and slave damping, N s/m"))

Params = namedtuple("Params", ["local", "theta_g", "K", "B", "master", "rx", "tx", "log"])
State = namedtuple("State", ["local", "chi", "f"])


@kernel
def example_step(p, s, io):
    meas, rx, tau, force, tx, log = io.meas, io.rx, io.tau, io.force, io.tx, io.log
    L = force.shape[0]
    end_effector_state(p.local, s.local, meas.q, meas.qd, s.chi)
    for i in range(L):
        if p.master:  # f_m: the delayed contact force, and damping
            force[i] = rx[p.rx.field + i] + p.B * s.chi[xd_index(L, i)]
            s.f[i] = -force[i]
            tx[p.tx.field + i] = s.chi[i]
        else:  # f_s: a PD towards the master's delayed position
            force[i] = p.K * (rx[p.rx.field + i] - s.chi[i]) - p.B * s.chi[xd_index(L, i)]
            s.f[i] = force[i]
    if not p.master:
        put(tx, p.tx.field, meas.force)
    gravity_compensated_torque(p.local, s.local, p.theta_g, meas.q, meas.qd, s.f, tau)
    log[p.log.x] = s.chi[0]


register_half(State, example_step)


def build(setup):
    halves = []
    for side, arm in (("master", setup.master), ("slave", setup.slave)):
        l = setup.l
        sends = Layout([("x_m", l)]) if side == "master" else Layout([("f_e", l)])
        receives = Layout([("f_e", l)]) if side == "master" else Layout([("x_m", l)])
        lp, ls = make_kinematics(arm, setup.dt)
        g = setup.gains
        signals = SignalLayout([("x", (f"x_{side}",))])
        params = Params(lp, gravity_parameters(arm, "exact"), float(g["stiffness"]),
                        float(g["damping"]), side == "master",
                        # one field each way (x_m, f_e): the kernel's "field" on either side
                        receives.single_field_offsets("ExampleOffsets", "field"),
                        sends.single_field_offsets("ExampleOffsets", "field"),
                        signals.offsets("ExampleLog"))
        halves.append(ControllerHalf(side, params, State(ls, np.zeros(2 * l), np.zeros(l)),
                                     sends=sends, receives=receives, n=arm.n, l=l,
                                     signals=signals, local=ls))
    return tuple(halves)


SPEC = ControllerSpec(name="example", description="a test's own position-force", keys=KEYS,
                      build=build)

# ----------------------------------------------------------------- the tests


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(CONTROLLERS, SPEC.name, SPEC)  # the one registry line


def test_a_new_controller_runs_from_its_module_and_one_registry_line(registered):
    res = teledelay.simulate("paper-fig3", controller="example",
                             overrides={"simulation.duration": 6.0, "delay.forward": 0.05,
                                        "delay.backward": 0.05})
    assert res.stable and res.metrics["controller"] == "example"
    # the slave stops at the wall (0.14 m) and the master feels what it pushes with
    assert res.metrics["max_penetration"] > 0.0
    assert res.metrics["steady_fex"] == pytest.approx(res.metrics["steady_fmx"], rel=0.02)
    np.testing.assert_array_equal(res.trace["x_master"], res.trace["xm"])  # its own signal
    # a loop with this module's types is compiled here and never cached: the package's
    # loop index must not name them (a process that cannot import this module would
    # otherwise fail on it, and an edit of this file could run stale machine code)
    from teledelay import _jit, schedule

    sim = teledelay.Simulator("paper-fig3", controller="example")
    assert _jit.foreign_types([numba.typeof(a) for a in sim._arguments(1)])
    index = pathlib.Path(schedule.run_samples._cache._cache_file._index_path)
    assert not index.exists() or b"test_example_controller" not in index.read_bytes()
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
