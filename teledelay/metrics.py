"""Figures of merit of one run, computed from its trace.

Alignment under delay (``d1``, ``d2``: forward and backward delay in samples; ``R``:
force scale; ``k``: sample index). Each pair is compared the way the proposed scheme
means it to match, and every controller is measured the same way:

``rms_position_error``
    ``x_s,k`` against ``x_m,k-d1``: the slave should be where the master was when the
    command it is executing was sent.
``rms_contact_force_error``
    ``f_e,k`` against ``R f_m,k-d1``: the master control force while the command the
    slave executes now was sent should be the contact force it produces (the master
    force (46) is built on the prediction of ``f_e,k+d1``).
``rms_slave_force_error``
    ``f_s,k`` against ``R f_h,k-d1-1``: the objective ``f_s,k+1 = R f_h,k-d1``.

Free motion: every controller is measured over the same window of its own run, the
samples ``k`` with ``transient <= t_k`` and ``k`` before that run's first contact (the
first sample with ``n . f_e > 0``; the whole run after the transient if it never touches).

The wall (``n``: its unit normal, ``environment.normal``, the x axis by default):
``max_penetration`` and ``steady_penetration`` are those of ``n . x_s - wall_x``; the
contact, the felt impedance, the settling forces and the steady mismatches are taken
along ``n``, and a run against a wall reports its steady forces along it
(``steady_fe_normal``, ``steady_fm_normal``, ``steady_fh_normal``, ``steady_fs_normal``)
beside the x components of the contract (``steady_fex`` ...). For the paper's wall the
two are the same numbers.

``free_motion_fh_rms``, ``free_motion_fh_peak``
    RMS and maximum of ``|f_h|``, the hand's force: what the operator exerts and feels
    (with the proposed scheme the hand also pushes against the master's imposed
    impedance, so this is not ``f_m``).
``free_motion_fm_rms``, ``free_motion_fm_peak``
    The same of ``|f_m|``, the master's control force: the figure the paper compares.

Theorem 1 (``rms_impedance_error_master``, ``rms_impedance_error_slave``): the RMS of
the norms of ``z_m``, ``z_s`` (:func:`impedance_errors`, N) over the steady window; the
per-sample errors are trace columns ``zm_x, zm_y (, zm_z), zs_x, ...``.

Energy (``channel_energy_*``, ``teleoperator_energy_*``): see :func:`energy_flows`;
``*_min`` is the lowest the cumulative energy went (0 for a passive run). Felt
impedance (``felt_stiffness``, ``felt_damping``: fitted from the hand's force ``f_h``
against ``x_m``, ``xd_m`` in contact, along the normal): :func:`felt_impedance`, compared with the wall's
``k_e``, ``b_e`` through ``transparency_error = |Z_felt - Z_e| / |Z_e|`` with
``Z = k + j 2 pi f b`` at ``f = 1`` Hz, in the band where a hand feels a wall. It is
reported only when the hand reference moves during the contact (by more than twice
``metrics.position_tolerance``), as in the built-in ``wall-probe``; with the paper's step
it is ``null``.

RMS figures leave out every pair whose earlier sample falls in ``[0, transient)``
(``metrics.transient``, 50 ms by default):
the proposed master force has a one-sample spike of about ``(1 - R/Theta_gamma) Δf_h``
when the hand force steps, which says nothing about the steady behaviour and is
reported apart (``initial_fm_peak``, ``initial_fm_rms``). Forces are compared as
vectors (Euclidean norm); steady-state values are means over the last
``metrics.steady_window`` seconds.
"""

import math

import numpy as np

__all__ = ["compute_metrics", "energy_flows", "felt_impedance", "impedance_errors",
           "FORCE_FLOOR", "wall_normal", "normal_component",
           "TRANSPARENCY_FREQUENCY", "METRIC_NAMES"]

FORCE_FLOOR = 0.01  # N: smallest force band used for settling
TRANSPARENCY_FREQUENCY = 1.0  # Hz: where felt and true impedance are compared

# Every field that metrics.json can hold: each key compute_metrics can return (a run
# returns those that apply to it: no steady_penetration in free space, no steady_zm in
# the plane, ...), then what
# teledelay.simulate adds (wall_time, compile_time, real_time_factor, warnings). A sweep reserves these
# names as columns of results.parquet; tests/test_sweep_faults.py checks real runs
# against this list, so a new metric must be added here.
METRIC_NAMES = (
    "stable", "status", "controller", "samples", "simulated_time", "forward_delay_steps",
    "backward_delay_steps", "first_contact_time", "rms_position_error",
    "rms_contact_force_error", "rms_slave_force_error", "free_motion_fh_rms",
    "free_motion_fh_peak", "free_motion_fm_rms", "free_motion_fm_peak", "initial_fm_rms",
    "initial_fm_peak",
    "peak_fh", "peak_fh_after_transient", "peak_fm", "peak_fm_after_transient",
    "peak_fs", "peak_fs_after_transient", "peak_fe", "peak_fe_after_transient",
    "max_penetration", "steady_xm", "steady_ym", "steady_zm", "steady_xs", "steady_ys",
    "steady_zs", "steady_fhx",
    "steady_fmx", "steady_fsx", "steady_fex", "steady_fh_normal", "steady_fm_normal",
    "steady_fs_normal", "steady_fe_normal", "steady_penetration",
    "steady_contact_force_mismatch", "steady_slave_force_mismatch",
    "channel_energy_master", "channel_energy_slave", "channel_energy_total",
    "channel_energy_min", "teleoperator_energy_total", "teleoperator_energy_min",
    "rms_impedance_error_master", "rms_impedance_error_slave",
    "felt_stiffness", "felt_damping", "felt_fit_r2", "transparency_error",
    "environment_stiffness", "environment_damping", "settled", "settling_time",
    "saturated_samples_master", "saturated_samples_slave", "predictor_dropped_maps",
    "wall_time", "compile_time", "real_time_factor", "warnings",
)


def _axes(trace):
    """The task coordinates of a trace: ``"xy"`` or ``"xyz"``."""
    return "xyz" if "zm" in trace or "zs" in trace else "xy"


def wall_normal(scenario, axes):
    """The wall's unit normal as ``{axis letter: component}``, the zero components left
    out (``environment.normal``; the x axis when a scenario has none)."""
    normal = scenario["environment"].get("normal") or [1.0]
    return {c: float(w) for c, w in zip(axes, normal) if w != 0.0}


def normal_component(trace, column, normal):
    """A vector signal's component along the wall's ``normal`` (:func:`wall_normal`),
    sample by sample; ``column(c)`` names its column of axis ``c``. For an axis normal
    this is that column itself (``fex`` for the paper's wall), bit for bit."""
    acc = None
    for c, w in normal.items():
        term = trace[column(c)] if w == 1.0 else w * trace[column(c)]
        acc = term if acc is None else acc + term
    return acc


def _dot(trace, a, b):
    """Sample-by-sample dot product of two vector signals, given their column names
    as functions of the axis letter."""
    return sum(trace[a(c)] * trace[b(c)] for c in _axes(trace))


def _magnitude(trace, name):
    """Euclidean norm over the task axes of a signal, by a function of the axis letter."""
    return np.sqrt(sum(trace[name(c)] ** 2 for c in _axes(trace)))


def energy_flows(trace, dt):
    """Cumulative energy that has entered each two-port, J, sample by sample.

    ``channel``: the controllers and channel between the master port (``f_m``, ``xd_m``:
    power ``f_m . xd_m`` in) and the slave port (``f_s``, ``xd_s``: power ``-f_s . xd_s``
    in). ``teleoperator``: everything between the hand (``f_h . xd_m`` in) and the
    environment (``-f_e . xd_s`` in). Powers are sampled at the start of each period.
    A two-port is passive while its cumulative energy stays >= 0. Only the flows whose
    columns the trace has (a live station's trace has its own side's).
    """
    ports = {"channel_master": ("fm", "m", 1.0), "channel_slave": ("fs", "s", -1.0),
             "teleoperator_hand": ("fh", "m", 1.0),
             "teleoperator_environment": ("fe", "s", -1.0)}
    out = {}
    for name, (force, side, sign) in ports.items():
        if f"{force}x" in trace and f"vx{side}" in trace:
            power = _dot(trace, lambda c: f"{force}{c}", lambda c: f"v{c}{side}")
            out[name] = np.cumsum(power if sign > 0 else -power) * dt
    return out


def felt_impedance(trace, samples, normal=None):
    """Stiffness and damping the operator feels in contact: ``f_h = k (x_m - c) + b xd_m``.

    Along the wall's ``normal`` (:func:`wall_normal`; the x axis by default), by least
    squares over ``samples`` (indices in contact). Returns ``(k, b, r2)``, or
    ``None`` when the samples do not excite the fit. The fit identifies the device only
    if the operator's reference moves during the contact: with the PD hand holding a
    fixed reference, ``f_h = K_h (x_h - x_m) - B_h xd_m`` holds on every sample and a
    fit would only find the hand again (the caller checks this).
    """
    if samples.size < 10:
        return None
    normal = {"x": 1.0} if normal is None else normal
    x = normal_component(trace, lambda c: f"{c}m", normal)[samples]
    v = normal_component(trace, lambda c: f"v{c}m", normal)[samples]
    f = normal_component(trace, lambda c: f"fh{c}", normal)[samples]
    A = np.column_stack([x, v, np.ones_like(x)])
    scale = np.linalg.norm(A, axis=0)
    if np.any(scale == 0):
        return None
    An = A / scale
    if np.linalg.cond(An) > 1e6:
        return None
    coef, *_ = np.linalg.lstsq(An, f, rcond=None)
    coef = coef / scale
    resid = f - A @ coef
    ss = np.sum((f - np.mean(f)) ** 2)
    r2 = 1.0 - np.sum(resid ** 2) / ss if ss > 0 else None
    return float(coef[0]), float(coef[1]), (float(r2) if r2 is not None else None)


def _reference_moves(scenario, times, by, normal):
    """Whether the hand reference spans more than ``by`` (m, along the wall's normal)
    over ``times``."""
    from .models.operator import hand_reference_axis, operator_from_section

    if times.size == 0:
        return False
    model = operator_from_section(scenario["operator"])
    axis = {c: i for i, c in enumerate("xyz")}
    xs = np.array([sum(w * hand_reference_axis(model, float(tk), axis[c])[0]
                       for c, w in normal.items())
                   for tk in times[:: max(1, times.size // 2000)]])
    return bool(np.ptp(xs) > by)


def _rms(v):
    v = np.asarray(v, dtype=np.float64)
    return float(np.sqrt(np.mean(v * v))) if v.size else None


def _shifted(current, past, lag):
    """Pairs ``(current[k], past[k - lag])`` for the valid ``k``."""
    if lag >= current.size:
        return current[:0], past[:0]
    return current[lag:], past[: current.size - lag]


def _settling(t, signals, end_window_start):
    """Time after which every signal stays within its band of its final value.

    ``signals``: list of ``(values, band)``. Returns ``(settled, settling_time)``;
    ``settled`` is False when some signal is still outside its band inside the final
    window, and then the settling time is None.
    """
    last_out = -1
    for values, band in signals:
        final = np.mean(values[t >= end_window_start])
        outside = np.nonzero(np.abs(values - final) > band)[0]
        if outside.size:
            last_out = max(last_out, int(outside[-1]))
    if last_out < 0:
        return True, 0.0
    if last_out + 1 >= t.size:
        return False, None
    settle = float(t[last_out + 1])
    if settle > end_window_start:
        return False, None
    return True, settle


def impedance_errors(trace, scenario):
    """The impedance errors ``z_m``, ``z_s`` of Theorem 1, per sample, in newtons.

    Over the period that ends at ``t_k``, the error of the end effector's motion against
    the impedance (13)/(14) sampled with a zero-order hold (the models (15)-(16) the
    fictitious controllers and the predictor are built on)::

        z_m,k = (M / T) (xd_m,k - Phi22 xd_m,k-1 - Gamma2 (f_h - f_m)_k-1)
        z_s,k = (R M / T) (xd_s,k - Phi22 xd_s,k-1 - Gamma2 (f_s - f_e)_k-1 / R)

    with ``Phi22 = exp(-B T / M)``, ``Gamma2 = (1 - Phi22) / B`` (``z_0 = 0``: at rest).
    As ``T -> 0`` it is the paper's ``z = M xdd + B xd + f_m - f_h`` (and its slave
    form) that Theorem 1 drives to zero; at a finite ``T`` it also holds the error of the
    sampled model that the paper's local law makes (``docs/derivation.md``, section 2),
    which ``controller.local_law = "zoh"`` removes. Returns ``{"zm_x": ..., "zs_y": ...}``
    over the task's axes. Meaningful for the schemes that impose the impedance
    (``adaptive``, ``fixed``); for the others it measures how far their end effectors
    are from it. Only the sides whose columns the trace has (a live station's trace has
    its own side's).
    """
    dt = scenario["simulation"]["dt"]
    m, b = scenario["impedance"]["m"], scenario["impedance"]["b"]
    R = scenario["controller"].get("force_scale", 1.0)
    phi22 = math.exp(-b * dt / m)
    gamma2 = (1.0 - phi22) / b
    out = {}
    sides = [(side, applied, reacted, scale)
             for side, applied, reacted, scale in (("m", "fh", "fm", 1.0), ("s", "fs", "fe", R))
             if all(f"{g}x" in trace for g in (applied, reacted)) and f"vx{side}" in trace]
    for c in _axes(trace):
        for side, applied, reacted, scale in sides:  # a live station's: its own side
            force = (trace[f"{applied}{c}"] - trace[f"{reacted}{c}"]) / scale
            v = trace[f"v{c}{side}"]
            z = np.zeros_like(v)
            z[1:] = (scale * m / dt) * (v[1:] - phi22 * v[:-1] - gamma2 * force[:-1])
            out[f"z{side}_{c}"] = z
    return out


def compute_metrics(trace, scenario, forward_delay_steps, backward_delay_steps, stable,
                    status="completed"):
    """The metrics dict of ``metrics.json`` for a trace (mapping of column -> array).

    The trace of a whole run has both sides' columns; a live station's has its own
    side's only (``t``, ``xm``, ``fh``, ``fm``, ``vm``, ``qm`` ... on the master). Each
    metric is computed from the columns it needs, with the same name and the same
    windows (in seconds) whatever the trace; those whose columns are missing are left
    out (no ``rms_position_error`` on one side alone).
    """
    dt = scenario["simulation"]["dt"]
    R = scenario["controller"].get("force_scale", 1.0)
    mcfg = scenario["metrics"]
    env = scenario["environment"]
    t = trace["t"]
    n = t.size
    d1 = int(forward_delay_steps)
    out = {
        "stable": bool(stable),
        "status": status,
        "controller": scenario["controller"]["name"],
        "samples": int(n),
        "simulated_time": float(n * dt),
        "forward_delay_steps": d1,
        "backward_delay_steps": int(backward_delay_steps),
    }
    if n == 0:
        return out
    axes = _axes(trace)

    def has(*groups):
        """Whether the trace has the columns of these groups (``"xm"``, ``"fe"``, ``"vs"``)."""
        return all(_columns(g, axes)[0] in trace for g in groups)

    wall = env["model"] == "wall"
    normal = wall_normal(scenario, axes)

    def along(column):
        return normal_component(trace, column, normal)

    first_contact = None
    if has("fe"):
        fe_n = along(lambda c: f"fe{c}")  # the contact force along the wall's normal
        contact = np.nonzero(fe_n > 0.0)[0]
        first_contact = int(contact[0]) if contact.size else None
        out["first_contact_time"] = float(t[first_contact]) if first_contact is not None else None

    skip = int(round(min(mcfg["transient"] / dt, n)))  # a transient beyond the run: all of it
    after = slice(skip, n)

    def lagged_error(now, before, lag, scale=1.0):
        """|now_k - scale before_{k-lag}| over the task axes, after the transient."""
        squares = 0.0
        for c in axes:
            a, b = _shifted(trace[now(c)], trace[before(c)], lag)
            squares = squares + (a - scale * b) ** 2
        return np.sqrt(squares)[skip:]

    # position tracking: x_s,k vs x_m,k-d1
    if has("xs", "xm"):
        out["rms_position_error"] = _rms(lagged_error(lambda c: f"{c}s", lambda c: f"{c}m", d1))
    # f_e,k vs R f_m,k-d1
    if has("fe", "fm"):
        out["rms_contact_force_error"] = _rms(lagged_error(lambda c: f"fe{c}",
                                                           lambda c: f"fm{c}", d1, R))
    # f_s,k vs R f_h,k-d1-1
    if has("fs", "fh"):
        out["rms_slave_force_error"] = _rms(lagged_error(lambda c: f"fs{c}",
                                                         lambda c: f"fh{c}", d1 + 1, R))

    # free motion, [skip, first contact): the hand's force f_h (what the operator exerts
    # and feels) and the master control force f_m, over the same samples
    if has("fh", "fm", "fe"):
        free_end = first_contact if first_contact is not None else n
        free = slice(skip, free_end)
        for name in ("fh", "fm"):
            mag = _magnitude(trace, lambda c, name=name: f"{name}{c}")
            out[f"free_motion_{name}_rms"] = _rms(mag[free]) if free_end > skip else None
            out[f"free_motion_{name}_peak"] = (float(np.max(mag[free])) if free_end > skip
                                               else None)
    if has("fm"):
        fm = _magnitude(trace, lambda c: f"fm{c}")
        out["initial_fm_rms"] = _rms(fm[:skip]) if skip else None
        out["initial_fm_peak"] = float(np.max(fm[:skip])) if skip else None

    # peaks
    for name in ("fh", "fm", "fs", "fe"):
        if not has(name):
            continue
        mag = _magnitude(trace, lambda c, name=name: f"{name}{c}")
        out[f"peak_{name}"] = float(np.max(mag))
        out[f"peak_{name}_after_transient"] = float(np.max(mag[after])) if skip < n else None

    # the wall, along its normal
    pen = None
    if has("xs"):
        if wall:
            pen = np.maximum(along(lambda c: f"{c}s") - env["wall_x"], 0.0)
            out["max_penetration"] = float(np.max(pen))
        else:
            out["max_penetration"] = None

    # steady state over the final window (seconds)
    window_start = max(t[-1] - mcfg["steady_window"], 0.0)
    last = t >= window_start
    for col in [f"{c}m" for c in axes] + [f"{c}s" for c in axes] + ["fhx", "fmx", "fsx", "fex"]:
        if col in trace:
            out[f"steady_{col}"] = float(np.mean(trace[col][last]))
    steady_n = {}  # the forces along the wall's normal
    for name in ("fh", "fm", "fs", "fe"):
        if has(name):
            steady_n[name] = float(np.mean(along(lambda c, name=name: f"{name}{c}")[last]))
            if wall:
                out[f"steady_{name}_normal"] = steady_n[name]
    if pen is not None:
        out["steady_penetration"] = float(np.mean(pen[last]))
    if has("fe", "fm"):
        fe_ss, fm_ss = steady_n["fe"], steady_n["fm"]
        out["steady_contact_force_mismatch"] = (abs(fe_ss - R * fm_ss) / abs(fe_ss)
                                                if abs(fe_ss) > 1e-9 else None)
    if has("fs", "fh"):
        fh_ss, fs_ss = steady_n["fh"], steady_n["fs"]
        out["steady_slave_force_mismatch"] = (abs(fs_ss - R * fh_ss) / abs(R * fh_ss)
                                              if abs(fh_ss) > 1e-9 else None)

    # Theorem 1's impedance errors over the steady window (needs the velocities)
    z = impedance_errors(trace, scenario)
    for side, name in (("m", "master"), ("s", "slave")):
        if f"z{side}_x" in z:
            norm = np.sqrt(sum(z[f"z{side}_{c}"] ** 2 for c in axes))
            out[f"rms_impedance_error_{name}"] = _rms(norm[last])

    # energy: two-port observers over the whole run
    flows = energy_flows(trace, dt)
    for port in ("master", "slave"):
        if f"channel_{port}" in flows:
            out[f"channel_energy_{port}"] = float(flows[f"channel_{port}"][-1])
    if len(flows) == 4:  # both sides: the two two-ports
        channel = flows["channel_master"] + flows["channel_slave"]
        tele = flows["teleoperator_hand"] + flows["teleoperator_environment"]
        out["channel_energy_total"] = float(channel[-1])
        out["channel_energy_min"] = float(min(np.min(channel), 0.0)) + 0.0  # no -0.0
        out["teleoperator_energy_total"] = float(tele[-1])
        out["teleoperator_energy_min"] = float(min(np.min(tele), 0.0)) + 0.0
        # the impedance the operator feels in contact, next to the wall's
        fit = None
        if first_contact is not None and wall:
            in_contact = np.nonzero((fe_n > 0.0) & (np.arange(n) >= skip))[0]
            if _reference_moves(scenario, t[in_contact], 2.0 * mcfg["position_tolerance"],
                                normal):
                fit = felt_impedance(trace, in_contact, normal)
        if fit is not None:
            k_f, b_f, r2 = fit
            w = 2.0 * math.pi * TRANSPARENCY_FREQUENCY
            z_true = complex(env["ke"], w * env["be"])
            out["felt_stiffness"] = k_f
            out["felt_damping"] = b_f
            out["felt_fit_r2"] = r2
            out["transparency_error"] = abs(complex(k_f, w * b_f) - z_true) / abs(z_true)
        else:
            out["felt_stiffness"] = out["felt_damping"] = out["felt_fit_r2"] = None
            out["transparency_error"] = None
    if wall and has("fe"):
        out["environment_stiffness"] = env["ke"]
        out["environment_damping"] = env["be"]

    # settling: positions within position_tolerance, forces within force_tolerance
    if has("xm", "xs", "fe", "fh"):
        ptol = mcfg["position_tolerance"]
        signals = [(trace[f"{c}{side}"], ptol) for c in axes for side in "sm"]
        for name in ("fe", "fh"):  # along the wall's normal
            force = along(lambda c, name=name: f"{name}{c}")
            final = abs(float(np.mean(force[last])))
            signals.append((force, max(FORCE_FLOOR, mcfg["force_tolerance"] * final)))
        if stable and t[-1] - window_start > 0:
            settled, settling_time = _settling(t, signals, window_start)
        else:
            settled, settling_time = False, None
        out["settled"] = bool(settled)
        out["settling_time"] = settling_time
    return {k: _clean(v) for k, v in out.items()}


def _columns(group, axes):
    """The trace columns of a group: ``xm -> xm, ym``, ``fe -> fex, fey``, ``vs -> vxs, vys``."""
    if group[0] == "v":
        return [f"v{c}{group[1]}" for c in axes]
    if group[0] == "f":
        return [f"{group}{c}" for c in axes]
    return [f"{c}{group[1]}" for c in axes]


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
