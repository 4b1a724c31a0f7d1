"""``teledelay animate``: the arms of a run, master and slave side by side, as GIF or MP4.

Everything comes from the run's folder: ``scenario.toml`` (the arms, the wall, the hand)
and ``trace.csv`` (the time ``t``, the joint angles ``qm1..``, ``qs1..`` and the forces
``fh*``, ``fe*``). Each arm gets two panels, titled with the robot's name:

- above, the whole arm at equal scale on every axis, within the space the arm sweeps
  over the run (planar tasks in the x-y plane of each arm's base, spatial ones in a
  3-D view), with the tip's path;
- below, a zoom on the tip: the tip's path at equal scale, in the plane of the task
  (the two axes along which the tip and the hand reference move most, for a spatial
  task), so that a motion of a few centimetres is seen. The master's zoom shows the
  hand's reference point and the hand force ``f_h`` at the tip, the slave's the wall
  and the wall's push on the tip (``-f_e``), as arrows of :data:`FORCE_LENGTH` per
  newton. Both zooms have the same scale.

A frame shows the sample nearest its time; frames are :data:`DEFAULT_FPS` per second
of the run unless told, at most :data:`MAX_FRAMES` (a longer run is played faster than
real time, and the command says how much). Rendering draws the still parts of the
figure once and only the moving artists per frame (blitting); a GIF gets one palette.

What is refused, before anything is drawn, with one line (a
:class:`~teledelay.keys.ScenarioError`): a folder that is not a run folder (or is one
station's folder of ``teledelay station``, which holds one side only), a ``trace.csv``
that is not a text CSV trace, lacks a column the animation needs, has a value that is
not a number or not finite (except the very last sample of a run that stopped early,
which is left out), or whose ``t`` is not increasing at the scenario's ``dt``; an
``--fps`` out of :data:`FPS_RANGE`; an ``--out`` that is a folder, does not end in
``.gif`` / ``.mp4``, or lies in a folder that is missing or cannot be written. The file
is written to a temporary name in its folder and renamed when complete.
"""

import json
import math
import os
import pathlib
import shutil
import subprocess
import tempfile
import time

import numpy as np

from .keys import ScenarioError

__all__ = ["animate_run", "FORMATS", "DEFAULT_FPS", "FPS_RANGE", "MAX_FRAMES",
           "read_run", "frame_plan", "robot_name"]

FORMATS = (".gif", ".mp4")
DEFAULT_FPS = 10
# a GIF's frame delay is counted in 1/100 s, and viewers slow down delays under 2/100 s
FPS_RANGE = {".gif": (1.0, 50.0), ".mp4": (1.0, 120.0)}
MAX_FRAMES = 600  # a longer animation is played faster than real time
FORCE_LENGTH = 0.05  # m drawn per newton
ZOOM_MIN, ZOOM_PAD, ZOOM_ASPECT = 0.02, 0.15, 0.4  # m; of the span; least height / width
TIME_TOLERANCE = 0.01  # of dt: how far the spacing of t may stray from simulation.dt
COLORS = {"m": "#1f77b4", "s": "#d62728", "hand": "#2ca02c", "env": "#9467bd",
          "path": "0.55", "wall": "0.45"}
SIDES = {"m": "master", "s": "slave"}


# --------------------------------------------------------------------------- reading


def _fail(message):
    raise ScenarioError(message)


def _station_side(folder):
    """``"master"`` / ``"slave"`` when ``folder`` is the folder of ``teledelay station``
    (its ``loop.json`` names the station's side), else None. The folder of ``teledelay
    live`` has a ``loop.json`` too, of both stations, with no side: it is a run folder."""
    path = folder / "loop.json"
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    side = info.get("side") if isinstance(info, dict) else None
    return side if side in ("master", "slave") else None


def _station_message(folder, side):
    other = "slave" if side == "master" else "master"
    return (f"RUN_DIR: {folder} is the folder of one station (teledelay station {side}; "
            f"its loop.json says side = {side!r}): its trace.csv holds the {side}'s "
            f"samples only, no {other} joint angles (q{other[0]}1, ...), and animate draws "
            "both arms; give the folder of teledelay live, which merges both stations, or "
            "of teledelay run")


def _text_lines(path):
    """The lines of ``trace.csv``, or ScenarioError for a file that is not text."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        _fail(f"RUN_DIR: {path} cannot be read ({exc.strerror})")
    nul = raw.find(b"\0")
    if nul >= 0:
        _fail(f"RUN_DIR: {path} is not a CSV trace (a binary file: byte 0x00 at offset {nul})")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        _fail(f"RUN_DIR: {path} is not a CSV trace (not UTF-8 text: byte "
              f"0x{raw[exc.start]:02x} at offset {exc.start})")
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        _fail(f"RUN_DIR: {path} is empty (not a CSV trace)")
    return lines


def _bad_value(path, lines, header, columns):
    """The line naming the first row of ``lines`` that does not parse; None if all do."""
    index = [header.index(c) for c in columns]
    for row, line in enumerate(lines[1:], start=1):
        fields = line.split(",")
        if len(fields) != len(header):
            return (f"RUN_DIR: {path} row {row} has {len(fields)} values, the header names "
                    f"{len(header)} columns")
        for c, i in zip(columns, index):
            try:
                float(fields[i])
            except ValueError:
                return (f"RUN_DIR: {path} column {c!r} is not a number at row {row} "
                        f"({fields[i].strip()[:20]!r})")
    return None


def _columns_needed(scenario, arms):
    l = arms["m"].l
    cols = ["t"]
    for side, arm in arms.items():
        cols += [f"q{side}{i + 1}" for i in range(arm.n)]
    cols += [f"fh{a}" for a in "xyz"[:l]] + [f"fe{a}" for a in "xyz"[:l]]
    return cols


def _stopped_early(folder):
    """True when the run's ``metrics.json`` says the run did not complete."""
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(metrics, dict) and (metrics.get("stable") is False or metrics.get(
        "status", "completed") != "completed")


def read_run(folder):
    """``(scenario, arms, trace, notes)`` of the run in ``folder``, every column the
    animation uses checked; ScenarioError with one line otherwise.

    ``trace`` maps the columns of :func:`_columns_needed` to arrays; rows are counted
    from 1, the first sample after the header being row 1 (line 2 of the file)."""
    from .models.arm_setup import arm_setup
    from .scenario import load_scenario

    folder = pathlib.Path(folder)
    if not folder.is_dir():
        _fail(f"RUN_DIR: {folder} is not a folder (give a run folder of teledelay run)")
    side = _station_side(folder)
    if side is not None:
        _fail(_station_message(folder, side))
    for name in ("scenario.toml", "trace.csv"):
        if not (folder / name).is_file():
            _fail(f"RUN_DIR: {folder} has no {name} (give a run folder of teledelay run)")
    path = folder / "trace.csv"
    lines = _text_lines(path)  # before the scenario: the cheap check first
    header = [c.strip() for c in lines[0].split(",")]
    if "t" not in header:
        _fail(f"RUN_DIR: {path} is not a CSV trace of teledelay: its header has no column "
              f"'t' (it starts {lines[0][:40]!r})")
    scenario = load_scenario(str(folder / "scenario.toml"))
    sim = scenario["simulation"]
    arms = {s: arm_setup(scenario[name], 1.0, sim["gravity"]) for s, name in SIDES.items()}
    columns = _columns_needed(scenario, arms)
    for c in columns:
        if c not in header:
            if c[0] == "q":
                what = f"the {SIDES[c[1]]}'s joint angles"
                why = ("; runs written before joint angles were traced cannot be animated")
            else:
                what, why = f"the {'hand' if c[1] == 'h' else 'wall'} force", ""
            _fail(f"RUN_DIR: {path} has no column {c!r} ({what}){why}")
        if header.count(c) > 1:
            _fail(f"RUN_DIR: {path} has the column {c!r} twice in its header")
    if len(lines) < 2:
        _fail(f"RUN_DIR: {path} has no samples")
    try:
        data = np.loadtxt(lines[1:], delimiter=",", usecols=[header.index(c) for c in columns],
                          ndmin=2)
    except ValueError:
        _fail(_bad_value(path, lines, header, columns) or f"RUN_DIR: {path} cannot be read")
    notes = []
    finite = np.isfinite(data)
    if not finite.all():
        rows = np.nonzero(~finite.all(axis=1))[0]
        if rows[0] == data.shape[0] - 1 and data.shape[0] > 1 and _stopped_early(folder):
            notes.append(f"the last sample (row {rows[0] + 1}, where the run stopped) is not "
                         "finite: drawn up to the one before")
            data = data[:-1]
        else:
            r = rows[0]
            c = columns[int(np.nonzero(~finite[r])[0][0])]
            _fail(f"RUN_DIR: {path} column {c!r} is not finite at row {r + 1} "
                  f"({data[r, columns.index(c)]})")
    trace = {c: data[:, i] for i, c in enumerate(columns)}
    _check_time(path, trace["t"], sim["dt"])
    return scenario, arms, trace, notes


def _check_time(path, t, dt):
    """``t`` must go up by ``dt`` from row to row (within :data:`TIME_TOLERANCE`)."""
    if t.size < 2:
        return
    step = np.diff(t)
    tol = TIME_TOLERANCE * dt + 1e-9 * np.abs(t[1:])  # the 10 digits of the trace
    bad = np.nonzero(~(np.abs(step - dt) <= tol))[0]
    if bad.size == 0:
        return
    i = int(bad[0])
    row = i + 2  # the row of t[i + 1], rows counted from 1
    if step[i] <= 0:
        _fail(f"RUN_DIR: {path} column 't' is not increasing at row {row} "
              f"({t[i]:.10g} s, then {t[i + 1]:.10g} s)")
    _fail(f"RUN_DIR: {path} column 't' jumps from {t[i]:.10g} s to {t[i + 1]:.10g} s at row "
          f"{row}; the samples of this run are {dt:g} s apart (simulation.dt)")


def robot_name(section):
    """The name of a ``[master]`` / ``[slave]`` arm: ``"two-link"`` for the paper's arm,
    the robot's name for a URDF arm (its ``<robot name>`` when given as a file)."""
    if section.get("model") != "urdf":
        return str(section.get("model", "arm"))
    source = str(section.get("urdf", "")) or "urdf"
    if source.lower().endswith(".urdf") or os.sep in source:
        p = pathlib.Path(source)
        try:
            import xml.etree.ElementTree as ET

            for _, elem in ET.iterparse(p, events=("start",)):
                name = elem.get("name") if elem.tag == "robot" else None
                return name or p.stem
        except (OSError, ET.ParseError):
            pass
        return p.stem
    return source


# --------------------------------------------------------------------------- options


def check_fps(fps, suffix=".gif"):
    """``fps`` as a float within :data:`FPS_RANGE` for the format, or ScenarioError."""
    lo, hi = FPS_RANGE[suffix]
    try:
        value = float(fps)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and lo <= value <= hi):
        others = ", ".join(f"{a:g} to {b:g} for {s}" for s, (a, b) in FPS_RANGE.items()
                           if s != suffix)
        _fail(f"--fps: frames per second must be a number from {lo:g} to {hi:g} for "
              f"{suffix} ({others}), got {fps}")
    return value


def check_out(out):
    """``--out``: a file name ending in .gif or .mp4, not a folder, in a folder where a
    file can be created (tried: the one honest test, also for root). Nothing is left."""
    if str(out).strip() == "":
        _fail(f"--out: the file name must not be empty (give a name ending in "
              f"{' or '.join(FORMATS)})")
    out = pathlib.Path(out)
    suffix = out.suffix.lower()
    if out.is_dir():
        _fail(f"--out: {out} is a folder; give a file name ending in {' or '.join(FORMATS)}")
    if suffix not in FORMATS:
        _fail(f"--out: {out} must end in {' or '.join(FORMATS)}")
    parent = out.parent
    if not parent.exists():
        _fail(f"--out: the folder {parent} of {out.name} does not exist")
    if not parent.is_dir():
        _fail(f"--out: {parent} is not a folder, so {out} cannot be written")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        _fail(f"--out: cannot write {out}: no file can be created in {parent} "
              f"({exc.strerror})")
    if suffix == ".mp4" and _ffmpeg() is None:
        _fail("--out: writing MP4 needs ffmpeg on the PATH; write a .gif instead")
    return out, suffix


def _ffmpeg():
    import matplotlib

    return shutil.which(matplotlib.rcParams["animation.ffmpeg_path"])


def frame_plan(t, fps, max_frames=None):
    """``(index, step)``: the trace row of each frame and the run time between frames.

    One frame per ``1/fps`` s of the run, from ``t[0]`` to ``t[-1]``; beyond
    ``max_frames`` the frames are spread evenly over the run (``step > 1/fps``: played
    faster than real time)."""
    max_frames = MAX_FRAMES if max_frames is None else max_frames
    span = float(t[-1] - t[0])
    frames = int(math.floor(span * fps + 1e-6)) + 1
    step = 1.0 / fps
    if frames > max_frames:
        frames = max_frames
        step = span / (max_frames - 1)
    times = t[0] + step * np.arange(frames)
    index = np.searchsorted(t, times).clip(0, t.size - 1)
    before = (index - 1).clip(0)
    nearer = np.abs(t[before] - times) < np.abs(t[index] - times)
    index = np.where(nearer, before, index)
    return index, step


# --------------------------------------------------------------------------- drawing


def _limits(points, pad_fraction, min_span):
    """Equal-scale limits (lo, hi) per axis around ``points`` (k, d)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = max(float(np.max(hi - lo)), min_span) * (1 + 2 * pad_fraction)
    centre = (lo + hi) / 2
    return centre - span / 2, centre + span / 2


def _zoom_axes(paths, l):
    """The two task axes the zoom shows: (0, 1) in the plane; in space the two along
    which the tips move most (x and the vertical z before y on a tie)."""
    if l == 2:
        return (0, 1)
    spread = sum(np.ptp(p, axis=0) for p in paths)
    order = sorted(range(3), key=lambda i: (-round(float(spread[i]), 4), (0, 2, 1).index(i)))
    return tuple(sorted(order[:2]))


class _Figure:
    """The figure, its still background and the artists moved per frame."""

    def __init__(self, scenario, arms, trace, index, dpi):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from .models.arms import joint_positions, make_arm_data
        from .models.environment import normal_axis
        from .models.operator import hand_reference, operator_from_section

        self.plt = plt
        self.trace, self.index = trace, index
        l = arms["m"].l
        self.spatial = spatial = l == 3
        # the arm at every frame, in its base frame, (frames, points, 3)
        data = {s: make_arm_data(arms[s].model) for s in SIDES}
        self.joints = {s: np.array([joint_positions(arms[s].model, q, data[s]) for q in
                                    np.column_stack([trace[f"q{s}{i + 1}"]
                                                     for i in range(arms[s].n)])[index]])
                       for s in SIDES}
        # the tip at every sample would be costly for a URDF arm: the frames' tips
        self.tips = {s: self.joints[s][:, -1, :] for s in SIDES}
        hand = operator_from_section(scenario["operator"])
        ref, refd = np.zeros(l), np.zeros(l)
        refs = []
        for k in index:
            hand_reference(hand, float(trace["t"][k]), ref, refd)
            refs.append(arms["m"].x0 + ref)
        self.ref = np.zeros((len(index), 3))
        self.ref[:, :l] = np.array(refs)
        env = scenario["environment"]
        # the wall, when its normal is a task axis: the plane (line) where that coordinate
        # is ``value``; a wall of another normal is not drawn
        self.wall = None
        found = normal_axis(env.get("normal")) if env["model"] == "wall" else None
        if found is not None:
            axis, sign = found
            self.wall = (axis, float(arms["s"].x0[axis]) + sign * env["wall_x"])
        self.forces = {s: np.column_stack([trace[f"f{'h' if s == 'm' else 'e'}{a}"]
                                           for a in "xyz"[:l]])[index] for s in SIDES}
        zoom = self.zoom = _zoom_axes([self.tips["m"], self.tips["s"], self.ref], l)
        names = "xyz"

        # the zoom windows: each tip's path (and the hand reference, the wall), the same
        # size for both, at equal scale: wide for a motion along x
        boxes = {}
        for s in SIDES:
            pts = [self.tips[s][:, zoom]]
            if s == "m":
                pts.append(self.ref[:, zoom])
            elif self.wall is not None and self.wall[0] in zoom:
                w = self.tips[s][:, zoom].copy()
                w[:, zoom.index(self.wall[0])] = self.wall[1]
                pts.append(w)
            pts = np.vstack(pts)
            boxes[s] = (pts.min(axis=0), pts.max(axis=0))
        span = np.max([hi - lo for lo, hi in boxes.values()], axis=0)
        big = max(float(span.max()), ZOOM_MIN) * (1 + 2 * ZOOM_PAD)
        window = np.maximum(span * (1 + 2 * ZOOM_PAD), ZOOM_ASPECT * big)
        self.window = window
        # inches: the columns are about 4 in wide; the zoom row as high as its window
        top_h = 3.7
        low_h = float(np.clip(4.0 * window[1] / window[0], 1.6, 4.0))
        height = top_h + low_h + 1.9
        self.fig = fig = plt.figure(figsize=(10, height), dpi=dpi)
        grid = fig.add_gridspec(2, 2, height_ratios=(top_h, low_h), left=0.07, right=0.97,
                                bottom=0.95 / height, top=1 - 0.3 / height, wspace=0.22,
                                hspace=0.65 / ((top_h + low_h) / 2))
        self.animated = []
        self.lines, self.zlines, self.arrows, self.ztexts = {}, {}, {}, {}
        for col, s in enumerate(SIDES):
            color = COLORS[s]
            title = f"{SIDES[s]}: {robot_name(scenario[SIDES[s]])}"
            pts = self.joints[s].reshape(-1, 3)
            if spatial:
                ax = fig.add_subplot(grid[0, col], projection="3d")
                lo, hi = _limits(pts, 0.05, 0.1)
                ax.set_xlim(lo[0], hi[0])
                ax.set_ylim(lo[1], hi[1])
                ax.set_zlim(lo[2], hi[2])
                ax.set_box_aspect((1, 1, 1))  # a cube of equal spans: equal scale
                ax.view_init(elev=20, azim=-60)
                for axis in "xyz":
                    getattr(ax, f"set_{axis}label")(f"{axis} (m)", fontsize=8, labelpad=-2)
                ax.tick_params(labelsize=7, pad=0)
                tip = self.tips[s]
                ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], color=COLORS["path"], lw=1)
                if s == "s" and self.wall is not None:
                    axis, value = self.wall
                    u, v = (i for i in range(3) if i != axis)
                    uu, vv = np.meshgrid([lo[u], hi[u]], [lo[v], hi[v]])
                    grid3 = [None] * 3
                    grid3[axis], grid3[u], grid3[v] = np.full_like(uu, value), uu, vv
                    ax.plot_surface(*grid3, color="0.5", alpha=0.25)
                (line,) = ax.plot([], [], [], "o-", lw=3, ms=4, color=color, animated=True)
            else:
                ax = fig.add_subplot(grid[0, col])
                lo, hi = _limits(pts[:, :2], 0.08, 0.1)
                ax.set_xlim(lo[0], hi[0])
                ax.set_ylim(lo[1], hi[1])
                ax.set_aspect("equal", adjustable="box")
                ax.set_xlabel("x (m)", fontsize=8)
                ax.set_ylabel("y (m)", fontsize=8)
                ax.tick_params(labelsize=7)
                ax.grid(True, lw=0.3)
                tip = self.tips[s]
                ax.plot(tip[:, 0], tip[:, 1], color=COLORS["path"], lw=1)
                if s == "s" and self.wall is not None:
                    axis, value = self.wall
                    (ax.axvline if axis == 0 else ax.axhline)(value, color=COLORS["wall"],
                                                              lw=2, alpha=0.6)
                (line,) = ax.plot([], [], "o-", lw=3, ms=5, color=color, animated=True)
            ax.set_title(title, fontsize=10)
            self.lines[s] = line
            # the zoom on the tip
            zx = fig.add_subplot(grid[1, col])
            lo, hi = boxes[s]
            centre = (lo + hi) / 2
            zx.set_xlim(centre[0] - window[0] / 2, centre[0] + window[0] / 2)
            zx.set_ylim(centre[1] - window[1] / 2, centre[1] + window[1] / 2)
            zx.set_aspect("equal", adjustable="box")
            a, b = zoom
            zx.set_xlabel(f"{names[a]} (m)", fontsize=8)
            zx.set_ylabel(f"{names[b]} (m)", fontsize=8)
            zx.tick_params(labelsize=7)
            zx.grid(True, lw=0.3)
            plane = f"{names[a]}-{names[b]} plane, " if spatial else ""
            zx.set_title(f"{SIDES[s]} tip, zoomed ({plane}{window[0] * 100:.3g} cm across)",
                         fontsize=9)
            zx.plot(self.tips[s][:, a], self.tips[s][:, b], color=COLORS["path"], lw=1,
                    label="tip path")
            if s == "s" and self.wall is not None and self.wall[0] in zoom:
                axis, value = self.wall
                (zx.axvline if a == axis else zx.axhline)(value, color=COLORS["wall"], lw=2,
                                                          alpha=0.6, label="wall")
            (zline,) = zx.plot([], [], "o-", lw=3, ms=6, color=color, animated=True)
            push = COLORS["hand"] if s == "m" else COLORS["env"]
            arrow = zx.quiver([centre[0]], [centre[1]], [0.0], [0.0], angles="xy",
                              scale_units="xy", scale=1.0, color=push, width=0.008,
                              animated=True, zorder=5)
            name = "f_h" if s == "m" else "-f_e"
            zx.plot([], [], color=push, lw=2, label=f"{name} ({FORCE_LENGTH * 100:g} cm/N)")
            if s == "m":
                (self.target,) = zx.plot([], [], "x", color=COLORS["hand"], ms=9, mew=2,
                                         label="hand reference", animated=True)
            zx.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=3, fontsize=7,
                      frameon=False)
            ztext = zx.text(0.02, 0.97, "", transform=zx.transAxes, fontsize=8, va="top",
                            animated=True)
            self.zlines[s], self.arrows[s], self.ztexts[s] = zline, arrow, ztext
            self.animated += [line, zline, arrow, ztext]
        self.animated.append(self.target)
        fig.canvas.draw()
        self.background = fig.canvas.copy_from_bbox(fig.bbox)
        self.size = fig.canvas.get_width_height()

    def draw(self, frame):
        """The RGBA pixels (h, w, 4) of ``frame``."""
        a, b = self.zoom
        t = self.trace["t"][self.index[frame]]
        for s in SIDES:
            pts = self.joints[s][frame]
            if self.spatial:
                self.lines[s].set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
            else:
                self.lines[s].set_data(pts[:, 0], pts[:, 1])
            self.zlines[s].set_data(pts[:, a], pts[:, b])
            f = self.forces[s][frame]
            # the force on each arm: +f_h on the master, -f_e on the slave (f_e > 0 when
            # the wall pushes back, entering eq. (2) as -J^T f_e)
            d = FORCE_LENGTH * (f if s == "m" else -f)
            d3 = np.zeros(3)
            d3[:d.size] = d
            self.arrows[s].set_offsets([[pts[-1, a], pts[-1, b]]])
            self.arrows[s].set_UVC([d3[a]], [d3[b]])
            name = "f_h" if s == "m" else "f_e"
            # one text per panel and frame (text is what costs most to draw)
            self.ztexts[s].set_text(f"t = {t:.2f} s   |{name}| = {np.linalg.norm(f):.3f} N")
        self.target.set_data([self.ref[frame, a]], [self.ref[frame, b]])
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for artist in self.animated:
            artist.axes.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba())

    def close(self):
        self.plt.close(self.fig)


def _palette(first):
    """One GIF palette for every frame: the first frame's colours and every colour the
    animation may draw later, blended with white (the antialiased edges)."""
    from matplotlib.colors import to_rgb
    from PIL import Image

    swatch = []
    for c in COLORS.values():
        rgb = np.array(to_rgb(c))
        for alpha in np.linspace(0.1, 1.0, 10):
            swatch.append(255 * (alpha * rgb + (1 - alpha)))
    swatch = np.array(swatch, dtype=np.uint8)
    w = first.shape[1]
    strip = np.zeros((4, w, 3), dtype=np.uint8) + 255
    n = min(len(swatch), w)
    strip[:, :n] = swatch[None, :n]
    img = Image.fromarray(np.vstack([first[:, :, :3], strip]))
    return img.quantize(colors=255, method=Image.Quantize.MEDIANCUT)


class _Progress:
    """``frames done / total, elapsed`` on a stream: rewritten in place on a terminal,
    a line per tenth otherwise."""

    def __init__(self, stream, total):
        self.stream, self.total = stream, total
        self.start = time.perf_counter()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.last_tenth, self.last_time = 0, 0.0

    def __call__(self, done):
        if self.stream is None:
            return
        now = time.perf_counter() - self.start
        if self.tty:
            if done == self.total or now - self.last_time >= 0.2:
                end = "\n" if done == self.total else ""
                self.stream.write(f"\ranimate: frame {done}/{self.total}, {now:.1f} s{end}")
                self.stream.flush()
                self.last_time = now
            return
        tenth = done * 10 // self.total
        if tenth > self.last_tenth or done == self.total:
            self.stream.write(f"animate: {done}/{self.total} frames, {now:.1f} s\n")
            self.stream.flush()
            self.last_tenth = tenth

    def say(self, text):
        if self.stream is not None:
            self.stream.write(f"animate: {text}\n")
            self.stream.flush()


def _gif_durations(frames, fps):
    """Per-frame delays in ms, whole centiseconds (a GIF's unit), adding up to
    ``frames / fps`` s: no drift at an fps that 100 does not divide."""
    ends = np.round(np.arange(1, frames + 1) * 100.0 / fps).astype(int)
    cs = np.diff(np.concatenate([[0], ends]))
    return [int(10 * max(c, 1)) for c in cs]


def _render_gif(figure, frames, fps, fh, progress):
    from PIL import Image

    w, h = figure.size
    images, palette = [], None
    for i in range(frames):
        rgba = figure.draw(i)
        if palette is None:
            palette = _palette(rgba)
        rgb = Image.frombuffer("RGBA", (w, h), rgba, "raw", "RGBA", 0, 1).convert("RGB")
        images.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
        progress(i + 1)
    progress.say("writing the GIF")
    images[0].save(fh, format="GIF", save_all=True, append_images=images[1:],
                   duration=_gif_durations(frames, fps), loop=0, optimize=False)


def _render_mp4(figure, frames, fps, tmp, progress):
    w, h = figure.size
    cmd = [_ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba",
           "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-",
           "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-f", "mp4", tmp]
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=err)
        try:
            for i in range(frames):
                proc.stdin.write(memoryview(figure.draw(i)).cast("B"))
                progress(i + 1)
            proc.stdin.close()
        except BrokenPipeError:  # ffmpeg stopped: its status and message say why
            try:
                proc.stdin.close()
            except OSError:
                pass
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        code = proc.wait()
        if code != 0:
            err.seek(0)
            tail = err.read().decode("utf-8", "replace").strip().splitlines()[-1:] or ["?"]
            _fail(f"--out: ffmpeg could not write the MP4 (exit status {code}): {tail[0]}")


def animate_run(folder, out=None, fps=DEFAULT_FPS, dpi=80, progress=None):
    """Write the animation of the run in ``folder``; returns ``(path, frames, speed)``,
    ``speed`` the playback speed (1.0: real time; more when the run needed more than
    :data:`MAX_FRAMES` frames). ``progress``: a stream (``sys.stderr``) told the frames
    done and the time taken, or None."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        _fail(f"RUN_DIR: {folder} is not a folder (give a run folder of teledelay run)")
    out, suffix = check_out(out if out is not None else folder / "animation.gif")
    fps = check_fps(fps, suffix)
    scenario, arms, trace, notes = read_run(folder)
    index, step = frame_plan(trace["t"], fps)
    frames = int(index.size)
    speed = step * fps
    tell = _Progress(progress, frames)
    for note in notes:
        tell.say(note)
    pace = "real time" if abs(speed - 1) < 1e-9 else f"{speed:.3g}x real time"
    tell.say(f"drawing {frames} frames ({trace['t'][index[-1]] - trace['t'][index[0]]:.3g} s "
             f"of the run, {fps:g} per second, {pace})")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent)
    figure = None
    try:
        figure = _Figure(scenario, arms, trace, index, dpi)
        if suffix == ".gif":
            with os.fdopen(fd, "wb") as fh:
                fd = None
                _render_gif(figure, frames, fps, fh, tell)
        else:
            os.close(fd)
            fd = None
            _render_mp4(figure, frames, fps, tmp, tell)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, out)
    except BaseException:
        if fd is not None:
            os.close(fd)
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    finally:
        if figure is not None:
            figure.close()
    return out, frames, speed


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask
