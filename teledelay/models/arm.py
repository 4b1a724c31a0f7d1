"""Two-link planar arm of eq. (59) of the paper.

Both links are uniform rods; the joint coordinates are *absolute* link angles
``q = (theta_1, theta_2)``, each measured from the base x axis, and gravity acts along
-y. The generalised forces ``tau`` are conjugate to these absolute angles (as for an
arm whose second link is driven from the base through a belt or a parallelogram); the
relative-joint torques are ``(tau_1 + tau_2, tau_2)``.

With ``c12 = cos(q1 - q2)`` and ``s12 = sin(q1 - q2)``, eq. (59) reads
``Y(q, qd, qdd) @ theta = tau`` with the five base parameters::

    theta_1 = (m1/3 + m2) l1^2          theta_4 = (m1/2 + m2) g l1
    theta_2 = m2 l1 l2 / 2              theta_5 = m2 g l2 / 2
    theta_3 = m2 l2^2 / 3

    Y = [[qdd1, qdd2 c12 + qd2^2 s12, 0,    cos q1, 0     ],
         [0,    qdd1 c12 - qd1^2 s12, qdd2, 0,      cos q2]]

so that the mass matrix is ``[[theta_1, theta_2 c12], [theta_2 c12, theta_3]]``.
The regressor depends on the joint signals only: the masses, lengths and gravity
all sit in ``theta``, which is what the local adaptive controllers estimate.

The module is written Pinocchio-style: each algorithm is a function of the model's
plain arrays (``theta``, the lengths) and the joint state, writing into an output
array where it is called in the simulation loop. :class:`TwoLinkArm` wraps them
for interactive use.
"""

import math

import numpy as np

from .._jit import allocating_kernel, inline_kernel, kernel

__all__ = [
    "TwoLinkArm",
    "base_parameters",
    "mass_matrix",
    "bias_torque",
    "gravity_torque",
    "coriolis_matrix",
    "regressor",
    "inverse_dynamics",
    "forward_dynamics",
    "accelerations",
    "end_effector",
    "forward_kinematics",
    "jacobian",
    "jacobian_dot_qd",
    "inverse_kinematics",
    "mechanical_energy",
    "GRAVITY",
]

GRAVITY = 9.81  # m/s^2, along -y

N_PARAMETERS = 5


@allocating_kernel
def base_parameters(m1, m2, l1, l2, g):
    """The five base parameters ``theta`` of eq. (59) (see the module docstring)."""
    theta = np.empty(N_PARAMETERS)
    theta[0] = (m1 / 3.0 + m2) * l1 * l1
    theta[1] = 0.5 * m2 * l1 * l2
    theta[2] = m2 * l2 * l2 / 3.0
    theta[3] = (0.5 * m1 + m2) * g * l1
    theta[4] = 0.5 * m2 * g * l2
    return theta


@kernel
def mass_matrix(theta, q, out):
    """Joint-space inertia ``M(q)`` into ``out`` (2x2)."""
    m12 = theta[1] * math.cos(q[0] - q[1])
    out[0, 0] = theta[0]
    out[0, 1] = m12
    out[1, 0] = m12
    out[1, 1] = theta[2]


@kernel
def gravity_torque(theta, q, out):
    """Gravity torque ``g(q)`` into ``out`` (2,)."""
    out[0] = theta[3] * math.cos(q[0])
    out[1] = theta[4] * math.cos(q[1])


@kernel
def coriolis_matrix(theta, q, qd, out):
    """A Coriolis/centripetal matrix ``C(q, qd)`` with ``Mdot - 2 C`` skew-symmetric."""
    s12 = math.sin(q[0] - q[1])
    out[0, 0] = 0.0
    out[0, 1] = theta[1] * s12 * qd[1]
    out[1, 0] = -theta[1] * s12 * qd[0]
    out[1, 1] = 0.0


@kernel
def bias_torque(theta, q, qd, out):
    """``C(q, qd) qd + g(q)`` into ``out`` (2,)."""
    s12 = math.sin(q[0] - q[1])
    out[0] = theta[1] * s12 * qd[1] * qd[1] + theta[3] * math.cos(q[0])
    out[1] = -theta[1] * s12 * qd[0] * qd[0] + theta[4] * math.cos(q[1])


@kernel
def regressor(q, qd, qdd, out):
    """The 2x5 regressor ``Y(q, qd, qdd)`` of Property 1 into ``out``."""
    c12 = math.cos(q[0] - q[1])
    s12 = math.sin(q[0] - q[1])
    out[0, 0] = qdd[0]
    out[0, 1] = qdd[1] * c12 + qd[1] * qd[1] * s12
    out[0, 2] = 0.0
    out[0, 3] = math.cos(q[0])
    out[0, 4] = 0.0
    out[1, 0] = 0.0
    out[1, 1] = qdd[0] * c12 - qd[0] * qd[0] * s12
    out[1, 2] = qdd[1]
    out[1, 3] = 0.0
    out[1, 4] = math.cos(q[1])


@kernel
def inverse_dynamics(theta, q, qd, qdd, out):
    """``M(q) qdd + C(q, qd) qd + g(q)`` (eq. 59) into ``out`` (2,)."""
    c12 = math.cos(q[0] - q[1])
    s12 = math.sin(q[0] - q[1])
    out[0] = (theta[0] * qdd[0] + theta[1] * (qdd[1] * c12 + qd[1] * qd[1] * s12)
              + theta[3] * math.cos(q[0]))
    out[1] = (theta[1] * (qdd[0] * c12 - qd[0] * qd[0] * s12) + theta[2] * qdd[1]
              + theta[4] * math.cos(q[1]))


@inline_kernel
def accelerations(theta, c1, s1, c2, s2, qd1, qd2, tau1, tau2):
    """``qdd = M(q)^-1 (tau - C qd - g)`` from the sines and cosines of ``q``.

    The scalar core of :func:`forward_dynamics`, used by the plant integration where
    it runs sixteen times per control period: no arrays, so it compiles inline.
    ``tau`` is the total generalised force, external forces (``J^T f``) included.
    """
    c12 = c1 * c2 + s1 * s2  # cos(q1 - q2)
    s12 = s1 * c2 - c1 * s2  # sin(q1 - q2)
    m12 = theta[1] * c12
    r0 = tau1 - (theta[1] * s12 * qd2 * qd2 + theta[3] * c1)
    r1 = tau2 - (-theta[1] * s12 * qd1 * qd1 + theta[4] * c2)
    det = theta[0] * theta[2] - m12 * m12
    return (theta[2] * r0 - m12 * r1) / det, (theta[0] * r1 - m12 * r0) / det


@kernel
def forward_dynamics(theta, q, qd, tau, out):
    """Joint accelerations ``qdd = M(q)^-1 (tau - C qd - g)`` into ``out`` (2,).

    ``tau`` is the total generalised force, external forces (``J^T f``) included.
    """
    out[0], out[1] = accelerations(theta, math.cos(q[0]), math.sin(q[0]), math.cos(q[1]),
                                   math.sin(q[1]), qd[0], qd[1], tau[0], tau[1])


@inline_kernel
def end_effector(l1, l2, c1, s1, c2, s2, qd1, qd2):
    """Hand position and velocity ``(x, y, xd, yd)`` in the base frame from the trig of ``q``."""
    return (l1 * c1 + l2 * c2, l1 * s1 + l2 * s2,
            -l1 * s1 * qd1 - l2 * s2 * qd2, l1 * c1 * qd1 + l2 * c2 * qd2)


@kernel
def forward_kinematics(l1, l2, q, out):
    """End-effector position in the base frame into ``out`` (2,)."""
    out[0] = l1 * math.cos(q[0]) + l2 * math.cos(q[1])
    out[1] = l1 * math.sin(q[0]) + l2 * math.sin(q[1])


@kernel
def jacobian(l1, l2, q, out):
    """End-effector Jacobian ``J(q)`` (2x2, ``xd = J qd``) into ``out``."""
    out[0, 0] = -l1 * math.sin(q[0])
    out[0, 1] = -l2 * math.sin(q[1])
    out[1, 0] = l1 * math.cos(q[0])
    out[1, 1] = l2 * math.cos(q[1])


@kernel
def jacobian_dot_qd(l1, l2, q, qd, out):
    """The drift term ``Jdot(q, qd) qd`` of ``xdd = J qdd + Jdot qd`` into ``out``."""
    out[0] = -l1 * math.cos(q[0]) * qd[0] * qd[0] - l2 * math.cos(q[1]) * qd[1] * qd[1]
    out[1] = -l1 * math.sin(q[0]) * qd[0] * qd[0] - l2 * math.sin(q[1]) * qd[1] * qd[1]


@kernel
def mechanical_energy(theta, q, qd):
    """Kinetic plus potential energy (zero potential at ``q_i = 0``)."""
    m12 = theta[1] * math.cos(q[0] - q[1])
    kinetic = 0.5 * (theta[0] * qd[0] * qd[0] + 2.0 * m12 * qd[0] * qd[1]
                     + theta[2] * qd[1] * qd[1])
    potential = theta[3] * math.sin(q[0]) + theta[4] * math.sin(q[1])
    return kinetic + potential


def inverse_kinematics(l1, l2, position, elbow="right"):
    """Absolute joint angles that put the end effector at ``position`` (base frame).

    Parameters
    ----------
    l1, l2 : float
        Link lengths, m.
    position : array_like, shape (2,)
        End-effector position in the base frame, m.
    elbow : {"right", "left"}
        Side of the base-to-hand line the elbow is on, looking from the base towards
        the hand. ``"right"`` means ``q2 > q1`` (so ``det J = l1 l2 sin(q2 - q1) > 0``).

    Raises
    ------
    ValueError
        If the position is out of reach.
    """
    x, y = float(position[0]), float(position[1])
    r2 = x * x + y * y
    cos_rel = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= cos_rel <= 1.0:
        raise ValueError(f"position ({x:g}, {y:g}) is out of reach of links {l1:g}, {l2:g}")
    rel = math.acos(cos_rel)  # q2 - q1 in [0, pi]
    if elbow == "left":
        rel = -rel
    elif elbow != "right":
        raise ValueError(f"elbow must be 'right' or 'left', not {elbow!r}")
    # hand = l1 e(q1) + l2 e(q1 + rel): rotate the base-to-hand direction back
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(rel), l1 + l2 * math.cos(rel))
    return np.array([q1, q1 + rel])


class TwoLinkArm:
    """The two-link arm of eq. (59) with its dynamics, regressor and kinematics.

    Parameters
    ----------
    m1, m2 : float
        Link masses, kg.
    l1, l2 : float
        Link lengths, m.
    g : float
        Gravity along -y, m/s^2.

    Examples
    --------
    >>> import numpy as np
    >>> arm = TwoLinkArm()
    >>> q, qd, qdd = np.array([1.0, 2.0]), np.array([0.3, -0.2]), np.array([1.0, 0.5])
    >>> bool(np.allclose(arm.regressor(q, qd, qdd) @ arm.parameters(),
    ...                  arm.inverse_dynamics(q, qd, qdd)))
    True
    """

    def __init__(self, m1=0.2, m2=0.2, l1=0.2, l2=0.2, g=GRAVITY):
        self.m1, self.m2, self.l1, self.l2 = (_real_scalar(name, value, positive=True)
                                              for name, value in (("m1", m1), ("m2", m2),
                                                                  ("l1", l1), ("l2", l2)))
        self.g = _real_scalar("g", g)
        self._theta = base_parameters(self.m1, self.m2, self.l1, self.l2, self.g)

    def __repr__(self):
        return (f"TwoLinkArm(m1={self.m1!r}, m2={self.m2!r}, l1={self.l1!r}, "
                f"l2={self.l2!r}, g={self.g!r})")

    @property
    def reach(self):
        """Largest distance of the end effector from the base, m."""
        return self.l1 + self.l2

    def parameters(self):
        """The five base parameters ``theta`` (a copy)."""
        return self._theta.copy()

    def regressor(self, q, qd, qdd):
        out = np.empty((2, N_PARAMETERS))
        regressor(_vec(q, "q"), _vec(qd, "qd"), _vec(qdd, "qdd"), out)
        return out

    def inverse_dynamics(self, q, qd, qdd):
        out = np.empty(2)
        inverse_dynamics(self._theta, _vec(q, "q"), _vec(qd, "qd"), _vec(qdd, "qdd"), out)
        return out

    def forward_dynamics(self, q, qd, tau):
        out = np.empty(2)
        forward_dynamics(self._theta, _vec(q, "q"), _vec(qd, "qd"), _vec(tau, "tau"), out)
        return out

    def mass_matrix(self, q):
        out = np.empty((2, 2))
        mass_matrix(self._theta, _vec(q, "q"), out)
        return out

    def coriolis_matrix(self, q, qd):
        out = np.empty((2, 2))
        coriolis_matrix(self._theta, _vec(q, "q"), _vec(qd, "qd"), out)
        return out

    def gravity_torque(self, q):
        out = np.empty(2)
        gravity_torque(self._theta, _vec(q, "q"), out)
        return out

    def forward_kinematics(self, q):
        out = np.empty(2)
        forward_kinematics(self.l1, self.l2, _vec(q, "q"), out)
        return out

    def jacobian(self, q):
        out = np.empty((2, 2))
        jacobian(self.l1, self.l2, _vec(q, "q"), out)
        return out

    def jacobian_dot_qd(self, q, qd):
        out = np.empty(2)
        jacobian_dot_qd(self.l1, self.l2, _vec(q, "q"), _vec(qd, "qd"), out)
        return out

    def inverse_kinematics(self, position, elbow="right"):
        return inverse_kinematics(self.l1, self.l2, _vec(position, "position"), elbow)

    def energy(self, q, qd):
        """Kinetic plus potential energy, J."""
        return float(mechanical_energy(self._theta, _vec(q, "q"), _vec(qd, "qd")))


def _real_scalar(name, value, positive=False):
    """``value`` as a finite real float (positive if asked), or ``ValueError`` naming it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer,
                                                                      np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and not v > 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v


def _vec(a, name="argument"):
    """A joint-space or task-space pair as a contiguous float64 (2,), checked."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name}: expected real numbers, got {arr.dtype}")
    if arr.shape != (2,):
        raise ValueError(f"{name}: expected 2 values, got shape {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr
