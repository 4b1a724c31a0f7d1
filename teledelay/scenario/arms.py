"""The arms of a scenario: defaults that depend on the arm, and what each arm can reach.

``[master]`` and ``[slave]`` are each the paper's two-link arm (closed form) or a serial
chain read from a URDF; both work in the same task (``l = 2`` for ``"xy"``, 3 for
``"xyz"``). Resolving them fills what depends on the arm: ``simulation.gravity``
(``[0, -9.81]`` for two two-link arms, ``[0, 0, -9.81]`` otherwise), each arm's
``start`` (the paper's pose, or a URDF arm's tip at its posture) and ``posture`` (the
neutral pose), ``operator.target`` and ``alpha0`` sized to the task; and it refuses an
arm that cannot be built, a start out of reach, or a hand reference that leaves the
workspace, naming the key. A URDF no physical arm has (a negative or missing mass, an
impossible inertia, a zero joint axis, a closed loop, a moving ``<mimic>`` joint, see
:func:`teledelay.models.urdf.check_urdf`) is refused as ``<arm>.urdf``, in one line; a
two-link slave MuJoCo would refuse (``[slave] engine = "mujoco"``, links too light for
its inertia check) as ``slave.m1`` / ``slave.m2``, before anything is built; a URDF
slave MuJoCo cannot build (a collision mesh it cannot find or read, such as a COLLADA
``.dae``, or an inertia it refuses) as ``slave.urdf``, MuJoCo's reason at the end of the
line (:func:`teledelay.plants.mujoco.check_slave` compiles the arm once).

Each arm's own keys are resolved and its reach checked by its type
(:data:`teledelay.models.arms.ARM_TYPES`): :mod:`teledelay.models.two_link_type`,
:mod:`teledelay.models.urdf_type`.
"""

from ..keys import ScenarioError
from ..models.arms import ARM_TYPES, arm_type
from ..models.environment import unit_normal

__all__ = ["resolve_arms", "task_dimension", "check_reach"]


def task_dimension(section):
    """``l`` of an arm section (two-link: 2)."""
    return arm_type(section["model"]).task_dimension(section)


def _default_gravity(planar):
    """Down is -y in the plane of a planar arm (the two-link arm of eq. (59)), -z for
    spatial arms; a planar arm beside a spatial one keeps its plane's -y, in three
    components. ``planar``: whether each arm's type is planar."""
    if all(planar):
        return [0.0, -9.81]
    return [0.0, -9.81, 0.0] if any(planar) else [0.0, 0.0, -9.81]


def resolve_arms(sc, folder=None):
    """Fill the arm-dependent defaults of a scenario and check its arms, in place.

    Each arm's own keys are resolved by its type (``ArmType.resolve``); ``folder``: where
    the scenario file is, for files given relative to it.
    """
    sim = sc["simulation"]
    each_planar = [ARM_TYPES[sc[arm]["model"]].planar for arm in ("master", "slave")]
    planar = all(each_planar)
    if sim["gravity"] is None:
        sim["gravity"] = _default_gravity(each_planar)
    want = 2 if planar else 3
    if len(sim["gravity"]) != want:
        raise ScenarioError(
            f"simulation.gravity: expected {want} components "
            f"({'two two-link arms: the x-y plane' if planar else 'a URDF arm: x, y, z'}), "
            f"got {sim['gravity']}")
    for name in ("master", "slave"):
        arm = sc[name]
        ARM_TYPES[arm["model"]].resolve(arm, name, sim["gravity"], folder)
        if name == "slave" and arm.get("engine", "builtin") == "mujoco":
            from ..plants.mujoco import check_slave

            check_slave(arm, sim["gravity"], where=name)
    l = task_dimension(sc["master"])
    if task_dimension(sc["slave"]) != l:
        raise ScenarioError(f"slave.task: the master works in {l} task coordinates and the slave "
                            f"in {task_dimension(sc['slave'])}; the two must share the task")
    op = sc["operator"]
    for key, default in (("target", [0.2, 0.0]), ("alpha0", [0.0, 0.0])):
        if op[key] is None:
            op[key] = default + [0.0] * (l - 2)
        if len(op[key]) != l:
            raise ScenarioError(f"operator.{key}: expected {l} numbers for a task of {l} "
                                f"coordinates, got {op[key]}")
    try:  # the one key of the environment that depends on another (the task's size)
        sc["environment"]["normal"] = [float(v) for v in
                                       unit_normal(sc["environment"]["normal"], l)]
    except ValueError as exc:
        raise ScenarioError(f"environment.normal: {exc}") from None
    for i, row in enumerate(op["waypoints"]):
        if len(row) != 1 + l:
            raise ScenarioError(f"operator.waypoints[{i}]: expected rows [t, {', '.join('xyz'[:l])}]"
                                f" for a task of {l} coordinates, got {row}")
    return l


def check_reach(sc, points, key):
    """Every start pose and every hand reference point is reachable by both arms."""
    for name in ("master", "slave"):
        arm = sc[name]
        ARM_TYPES[arm["model"]].check_reach(arm, name, sc["simulation"]["gravity"], points,
                                            key)
