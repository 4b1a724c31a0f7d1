"""The classical schemes' posture torque of a redundant arm: passive, and shown to be.

docs/derivation.md, section 9 ("The posture torque of the classical schemes"):
``tau_0 = W_hat (beta K_p (I - J^+ J)(q_p - q) - K_d qd)`` (9.1)-(9.2), ``W_hat = M_hat -
J^T (J M_hat^-1 J^T)^-1 J``, the spring fed by a tank (9.5)-(9.6), so that
the energy the term gives the arm never exceeds the tank's capacity (9.7). The law it
replaced as the default, ``M_hat (I - J^+ J) (K_p (q_p - q) - K_d qd)`` (9.8,
``posture_law = "euclidean"``), has a damper that injects energy.

Each check is made beside the Euclidean law on the same states, and asserts that the
Euclidean law fails it: the test goes red if the passive law is undone.
"""

import numpy as np
import pytest

pytest.importorskip("pinocchio")  # the redundant arms are URDF arms

import teledelay  # noqa: E402
from teledelay.controllers.local import (LocalParams, end_effector_state,  # noqa: E402
                                         gravity_compensated_torque, gravity_parameters,
                                         make_kinematics)
from teledelay.scenario import load_scenario  # noqa: E402
from teledelay.models.urdf_type import urdf_arm  # noqa: E402

CLASSICAL = ("pd-damping", "position-force", "position-position", "wave-variable", "tdpa",
             "smith")
RAMP = 0.1  # TANK_RAMP of controllers/local.py, (9.5)


def _arm(scenario, side="slave"):
    sc = load_scenario(scenario, controller="pd-damping")
    setup = teledelay.simulation.build_loop(sc).setup
    arm = getattr(setup, side)
    return sc, setup, arm, urdf_arm(sc[side], sc["simulation"]["gravity"], where=side)


def _posture_torque(law, M, J, spring, qd, kd):
    """(9.1)-(9.2) or (9.8) in NumPy, with the model's mass matrix ``M``; ``spring`` is
    ``beta K_p (q_p - q)`` (passive) or ``K_p (q_p - q)`` (Euclidean)."""
    euclid = np.eye(J.shape[1]) - np.linalg.pinv(J) @ J  # I - J^+ J
    if law == "passive":
        a = euclid @ spring - kd * qd
        return M @ a - J.T @ np.linalg.solve(J @ np.linalg.solve(M, J.T), J @ a)
    return M @ euclid @ (spring - kd * qd)


@pytest.mark.parametrize("scenario", ["planar-3link", "panda-wall"])
def test_the_posture_damper_dissipates_and_the_euclidean_one_does_not(scenario):
    """(9.4): the damper alone (``K_p = 0``) has power ``-K_d (N qd)^T M_hat (N qd) <= 0``
    at every state, with the model right or off by the mass scale; the Euclidean law's
    damper gives the arm energy at some of the same states. Both leave the tip alone
    (9.3), and the kernel is (9.2) to rounding."""
    sc, setup, arm, robot = _arm(scenario)
    chi, f, tau = np.zeros(2 * arm.l), np.zeros(arm.l), np.zeros(arm.n)
    for which in ("exact", "model"):
        theta = gravity_parameters(arm, which)
        power = {}
        for law in ("passive", "euclidean"):
            lp, ls = make_kinematics(arm, setup.dt, 0.0, 10.0, posture_law=law,
                                     posture_energy=np.inf)
            rng = np.random.default_rng(3)
            p, tip = [], []
            for _ in range(100):
                q = arm.posture + rng.uniform(-0.5, 0.5, arm.n)
                qd = rng.uniform(-1.0, 1.0, arm.n)
                end_effector_state(lp, ls, q, qd, chi)
                gravity_compensated_torque(lp, ls, theta, q, qd, f, tau)
                tau0 = tau - ls.grav
                M = robot.mass_matrix(q)
                scale = qd @ M @ qd
                p.append(qd @ tau0 / scale)
                qdd = np.linalg.solve(M, tau0)
                tip.append(np.abs(robot.jacobian(q) @ qdd).max() / np.abs(qdd).max())
                Mhat = M if which == "exact" else sc["uncertainty"]["mass_scale"] * M
                expected = _posture_torque(law, Mhat, robot.jacobian(q), 0.0 * q, qd, 10.0)
                assert np.allclose(tau0, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
            power[law] = np.array(p)
            assert max(tip) < 1e-9, (law, which, max(tip))  # (9.3)
        assert power["passive"].max() <= 1e-12, power["passive"].max()  # (9.4)
        # the Euclidean damper injects energy (at 18 % of the Panda states, 31 % on planar-3link)
        assert power["euclidean"].max() > 0.1, power["euclidean"].max()
        assert (power["euclidean"] > 0).mean() > 0.05


def _local_of(params):
    """The LocalParams inside a half's parameters (or None)."""
    for value in params:
        if isinstance(value, LocalParams):
            return value
        if isinstance(value, tuple) and hasattr(value, "_fields"):
            found = _local_of(value)
            if found is not None:
                return found
    return None


@pytest.mark.parametrize("controller", CLASSICAL)
def test_every_classical_scheme_runs_the_passive_law_by_default(controller):
    loop = teledelay.simulation.build_loop(load_scenario("planar-3link", controller=controller))
    for half in (loop.master, loop.slave):
        lp = _local_of(half.params)
        assert lp is not None and lp.posture_law == 0 and lp.posture_energy == 1.0
        assert lp.posture_stiffness == 25.0 and lp.posture_damping == 10.0


def test_the_paper_arms_have_no_posture_term():
    """``n = l``: ``tau = g + J^T f`` exactly, whatever the law, and the tank untouched."""
    sc = load_scenario("paper-fig3", controller="pd-damping")
    setup = teledelay.simulation.build_loop(sc).setup
    arm = setup.slave
    theta = gravity_parameters(arm, "exact")
    rng = np.random.default_rng(1)
    chi, tau = np.zeros(4), np.zeros(2)
    for law in ("passive", "euclidean"):
        lp, ls = make_kinematics(arm, setup.dt, 25.0, 10.0, posture_law=law)
        for _ in range(3):
            q, qd, f = arm.q0 + rng.uniform(-0.2, 0.2, 2), rng.normal(size=2), rng.normal(size=2)
            end_effector_state(lp, ls, q, qd, chi)
            gravity_compensated_torque(lp, ls, theta, q, qd, f, tau)
            assert np.allclose(tau, ls.grav + ls.J.T @ f, rtol=1e-14, atol=1e-15)
        assert ls.tank[0] == 1.0 and ls.has_null[0] == 0


def _run_balance(scenario, energy, seconds, offset=0.0):
    """A pd-damping run with the passive posture law of capacity ``energy`` on both arms,
    stepped one sample at a time. Returns, per arm, the energy the posture term gave
    over each period, from the plant's joints and the torque (9.2) re-evaluated in
    NumPy (true mass matrix, the run's ``gravity = "exact"``), its damper's share, the
    same for the Euclidean damper at the same states, and the tank the controller kept."""
    sc = load_scenario(scenario, controller="pd-damping",
                       overrides={"simulation.duration": seconds})
    loop = teledelay.simulation.build_loop(sc)
    setup, g = loop.setup, loop.setup.gains
    arms = {}
    for side, half, arm in (("master", loop.master, setup.master),
                            ("slave", loop.slave, setup.slave)):
        lp, ls = make_kinematics(arm, setup.dt, g["posture_stiffness"], g["posture_damping"],
                                 posture_law="passive", posture_energy=energy)
        half.params = half.params._replace(local=lp)
        half.state = half.state._replace(local=ls)
        arms[side] = (arm, ls, urdf_arm(sc[side], sc["simulation"]["gravity"], where=side))
    sim = teledelay.simulation.Simulator(loop)
    plants = {"master": sim.master_plant, "slave": sim.slave_plant}  # y = [q, qd] each
    for side, (arm, ls, robot) in arms.items():  # start off the posture, tip where it was
        null = np.linalg.svd(robot.jacobian(arm.q0))[2][-1]
        plants[side].data.y[:arm.n] += offset * null
    kp, kd = g["posture_stiffness"], g["posture_damping"]
    rec = {side: {"E": [], "Ed": [], "Ed_euclid": [], "tank": [], "beta": [], "mismatch": 0.0}
           for side in arms}
    while not sim.done:
        y = {side: p.data.y.copy() for side, p in plants.items()}
        sim.advance(1)
        for side, (arm, ls, robot) in arms.items():
            n, y0, y1 = arm.n, y[side], plants[side].data.y
            q, qd, dq = y0[:n], y0[n:], y1[:n] - y0[:n]
            tank = ls.tank[0]  # T_k: booked up to the last period, used for beta_k
            beta = 1.0 if energy == np.inf else min(1.0, max(0.0, tank / (RAMP * energy)))
            M, J = robot.mass_matrix(q), robot.jacobian(q)
            spring = beta * kp * (arm.posture - q)
            tau0 = _posture_torque("passive", M, J, spring, qd, kd)
            damper = _posture_torque("passive", M, J, 0.0 * q, qd, kd)
            euclid = _posture_torque("euclidean", M, J, 0.0 * q, qd, kd)
            r = rec[side]
            r["mismatch"] = max(r["mismatch"], np.abs(tau0 - ls.tau_null).max())
            r["E"].append(tau0 @ dq)
            r["Ed"].append(damper @ dq)
            r["Ed_euclid"].append(euclid @ dq)
            r["tank"].append(tank)
            r["beta"].append(beta)
    assert sim.status == 0
    return {side: {k: np.array(v) if isinstance(v, list) else v for k, v in r.items()}
            for side, r in rec.items()}


@pytest.fixture(scope="module")
def unlimited():
    """The same run with no tank (``posture_energy = inf``): what the spring alone gives."""
    return _run_balance("planar-3link", np.inf, SECONDS, OFFSET)


SECONDS, OFFSET, SMALL = 8.0, 0.3, 5e-5  # run length (s), start off the posture (rad), J


@pytest.mark.parametrize("energy", [1.0, SMALL])
def test_the_posture_term_never_gives_the_arm_more_than_its_tank(energy, unlimited):
    """(9.7) on a planar-3link pd-damping run (the paper's step, wall and 0.4 s delays,
    both arms started 0.3 rad off their posture along the null space): the energy the
    posture term gave each arm up to any sample, summed from the plant's joint motion
    and the torque re-evaluated in NumPy, is at most the tank's decrease, hence at most
    its capacity ``T_bar``. With ``T_bar = 5e-5`` J the spring alone (no tank) gives the
    master 3.2e-4 J and the slave 6.9e-5 J: the tank fades it and the bound holds. The
    damper's energy over every period is negative to rounding; the Euclidean damper's,
    at the same states, is positive over some periods (4 % to 10 % here), by up to as much
    as it dissipates at most."""
    rec = _run_balance("planar-3link", energy, SECONDS, OFFSET)
    for side, r in rec.items():
        given = np.cumsum(r["E"])  # given[k] = W_k+1 = sum_{j <= k} tau_0,j^T (q_j+1 - q_j)
        assert r["mismatch"] < 1e-12, r["mismatch"]  # the kernel is (9.1)-(9.2)
        # the controller's book is the plant's energy: T_k+1 = min(T_bar, T_k - E_k) (9.6)
        booked = np.minimum(energy, r["tank"][:-1] - r["E"][:-1])
        assert np.allclose(r["tank"][1:], booked, rtol=0, atol=1e-15)
        # (9.7): W_k <= T_0 - T_k <= T_bar, T_k >= 0 to the sampled damper's excess
        assert np.all(given[:-1] <= energy - r["tank"][1:] + 1e-11 * energy)  # rounding
        assert r["tank"].min() > -1e-9 * energy, r["tank"].min()
        assert given.max() <= energy * (1 + 1e-9), (side, given.max())
        # (9.4) per period: the damper dissipates (sampled: to rounding here)
        scale = np.abs(r["Ed"]).max()
        assert r["Ed"].max() <= 1e-5 * scale, r["Ed"].max()
        euclid = r["Ed_euclid"]
        assert (euclid > 1e-3 * np.abs(euclid).max()).mean() > 0.02, side
        assert euclid.max() > 0.2 * np.abs(euclid).max(), side
        assert euclid[euclid > 0].sum() > 1e-5
    if energy == SMALL:  # the tank held the spring back where it alone would pass T_bar
        for side in rec:
            spring_alone = np.cumsum(unlimited[side]["E"]).max()
            assert spring_alone > 1.2 * SMALL, (side, spring_alone)
            assert rec[side]["beta"].min() < 0.8 and rec[side]["tank"].min() < RAMP * SMALL
    else:  # the default tank never held the spring back in this run: the law of no tank
        for side in rec:
            assert np.cumsum(unlimited[side]["E"]).max() < 0.01 * energy
            assert rec[side]["beta"].min() == 1.0
            assert np.array_equal(rec[side]["E"], unlimited[side]["E"])


def test_the_posture_law_is_a_scenario_key_of_the_classical_schemes():
    """``controller.posture_law`` reaches the kernel (the old law runs and gives another
    run), and a law that does not exist is refused naming the key."""
    base = {"simulation.duration": 0.5}
    passive = teledelay.simulate("planar-3link", controller="pd-damping", overrides=base)
    euclid = teledelay.simulate("planar-3link", controller="pd-damping",
                                overrides={**base, "controller.posture_law": "euclidean"})
    assert passive.stable and euclid.stable
    assert passive.metrics["samples"] == euclid.metrics["samples"]
    assert not np.array_equal(passive.trace["qs1"], euclid.trace["qs1"])
    assert any(not np.array_equal(passive.trace[c], euclid.trace[c]) for c in passive.trace)
    with pytest.raises(teledelay.ScenarioError, match=r"^controller\.posture_law"):
        load_scenario("planar-3link", controller="pd-damping",
                      overrides={"controller.posture_law": "nope"})
    for controller in CLASSICAL:  # every classical scheme lists both keys ...
        sc = load_scenario("planar-3link", controller=controller,
                           overrides={"controller.posture_law": "euclidean",
                                      "controller.posture_energy": 2.0})
        loop = teledelay.simulation.build_loop(sc)
        for half in (loop.master, loop.slave):
            lp = _local_of(half.params)
            assert lp.posture_law == 1 and lp.posture_energy == 2.0, controller
    for controller in ("adaptive", "fixed"):  # ... and the paper's local law does not
        with pytest.raises(teledelay.ScenarioError, match=r"^controller\.posture_law"):
            load_scenario("planar-3link", controller=controller,
                          overrides={"controller.posture_law": "euclidean"})


@pytest.mark.parametrize("scenario", ["planar-3link", "panda-wall"])
def test_the_model_mass_matrix_is_the_regressors(scenario):
    """``M_hat`` of the posture law (one CRBA pass on the base parameters) is the mass
    matrix of the regressor, ``M_hat e_j = Y(q, 0, e_j) theta - g(q)``, to rounding."""
    from teledelay.models.arms import arm_mass_matrix, arm_regressor, make_arm_data

    sc, setup, arm, robot = _arm(scenario)
    model, data = arm.model, make_arm_data(arm.model)
    n = arm.n
    rng = np.random.default_rng(5)
    zero, Y, Mhat = np.zeros(n), np.zeros((n, arm.theta_model.size)), np.zeros((n, n))
    worst = 0.0
    for which in ("exact", "model"):
        theta = gravity_parameters(arm, which)
        for _ in range(50):
            q = arm.posture + rng.uniform(-1.0, 1.0, n)
            arm_regressor(model, data, q, zero, zero, Y)
            g = Y @ theta
            columns = np.empty((n, n))
            for j in range(n):
                arm_regressor(model, data, q, zero, np.eye(n)[j], Y)
                columns[:, j] = Y @ theta - g
            arm_mass_matrix(model, data, theta, q, Mhat)
            assert np.array_equal(Mhat, Mhat.T)
            worst = max(worst, np.abs(Mhat - columns).max() / np.abs(columns).max())
    assert worst < 1e-10, worst
