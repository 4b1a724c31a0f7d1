"""The slave arm and its wall simulated by MuJoCo (``[slave] engine = "mujoco"``).

Needs the ``mujoco`` package (``pip install 'teledelay[mujoco]'``). Only the paper's
two-link arm (``[slave] model = "two-link"``) is supported; a URDF slave is refused.

The arm
    :func:`slave_mjcf` writes the MJCF of eq. (59): two uniform rods of masses ``m1``,
    ``m2`` and lengths ``l1``, ``l2`` in the x-y plane, each with an explicit inertial
    (mass, centre at mid-length, ``I_zz = m l^2 / 12`` about it), chained by two hinges
    about z. Joint damping, armature and friction loss are zero; gravity is the
    scenario's ``simulation.gravity`` (along -y for this arm); ``timestep =
    simulation.dt / simulation.substeps``. The integrator is :data:`INTEGRATOR`,
    ``"implicitfast"`` (one evaluation per step; with no joint damping it is semi-implicit
    Euler), or ``"RK4"`` as the builtin plant (four evaluations per step: with it a free
    motion is the builtin's to 1e-12; against the wall both agree with the builtin to
    1e-6 at steady state, and ``implicitfast`` runs twice as fast). MuJoCo's
    automatic reset on a diverging state is disabled (the loop's envelope sees it), and so
    is its island discovery (one kinematic tree: it only costs time).

Angles
    The paper's ``q`` are *absolute* link angles; MuJoCo's hinges are *relative*
    (``r1 = q1``, ``r2 = q2 - q1``). With ``A = [[1, 0], [1, 1]]``: ``q = A r``,
    ``qd = A rd``, ``qdd = A rdd``, and, power being invariant (``tau . qd = tau_r . rd``),
    the hinge torques are ``tau_r = A^T tau = (tau1 + tau2, tau2)``; the other way round
    ``tau = A^-T tau_r = (tau_r1 - tau_r2, tau_r2)`` (used on ``mj_inverse``'s output).

The wall
    A plane geom of the world body at ``x = x0 + wall_x + radius`` (``x0``: the slave's
    start tip, in the base frame, which is MuJoCo's world frame), normal ``-x``, and the
    tip a sphere of ``radius`` centred at the tip of link 2: the sphere's signed distance
    to the plane is ``-p``, with ``p = x_s - wall_x`` the builtin penetration. One
    explicit contact pair, ``condim = 1`` (frictionless, like the builtin wall); no other
    geom collides.

solref / solimp (MuJoCo's direct form, constant impedance)
    For one frictionless contact MuJoCo's solver gives the normal force
    ``f = (a_ref - a_n) / R`` (clamped at ``f >= 0``), with the reference acceleration
    ``a_ref = -B v_n - K d r`` (``r = -p`` the signed distance, ``v_n = -pd``, ``a_n`` the
    separating acceleration), ``R = (1 - d) / d * Ahat`` and, for
    ``solref = (-k, -b)`` and ``solimp = (d, d, ...)`` (``dmin = dmax = d``),
    ``K = k / d^2``, ``B = b / d``. ``Ahat`` is MuJoCo's diagonal approximation of the
    contact's inverse inertia, ``body_invweight0`` of link 2 (a model constant: the wall
    is static). Substituting, the wall MuJoCo renders is::

        f = K_e p + B_e pd + m_a pdd,   K_e = k / ((1-d) Ahat),  B_e = b / ((1-d) Ahat),
                                        m_a = d / ((1-d) Ahat)

    so :func:`wall_solref` sets ``k = ke (1-d) Ahat`` and ``b = be (1-d) Ahat``: the
    stiffness and damping are exactly ``ke``, ``be``, in every configuration, and the
    soft constraint adds a normal inertia ``m_a`` to the tip while it is in contact
    (``IMPEDANCE = d = 0.01``: ``m_a = 0.0101 / Ahat`` = 7.1 g for the paper's arm). It
    acts only in transients, never at rest, and it is not small: ``1 / Ahat`` is MuJoCo's
    body-level approximation, not the tip's inertia along the normal
    ``1 / (J M^-1 J^T)_xx``, and against the latter ``m_a`` is 7.6 % where paper-fig3's
    slave rests on the wall (0.147 m from the start; 7.35 % at the wall's surface, 3.7 %
    at the start pose, all measured by ``tests/test_mujoco.py``). The built-in wall adds
    no inertia, so in contact transients the MuJoCo slave is that much heavier along the
    normal. The press test (``tests/test_mujoco.py``) measures the rendered stiffness.

The contact force
    ``f_e`` is MuJoCo's: :func:`mujoco.mj_contactForce` of the pair, rotated to the
    world frame, as the force of the wall on the tip, then given the builtin sign
    (:func:`teledelay.models.environment.contact_force`: positive when the wall pushes
    back, ``f_e = -F_wall->tip``), in the task's (x, y). It is read at ``t_k`` under the
    torque held over the previous period (MuJoCo's soft contact depends on the
    acceleration, so on the torque, through ``m_a``). The compiled plant
    (:mod:`teledelay.plants.mujoco`) reads the same force from
    ``qfrc_constraint`` instead.

The loop
    :class:`MujocoArm` is a :class:`~teledelay.devices.Device`: the sample schedule run
    as Python (:func:`teledelay.schedule.run_devices`) and ``teledelay live``'s slave
    station (:mod:`teledelay.live.station`) drive it through that interface; the
    compiled plant of ``teledelay run`` (:mod:`teledelay.plants.mujoco`) makes the same
    MuJoCo calls on its ``mjModel`` / ``mjData`` from compiled code. The master keeps
    the builtin plant. Per control period MuJoCo runs
    one ``mj_forward`` under the new torque (the accelerometer, ``qacc`` at ``t_k+``),
    ``substeps`` steps (the first one from that ``mj_forward``, with ``mj_implicit`` or
    ``mj_RungeKutta``: what ``mj_step`` does after its own ``mj_forward``) and one
    ``mj_forward`` for the next sample's sensors.
"""

import numpy as np

from ..devices.base import Device, DeviceLimits, DeviceState
from ..models.environment import MODELS as ENVIRONMENT_MODELS

__all__ = ["MujocoArm", "MujocoSlave", "slave_mjcf", "wall_solref", "IMPEDANCE", "TIP_RADIUS",
           "INTEGRATOR", "INTEGRATORS", "require_mujoco", "check_slave_arm", "ROD_AXIAL_INERTIA"]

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


def slave_mjcf(m1, m2, l1, l2, gravity, timestep, wall=None, radius=TIP_RADIUS,
               integrator=INTEGRATOR):
    """The MJCF of the two-link arm of eq. (59) (and, with ``wall = x_wall``, the wall
    whose surface the tip's centre meets at ``x = x_wall``); see the module docstring."""
    g = [float(v) for v in gravity] + [0.0] * (3 - len(gravity))
    m1, m2, l1, l2 = float(m1), float(m2), float(l1), float(l2)  # repr of a numpy float is not MJCF
    eps = ROD_AXIAL_INERTIA  # the rods' inertia about their own axis

    def rod(m, l):
        i = m * l * l / 12.0
        return f'<inertial pos="{l / 2!r} 0 0" mass="{m!r}" diaginertia="{eps!r} {i!r} {i!r}"/>'

    wall_geom = pair = ""
    if wall is not None:
        wall_geom = (f'<geom name="wall" type="plane" pos="{wall + radius!r} 0 0" '
                     'zaxis="-1 0 0" size="0 0 1" contype="0" conaffinity="0"/>')
        pair = ('<contact><pair name="wall" geom1="wall" geom2="tip" condim="1" '
                f'solref="-1 -1" solimp="{IMPEDANCE!r} {IMPEDANCE!r} 0.001 0.5 2"/></contact>')
    return f"""<mujoco model="teledelay-two-link-slave">
  <compiler angle="radian"/>
  <option timestep="{timestep!r}" gravity="{g[0]!r} {g[1]!r} {g[2]!r}" integrator="{integrator}">
    <flag autoreset="disable" island="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1" damping="0" armature="0" frictionloss="0"/></default>
  <worldbody>
    {wall_geom}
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


def wall_solref(ke, be, ahat, d=IMPEDANCE):
    """``solref`` (direct form) rendering stiffness ``ke`` and damping ``be`` at the
    constant impedance ``d``, for the diagonal approximation ``ahat``."""
    return np.array([-ke * (1.0 - d) * ahat, -be * (1.0 - d) * ahat])


def rendered_wall(model, d=IMPEDANCE):
    """``(K_e, B_e, m_a)`` the model's wall pair renders (see the module docstring)."""
    ahat = model.body_invweight0[model.body("link2").id, 0]
    k, b = -model.pair_solref[0]
    return k / ((1 - d) * ahat), b / ((1 - d) * ahat), d / ((1 - d) * ahat)


def to_absolute(r):
    return np.array([r[0], r[0] + r[1]])


def to_relative(q):
    return np.array([q[0], q[1] - q[0]])


class MujocoArm(Device):
    """The slave's arm and wall in MuJoCo: a :class:`~teledelay.devices.Device`.

    What :meth:`read` gives: ``q``, ``qd`` from MuJoCo's state (absolute angles), the
    hand ``x``, ``xd`` by the package's kinematics of the same arm (exactly the columns
    the builtin loop records), ``force`` = :meth:`contact_force_now` (zero without a
    wall) and ``qdd`` the accelerometer of the last :meth:`command` (one ``mj_forward``
    under the new torque). :meth:`advance` runs the period: ``substeps`` MuJoCo steps,
    the first from the command's ``mj_forward`` (``mj_implicit`` or ``mj_RungeKutta``,
    what ``mj_step`` does after its own ``mj_forward``), then one ``mj_forward`` for the
    next sample's sensors. The compiled plant of :mod:`teledelay.plants.mujoco`
    runs the same calls on the same ``mjModel`` / ``mjData``.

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
    """

    def __init__(self, m1, m2, l1, l2, gravity, dt, substeps, environment, x0, l=2,
                 integrator=INTEGRATOR, limits=None):
        from ..models.arms import make_two_link

        mujoco = require_mujoco()
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}")
        check_slave_arm(m1, m2, l1, l2)
        self.integrator = integrator
        self.mujoco = mujoco
        wall = None
        if environment.model == ENVIRONMENT_MODELS.index("wall"):
            wall = float(x0[0]) + environment.wall_x
        try:
            self.model = mujoco.MjModel.from_xml_string(
                slave_mjcf(m1, m2, l1, l2, gravity, dt / substeps, wall, integrator=integrator))
        except ValueError as exc:  # what check_slave_arm does not foresee, still one line
            from ..keys import ScenarioError

            reason = next((line.strip() for line in str(exc).splitlines() if line.strip()),
                          type(exc).__name__)
            raise ScenarioError(f"slave.engine: MuJoCo refuses the slave's model: "
                                f"{reason.removeprefix('Error: ')}") from None
        self.data = mujoco.MjData(self.model)
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.l = l
        self.n_joints = 2
        self.task_dim = int(l)
        self.limits = limits if limits is not None else DeviceLimits(
            np.full(2, np.inf), np.inf, np.inf)
        self.has_wall = wall is not None
        self.tip_geom = self.model.geom("tip").id
        if self.has_wall:
            ahat = self.model.body_invweight0[self.model.body("link2").id, 0]
            self.model.pair_solref[0] = wall_solref(environment.ke, environment.be, ahat)
        self._force6 = np.zeros(6)
        self._fe = np.zeros(l)
        self._arm = make_two_link(l1, l2)
        self._x0 = np.array(x0, dtype=np.float64)
        self._x, self._xd, self._J = np.zeros(l), np.zeros(l), np.zeros((l, 2))
        self._qdd = np.zeros(2)
        self._k = 0
        self.set_torque(np.zeros(2))
        self.mujoco.mj_forward(self.model, self.data)

    @classmethod
    def from_loop(cls, loop, integrator=INTEGRATOR):
        """The slave of a wired loop, at its start state, the scenario's envelope as its
        limits."""
        sc = loop.scenario
        section = sc["slave"]
        if section["model"] != "two-link":
            from ..keys import ScenarioError

            raise ScenarioError("slave.engine: \"mujoco\" supports the two-link slave only "
                                f"(slave.model = \"{section['model']}\")")
        sim = sc["simulation"]
        model, env = loop.slave_model, loop.envelope
        self = cls(section["m1"], section["m2"], section["l1"], section["l2"],
                   sim["gravity"], sim["dt"], sim["substeps"], model.load, model.x0,
                   loop.setup.l, integrator,
                   DeviceLimits(np.full(2, np.inf), float(env.max_force), float(env.max_speed)))
        self.set_state(loop.setup.slave.q0, np.zeros(2))
        return self

    # ------------------------------------------------------------ state and torque

    def set_state(self, q, qd):
        """Put the arm at absolute angles ``q``, velocities ``qd`` (and run mj_forward)."""
        self.data.qpos[:] = to_relative(q)
        self.data.qvel[:] = to_relative(qd)
        self.mujoco.mj_forward(self.model, self.data)

    def state(self):
        """Absolute angles and velocities."""
        return to_absolute(self.data.qpos), to_absolute(self.data.qvel)

    def set_torque(self, tau):
        """Hold the generalised forces ``tau`` (conjugate to the absolute angles)."""
        self.data.qfrc_applied[0] = tau[0] + tau[1]
        self.data.qfrc_applied[1] = tau[1]

    def tip(self):
        return self.data.site_xpos[self.model.site("tip").id].copy()

    def contact_force_now(self):
        """f_e (l,) of the current mj_forward, builtin sign: minus the wall's force on the
        tip, world frame."""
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
            fe -= on_tip[:self.l]
        return fe

    # ------------------------------------------------------------ the device

    def read(self, t):
        from ..models.arms import arm_hand

        if abs(t - self._k * self.dt) > 0.5 * self.dt:
            raise RuntimeError(f"read at t = {t!r} s, but the MuJoCo arm is at "
                               f"{self._k * self.dt!r} s (advance it in lockstep)")
        q, qd = self.state()
        arm_hand(self._arm, self._x0, q, qd, self._x, self._xd, self._J)
        force = self.contact_force_now().copy() if self.has_wall else np.zeros(self.l)
        return DeviceState(q, qd, self._qdd.copy(), self._x.copy(), self._xd.copy(), force)

    def command(self, tau):
        self.set_torque(tau)
        self.mujoco.mj_forward(self.model, self.data)  # the accelerometer at t_k+
        self._qdd[:] = to_absolute(self.data.qacc)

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


MujocoSlave = MujocoArm
"""The former name of :class:`MujocoArm`."""
