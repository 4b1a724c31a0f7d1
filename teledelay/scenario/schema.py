"""The scenario schema: every section, every key, its type, default, bounds and meaning.

This is the one place the keys are declared; validation (:mod:`.checks`), the writer
(:mod:`.writing`) and the key reference of ``docs/scenarios.md`` (:mod:`.reference`) all
read it. A key whose ``used_when`` names another key of its section applies only when
that key has one of the given values (``delay.jitter`` only with ``delay.model =
"jitter"``); a scenario that sets it otherwise is refused, as another controller's gain
is.
"""

import pathlib

from ..channel.models import CHANNEL_MODELS, VARYING_SHAPES
from ..keys import Key
from ..models.arms import ARM_TYPES
from ..models.environment import MODELS as ENVIRONMENT_MODELS
from ..models.operator import INTERPOLATIONS, REFERENCES
from ..models.two_link_type import START as TWO_LINK_START
from ..models.two_link_type import WORKSPACE_MARGIN

__all__ = ["SECTIONS", "TOP_LEVEL", "BUILTINS", "BUILTIN_DIR", "MAX_SAMPLES", "MAX_DELAY",
           "MAX_DELAY_SAMPLES", "MAX_SEED", "WORKSPACE_MARGIN", "ARM_MODELS", "TASKS",
           "TWO_LINK_START"]

MAX_SAMPLES = 5_000_000

MAX_DELAY = 100.0  # s, one way

MAX_DELAY_SAMPLES = 1_000_000  # round trip, in samples: the predictor's window

MAX_SEED = 2**63 - 1  # seeds are stored as 64-bit integers (sweep tables)


_POSITIVE = dict(low=0.0, low_open=True)

_NON_NEGATIVE = dict(low=0.0)
_VARYING = ("model", ("varying",))



ARM_MODELS = tuple(ARM_TYPES)
TASKS = ("xy", "xyz")
_TWO_LINK = ("model", ("two-link",))
_URDF = ("model", ("urdf",))
_RECORDED = ("reference", ("recorded",))


def _arm_keys():
    return (
        Key("model", "str", "two-link",
            "the arm: the paper's planar two-link of eq. (59) in closed form, or a serial "
            "chain from a URDF", choices=ARM_MODELS),
        Key("m1", "float", 0.2, "mass of link 1, kg", used_when=_TWO_LINK, **_POSITIVE),
        Key("m2", "float", 0.2, "mass of link 2, kg", used_when=_TWO_LINK, **_POSITIVE),
        Key("l1", "float", 0.2, "length of link 1, m", used_when=_TWO_LINK, **_POSITIVE),
        Key("l2", "float", 0.2, "length of link 2, m", used_when=_TWO_LINK, **_POSITIVE),
        Key("elbow", "str", "right",
            "side of the base-to-hand line the elbow is on, seen from the base",
            choices=("right", "left"), used_when=_TWO_LINK),
        Key("urdf", "str", "",
            "the robot: a URDF file (relative to the scenario file), a robot of the "
            "example-robot-data package (panda, ur5, ...) or of teledelay (planar_3link, "
            "paper_two_link)", used_when=_URDF),
        Key("tip", "str", "", "the frame whose origin is the end effector", used_when=_URDF),
        Key("joints", "strings", [],
            "the joints that move (default: those from the base to the tip); the others are "
            "locked", used_when=_URDF),
        Key("lock", "angles", {},
            "angles (rad) or positions (m) of locked joints, by name (default: the neutral "
            "pose)", used_when=_URDF),
        Key("task", "str", "xyz", "the task coordinates of the tip, in the base frame",
            choices=TASKS, used_when=_URDF),
        Key("start", "vector", None,
            "end-effector start position in the arm's base frame, task coordinates, m",
            length=(2, 3),
            default_doc=f"{TWO_LINK_START} (two-link); the tip at the posture (urdf)"),
        Key("posture", "vector", [],
            "joint angles of the moving joints from which the start pose is sought and to "
            "which a redundant arm's null-space motion is pulled (default: the neutral "
            "pose)", length=None, used_when=_URDF),
        Key("max_force", "float", None,
            "limit on the controller's end-effector force command: its norm is saturated "
            "at this, N (f_m / f_s in the trace are the limited force; for adaptive and "
            "fixed the motors also compensate the arm's own dynamics beyond it)",
            default_doc="unlimited", **_POSITIVE),
    )


SECTIONS = {
    "simulation": (
        Key("dt", "float", 0.001, "control sampling period T, s", **_POSITIVE),
        Key("duration", "float", 20.0, "simulated time, s", **_POSITIVE),
        Key("substeps", "int", 4, "RK4 plant steps per control period", low=1, high=1000),
        Key("max_speed", "float", 10.0,
            "a run whose end-effector speed exceeds this is stopped as unstable, m/s", **_POSITIVE),
        Key("max_force", "float", 1.0e4,
            "a run whose forces exceed this is stopped as unstable, N", **_POSITIVE),
        Key("gravity", "vector", None, "gravity in the arms' base frame, m/s^2", length=(2, 3),
            default_doc="[0, -9.81] with two two-link arms, [0, 0, -9.81] otherwise"),
    ),
    "delay": (
        Key("forward", "float", 0.4, "mean master -> slave delay, s", low=0.0, high=MAX_DELAY),
        Key("backward", "float", 0.4, "mean slave -> master delay, s", low=0.0, high=MAX_DELAY),
        Key("model", "str", "constant",
            "channel: constant delay, smoothly varying delay, or per-packet jitter",
            choices=CHANNEL_MODELS),
        Key("min", "float", 0.0, "varying: smallest one-way delay, s", low=0.0, high=MAX_DELAY,
            used_when=_VARYING),
        Key("max", "float", 1.0, "varying: largest one-way delay, s", low=0.0, high=MAX_DELAY,
            used_when=_VARYING),
        Key("period", "float", 2.0, "varying: period of the sine, time to cross the band "
            "for the walk, s (at least two samples)", low=0.0, low_open=True, high=1.0e6,
            used_when=_VARYING),
        Key("shape", "str", "sine", "varying: sinusoidal or bounded random walk",
            choices=VARYING_SHAPES, used_when=_VARYING),
        Key("jitter", "float", 0.02, "jitter: standard deviation of each packet's delay, s",
            low=0.0, high=MAX_DELAY, used_when=("model", ("jitter",))),
        Key("loss", "float", 0.0, "fraction of packets lost (Gilbert-Elliott), any model",
            low=0.0, high=1.0, high_open=True),
        Key("burst", "float", 1.0, "mean number of packets lost in a row (loss at most "
            "burst / (1 + burst))", low=1.0, high=1.0e6),
        Key("seed", "int", 0, "seed of the channel's randomness", low=0, high=MAX_SEED),
    ),
    "operator": (
        Key("kh", "float", 5.0, "hand stiffness K_h, N/m", **_NON_NEGATIVE),
        Key("bh", "float", 0.7, "hand damping B_h, N s/m", **_NON_NEGATIVE),
        Key("target", "vector", None,
            "hand reference: step size / ramp end / sine amplitude, m (x, y or x, y, z)",
            length=(2, 3), default_doc="[0.2, 0.0] (a planar task), [0.2, 0.0, 0.0] (spatial)"),
        Key("reference", "str", "step", "shape of the hand reference x_h(t)",
            choices=REFERENCES),
        Key("alpha0", "vector", None, "constant non-passive hand force alpha_0 of (3), N",
            length=(2, 3), default_doc="zero"),
        Key("onset", "float", 0.0, "time the reference starts to move, s", **_NON_NEGATIVE),
        Key("rise_time", "float", 1.0, "duration of a ramp or smooth move, s", **_POSITIVE),
        Key("frequency", "float", 0.5, "frequency of the sine reference, Hz", **_POSITIVE),
        Key("waypoints", "table", [], "rows [t, x, y] (or [t, x, y, z]) of the waypoints "
            "reference (s, m, m)", length=(3, 4)),
        Key("file", "str", "", "the recording the \"recorded\" reference replays: a CSV "
            "file with the header t,x,y (or t,x,y,z) and one row per instant, s and m from "
            "the start pose (the operator.csv of a console session); relative to the "
            "scenario file's folder, else to the working folder", used_when=_RECORDED),
        Key("interpolation", "str", "hold", "how the recording is read between its rows: "
            "\"hold\" keeps each row's position until the next row (xd_h = 0), as the "
            "console applied it; \"linear\" joins the rows as waypoints do",
            choices=INTERPOLATIONS, used_when=_RECORDED),
    ),
    "environment": (
        Key("model", "str", "wall", "\"wall\": unilateral spring-damper; \"free\": no contact",
            choices=ENVIRONMENT_MODELS),
        Key("wall_x", "float", 0.14, "wall position, m from the slave's start pose along the "
            "normal"),
        Key("normal", "vector", None, "the wall's unit normal in the task frame, pointing into "
            "the wall (the direction the slave presses it, and of a positive contact force): "
            "[0, 0, -1] is a table under the arm", length=(2, 3),
            default_doc="the x axis, [1, 0] or [1, 0, 0]"),
        Key("ke", "float", 30.0, "wall stiffness, N/m", **_NON_NEGATIVE),
        Key("be", "float", 1.0, "wall damping, N s/m", **_NON_NEGATIVE),
    ),
    "master": _arm_keys(),
    "slave": _arm_keys() + (
        Key("engine", "str", "builtin",
            "what simulates the slave arm and its environment: the package's own plant, "
            "or MuJoCo (the two-link slave or a URDF slave, its collision meshes inert: only "
            "the tip touches the wall; pip install 'teledelay[mujoco]')",
            choices=("builtin", "mujoco")),
    ),
    "uncertainty": (
        Key("mass_scale", "float", 0.5,
            "the controllers' robot models start from the true masses times this", **_POSITIVE),
    ),
    "impedance": (
        Key("m", "float", 0.1, "desired end-effector mass M, kg", **_POSITIVE),
        Key("b", "float", 5.0, "desired end-effector damping B, N s/m", **_POSITIVE),
    ),
    "live": (
        Key("watchdog", "float", 0.1,
            "teledelay station / live: a station whose packets lag the channel's schedule by "
            "more than this commands zero force (gravity held) until they return, s",
            low=0.0, low_open=True, high=100.0),
        Key("max_lateness", "float", 0.1,
            "teledelay station / live: a station whose sample starts or ends more than this "
            "after its deadline (fallen behind real time, or a device call that does not "
            "return) stops in its safe state: status overrun or device fault, exit 1, s",
            low=0.0, low_open=True, high=100.0),
    ),
    "metrics": (
        Key("transient", "float", 0.05,
            "initial interval left out of RMS figures and reported apart, s", **_NON_NEGATIVE),
        Key("steady_window", "float", 1.0, "final interval averaged for steady-state values, s",
            **_POSITIVE),
        Key("position_tolerance", "float", 0.002, "settling band for positions, m",
            **_POSITIVE),
        Key("force_tolerance", "float", 0.05,
            "settling band for forces, relative to the steady value (at least 0.01 N)",
            **_POSITIVE),
    ),
}

TOP_LEVEL = (
    Key("description", "str", "", "one line saying what the scenario is"),
)


BUILTIN_DIR = pathlib.Path(__file__).resolve().parent.parent / "scenarios"

BUILTINS = {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.toml"))}

