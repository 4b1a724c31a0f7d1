"""The slave arm and its wall simulated by MuJoCo (``[slave] engine = "mujoco"``): the
whole back-end, one module.

Needs the ``mujoco`` package (``pip install 'teledelay[mujoco]'``); a URDF slave needs
the ``robots`` extra too (pinocchio reads the URDF). The module writes the MuJoCo model
(MJCF) of the scenario's slave arm and wall, drives it from Python as a
:class:`~teledelay.devices.Device` (:class:`MujocoSlaveArm`: ``teledelay live``'s slave
station, :func:`teledelay.schedule.run_devices`), and from compiled code as a plant of
the sample schedule (:data:`MujocoPlant`: ``teledelay run``, ``simulate``,
``Simulator``), and registers both as the engine ``"mujoco"``
(:func:`teledelay.plants.base.register_engine`). The master keeps the built-in plant.

The arms
    Two writers, one device and one compiled plant for both:

    * the paper's two-link arm (``[slave] model = "two-link"``, :func:`slave_mjcf`,
      :class:`MujocoArm`): two uniform rods of masses ``m1``, ``m2`` and lengths ``l1``,
      ``l2`` in the x-y plane, each with an explicit inertial (mass, centre at
      mid-length, ``I_zz = m l^2 / 12`` about it), chained by two hinges about z;
    * any URDF arm (``[slave] model = "urdf"``, :func:`chain_mjcf`,
      :class:`MujocoURDFArm`): written from the package's own chain of that URDF
      (:func:`teledelay.models.urdf.load_chain`, the arm the built-in plant
      integrates), not by MuJoCo's URDF importer, so that the two are the same arm: the
      same moving joints, the locked joints folded into the body they are locked to at
      their ``lock`` values, one MuJoCo body per moving joint placed as the chain's joint
      frame at ``q = 0`` (``pos``, ``quat`` of its ``rot``, ``pos``), a hinge or a slide
      about the chain's axis, the inertia of the URDF (``theta``, the locked links'
      merged in: the mass, the centre of mass and the inertia about it,
      ``inertiafromgeom = "false"``, so no geom adds any), and the tip frame as a site.
      The URDF's collision geometry (:func:`teledelay.models.urdf.collision_shapes`:
      meshes, boxes, spheres, cylinders, capsules) is placed on the same bodies, but it is
      *inert*: no geom collides (``contype = conaffinity = 0``) except the tip sphere
      with the wall, through one explicit pair. So the arm's links pass through the
      wall and through each other, as in the built-in plant; the meshes are there to be
      seen (and for a later contact model), not for contact.

    For both: joint damping, armature and friction loss zero and no joint limits (the
    built-in plant has none: its joints are free, what the controllers keep in range is
    theirs), gravity the scenario's ``simulation.gravity``, ``timestep =
    simulation.dt / simulation.substeps``. The integrator is :data:`INTEGRATOR`,
    ``"implicitfast"`` (one evaluation per step; with no joint damping it is
    semi-implicit Euler), or ``"RK4"`` as the builtin plant (four evaluations per step:
    with it a free motion is the builtin's to 1e-12 for the two-link arm; against the
    wall both agree with the builtin to 1e-6 at steady state, and ``implicitfast`` runs
    twice as fast). MuJoCo's automatic reset on a diverging state is disabled (the loop's
    envelope sees it), and so is its island discovery (one kinematic tree: it only costs
    time).

Angles
    The chain's coordinates are MuJoCo's (relative joint angles or positions). The
    paper's two-link ``q`` are *absolute* link angles; MuJoCo's hinges are *relative*
    (``r1 = q1``, ``r2 = q2 - q1``). With ``A = [[1, 0], [1, 1]]``: ``q = A r``,
    ``qd = A rd``, ``qdd = A rdd``, and, power being invariant (``tau . qd = tau_r .
    rd``), the hinge torques are ``tau_r = A^T tau = (tau1 + tau2, tau2)``; the other way
    round ``tau = A^-T tau_r = (tau_r1 - tau_r2, tau_r2)``. The device and the plant hold
    ``A`` (the identity for a chain) and apply it as a matrix; its entries are 0 and
    +-1, so the products are exact and the two-link numbers are those of the explicit
    sums.

The wall
    A plane geom of the world body and the tip a sphere of ``radius`` centred at the tip
    (the end of link 2; the URDF's tip frame). For the wall's unit normal ``n`` in the
    task frame (default the first task axis, the built-in wall's; ``normal`` of the
    devices and of :func:`wall_geom`), written ``n3`` in the world frame (the base frame:
    zero on the coordinates the task leaves out), the plane is ``n3 . y = n3 . x0 +
    wall_x + radius`` (``x0``: the slave's start tip, world frame) with its outward normal
    ``-n3``: the sphere's signed distance to it is ``-p``, with ``p = n . x_s - wall_x``
    the built-in penetration (``x_s`` the tip's displacement from its start, task
    frame). So ``n = x`` is the built-in wall ``x = wall_x``, and ``n = (0, 0, -1)`` with
    ``wall_x = 0.05`` a table 5 cm under the start tip, which the tip pushes down on (the
    wall pushes back up, along ``-n``); ``n = (0, 0, 1)`` is a ceiling the tip pushes up
    into. One explicit contact pair, ``condim = 1`` (frictionless, like the builtin
    wall); no other geom collides.

solref / solimp (MuJoCo's direct form, constant impedance)
    For one frictionless contact MuJoCo's solver gives the normal force
    ``f = (a_ref - a_n) / R`` (clamped at ``f >= 0``), with the reference acceleration
    ``a_ref = -B v_n - K d r`` (``r = -p`` the signed distance, ``v_n = -pd``, ``a_n`` the
    separating acceleration), ``R = (1 - d) / d * Ahat`` and, for
    ``solref = (-k, -b)`` and ``solimp = (d, d, ...)`` (``dmin = dmax = d``),
    ``K = k / d^2``, ``B = b / d``. ``Ahat`` is MuJoCo's diagonal approximation of the
    contact's inverse inertia, ``body_invweight0`` of the tip's body (link 2; the last
    moving body of a chain), a model constant (computed at ``qpos0``, the wall is
    static). Substituting, the wall MuJoCo renders is::

        f = K_e p + B_e pd + m_a pdd,   K_e = k / ((1-d) Ahat),  B_e = b / ((1-d) Ahat),
                                        m_a = d / ((1-d) Ahat)

    so :func:`wall_solref` sets ``k = ke (1-d) Ahat`` and ``b = be (1-d) Ahat``: the
    stiffness and damping are exactly ``ke``, ``be``, in every configuration, and the
    soft constraint adds a normal inertia ``m_a`` to the tip while it is in contact
    (``IMPEDANCE = d = 0.01``: ``m_a = 0.0101 / Ahat``). It acts only in transients, never
    at rest, and it is not small: ``1 / Ahat`` is MuJoCo's body-level approximation, not
    the tip's inertia along the normal ``1 / (n^T J M^-1 J^T n)``. For the paper's arm
    ``m_a`` = 7.1 g, 7.6 % of the latter where paper-fig3's slave rests on the wall
    (0.147 m from the start; 7.35 % at the wall's surface, 3.7 % at the start pose); for
    the Panda of panda-wall (tip ``panda_hand_tcp``, ``1 / Ahat`` = 4.34 kg) ``m_a`` =
    43.9 g, 4.27 % of the tip's 1.028 kg along x where it rests on the wall (4.29 % at
    the wall's surface, 4.57 % at the start pose; measured by ``tests/test_mujoco.py``
    and ``tests/test_mujoco_urdf.py``). The built-in wall adds
    no inertia, so in contact transients the MuJoCo slave is that much heavier along the
    normal. The press tests measure the rendered stiffness.

The contact force
    ``f_e`` is MuJoCo's, in the task frame, with the builtin sign
    (:func:`teledelay.models.environment.contact_force`: positive when the wall pushes
    back, ``f_e = -F_wall->tip``). The device reads :func:`mujoco.mj_contactForce` of the
    tip's contacts, rotated to the world frame; the compiled plant reads MuJoCo's
    constraint force in joint space, ``qfrc_constraint`` (the wall contact is the model's
    only constraint: no joint limits, no friction loss), and solves ``J^T F =
    A^-T qfrc_constraint`` for the force ``F`` of the wall on the tip (``J``: the
    package's tip Jacobian, task rows): exactly when ``J`` is square (the two-link
    arm), in the least-squares sense ``J J^T F = J c`` otherwise (the force lies in the
    task's span: the normal does). The frictionless contact's force passes through the
    sphere's centre, the tip, so both readings are the same force (2e-16 N apart at a
    contact state of the Panda; ``tests/test_mujoco_urdf.py``). It is read at ``t_k`` under the torque held over the previous period
    (MuJoCo's soft contact depends on the acceleration, so on the torque, through
    ``m_a``).

The loop
    Per control period MuJoCo runs one ``mj_forward`` under the new torque (the
    accelerometer, ``qacc`` at ``t_k+``), ``substeps`` steps (the first one from that
    ``mj_forward``, with ``mj_implicit`` or ``mj_RungeKutta``: what ``mj_step`` does
    after its own ``mj_forward``) and one ``mj_forward`` for the next sample's sensors.
    The device makes these calls through the ``mujoco`` package; the compiled plant
    calls the same C functions of the ``libmujoco`` the package loaded, through their
    addresses, on the same ``mjModel`` / ``mjData``, whose arrays are read and written in
    place. So a compiled schedule runs a MuJoCo slave at MuJoCo's speed, and the device
    and the plant give the same numbers (``tests/test_mujoco.py``,
    ``tests/test_mujoco_urdf.py``). The tip's ``x`` and ``xd`` are the package's
    kinematics of the same arm at MuJoCo's state (exactly the columns the builtin loop
    records).
"""

import copy
import ctypes
import functools
import glob
import math
import os
from collections import namedtuple

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from .._jit import kernel
from ..linalg import solve_square
from ..devices.base import Device, DeviceLimits, DeviceState
from ..models.arms import arm_hand, joint_positions, make_arm_data
from ..models.two_link_type import make_two_link
from ..models.urdf_type import Chain, make_chain_arm
from ..models.chain import PRISMATIC
from ..models.environment import MODELS as ENVIRONMENT_MODELS
from ..models.environment import unit_normal
from .base import register_engine, register_plant

__all__ = ["MujocoSlaveArm", "MujocoArm", "MujocoURDFArm", "MujocoSlave", "MujocoPlant",
           "MujocoTwoLink", "slave_mjcf", "chain_mjcf", "wall_geom", "wall_solref",
           "rendered_wall", "mujoco_device", "mujoco_plant", "mujoco_two_link",
           "make_mujoco_plant", "check_slave", "check_urdf_slave", "check_slave_arm",
           "require_mujoco",
           "to_absolute", "to_relative", "IMPEDANCE", "TIP_RADIUS", "INTEGRATOR", "INTEGRATORS",
           "ROD_AXIAL_INERTIA", "MJ_MINVAL"]

INTEGRATORS = ("implicitfast", "RK4")
INTEGRATOR = "implicitfast"
"""MuJoCo's integrator for the slave (one of :data:`INTEGRATORS`)."""

IMPEDANCE = 0.01
"""The constant impedance ``d`` of the wall contact (``solimp = (d, d, ...)``)."""

TIP_RADIUS = 0.005
"""Radius of the tip sphere, m."""

ROD_AXIAL_INERTIA = 1e-9
"""The rods' inertia about their own axis in :func:`slave_mjcf`, kg m^2 (no effect on
planar motion; MuJoCo needs a body's three principal moments)."""

MJ_MINVAL = 1e-15
"""MuJoCo's ``mjMINVAL``: a moving body's mass must not be below it."""

TWO_LINK_MAP = ((1.0, 0.0), (1.0, 1.0))
"""``A`` of the two-link arm: absolute link angles ``q = A r`` of MuJoCo's relative ``r``."""


# --------------------------------------------------------------------------- checks

def require_mujoco():
    """The ``mujoco`` module, or a one-line error naming the key."""
    from ..extras import install_hint
    from ..keys import ScenarioError

    try:
        import mujoco
    except ImportError:
        raise ScenarioError("slave.engine: \"mujoco\" needs the mujoco package "
                            f"({install_hint('mujoco')})") from None
    return mujoco


def check_slave_arm(m1, m2, l1, l2, where="slave"):
    """Refuse, before MuJoCo builds it, a two-link slave MuJoCo would refuse.

    MuJoCo compiles a body's principal moments only if they satisfy the triangle
    inequality exactly (``A + B >= C``: "inertia must satisfy A + B >= C"), and a moving
    body's mass only from ``mjMINVAL`` = 1e-15 kg. The rods of :func:`slave_mjcf` have the
    moments ``(ROD_AXIAL_INERTIA, m l^2/12, m l^2/12)``, so a rod must have
    ``2 m l^2 / 12 >= ROD_AXIAL_INERTIA`` (1e-9 kg m^2): ``m >= 6e-9 / l^2`` kg, 1.5e-7 kg
    for a 0.2 m rod. Raises :class:`~teledelay.keys.ScenarioError` naming
    ``<where>.m1`` / ``<where>.m2``.
    """
    from ..keys import ScenarioError

    for i, (m, l) in enumerate(((m1, l1), (m2, l2)), start=1):
        m, l = float(m), float(l)
        moment = m * l * l / 12.0  # as slave_mjcf writes it
        lightest = max(6.0 * ROD_AXIAL_INERTIA / (l * l), MJ_MINVAL) if l > 0 else float("inf")
        if not (m >= MJ_MINVAL and moment + moment >= ROD_AXIAL_INERTIA):
            raise ScenarioError(
                f"{where}.m{i}: {m:g} kg is too light for MuJoCo: a rod of {where}.l{i} = "
                f"{l:g} m needs at least {lightest:.3g} kg (its two moments of inertia "
                f"m l^2/12 = {moment:.3g} kg m^2 must add up to its axial one, "
                f"{ROD_AXIAL_INERTIA:g})")


# --------------------------------------------------------------------------- MJCF

def _f(v):
    """A float as MJCF reads it back exactly (``repr``), without a negative zero."""
    return repr(float(v) + 0.0)


def _v(values):
    return " ".join(_f(v) for v in values)


def wall_geom(offset, normal):
    """The MJCF of the wall plane ``normal . y = offset`` (world frame, ``normal`` a unit
    3-vector pointing into the wall), its outward normal ``-normal`` toward the arm."""
    n = [float(v) for v in normal]
    return (f'<geom name="wall" type="plane" pos="{_v([offset * v for v in n])}" '
            f'zaxis="{_v([0.0 - v for v in n])}" size="0 0 1" contype="0" conaffinity="0"/>')


def _wall_pair():
    return ('<contact><pair name="wall" geom1="wall" geom2="tip" condim="1" '
            f'solref="-1 -1" solimp="{IMPEDANCE!r} {IMPEDANCE!r} 0.001 0.5 2"/></contact>')


def _header(name, gravity, timestep, integrator, compiler=""):
    g = [float(v) for v in gravity] + [0.0] * (3 - len(gravity))
    return f"""<mujoco model="{name}">
  <compiler angle="radian"{compiler}/>
  <option timestep="{timestep!r}" gravity="{g[0]!r} {g[1]!r} {g[2]!r}" integrator="{integrator}">
    <flag autoreset="disable" island="disable"/>
  </option>"""


def slave_mjcf(m1, m2, l1, l2, gravity, timestep, wall=None, radius=TIP_RADIUS,
               integrator=INTEGRATOR, normal=None):
    """The MJCF of the two-link arm of eq. (59) and, with ``wall = x_wall``, the wall
    whose surface the tip's centre meets at ``normal . y = x_wall`` (``normal``: a unit
    vector of the x-y plane, default x); see the module docstring."""
    m1, m2, l1, l2 = float(m1), float(m2), float(l1), float(l2)  # repr of a numpy float is not MJCF
    eps = ROD_AXIAL_INERTIA  # the rods' inertia about their own axis

    def rod(m, l):
        i = m * l * l / 12.0
        return f'<inertial pos="{l / 2!r} 0 0" mass="{m!r}" diaginertia="{eps!r} {i!r} {i!r}"/>'

    wall_xml = pair = ""
    if wall is not None:
        n = unit_normal(normal, 2)
        wall_xml = wall_geom(wall + radius, (n[0], n[1], 0.0))
        pair = _wall_pair()
    return f"""{_header("teledelay-two-link-slave", gravity, timestep, integrator)}
  <default><geom contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1" damping="0" armature="0" frictionloss="0"/></default>
  <worldbody>
    {wall_xml}
    <body name="link1">
      <joint name="joint1"/>
      {rod(m1, l1)}
      <geom type="capsule" fromto="0 0 0 {l1!r} 0 0" size="0.004"/>
      <body name="link2" pos="{l1!r} 0 0">
        <joint name="joint2"/>
        {rod(m2, l2)}
        <geom type="capsule" fromto="0 0 0 {l2!r} 0 0" size="0.004"/>
        <geom name="tip" type="sphere" pos="{l2!r} 0 0" size="{radius!r}"/>
        <site name="tip" pos="{l2!r} 0 0"/>
      </body>
    </body>
  </worldbody>
  {pair}
</mujoco>
"""


def _quat(rot):
    """The unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    r = np.asarray(rot, dtype=np.float64)
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def _placement(rot, pos):
    return f'pos="{_v(pos)}" quat="{_v(_quat(rot))}"'


def _inertial(theta):
    """The ``<inertial>`` of one body's ten parameters (Pinocchio's order, about the
    joint-frame origin): the mass, its centre and the inertia about the centre."""
    m = float(theta[0])
    if not m > 0.0:
        return ""  # no mass: MuJoCo judges a moving body without one
    c = np.asarray(theta[1:4], dtype=np.float64) / m
    ixx, ixy, iyy, ixz, iyz, izz = (float(v) for v in theta[4:10])
    origin = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    about_c = origin - m * (float(c @ c) * np.eye(3) - np.outer(c, c))
    full = [about_c[0, 0], about_c[1, 1], about_c[2, 2], about_c[0, 1], about_c[0, 2],
            about_c[1, 2]]
    return f'<inertial pos="{_v(c)}" mass="{_f(m)}" fullinertia="{_v(full)}"/>'


def _shape_geom(k, shape, meshes):
    where = _placement(shape.rot, shape.pos)
    if shape.kind == "mesh":
        key = (shape.mesh, tuple(float(v) for v in shape.scale))
        name = meshes.setdefault(key, f"mesh{len(meshes)}")
        return f'<geom name="collision{k}" type="mesh" mesh="{name}" {where} group="3"/>'
    size = {"box": shape.size, "sphere": shape.size, "cylinder": shape.size,
            "capsule": shape.size}[shape.kind]
    return (f'<geom name="collision{k}" type="{shape.kind}" size="{_v(size)}" {where} '
            'group="3"/>')


def chain_mjcf(chain, theta, gravity, timestep, wall=None, shapes=(), radius=TIP_RADIUS,
               integrator=INTEGRATOR, joint_names=None):
    """The MJCF of a serial chain (:class:`~teledelay.models.chain.ChainModel` and its
    ``theta``, ten inertial parameters per body) and, with ``wall = (offset, n3)``, the
    wall plane ``n3 . y = offset`` (world frame; :func:`wall_geom`); ``shapes``: the inert
    collision geometry (:func:`teledelay.models.urdf.collision_shapes`). See the module
    docstring."""
    n = chain.jtype.shape[0]
    names = list(joint_names) if joint_names is not None else [f"joint{i + 1}"
                                                                for i in range(n)]
    meshes = {}
    on_body = {i: [] for i in range(-1, n)}
    for k, shape in enumerate(shapes):
        on_body[shape.body].append(_shape_geom(k, shape, meshes))
    inner = (f'<geom name="tip" type="sphere" pos="{_v(chain.tip_pos)}" size="{radius!r}"/>\n'
             f'<site name="tip" {_placement(chain.tip_rot, chain.tip_pos)}/>')
    for i in reversed(range(n)):
        kind = "slide" if chain.jtype[i] == PRISMATIC else "hinge"
        inner = "\n".join([
            f'<body name="body{i + 1}" {_placement(chain.rot[i], chain.pos[i])}>',
            f'<joint name="{names[i]}" type="{kind}" axis="{_v(chain.axis[i])}"/>',
            _inertial(theta[10 * i:10 * i + 10]), *on_body[i], inner, "</body>"])
    asset = "".join(f'<mesh name="{name}" file="{path}" scale="{_v(scale)}"/>'
                    for (path, scale), name in meshes.items())
    wall_xml = pair = ""
    if wall is not None:
        wall_xml = wall_geom(*wall)
        pair = _wall_pair()
    return f"""{_header("teledelay-urdf-slave", gravity, timestep, integrator,
                        ' inertiafromgeom="false" autolimits="false"')}
  <default><geom contype="0" conaffinity="0"/>
    <joint damping="0" armature="0" frictionloss="0" limited="false"/></default>
  <asset>{asset}</asset>
  <worldbody>
    {wall_xml}
    {"".join(on_body[-1])}
    {inner}
  </worldbody>
  {pair}
</mujoco>
"""


def wall_solref(ke, be, ahat, d=IMPEDANCE):
    """``solref`` (direct form) rendering stiffness ``ke`` and damping ``be`` at the
    constant impedance ``d``, for the diagonal approximation ``ahat``."""
    return np.array([-ke * (1.0 - d) * ahat, -be * (1.0 - d) * ahat])


def _tip_body(model):
    return int(model.geom_bodyid[model.geom("tip").id])


def rendered_wall(model, d=IMPEDANCE):
    """``(K_e, B_e, m_a)`` the model's wall pair renders (see the module docstring)."""
    ahat = model.body_invweight0[_tip_body(model), 0]
    k, b = -model.pair_solref[0]
    return k / ((1 - d) * ahat), b / ((1 - d) * ahat), d / ((1 - d) * ahat)


def to_absolute(r):
    """The two-link arm's absolute link angles of MuJoCo's relative ones."""
    return np.array([r[0], r[0] + r[1]])


def to_relative(q):
    """MuJoCo's relative hinge angles of the two-link arm's absolute ones."""
    return np.array([q[0], q[1] - q[0]])


def _refusal(exc):
    reason = next((line.strip() for line in str(exc).splitlines() if line.strip()),
                  type(exc).__name__)
    return reason.removeprefix("Error: ")


@functools.lru_cache(maxsize=16)
def _compiled(xml):
    """MuJoCo's model of ``xml``, compiled once per process (a sweep builds many runs of
    one arm): the callers take a copy."""
    return require_mujoco().MjModel.from_xml_string(xml)


# --------------------------------------------------------------------------- the device

class MujocoSlaveArm(Device):
    """The slave's arm and wall in MuJoCo: a :class:`~teledelay.devices.Device`.

    The general device; :class:`MujocoArm` (the two-link arm) and
    :class:`MujocoURDFArm` (any URDF arm) write its model. What :meth:`read` gives:
    ``q``, ``qd`` from MuJoCo's state (``q = A r``), the tip ``x``, ``xd`` by the
    package's kinematics of the same arm (exactly the columns the builtin loop
    records), ``force`` = :meth:`contact_force_now` (zero without a wall) and ``qdd``
    the accelerometer of the last :meth:`command` (one ``mj_forward`` under the new
    torque). :meth:`advance` runs the period: ``substeps`` MuJoCo steps, the first from
    the command's ``mj_forward`` (``mj_implicit`` or ``mj_RungeKutta``, what ``mj_step``
    does after its own ``mj_forward``), then one ``mj_forward`` for the next sample's
    sensors. The compiled plant (:func:`mujoco_plant`) runs the same calls on the same
    ``mjModel`` / ``mjData``.

    Parameters
    ----------
    xml : str
        The MJCF (a wall pair named ``"wall"`` between the geoms ``"wall"`` and ``"tip"``,
        a site ``"tip"``).
    arm : the package's model of the same arm (:mod:`teledelay.models.arms`)
    x0 : sequence of float
        The start tip (task coordinates, base frame), m: ``x`` is read from it.
    task : sequence of int
        The world coordinates of the task (``[0, 1]``, ``[0, 1, 2]``).
    dt : float
        The control period, s.
    substeps : int
        MuJoCo steps per period.
    environment : the loop's environment (:func:`teledelay.models.environment.make_environment`)
    amap : array_like (n, n), optional
        ``A`` of the module docstring (default the identity).
    integrator : one of :data:`INTEGRATORS`
    limits : teledelay.devices.DeviceLimits, optional
        Default: no limit declared (``inf``).
    where : str
        The key a model MuJoCo refuses is refused as (``ScenarioError``).
    """

    def __init__(self, xml, arm, x0, task, dt, substeps, environment, amap=None,
                 integrator=INTEGRATOR, limits=None, where="slave.engine"):
        mujoco = require_mujoco()
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}")
        self.integrator = integrator
        self.mujoco = mujoco
        try:
            self.model = copy.copy(_compiled(xml))
        except ValueError as exc:  # one line, naming the key
            from ..keys import ScenarioError

            raise ScenarioError(f"{where}: MuJoCo refuses the slave's model: "
                                f"{_refusal(exc)}") from None
        self.data = mujoco.MjData(self.model)
        n = self.model.nv
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.task = np.array(task, dtype=np.int64)
        self.l = int(self.task.shape[0])
        self.n_joints = n
        self.task_dim = self.l
        self.amap = np.eye(n) if amap is None else np.array(amap, dtype=np.float64)
        self.amap_inverse = np.ascontiguousarray(np.round(np.linalg.inv(self.amap)))
        if not np.array_equal(self.amap_inverse @ self.amap, np.eye(n)):
            raise ValueError("amap must be a matrix of integers with an integer inverse")
        self.limits = limits if limits is not None else DeviceLimits(
            np.full(n, np.inf), np.inf, np.inf)
        self.has_wall = self.model.npair > 0
        self.tip_geom = self.model.geom("tip").id
        self.tip_body = _tip_body(self.model)
        if self.has_wall:
            ahat = self.model.body_invweight0[self.tip_body, 0]
            self.model.pair_solref[0] = wall_solref(environment.ke, environment.be, ahat)
        self._force6 = np.zeros(6)
        self._fe = np.zeros(self.l)
        self._arm = arm
        self._arm_data = make_arm_data(arm)
        self._x0 = np.array(x0, dtype=np.float64)
        self._x, self._xd, self._J = np.zeros(self.l), np.zeros(self.l), np.zeros((self.l, n))
        self._qdd = np.zeros(n)
        self._k = 0
        self.set_torque(np.zeros(n))
        self.mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------ state and torque

    def set_state(self, q, qd):
        """Put the arm at joint coordinates ``q``, velocities ``qd`` (and run mj_forward)."""
        self.data.qpos[:] = self.amap_inverse @ np.asarray(q, dtype=np.float64)
        self.data.qvel[:] = self.amap_inverse @ np.asarray(qd, dtype=np.float64)
        self.mujoco.mj_forward(self.model, self.data)

    def state(self):
        """The joint coordinates and velocities (``q = A r``)."""
        return self.amap @ self.data.qpos, self.amap @ self.data.qvel

    def set_torque(self, tau):
        """Hold the generalised forces ``tau`` (conjugate to ``q``: ``A^T tau`` on
        MuJoCo's joints)."""
        self.data.qfrc_applied[:] = self.amap.T @ np.asarray(tau, dtype=np.float64)

    def tip(self):
        """The tip site's position, world frame (3,)."""
        return self.data.site_xpos[self.model.site("tip").id].copy()

    def contact_force_now(self):
        """f_e (l,) of the current mj_forward, builtin sign: minus the wall's force on the
        tip, task frame."""
        mujoco, m, d = self.mujoco, self.model, self.data
        fe = self._fe
        fe[:] = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if self.tip_geom not in (c.geom1, c.geom2):
                continue
            mujoco.mj_contactForce(m, d, i, self._force6)
            frame = c.frame.reshape(3, 3)  # rows: normal, tangents (from geom1 to geom2)
            on_geom2 = frame.T @ self._force6[:3]
            on_tip = on_geom2 if c.geom2 == self.tip_geom else -on_geom2
            fe -= on_tip[self.task]
        return fe

    # ------------------------------------------------------------ the device

    def read(self, t):
        if abs(t - self._k * self.dt) > 0.5 * self.dt:
            raise RuntimeError(f"read at t = {t!r} s, but the MuJoCo arm is at "
                               f"{self._k * self.dt!r} s (advance it in lockstep)")
        q, qd = self.state()
        arm_hand(self._arm, self._arm_data, self._x0, q, qd, self._x, self._xd, self._J)
        force = self.contact_force_now().copy() if self.has_wall else np.zeros(self.l)
        return DeviceState(q, qd, self._qdd.copy(), self._x.copy(), self._xd.copy(), force)

    def command(self, tau):
        self.set_torque(tau)
        self.mujoco.mj_forward(self.model, self.data)  # the accelerometer at t_k+
        self._qdd[:] = self.amap @ self.data.qacc

    def advance(self, dt):
        if abs(dt - self.dt) > 1e-12 * self.dt:
            raise ValueError(f"the MuJoCo arm advances by its period {self.dt!r} s, "
                             f"not {dt!r}")
        # the first step starts from the last mj_forward (the command's, or the previous
        # period's last): the one mj_step would run first, at this state and torque
        if self.integrator == "RK4":
            self.mujoco.mj_RungeKutta(self.model, self.data, 4)
        else:
            self.mujoco.mj_implicit(self.model, self.data)
        if self.substeps > 1:
            self.mujoco.mj_step(self.model, self.data, self.substeps - 1)
        self.mujoco.mj_forward(self.model, self.data)  # the sensors of the next sample
        self._k += 1

    # ------------------------------------------------------------ from a loop

    SLAVE_MODEL = None  # the ``slave.model`` a subclass's from_loop builds

    @classmethod
    def _loop_parts(cls, loop, integrator, normal):
        """What every slave of a wired loop shares: the wall's unit normal, the
        integrator and the scenario's envelope as the limits; a loop whose slave is not
        this class's model is refused."""
        given = loop.scenario["slave"]["model"]
        if given != cls.SLAVE_MODEL:
            from ..keys import ScenarioError

            raise ScenarioError(f"slave.engine: {cls.__name__} is the {cls.SLAVE_MODEL} "
                                f"slave (slave.model = \"{given}\"): mujoco_device(loop) "
                                "picks the device of the loop's slave")
        env, model = loop.envelope, loop.slave_model
        if normal is None:  # the scenario's, resolved
            normal = loop.setup.environment.normal
        n = len(loop.setup.slave.q0)
        limits = DeviceLimits(np.full(n, np.inf), float(env.max_force), float(env.max_speed))
        return unit_normal(normal, len(model.x0)), integrator or INTEGRATOR, limits


class MujocoArm(MujocoSlaveArm):
    """The paper's two-link slave and its wall in MuJoCo (:func:`slave_mjcf`, absolute
    link angles: ``A = [[1, 0], [1, 1]]``); see :class:`MujocoSlaveArm`.

    Parameters
    ----------
    m1, m2, l1, l2 : float
        The two rods' masses (kg) and lengths (m).
    gravity : sequence of float
        ``simulation.gravity``, m/s^2.
    dt : float
        The control period, s.
    substeps : int
        MuJoCo steps per period.
    environment : the loop's environment (:func:`teledelay.models.environment.make_environment`)
    x0 : sequence of float
        The start tip position (base frame), m: ``x`` is read from it.
    l : int
        Task dimension (2).
    integrator : one of :data:`INTEGRATORS`
    limits : teledelay.devices.DeviceLimits, optional
        Default: no limit declared (``inf``).
    normal : array_like (2,), optional
        The wall's unit normal in the task frame (default x).
    """

    SLAVE_MODEL = "two-link"

    def __init__(self, m1, m2, l1, l2, gravity, dt, substeps, environment, x0, l=2,
                 integrator=INTEGRATOR, limits=None, normal=None):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}")
        check_slave_arm(m1, m2, l1, l2)
        n = unit_normal(normal, 2)
        wall = None
        if environment.model == ENVIRONMENT_MODELS.index("wall"):
            wall = float(n[0] * x0[0] + n[1] * x0[1]) + environment.wall_x
        xml = slave_mjcf(m1, m2, l1, l2, gravity, dt / substeps, wall, integrator=integrator,
                         normal=n)
        super().__init__(xml, make_two_link(l1, l2), x0, tuple(range(int(l))), dt, substeps,
                         environment, TWO_LINK_MAP, integrator, limits)

    @classmethod
    def from_loop(cls, loop, integrator=INTEGRATOR, normal=None):
        """The two-link slave of a wired loop, at its start state, the scenario's
        envelope as its limits (a URDF slave is :class:`MujocoURDFArm`'s, and
        :func:`mujoco_device` picks the right one)."""
        normal, integrator, limits = cls._loop_parts(loop, integrator, normal)
        sc = loop.scenario
        section = sc["slave"]
        sim = sc["simulation"]
        model = loop.slave_model
        self = cls(section["m1"], section["m2"], section["l1"], section["l2"],
                   sim["gravity"], sim["dt"], sim["substeps"], model.load, model.x0,
                   loop.setup.l, integrator, limits, normal)
        self.set_state(loop.setup.slave.q0, np.zeros(2))
        return self


@functools.lru_cache(maxsize=16)
def _shapes(source, tip, joints, lock):
    from ..models.urdf import collision_shapes

    return tuple(collision_shapes(source, tip, joints=list(joints) or None,
                                  lock=dict(lock) or None))


def urdf_shapes(section, where="slave"):
    """The collision geometry of a URDF arm section (cached), or a one-line
    :class:`~teledelay.keys.ScenarioError` naming ``<where>.urdf``."""
    from ..keys import ScenarioError

    try:
        return _shapes(section["urdf"], section["tip"], tuple(section["joints"]),
                       tuple(sorted(section["lock"].items())))
    except ValueError as exc:
        raise ScenarioError(f"{where}.urdf: {str(exc).removeprefix('source: ')}") from None


class MujocoURDFArm(MujocoSlaveArm):
    """A URDF slave and its wall in MuJoCo (:func:`chain_mjcf`: the package's chain of
    the URDF, its inertias, its inert collision geometry); see :class:`MujocoSlaveArm`.

    Parameters
    ----------
    arm : teledelay.models.urdf_type.Chain or teledelay.models.urdf.SerialArm
        The package's chain of the arm (a ``SerialArm`` gives its ``model``).
    theta : array_like (10 n,)
        The inertial parameters the plant integrates (the URDF's).
    q0 : array_like (n,)
        The start joint coordinates: the arm is put there, and the wall is placed from
        its tip.
    x0 : sequence of float
        The start tip (task coordinates), m: ``x`` is read from it.
    gravity : sequence of float (3,)
    dt : float
    substeps : int
    environment : the loop's environment
    shapes : sequence of CollisionShape, optional
        The inert collision geometry (:func:`teledelay.models.urdf.collision_shapes`).
    integrator : one of :data:`INTEGRATORS`
    limits : teledelay.devices.DeviceLimits, optional
    normal : array_like (l,), optional
        The wall's unit normal in the task frame (default the first task axis).
    joint_names : sequence of str, optional
        Names of MuJoCo's joints.
    where : str
        The key a model MuJoCo refuses is refused as.
    """

    SLAVE_MODEL = "urdf"

    def __init__(self, arm, theta, q0, x0, gravity, dt, substeps, environment, shapes=(),
                 integrator=INTEGRATOR, limits=None, normal=None, joint_names=None,
                 where="slave.urdf"):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}")
        if not isinstance(arm, Chain):  # a SerialArm
            joint_names = arm.joint_names if joint_names is None else joint_names
            arm = make_chain_arm(arm.model, arm.base_columns)
        chain = arm.model
        q0 = np.ascontiguousarray(q0, dtype=np.float64)
        task = chain.task
        n3 = np.zeros(3)
        n3[task] = unit_normal(normal, task.shape[0])
        wall = None
        if environment.model == ENVIRONMENT_MODELS.index("wall"):
            start = joint_positions(arm, q0)[-1]  # the start tip, world frame
            wall = (float(n3 @ start) + environment.wall_x + TIP_RADIUS, n3)
        xml = chain_mjcf(chain, np.asarray(theta, dtype=np.float64), gravity, dt / substeps,
                         wall, shapes, integrator=integrator, joint_names=joint_names)
        super().__init__(xml, arm, x0, task, dt, substeps, environment, None, integrator,
                         limits, where)
        self.set_state(q0, np.zeros_like(q0))

    @classmethod
    def from_loop(cls, loop, integrator=INTEGRATOR, normal=None):
        """The URDF slave of a wired loop, at its start state, the scenario's envelope
        as its limits."""
        normal, integrator, limits = cls._loop_parts(loop, integrator, normal)
        sc = loop.scenario
        section = sc["slave"]
        sim = sc["simulation"]
        model = loop.slave_model
        return cls(model.arm, model.theta, loop.setup.slave.q0, model.x0, sim["gravity"],
                   sim["dt"], sim["substeps"], model.load, urdf_shapes(section), integrator,
                   limits, normal)


MujocoSlave = MujocoArm
"""The former name of :class:`MujocoArm`."""


def mujoco_device(loop, integrator=None, normal=None):
    """The MuJoCo slave of a wired loop as a device: :class:`MujocoArm` for a two-link
    slave, :class:`MujocoURDFArm` for a URDF one, at the start state."""
    kind = (MujocoArm if loop.scenario["slave"]["model"] == MujocoArm.SLAVE_MODEL
            else MujocoURDFArm)
    return kind.from_loop(loop, integrator or INTEGRATOR, normal)


def check_slave(section, gravity, where="slave"):
    """Refuse, before a run, a ``[slave]`` with ``engine = "mujoco"`` that MuJoCo would
    refuse to build: a two-link arm by :func:`check_slave_arm`, a URDF arm by
    :func:`check_urdf_slave`. Raises :class:`~teledelay.keys.ScenarioError` naming the
    key."""
    if section["model"] == MujocoArm.SLAVE_MODEL:
        check_slave_arm(section["m1"], section["m2"], section["l1"], section["l2"], where)
    else:
        from ..models.urdf_type import urdf_arm

        check_urdf_slave(section, urdf_arm(section, gravity, where=where), gravity, where)


def check_urdf_slave(section, robot, gravity, where="slave"):
    """Refuse, before a run, a URDF slave MuJoCo cannot build (a collision mesh it
    cannot read or find, an inertia it refuses): compiles the arm without its wall (the
    model is cached for the run). ``robot``: the section's
    :class:`~teledelay.models.urdf.SerialArm`. Raises
    :class:`~teledelay.keys.ScenarioError` naming ``<where>.urdf``."""
    from ..keys import ScenarioError

    require_mujoco()
    xml = chain_mjcf(robot.model, robot.full_parameters(), gravity, 1e-3,
                     shapes=urdf_shapes(section, where))
    try:
        _compiled(xml)
    except ValueError as exc:
        raise ScenarioError(f"{where}.urdf: MuJoCo cannot build the arm: "
                            f"{_refusal(exc)}") from None


# --------------------------------------------------------------------------- the plant

MujocoPlant = namedtuple("MujocoPlant", [
    "step", "forward", "first_step", "rk4", "model", "data", "substeps",
    "qpos", "qvel", "qacc", "qfrc_applied", "qfrc_constraint",
    "arm", "arm_data", "x0", "q", "qd", "J", "amap", "amap_inverse_t", "c", "gram"])
MujocoPlant.__doc__ = """A MuJoCo slave as a compiled plant: the addresses of the MuJoCo
functions, of its ``mjModel`` and ``mjData``, the substeps and integrator (``rk4``), the
data's arrays, the package's kinematics of the same arm (``arm``, the plant's data of
it ``arm_data``, the start tip ``x0``)
with scratch for the joint coordinates and the tip Jacobian, the map ``A`` of the joint
coordinates (``q = A r``) and ``A^-T``, and scratch for the constraint force (``c``) and
its least-squares solve (``gram``, (l, l + 1))."""

MujocoTwoLink = MujocoPlant
"""The former name of :data:`MujocoPlant` (it was the two-link slave's)."""


@intrinsic
def _mj_call(typingctx, fn, model, data):
    """``fn(model, data)`` for the address ``fn`` of a MuJoCo ``void f(const mjModel*,
    mjData*)`` and the addresses of the model and the data."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _mj_call_n(typingctx, fn, model, data, n):
    """``fn(model, data, n)`` for a MuJoCo ``void f(const mjModel*, mjData*, int)``."""
    sig = types.void(types.uint64, types.uint64, types.uint64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr, ir.IntType(32)])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr),
                         builder.trunc(args[3], ir.IntType(32))])
        return context.get_dummy_value()

    return sig, codegen


def _library(mujoco):
    found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*")))
    if not found:
        raise RuntimeError("slave.engine: the mujoco package has no libmujoco beside it")
    return ctypes.CDLL(found[0])


def mujoco_plant(device, arm=None, x0=None):
    """The compiled plant of a :class:`MujocoSlaveArm` ``device`` (at its present
    state), with the package's kinematics ``arm`` and start tip ``x0`` (default the
    device's own, copied). The device must outlive the plant: the plant holds the
    addresses of its MuJoCo model and data."""
    lib = _library(device.mujoco)

    def address(name):
        return np.uint64(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value)

    arm = device._arm if arm is None else arm
    x0 = tuple(float(v) for v in (device._x0 if x0 is None else x0))
    d = device.data
    rk4 = device.integrator == "RK4"
    n, l = device.n_joints, len(x0)
    return MujocoPlant(address("mj_step"), address("mj_forward"),
                       address("mj_RungeKutta" if rk4 else "mj_implicit"), rk4,
                       np.uint64(device.model._address), np.uint64(d._address),
                       int(device.substeps), d.qpos, d.qvel, d.qacc, d.qfrc_applied,
                       d.qfrc_constraint, arm, make_arm_data(arm), x0, np.zeros(n),
                       np.zeros(n), np.zeros((l, n)),
                       np.ascontiguousarray(device.amap),
                       np.ascontiguousarray(device.amap_inverse.T), np.zeros(n),
                       np.zeros((l, l + 1)))


def mujoco_two_link(device, arm, x0):
    """:func:`mujoco_plant` of a two-link device (its former name)."""
    return mujoco_plant(device, arm, x0)


def make_mujoco_plant(loop, integrator=None):
    """The engine's plant of a wired loop's slave: ``(plant, device)``, the device owning
    the plant's memory. With the compiler off (``NUMBA_DISABLE_JIT``) the plant is the
    device itself (:mod:`teledelay.plants.device`): the compiled plant's calls of
    MuJoCo's C functions need the compiler."""
    from .._jit import jit_disabled

    device = mujoco_device(loop, integrator)
    if jit_disabled():
        from .device import DevicePlant

        return DevicePlant(device, loop.setup.dt), device
    model = loop.slave_model
    return mujoco_plant(device, model.arm, model.x0), device


@kernel
def constraint_force(J, c, gram, out):
    """The force ``F`` (l,) on the tip with ``J^T F = c`` (``J`` (l, n), ``c`` (n,)), as
    ``-F`` into ``out`` (the builtin sign of ``f_e``): solved exactly for a square
    two-by-two ``J``, in the least-squares sense ``J J^T F = J c`` otherwise
    (:func:`teledelay.linalg.solve_square` on ``gram``, (l, l + 1), in place); not finite
    if singular."""
    l = J.shape[0]
    n = J.shape[1]
    if l == 2 and n == 2:
        det = J[0, 0] * J[1, 1] - J[1, 0] * J[0, 1]
        if det != 0.0:
            out[0] = -(J[1, 1] * c[0] - J[1, 0] * c[1]) / det
            out[1] = -(J[0, 0] * c[1] - J[0, 1] * c[0]) / det
        else:
            out[0] = math.nan
            out[1] = math.nan
        return
    for r in range(l):  # [J J^T | J c] in gram, solved in place
        for s in range(l):
            acc = 0.0
            for j in range(n):
                acc += J[r, j] * J[s, j]
            gram[r, s] = acc
        acc = 0.0
        for j in range(n):
            acc += J[r, j] * c[j]
        gram[r, l] = acc
    solve_square(gram[:, :l], gram[:, l], out, gram)
    for k in range(l):
        out[k] = -out[k]


@kernel
def mujoco_sense(p, t, meas, x, xd):
    """The state from MuJoCo (``q = A r``), the tip by the package's kinematics, the
    contact force from ``qfrc_constraint``."""
    n = p.q.shape[0]
    for i in range(n):
        a = 0.0
        b = 0.0
        for j in range(n):
            a += p.amap[i, j] * p.qpos[j]
            b += p.amap[i, j] * p.qvel[j]
        p.q[i] = a
        p.qd[i] = b
    arm_hand(p.arm, p.arm_data, p.x0, p.q, p.qd, x, xd, p.J)
    # f_e: J^T F = A^-T qfrc_constraint (the joint coordinates'), f_e = -F
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += p.amap_inverse_t[i, j] * p.qfrc_constraint[j]
        p.c[i] = a
    constraint_force(p.J, p.c, p.gram, meas.force)
    for i in range(n):
        meas.q[i] = p.q[i]
        meas.qd[i] = p.qd[i]


@kernel
def mujoco_command(p, tau, meas):
    """Hold ``tau`` (``A^T tau`` on MuJoCo's joints); the accelerometer from one
    ``mj_forward``."""
    n = p.q.shape[0]
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += p.amap[j, i] * tau[j]
        p.qfrc_applied[i] = a
    _mj_call(p.forward, p.model, p.data)
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += p.amap[i, j] * p.qacc[j]
        meas.qdd[i] = a


@kernel
def mujoco_advance(p, t):
    """``substeps`` MuJoCo steps (the first from the command's ``mj_forward``), then the
    ``mj_forward`` of the next sample's sensors."""
    if p.rk4:
        _mj_call_n(p.first_step, p.model, p.data, 4)
    else:
        _mj_call(p.first_step, p.model, p.data)
    for i in range(1, p.substeps):
        _mj_call(p.step, p.model, p.data)
    _mj_call(p.forward, p.model, p.data)


register_plant(MujocoPlant, mujoco_sense, mujoco_command, mujoco_advance)
register_engine("mujoco", make_mujoco_plant, mujoco_device)
