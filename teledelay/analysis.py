"""Model-free frequency analysis of the closed loop: transparency and Z-width.

Both work by probing the simulated loop, so they apply unchanged to the nonlinear,
adaptive and passivity-based schemes (``docs/comparison.md``, "Transparency and
Z-width").

**Units.** Impedances are force over velocity, ``Z = F / V`` in N s/m, the convention
of the two-port literature (Hannaford, IEEE T-RA 5(4) 1989; Lawrence, IEEE T-RA 9(5)
1993). The wall of eq. (4), ``f_e = k_e p + b_e pd``, is then

    Z_e(jw) = b_e + k_e / (jw)                                         (N s/m)

(95.5 N s/m at -89.4 deg for paper-fig3's wall at 0.05 Hz); the stiffness felt at low
frequency is ``|Z| w`` (N/m).

**Transparency** (:func:`transparency`). The loop is held at a steady operating point
and the operator's hand reference is made to oscillate about it, one run per
frequency. The operating point is where the scenario's hand reference ends (for the
paper's step, ``operator.target``): the probe replaces the reference by the constant
force ``alpha_0 + K_h x_op`` (the same pull as a hand holding ``x_op``) plus a sine of
amplitude ``A`` along the wall normal (x) that starts after ``settle`` seconds (at least
``SETTLE`` s and ``SETTLE_ROUND_TRIPS`` round trips)::

    f_h = alpha_0 + K_h (x_op + A sin(w (t - t_0)) - x_m) + B_h (A w cos(w (t - t_0)) - xd_m)

After a ``wait`` of whole periods (at least ``WAIT`` s and ``WAIT_ROUND_TRIPS`` round
trips), the fundamental of each signal is read over a whole number of periods (at least
``MEASURE`` s) by least squares on ``[sin, cos, 1, t]`` (the constant and the slope take
the operating point and any slow drift, e.g. of an adaptive estimate). Phasors ``F_h``,
``V_m``, ``V_s``, ``F_e`` (trace columns ``fhx``, ``vxm``, ``vxs``, ``fex``) give the
transmitted impedance ``Z_t = F_h / V_m``, the impedance the operator is presented with
(a transparent scheme has ``Z_t = Z_e``). The hand's own stiffness does not enter:
``F_h`` and ``V_m`` are both measured at the master's port.

What is left at ``t_0`` of the approach to the wall, and at the measured periods of the
sine's own start, goes into the figures. A delayed loop is lightly damped (position-force
at 0.4 s each way rings near 0.36 Hz), so the defaults count many round trips: for
paper-fig3 at 0.4 s (24 s of settle, 32 s of wait) position-force's ``|h12|``, exactly
1, comes out within 0.3 % across 0.05-5 Hz, where 10 s and 6 round trips gave 0.27 to
1.66.

**Hybrid matrix.** The two-port (Hannaford 1989; Lawrence 1993)
``[F_h; -V_s] = H [V_m; F_e]`` needs two independent experiments per frequency *at one
operating point*: the loop is nonlinear (the arms' task-space inertia depends on the
pose), and ``H`` is that of its linearisation about the pose. The package has no hook to
shake the environment, so the second experiment changes the environment instead, and
keeps the pose:

1. a run at the operating point without the sine (``settle`` s, the first part of every
   probe) measures the contact pose: the slave at ``x_s*``, pressed into the wall with
   ``k_e (x_s* - wall_x)``;
2. at every frequency the probe runs twice, with the scenario's wall (``"contact"``)
   and with a *second wall* (``"second-wall"``): ``k_e`` and ``b_e`` scaled by
   :data:`SECOND_WALL` and moved to ``wall_x' = x_s* - (x_s* - wall_x) / SECOND_WALL``,
   so that it pushes with the same force at the same pose. Both runs share the
   equilibrium (same forces at the same pose of both arms), so their linearisations are
   the same system; the hand then excites it against ``Z_e`` and ``SECOND_WALL Z_e``, two
   independent columns at every frequency: ``H = Y X^-1`` with the two runs'
   ``Y = [F_h; -V_s]`` and ``X = [V_m; F_e]`` as columns.

The pose of each run (the mean over the measured periods of ``x_m``, ``x_s``, every task
axis) is in the result; runs of one frequency more than :data:`POSE_TOLERANCE` apart are
noted (``H`` would mix two operating points; settled, they agree to a micrometre
without delay and to 0.05 mm at 0.4 s, and a loop still moving at ``t_0``, or one whose
equilibrium depends on its history like ``tdpa``'s, shows there). The second wall is softer, not
stiffer: position-force and wave variables bounce on a wall twice as stiff at 0.4 s. A
free-motion run is no second experiment: the free arms settle where the hand holds them
(0.20 m for paper-fig3, against 0.158 m and 0.147 m in contact), and above about 0.5 Hz
their inertia there is another system's.

For a loop whose linearisation does not depend on the environment, ``H`` is exact; for
the schemes that adapt to it (``adaptive`` estimates ``k_e``, ``b_e``) or switch with it
(``tdpa``), ``H`` from two walls is only an average description, and ``Z_t`` is the
figure to read.

``point = "free"`` probes the free-motion operating point instead (``environment.model
= "free"``, the same hand operating point, one run per frequency): ``Z_t`` there, and the
half of ``H`` that free motion determines, ``h11 = F_h / V_m`` and ``h21 = -V_s / V_m``
(``F_e = 0``). ``h12`` and ``h22`` need a force on the slave, which a free pose does not
have: they are NaN.

**transparency.csv** (:func:`write_transparency`), one row per probed frequency:

``controller``
    the controller's name (first column, only when several controllers were probed:
    one block of rows each, in the order given);
``frequency``
    Hz;
``zt_mag``, ``zt_phase``
    ``Z_t = F_h / V_m``, N s/m and degrees in (-180, 180];
``ze_mag``, ``ze_phase``
    ``Z_e(jw) = b_e + k_e / (jw)`` of the scenario's wall, same units (0 and 0 at the
    free point: no environment);
``h11_mag``, ``h12_mag``, ``h21_mag``, ``h22_mag``
    magnitudes of the hybrid parameters: ``h11`` N s/m (the impedance felt with the
    slave unloaded), ``h12`` and ``h21`` dimensionless (force and velocity transfer),
    ``h22`` m/(N s) (the slave's admittance with the master held). NaN where not
    identified (a run of the frequency went unstable or lost contact; ``h12``, ``h22`` at
    the free point).

**Z-width** (:func:`zwidth_spec_text`, :func:`run_zwidth`). After Colgate & Brown (1994):
the range of environments a scheme renders stably. The scenario runs as it is, for each
``(k_e, b_e)`` of a log-spaced grid and each controller, through the sweep machinery
(``teledelay.sweep``: local cores or a Dask cluster, resumable); a run renders its wall
stably when it stays inside the envelope and settles (``status == "ok"`` and
``settled``).
"""

import math
import pathlib
import shutil

import numpy as np

from .keys import ScenarioError

__all__ = ["TRANSPARENCY_COLUMNS", "POINTS", "RUNS", "DEFAULT_FREQUENCIES", "DEFAULT_COUNT",
           "DEFAULT_AMPLITUDE", "SECOND_WALL", "POSE_TOLERANCE", "DEFAULT_KE", "DEFAULT_BE",
           "DEFAULT_GRID", "ZWIDTH_OUTCOMES", "operating_point", "probe_plan", "contact_pose",
           "second_wall", "probe_cases", "phasor", "transparency", "write_transparency",
           "plot_transparency", "wall_impedance", "load_zwidth_spec", "zwidth_maps",
           "zwidth_spec_text", "run_zwidth", "zwidth_outcome", "plot_zwidth",
           "log_frequencies"]

TRANSPARENCY_COLUMNS = ("frequency", "zt_mag", "zt_phase", "ze_mag", "ze_phase", "h11_mag",
                        "h12_mag", "h21_mag", "h22_mag")
POINTS = ("contact", "free")
RUNS = {"contact": ("contact", "second-wall"), "free": ("free",)}  # per point, Z_t's first
DEFAULT_FREQUENCIES = (0.05, 5.0)  # Hz
DEFAULT_COUNT = 8
DEFAULT_AMPLITUDE = 0.005  # m: of the hand reference's oscillation
SECOND_WALL = 0.5  # the second contact run's wall: k_e and b_e times this, moved (docstring)
POSE_TOLERANCE = 1e-4  # m: the two contact runs of a frequency further apart are noted
SETTLE = 10.0  # s: at least this long at the operating point before the sine starts ...
SETTLE_ROUND_TRIPS = 30  # ... and this many round trips (docstring: why so many)
WAIT = 4.0  # s: at least this long (whole periods, >= 1) for the sine's transient ...
WAIT_ROUND_TRIPS = 40  # ... and this many round trips
MEASURE = 2.0  # s: the fundamental is read over whole periods covering at least this
DEFAULT_KE = (10.0, 3000.0)  # N/m
DEFAULT_BE = (0.1, 30.0)  # N s/m
DEFAULT_GRID = (6, 6)
ZWIDTH_OUTCOMES = ("failed", "unstable", "bounded, not settled", "stable")
ZWIDTH_SWEEP = "zwidth-sweep"  # subfolder of --out holding the resumable sweep


def log_frequencies(fmin, fmax, count):
    """``count`` log-spaced frequencies from ``fmin`` to ``fmax`` (Hz)."""
    if count == 1 or fmin == fmax:
        return np.array([float(fmin)])
    return np.geomspace(fmin, fmax, int(count))


def wall_impedance(ke, be, frequency):
    """``Z_e(jw) = b_e + k_e / (jw)`` of the wall (N s/m), at ``frequency`` (Hz, > 0)."""
    w = 2.0 * math.pi * np.asarray(frequency, dtype=float)
    return be + ke / (1j * w)


# --------------------------------------------------------------------------- probing

def operating_point(scenario):
    """The hand position the scenario's reference ends at (``x_op``, one per axis)."""
    from .models.operator import hand_reference, operator_from_section

    op = operator_from_section(scenario["operator"])
    x = np.zeros(len(op.target))
    xd = np.zeros(len(op.target))
    hand_reference(op, float(scenario["simulation"]["duration"]), x, xd)
    return x


def _round_trip(scenario):
    return float(scenario["delay"]["forward"]) + float(scenario["delay"]["backward"])


def _onset(scenario, settle=None):
    """``t_0``, when the sine starts (s)."""
    return max(SETTLE, SETTLE_ROUND_TRIPS * _round_trip(scenario)) if settle is None \
        else float(settle)


def _timing(scenario, frequency, settle=None, wait=None):
    """``(t_0, wait, measure, duration)`` of the probe at ``frequency`` (s)."""
    rt = _round_trip(scenario)
    period = 1.0 / frequency
    t0 = _onset(scenario, settle)
    least = max(WAIT, WAIT_ROUND_TRIPS * rt) if wait is None else float(wait)
    wait = period * max(1, math.ceil(least / period - 1e-9))
    measure = period * max(1, math.ceil(MEASURE / period - 1e-9))
    return t0, wait, measure, t0 + wait + measure + 2.0 * scenario["simulation"]["dt"]


def probe_plan(scenario, frequency, amplitude, environment, settle=None, wall=None,
               wait=None):
    """The overrides that turn a resolved ``scenario`` into a probe at ``frequency``.

    ``environment``: one of the :data:`RUNS`, ``"contact"`` (the scenario's wall),
    ``"second-wall"`` (the wall ``wall``, overrides of ``environment.*`` from
    :func:`second_wall`) or ``"free"`` (no wall).
    """
    op = scenario["operator"]
    x_op = operating_point(scenario)
    kh = float(op["kh"])
    alpha = [float(a) + kh * float(x) for a, x in zip(op["alpha0"], x_op)]
    target = [float(amplitude)] + [0.0] * (len(x_op) - 1)
    t0, _, _, duration = _timing(scenario, frequency, settle, wait)
    ov = {"operator.reference": "sine", "operator.target": target,
          "operator.frequency": float(frequency), "operator.onset": t0,
          "operator.alpha0": alpha, "simulation.duration": duration}
    if environment == "free":
        ov["environment.model"] = "free"
    elif environment == "second-wall":
        if wall is None:
            raise ValueError("the second-wall run needs its wall (second_wall())")
        ov.update(wall)
    elif environment != "contact":
        raise ValueError(f"environment: one of contact, second-wall, free, got {environment!r}")
    return ov


def _pose_columns(trace):
    """The trace's end-effector position columns, master's then slave's (every axis)."""
    l = sum(1 for c in ("xm", "ym", "zm") if c in trace)
    return [a + "m" for a in "xyz"[:l]] + [a + "s" for a in "xyz"[:l]]


def contact_pose(source, controller, user_overrides, amplitude=DEFAULT_AMPLITUDE,
                 settle=None):
    """The pose the loop holds at the contact operating point, before the sine starts.

    Runs the first ``t_0`` seconds of the contact probe (the hand holding ``x_op``, the
    scenario's wall). Returns ``(pose, f_e, problem)``: the end effectors' displacements
    at ``t_0`` (master's axes, then the slave's, m), the contact force then (N), and
    ``None`` or what went wrong (the run went unstable, or is not in contact).
    """
    from .batch import simulate_many
    from .scenario import load_scenario, override_items

    base = dict(override_items(user_overrides))
    resolved = load_scenario(source, controller=controller, overrides=base or None)
    ov = dict(base)
    ov.update(probe_plan(resolved, 1.0, amplitude, "contact", settle))
    ov["simulation.duration"] = _onset(resolved, settle) + resolved["simulation"]["dt"]
    res = simulate_many([{"scenario": source, "controller": controller, "overrides": ov}])[0]
    tr = res.trace
    pose = np.array([float(tr[c][-1]) for c in _pose_columns(tr)])
    fe = float(tr["fex"][-1])
    problem = None
    if not res.stable:
        problem = "went unstable before the sine"
    elif not fe > 0.0:
        problem = "is not in contact with the wall when the sine starts"
    return pose, fe, problem


def second_wall(scenario, x_s):
    """The ``environment.*`` overrides of the second contact run: the scenario's wall
    with ``k_e``, ``b_e`` times :data:`SECOND_WALL`, moved so that it pushes with the same
    force ``k_e (x_s - wall_x)`` with the slave at ``x_s`` (m, along the wall normal)."""
    env = scenario["environment"]
    ke, be, wall_x = float(env["ke"]), float(env["be"]), float(env["wall_x"])
    return {"environment.ke": SECOND_WALL * ke, "environment.be": SECOND_WALL * be,
            "environment.wall_x": float(x_s) - (float(x_s) - wall_x) / SECOND_WALL}


def _check_probe(scenario, point):
    op = scenario["operator"]
    if float(op["kh"]) <= 0.0:
        raise ScenarioError("operator.kh: analyze drives the loop through the hand's reference, "
                            "which needs a hand stiffness above 0")
    env = scenario["environment"]
    x_op = operating_point(scenario)
    if env["model"] == "free":
        raise ScenarioError("environment.model: analyze needs the scenario's wall (the contact "
                            "point, and the second equation of the hybrid matrix); "
                            "the scenario has none (\"free\")")
    normal = [float(v) for v in env.get("normal") or [1.0]]
    if normal[0] != 1.0:
        raise ScenarioError(f"environment.normal: analyze probes the wall along x (the "
                            f"hybrid matrix of the x axis); this wall's normal is {normal}")
    if x_op[0] <= float(env["wall_x"]):
        raise ScenarioError(f"operator.target: the hand's operating point x = {x_op[0]:g} m "
                            f"does not reach the wall (environment.wall_x = "
                            f"{float(env['wall_x']):g} m), so there is no contact point")
    if float(env["ke"]) <= 0.0:
        raise ScenarioError("environment.ke: the contact point needs a wall stiffness above 0")


def _check_timing(scenario, frequencies, settle, wait):
    """``settle`` and ``wait`` must leave every probe within the samples one run may
    record (the longest is at the lowest frequency)."""
    from .scenario import MAX_SAMPLES

    for flag, value in (("--settle", settle), ("--wait", wait)):
        if value is not None and not (math.isfinite(float(value)) and float(value) > 0.0):
            raise ScenarioError(f"{flag}: a finite number of seconds above 0, got {value!r}")
    if settle is None and wait is None:
        return
    dt = float(scenario["simulation"]["dt"])
    fmin = float(np.min(frequencies))
    t0, w, measure, duration = _timing(scenario, fmin, settle, wait)
    if duration / dt > MAX_SAMPLES:
        flag, value, own = (("--settle", settle, t0) if settle is not None and
                            (wait is None or t0 >= w) else ("--wait", wait, w))
        longest = MAX_SAMPLES * dt - (duration - own)
        limit = (f"at most {longest:.6g} s" if longest > 0.0 else
                 f"none fits: raise the lowest frequency ({fmin:g} Hz) or simulation.dt")
        raise ScenarioError(f"{flag}: {float(value):g} s makes the {fmin:g} Hz probe "
                            f"{duration:.6g} s long, more than the {MAX_SAMPLES} samples one "
                            f"run may record at simulation.dt = {dt:g} s ({limit})")


def probe_cases(source, controller, user_overrides, frequencies, amplitude, point, settle,
                wait=None):
    """Every probe run (validated), as simulate_many cases, with their labels.

    At the contact point this runs the loop once to the contact pose first
    (:func:`contact_pose`) to place the second wall (:func:`second_wall`). Returns
    ``(resolved, cases, labels, info)``: ``labels`` are ``(frequency, run)``, ``info``
    ``{"pose": the pose at t_0 (contact point) or None, "wall": the second wall's
    overrides or None, "notes": [...]}``.
    """
    from .scenario import load_scenario, override_items

    if point not in POINTS:
        raise ScenarioError(f"--point: one of {', '.join(POINTS)}, got {point!r}")
    base = dict(override_items(user_overrides))
    resolved = load_scenario(source, controller=controller, overrides=base or None)
    _check_probe(resolved, point)
    _check_timing(resolved, frequencies, settle, wait)
    for f in frequencies:  # validated before the run to the contact pose
        ov = dict(base)
        ov.update(probe_plan(resolved, f, amplitude, RUNS[point][0], settle, wait=wait))
        load_scenario(source, controller=controller, overrides=ov)
    info = {"pose": None, "wall": None, "notes": []}
    runs = RUNS[point]
    if point == "contact":
        pose, _, problem = contact_pose(source, controller, base, amplitude, settle)
        info["pose"] = pose
        if problem is None:
            info["wall"] = second_wall(resolved, pose[len(pose) // 2])
        else:
            info["notes"].append(f"{resolved['controller']['name']}: the loop {problem}: no "
                                 "second wall, the hybrid matrix is not identified")
            runs = runs[:1]
    cases, labels = [], []
    for f in frequencies:
        for run in runs:
            ov = dict(base)
            ov.update(probe_plan(resolved, f, amplitude, run, settle, info["wall"], wait))
            load_scenario(source, controller=controller, overrides=ov)  # validate now
            cases.append({"scenario": source, "controller": controller, "overrides": ov})
            labels.append((float(f), run))
    return resolved, cases, labels, info


def phasor(t, x, frequency, start, stop):
    """The complex amplitude ``X`` of ``x(t) = Im(X e^{j w t}) + a + b t`` over
    ``[start, stop)``, by least squares (``t`` measured from the sine's onset)."""
    w = (t >= start) & (t < stop)
    ts = t[w]
    arg = 2.0 * math.pi * frequency * ts
    A = np.column_stack([np.sin(arg), np.cos(arg), np.ones_like(ts), ts - ts.mean()])
    c = np.linalg.lstsq(A, x[w], rcond=None)[0]
    return complex(c[0], c[1])


_NAN = complex(np.nan, np.nan)


def transparency(source, controller=None, overrides=None, frequencies=None, amplitude=None,
                 point="contact", settle=None, workers=1, prepared=None, wait=None):
    """Probe the loop and identify ``Z_t(w)`` and the hybrid matrix ``H(w)``.

    Parameters
    ----------
    source : str, path or mapping
        A scenario, as :func:`teledelay.simulate` takes it.
    controller : str, optional
        Run this controller instead of the scenario's.
    overrides : mapping or list of ``"key=value"``, optional
        Applied before the probe's own keys (the probe sets the operator's reference,
        target, frequency, onset and ``alpha0``, and the duration; the second contact run
        the wall's ``ke``, ``be`` and ``wall_x``).
    frequencies : sequence of float, optional
        Hz (default: :data:`DEFAULT_COUNT` log-spaced over :data:`DEFAULT_FREQUENCIES`).
    amplitude : float, optional
        Of the hand reference's oscillation, m (default :data:`DEFAULT_AMPLITUDE`).
    point : {"contact", "free"}
        The operating point probed.
    settle : float, optional
        Seconds at the operating point before the sine starts (default: the larger of
        :data:`SETTLE` and :data:`SETTLE_ROUND_TRIPS` round trips).
    wait : float, optional
        Seconds from the sine's start to the measured periods, rounded up to whole
        periods (default: the larger of :data:`WAIT` and :data:`WAIT_ROUND_TRIPS` round
        trips).
    workers : int
        Processes for the runs (as :func:`teledelay.simulate_many`).
    prepared : tuple, optional
        What :func:`probe_cases` returned for these arguments (the runs validated, and
        the second wall placed, beforehand).

    Returns
    -------
    dict
        ``frequency`` (Hz), ``zt``, ``ze`` (complex, N s/m: ``Z_e = b_e + k_e/(jw)``, 0 at
        the free point), ``h`` (complex, (n, 2, 2); NaN where not identified),
        ``controller``, ``point``, ``x_op`` (the hand operating point, m), ``ke``, ``be``,
        ``wall`` (the second wall's ``environment.*`` overrides, or None), ``notes``
        (runs that went unstable or lost or made contact, or of one frequency at
        different poses), ``phasors`` (per run label ``(f, run)``: ``fh, vm, vs, fe``),
        ``pose`` (per run label: the mean end-effector displacements over the measured
        periods, master's axes then the slave's, m; and under ``"settled"`` the pose at
        ``t_0`` of the contact point).
    """
    from .batch import simulate_many

    if point not in POINTS:
        raise ScenarioError(f"--point: one of {', '.join(POINTS)}, got {point!r}")
    if frequencies is None:
        frequencies = log_frequencies(*DEFAULT_FREQUENCIES, DEFAULT_COUNT)
    frequencies = np.asarray(frequencies, dtype=float)
    amplitude = DEFAULT_AMPLITUDE if amplitude is None else float(amplitude)
    if prepared is None:
        prepared = probe_cases(source, controller, overrides, frequencies, amplitude, point,
                               settle, wait)
    resolved, cases, labels, info = prepared
    name = resolved["controller"]["name"]
    results = simulate_many(cases, workers=workers)
    notes, ph, pose = list(info["notes"]), {}, {}
    if info["pose"] is not None:
        pose["settled"] = info["pose"]
    for (f, run), res in zip(labels, results):
        tr = res.trace
        t0, start, measure, _ = _timing(resolved, f, settle, wait)
        t = tr["t"] - t0
        window = (t >= start) & (t < start + measure)
        bad = None
        if not res.stable or not np.any(window):
            bad = "went unstable"
        elif run != "free" and not np.all(tr["fex"][window] > 0.0):
            bad = "lost contact with the wall (amplitude too large?)"
        elif run == "free" and np.any(tr["fex"][window] > 0.0):
            bad = "touched the wall in free motion"
        if bad is not None:
            notes.append(f"{name}, {f:.4g} Hz, {run}: the probe {bad}")
            ph[(f, run)] = dict.fromkeys(("fh", "vm", "vs", "fe"), _NAN)
            pose[(f, run)] = None
            continue
        signals = (("fh", "fhx"), ("vm", "vxm"), ("vs", "vxs"), ("fe", "fex"))
        ph[(f, run)] = {k: phasor(t, tr[c], f, start, start + measure) for k, c in signals}
        pose[(f, run)] = np.array([float(np.mean(tr[c][window])) for c in _pose_columns(tr)])
    runs = sorted({r for _, r in labels}, key=RUNS[point].index)
    first = RUNS[point][0]
    zt = np.array([ph[(f, first)]["fh"] / ph[(f, first)]["vm"] for f in frequencies])
    h = np.full((frequencies.size, 2, 2), _NAN)
    for i, f in enumerate(frequencies):
        a = ph[(f, first)]
        if len(runs) == 1:  # free point: F_e = 0, the first column of H only
            if point == "free" and np.isfinite(a["vm"]) and a["vm"] != 0:
                h[i, 0, 0] = a["fh"] / a["vm"]
                h[i, 1, 0] = -a["vs"] / a["vm"]
            continue
        b = ph[(f, runs[1])]
        Y = np.array([[a["fh"], b["fh"]], [-a["vs"], -b["vs"]]])
        X = np.array([[a["vm"], b["vm"]], [a["fe"], b["fe"]]])
        if np.all(np.isfinite(X)) and np.all(np.isfinite(Y)) and abs(np.linalg.det(X)) > 0:
            h[i] = Y @ np.linalg.inv(X)
        pa, pb = pose[(f, runs[0])], pose[(f, runs[1])]
        if pa is not None and pb is not None and np.max(np.abs(pa - pb)) > POSE_TOLERANCE:
            notes.append(f"{name}, {f:.4g} Hz: the two contact runs sit "
                         f"{1e3 * np.max(np.abs(pa - pb)):.3g} mm apart (more than "
                         f"{1e3 * POSE_TOLERANCE:g} mm; not settled at t_0? a longer settle): "
                         "H mixes two operating points")
    ke, be = float(resolved["environment"]["ke"]), float(resolved["environment"]["be"])
    ze = wall_impedance(ke, be, frequencies) if point == "contact" else \
        np.zeros(frequencies.size, complex)
    return {"frequency": frequencies, "zt": zt, "ze": ze, "h": h, "controller": name,
            "point": point, "x_op": operating_point(resolved), "ke": ke, "be": be,
            "wall": info["wall"], "notes": notes, "phasors": ph, "pose": pose}


def _rows(res):
    deg = 180.0 / math.pi
    for i, f in enumerate(res["frequency"]):
        zt, ze, h = res["zt"][i], res["ze"][i], res["h"][i]
        yield [f, abs(zt), np.angle(zt) * deg, abs(ze), np.angle(ze) * deg if ze != 0 else 0.0,
               abs(h[0, 0]), abs(h[0, 1]), abs(h[1, 0]), abs(h[1, 1])]


def write_transparency(results, out):
    """``transparency.csv`` and ``transparency.png`` into ``out``; returns their paths.

    One controller: exactly :data:`TRANSPARENCY_COLUMNS`; several: a ``controller``
    column first (the controller's name), then the same, one block of rows per
    controller. Every column is described in the module docstring: impedances as force
    over velocity (N s/m; ``Z_e = b_e + k_e/(jw)``), ``h11`` N s/m, ``h12``, ``h21`` 1,
    ``h22`` m/(N s), phases in degrees in (-180, 180].
    """
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    several = len(results) > 1
    lines = [",".join((("controller",) if several else ()) + TRANSPARENCY_COLUMNS)]
    for res in results:
        for row in _rows(res):
            cells = [f"{v:.9g}" for v in row]
            lines.append(",".join(([res["controller"]] if several else []) + cells))
    csv = out / "transparency.csv"
    csv.write_text("\n".join(lines) + "\n", encoding="utf-8")
    png = out / "transparency.png"
    plot_transparency(results, png)
    return csv, png


def plot_transparency(results, path):
    """Bode plots of ``Z_t`` (one curve per controller) against ``Z_e``, both force over
    velocity (N s/m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 7.0), sharex=True)
    for res in results:
        f = res["frequency"]
        line, = ax_m.loglog(f, np.abs(res["zt"]), "o-", ms=4, label=f"$Z_t$ {res['controller']}")
        ax_p.semilogx(f, np.angle(res["zt"], deg=True), "o-", ms=4, color=line.get_color())
    first = results[0]
    if first["point"] == "contact":
        fd = np.geomspace(first["frequency"].min(), first["frequency"].max(), 200)
        ze = wall_impedance(first["ke"], first["be"], fd)
        ax_m.loglog(fd, np.abs(ze), "k--", lw=2,
                    label=f"$Z_e = b_e + k_e/(j\\omega)$ wall ($k_e$ = {first['ke']:g} N/m, "
                          f"$b_e$ = {first['be']:g} N s/m)")
        ax_p.semilogx(fd, np.angle(ze, deg=True), "k--", lw=2)
    ax_m.set_ylabel("impedance |F/V| (N s/m)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.set_ylim(-185, 185)
    ax_p.set_yticks(range(-180, 181, 90))
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8, loc="best")
    x = ", ".join(f"{v:.3g}" for v in first["x_op"])
    ax_m.set_title(f"transmitted impedance $Z_t = F_h/V_m$, {first['point']} point "
                   f"(hand at [{x}] m)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- Z-width

def zwidth_spec_text(base, controllers, fixed, ke_values, be_values, description=None):
    """The TOML text of the Z-width sweep: ``base`` (a built-in name or an absolute
    scenario path), ``fixed`` (dotted keys to values, the ``--set``), a grid of
    ``environment.ke`` x ``environment.be``."""
    from .scenario.writing import toml_value

    lines = [f"base = {toml_value(str(base))}",
             f"controllers = {toml_value(list(controllers))}",
             f"description = {toml_value(description or 'Z-width: wall stiffness x damping')}",
             "", "[set]"]
    for key, value in fixed.items():
        lines.append(f"{toml_value(key)} = {toml_value(value)}")
    lines += ["", "[grid]",
              f"\"environment.ke\" = {toml_value([float(f'{v:.6g}') for v in ke_values])}",
              f"\"environment.be\" = {toml_value([float(f'{v:.6g}') for v in be_values])}", ""]
    return "\n".join(lines)


def load_zwidth_spec(base, controllers, fixed, ke_values, be_values):
    """Validate the Z-width sweep (nothing written outside a temporary folder)."""
    import tempfile

    from .scenario import BUILTINS
    from .sweep import load_spec

    if str(base) not in BUILTINS:
        path = pathlib.Path(base)
        if not path.is_file():
            raise ScenarioError(f"{base}: no built-in scenario or file of that name")
        base = str(path.resolve())
    text = zwidth_spec_text(base, controllers, fixed, ke_values, be_values)
    with tempfile.TemporaryDirectory(prefix="teledelay-zwidth-") as tmp:
        spec_path = pathlib.Path(tmp) / "zwidth.toml"
        spec_path.write_text(text, encoding="utf-8")
        return load_spec(spec_path)


def run_zwidth(spec, out, workers=None, scheduler=None):
    """Run the Z-width sweep into ``out/zwidth-sweep`` (resumable), copy its table to
    ``out/zwidth.parquet`` and draw ``out/zwidth.png``; returns ``(summary, paths)``."""
    from .sweep import run_sweep

    out = pathlib.Path(out)
    summary = run_sweep(spec, out / ZWIDTH_SWEEP, workers=workers, scheduler=scheduler)
    table = out / "zwidth.parquet"
    shutil.copyfile(out / ZWIDTH_SWEEP / "results.parquet", table)
    png = plot_zwidth(out / ZWIDTH_SWEEP, out / "zwidth.png")
    return summary, (table, png)


def zwidth_outcome(status, settled):
    """Index into :data:`ZWIDTH_OUTCOMES` of one run."""
    if status == "failed":
        return 0
    if status == "unstable":
        return 1
    return 3 if settled else 2


def _edges(centres):
    c = np.log(np.asarray(centres, dtype=float))
    if c.size == 1:
        return np.exp([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2.0
    return np.exp(np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]]))


def zwidth_maps(folder):
    """``{controller: (ke values, be values, outcome grid (be x ke))}`` of a Z-width sweep."""
    from .sweep import read_results

    data, _, _ = read_results(folder)
    ke_all = sorted(set(data["environment.ke"]))
    be_all = sorted(set(data["environment.be"]))
    maps = {}
    for i, c in enumerate(data["controller"]):
        grid = maps.setdefault(c, np.full((len(be_all), len(ke_all)), np.nan))
        grid[be_all.index(data["environment.be"][i]), ke_all.index(data["environment.ke"][i])] = \
            zwidth_outcome(data["status"][i], data["settled"][i])
    return {c: (np.array(ke_all), np.array(be_all), g) for c, g in maps.items()}


def plot_zwidth(folder, path):
    """Per controller, the (k_e, b_e) region rendered stably."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    colors = ["#7f7f7f", "#d62728", "#ff9f1c", "#2ca02c"]
    maps = zwidth_maps(folder)
    n = len(maps)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols + 0.4, 3.3 * rows + 0.8),
                             squeeze=False, sharex=True, sharey=True)
    cmap, norm = ListedColormap(colors), BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], 4)
    for ax, (name, (ke, be, grid)) in zip(axes.flat, maps.items()):
        ax.pcolormesh(_edges(ke), _edges(be), np.ma.masked_invalid(grid), cmap=cmap, norm=norm,
                      edgecolors="white", linewidth=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ok = int(np.sum(grid == 3))
        ax.set_title(f"{name}: {ok}/{grid.size} stable", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("wall stiffness $k_e$ (N/m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("wall damping $b_e$ (N s/m)")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.legend(handles=[Patch(color=c, label=o) for c, o in zip(colors, ZWIDTH_OUTCOMES)],
               loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Z-width: walls each controller renders stably", fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
