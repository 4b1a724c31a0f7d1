"""teledelay analyze: the transparency probe against physics, and the Z-width sweep.

The probe is model-free; these tests hold it to what the physics of the loop without
delay says (Lawrence 1993's two-port), impedances as force over velocity (N s/m):

- in contact, at low frequency, position-force presents the master's damping ``B_m``
  plus the slave's PD ``B_s + K_s/(jw)`` in series with the wall
  ``Z_e = b_e + k_e/(jw)`` (the felt stiffness ``|Z_t| w`` is then the series spring
  ``K_s k_e / (K_s + k_e)``);
- in free motion, the master's own impedance: its task-space inertia and the local
  damping ``B_m`` (the y axis, held by the hand, couples in through the inertia);
- the hybrid matrix at the contact point against the loop linearised by hand about the
  contact pose (:func:`_linear_hybrid`): position-force's ``h12 = 1`` exactly (the force
  comes back through a pure delay), pd-damping's from its PD coupling, across
  0.05-5 Hz; both probe runs of a frequency sit at that pose.
"""

import csv
import math

import numpy as np
import pytest

import teledelay
from teledelay.analysis import (POSE_TOLERANCE, TRANSPARENCY_COLUMNS, phasor, transparency,
                                wall_impedance)
from teledelay.cli import main
from teledelay.scenario import load_scenario

NO_DELAY = {"delay.forward": 0.0, "delay.backward": 0.0}
BAND = np.geomspace(0.05, 5.0, 5)  # Hz: 0.05, 0.158, 0.5, 1.58, 5
LINEAR = ("position-force", "pd-damping")


@pytest.fixture(scope="module")
def contact():
    """The contact probe of both linear schemes over BAND at zero delay (default settle)."""
    return {c: transparency("paper-fig3", controller=c, overrides=NO_DELAY, frequencies=BAND)
            for c in LINEAR}


def _contact_pose(sc):
    """The static equilibrium in contact, by hand: ``(x_m, x_s)`` along x (m).

    At rest every damper is idle and the force balance is of springs: the hand
    ``K_h (x_op - x_m)`` on the master against what the controller shows it, the
    slave's coupling against the wall ``k_e (x_s - wall_x)``::

        position-force:  K_h (x_op - x_m) = f_e / R,  K_s (x_m - x_s) = f_e
        pd-damping:      K_h (x_op - x_m) = K_m (x_m - x_s),  K_s (x_m - x_s) = f_e
    """
    g, op, env = sc["controller"], sc["operator"], sc["environment"]
    kh, x_op, ke, wall = op["kh"], op["target"][0], env["ke"], env["wall_x"]
    km = g.get("master_stiffness")
    ks = g["slave_stiffness"]
    # unknowns x_m, x_s, f_e
    if g["name"] == "position-force":
        A = [[kh, 0.0, 1.0 / g["force_scale"]], [ks, -ks, -1.0], [0.0, ke, -1.0]]
    else:
        A = [[kh + km, -km, 0.0], [ks, -ks, -1.0], [0.0, ke, -1.0]]
    xm, xs, _ = np.linalg.solve(A, [kh * x_op, 0.0, ke * wall])
    return xm, xs


def _task_inertia(sc, side, x):
    """``Lambda = (J M^-1 J^T)^-1`` of ``side``'s true arm with its end effector displaced
    by ``(x, 0)`` from the start pose."""
    a = sc[side]
    arm = teledelay.TwoLinkArm(a["m1"], a["m2"], a["l1"], a["l2"])
    q = arm.inverse_kinematics(np.array(a["start"]) + [x, 0.0], a["elbow"])
    J, M = arm.jacobian(q), arm.mass_matrix(q)
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


def _linear_hybrid(sc, f, lam_m, lam_s):
    """``H(jw)`` of the loop linearised about the contact pose at zero delay, by hand.

    Both arms, gravity compensated exactly, are their task-space inertia at the pose
    (the velocity terms are of second order about rest), planar (x, y)::

        master:  jw Lam_m V_m = F_h - F_m        slave:  jw Lam_s V_s = F_s - [F_e, 0]

    with the hand on the master's y, ``F_hy = -(K_h/(jw) + B_h) V_my`` (x is the port),
    and the controllers' forces, computed at the samples and held (``z_h = e^{-jwT/2}``),
    from what the other side sent one sample before (``z_1 = e^{-jwT}``, a zero delay)::

        position-force:  F_m = z_h (z_1 [F_e, 0] / R + B_m V_m)
                         F_s = z_h (K_s (z_1 X_m - X_s) + B_s (z_1 V_m - V_s))
        pd-damping:      F_m = z_h (K_m (X_m - z_1 X_s) + B_m V_m)
                         F_s = -z_h (K_s (X_s - z_1 X_m) + B_s V_s)

    (``X = V/(jw)``). ``[F_h; -V_s] = H [V_m; F_e]``: each column solves the four
    equations for ``V_my, V_sx, V_sy, F_hx`` with ``(V_mx, F_e)`` = (1, 0), (0, 1).
    Position-force's ``h12`` is then ``z_h z_1 / R``: 1 in magnitude at every frequency.
    """
    g, op = sc["controller"], sc["operator"]
    s = 2j * math.pi * f
    dt = sc["simulation"]["dt"]
    z1, zh = np.exp(-s * dt), np.exp(-0.5 * s * dt)

    def residual(u, v, fe):
        vm, vs = np.array([v, u[0]]), np.array([u[1], u[2]])
        xm, xs = vm / s, vs / s
        fh = np.array([u[3], -(op["kh"] / s + op["bh"]) * vm[1]])
        e = np.array([fe, 0.0])
        if g["name"] == "position-force":
            fm = zh * (z1 * e / g["force_scale"] + g["master_damping"] * vm)
            fs = zh * (g["slave_stiffness"] * (z1 * xm - xs)
                       + g["slave_damping"] * (z1 * vm - vs))
        else:
            fm = zh * (g["master_stiffness"] * (xm - z1 * xs) + g["master_damping"] * vm)
            fs = -zh * (g["slave_stiffness"] * (xs - z1 * xm) + g["slave_damping"] * vs)
        return np.concatenate([s * lam_m @ vm - fh + fm, s * lam_s @ vs - fs + e])

    H = np.zeros((2, 2), complex)
    for col, (v, fe) in enumerate(((1.0, 0.0), (0.0, 1.0))):
        r0 = residual(np.zeros(4, complex), v, fe)
        A = np.column_stack([residual(np.eye(4, dtype=complex)[i], v, fe) - r0
                             for i in range(4)])
        u = np.linalg.solve(A, -r0)
        H[:, col] = [u[3], -u[1]]
    return H


def _linear_model(controller):
    sc = load_scenario("paper-fig3", controller=controller, overrides=NO_DELAY)
    xm, xs = _contact_pose(sc)
    lam_m, lam_s = _task_inertia(sc, "master", xm), _task_inertia(sc, "slave", xs)
    return sc, (xm, xs), np.array([_linear_hybrid(sc, f, lam_m, lam_s) for f in BAND])


def test_phasor_reads_amplitude_and_phase_over_whole_periods():
    f = 0.7
    t = np.arange(0.0, 10.0, 0.001)
    x = 0.3 * np.sin(2 * math.pi * f * t + 0.4) + 2.0 + 0.01 * t
    X = phasor(t, x, f, 0.0, 10.0 / 7.0 * 7)
    assert abs(X) == pytest.approx(0.3, rel=1e-6)
    assert np.angle(X) == pytest.approx(0.4, abs=1e-6)


def test_contact_low_frequency_is_the_slave_pd_in_series_with_the_wall(contact):
    res = contact["position-force"]
    assert res["notes"] == []
    f, zt, ze = res["frequency"][0], res["zt"][0], res["ze"][0]
    assert f == pytest.approx(0.05)
    w = 2 * math.pi * f
    # the wall as force over velocity: b_e + k_e/(jw), 95.5 N s/m at -89.4 deg
    assert ze == pytest.approx(1.0 + 30.0 / (1j * w), rel=1e-12)
    assert abs(ze) == pytest.approx(95.50, abs=0.01)
    assert math.degrees(np.angle(ze)) == pytest.approx(-89.40, abs=0.01)
    # in the same unit, the operator is presented with the master's damping B_m plus the
    # slave PD B_s + K_s/(jw) in series with the wall (the arms' inertia is negligible)
    bm, bs, ks = 5.0, 2.0, 20.0  # master_damping, slave_damping, slave_stiffness
    zpd = bs + ks / (1j * w)
    expected = bm + zpd * ze / (zpd + ze)  # 38.65 N s/m at -81.2 deg
    assert abs(zt - expected) / abs(expected) < 0.01  # measured 0.12 %: 38.62 at -81.3 deg
    assert abs(zt) / abs(ze) == pytest.approx(0.40, abs=0.01)  # softer than the wall
    series = ks * 30.0 / (ks + 30.0)
    assert abs(zt) * w == pytest.approx(series, rel=0.03)  # felt stiffness 12.13 against 12.0
    h = res["h"][0]
    assert abs(h[0, 1]) == pytest.approx(1.0, rel=0.02)  # force reflected with R = 1
    assert h[1, 0].real == pytest.approx(-1.0, rel=0.02)  # the slave follows the master


@pytest.mark.parametrize("controller", LINEAR)
def test_both_contact_runs_sit_at_the_hand_derived_contact_pose(contact, controller):
    res = contact[controller]
    assert res["notes"] == []
    _, (xm, xs), _ = _linear_model(controller)  # 0.1576, 0.1471 / 0.1640, 0.1460 m
    for f in BAND:
        a, b = res["pose"][(f, "contact")], res["pose"][(f, "second-wall")]
        assert np.max(np.abs(a - b)) < POSE_TOLERANCE  # 0.1 mm; measured about 1 um
        for pose in (a, b):
            assert abs(pose[0] - xm) < 1e-3 and abs(pose[2] - xs) < 1e-3  # x_m, x_s
            assert abs(pose[1]) < 1e-3 and abs(pose[3]) < 1e-3  # y held at 0


@pytest.mark.parametrize("controller", LINEAR)
def test_hybrid_matrix_is_the_linearised_loop_across_the_band(contact, controller):
    """Every entry of H within 1 % (complex) of the hand linearisation, 0.05-5 Hz
    (measured: 0.11 % at most for position-force, 0.42 % for pd-damping's h12 at 5 Hz)."""
    res = contact[controller]
    assert res["notes"] == []
    _, _, model = _linear_model(controller)
    for f, h, hl in zip(BAND, res["h"], model):
        assert np.all(np.abs(h - hl) <= 0.01 * np.abs(hl)), (f, h, hl)
    if controller == "position-force":  # the force comes back through a pure delay
        assert np.abs(res["h"][:, 0, 1]) == pytest.approx(np.ones(BAND.size), abs=1e-3)
        assert np.abs(model[:, 0, 1]) == pytest.approx(np.ones(BAND.size), abs=1e-4)
    else:  # the PD coupling filters the contact force: 0.98 at 0.05 Hz, 0.042 at 5 Hz
        assert abs(res["h"][-1, 0, 1]) == pytest.approx(0.0416, abs=0.001)


@pytest.mark.parametrize("controller", LINEAR)
def test_zt_is_the_hybrid_matrix_closed_by_the_wall_in_one_unit(contact, controller):
    """``Z_t = h11 - h12 h21 Z_e / (1 + h22 Z_e)`` with the linearised H and the wall as
    force over velocity: Z_t and Z_e are in one unit, N s/m, across the band."""
    res = contact[controller]
    _, _, model = _linear_model(controller)
    ze = wall_impedance(30.0, 1.0, BAND)
    assert res["ze"] == pytest.approx(ze, rel=1e-12)
    closed = model[:, 0, 0] - model[:, 0, 1] * model[:, 1, 0] * ze / (1 + model[:, 1, 1] * ze)
    assert np.all(np.abs(res["zt"] - closed) <= 0.01 * np.abs(closed))


def test_free_motion_is_the_masters_own_impedance():
    freqs = np.array([0.5, 5.0])
    res = transparency("paper-fig3", controller="position-force", overrides=NO_DELAY,
                       frequencies=freqs, point="free", settle=3.0)
    assert res["notes"] == []
    # the master's task-space inertia at the operating point (start + x_op)
    arm = teledelay.TwoLinkArm()
    q = arm.inverse_kinematics(np.array([-0.1, 0.25]) + res["x_op"])
    J, M = arm.jacobian(q), arm.mass_matrix(q)
    lam = np.linalg.inv(J @ np.linalg.solve(M, J.T))
    bm, kh, bh, dt = 5.0, 5.0, 0.7, 0.001  # master_damping, the hand, simulation.dt
    for f, zt, h11 in zip(freqs, res["zt"], res["h"][:, 0, 0]):
        w = 2 * math.pi * f
        # the damper acts on the sampled velocity, held: half a sample late
        Z = 1j * w * lam + bm * np.exp(-0.5j * w * dt) * np.eye(2)
        zyy = Z[1, 1] + bh + kh / (1j * w)  # y: the hand holds the master there
        expected = Z[0, 0] - Z[0, 1] * Z[1, 0] / zyy
        assert abs(zt - expected) / abs(expected) < 0.02
        assert zt.real == pytest.approx(bm, rel=0.10)
        assert h11 == pytest.approx(zt)  # F_e = 0: h11 is the free-motion impedance
    assert np.all(np.isnan(res["h"][:, :, 1]))  # h12, h22: no force on a free slave
    assert np.all(np.isfinite(res["h"][:, :, 0]))


def test_plot_draws_zt_and_ze_in_one_unit(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from teledelay.analysis import plot_transparency

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to look at
    f = np.array([0.05, 5.0])
    res = {"frequency": f, "zt": np.array([38.6 - 5.8j, 6.0 + 2.5j]), "controller": "x",
           "point": "contact", "ke": 30.0, "be": 1.0, "x_op": np.array([0.2, 0.0])}
    plot_transparency([res], tmp_path / "t.png")
    ax = figures[0].axes[0]
    assert ax.get_ylabel() == "impedance |F/V| (N s/m)"
    wall = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    assert len(wall) == 1
    fd, zd = wall[0].get_data()
    assert zd == pytest.approx(np.abs(wall_impedance(30.0, 1.0, fd)))
    assert zd[0] == pytest.approx(95.50, abs=0.01)  # force over velocity at 0.05 Hz


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_cli_writes_transparency_csv_and_png(tmp_path, capsys):
    out = tmp_path / "tr"
    assert main(["analyze", "paper-fig3", "--controller", "position-force", "--frequencies",
                 "0.5,2", "--count", "2", "--settle", "3", "--set", "delay.forward=0",
                 "--set", "delay.backward=0", "--out", str(out)]) == 0
    rows = _rows(out / "transparency.csv")
    assert tuple(rows[0]) == TRANSPARENCY_COLUMNS
    assert len(rows) == 3
    assert float(rows[1][0]) == pytest.approx(0.5) and float(rows[2][0]) == pytest.approx(2.0)
    assert all(math.isfinite(float(v)) for r in rows[1:] for v in r)
    # Z_e = b_e + k_e/(jw), N s/m: 9.60 N s/m at -84.0 deg at 0.5 Hz
    assert float(rows[1][3]) == pytest.approx(math.hypot(1.0, 30.0 / (2 * math.pi * 0.5)))
    assert float(rows[1][4]) == pytest.approx(-math.degrees(math.atan(30.0 / math.pi)))
    assert (out / "transparency.png").stat().st_size > 0
    assert "wrote" in capsys.readouterr().out


def test_cli_several_controllers_add_a_controller_column(tmp_path):
    out = tmp_path / "tr2"
    assert main(["analyze", "paper-fig3", "--controllers", "position-force,pd-damping",
                 "--frequencies", "1,1", "--count", "1", "--settle", "3", "--point", "free",
                 "--out", str(out)]) == 0
    rows = _rows(out / "transparency.csv")
    assert tuple(rows[0]) == ("controller",) + TRANSPARENCY_COLUMNS
    assert [r[0] for r in rows[1:]] == ["position-force", "pd-damping"]
    header = rows[0]
    for r in rows[1:]:
        assert float(r[header.index("ze_mag")]) == 0.0  # |Z_e| in free motion
        assert math.isnan(float(r[header.index("h12_mag")]))  # not identified in free motion
        assert math.isnan(float(r[header.index("h22_mag")]))
        assert math.isfinite(float(r[header.index("h11_mag")]))


@pytest.mark.parametrize("args, needle", [
    (["--frequencies", "5,0.1"], "--frequencies"),
    (["--frequencies", "abc"], "--frequencies"),
    (["--frequencies", "0.1,400"], "--frequencies"),
    (["--frequencies", ""], "--frequencies"),
    (["--frequencies", " "], "--frequencies"),
    (["--settle", "1e12"], "--settle"),
    (["--settle", "1e5", "--frequencies", "0.001,1"], "--settle"),
    (["--settle", "0"], "--settle"),
    (["--wait", "1e12"], "--wait"),
    (["--wait", "-1"], "--wait"),
    (["--zwidth", "--wait", "3"], "--wait"),
    (["--amplitude", "-1"], "--amplitude"),
    (["--count", "0"], "--count"),
    (["--point", "wall"], "--point"),
    (["--controller", "adaptive", "--controllers", "tdpa"], "--controllers"),
    (["--controllers", "nope"], "nope"),
    (["--set", "environment.model=free"], "environment.model"),
    (["--set", "operator.target=[0.1, 0.0]"], "operator.target"),
    (["--zwidth", "--frequencies", "0.1,1"], "--frequencies"),
    (["--zwidth", "--grid", "2"], "--grid"),
    (["--zwidth", "--ke", ""], "--ke"),
    (["--zwidth", "--grid", ""], "--grid"),
    (["--zwidth", "--set", "environment.ke=50"], "environment.ke"),
    (["--scheduler", "tcp://x:1"], "--scheduler"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    try:
        code = main(["analyze", "paper-fig3", "--out", str(out)] + args)
    except SystemExit as exc:  # argparse's own refusals (--point wall)
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not out.exists()


def test_zwidth_tiny_grid(tmp_path, capsys):
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    out = tmp_path / "zw"
    assert main(["analyze", "paper-fig3", "--zwidth", "--controllers", "position-force",
                 "--ke", "20,2000", "--be", "0.5,5", "--grid", "2,2", "--workers", "1",
                 "--set", "simulation.duration=8", "--out", str(out)]) == 0
    table = pq.read_table(out / "zwidth.parquet").to_pydict()
    assert len(table["controller"]) == 4
    assert sorted(set(table["environment.ke"])) == [20.0, 2000.0]
    assert sorted(set(table["environment.be"])) == [0.5, 5.0]
    assert (out / "zwidth.png").stat().st_size > 0
    assert "position-force" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["--frequencies", ""], "--frequencies: expected two numbers A,B, got ''"),
    (["--settle", "1e12"], "--settle: 1e+12 s makes the 0.05 Hz probe"),
])
def test_command_line_refuses_in_one_line_naming_the_option(tmp_path, args, needle):
    """From a shell, as typed: ``--frequencies ''`` is not the default band, and a
    ``--settle`` too long is the option's fault, not ``simulation.duration``'s."""
    import subprocess
    import sys

    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "teledelay.cli", "analyze", "paper-fig3",
                           "--out", str(out)] + args, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0], proc.stderr
    assert "simulation.duration" not in err[0]
    assert not out.exists()
