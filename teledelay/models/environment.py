"""The slave's environment: free space, or a wall with a declared normal.

The wall is a plane of the task frame, with the unit normal ``n`` (``environment.normal``,
default the x axis, the first task coordinate) pointing *into* the wall: the direction
the slave moves to press it, and the direction of a positive contact force. It stands
at ``wall_x`` along ``n`` (displacement of the slave end effector from its start pose,
m) and is a unilateral spring-damper, eq. (4) of the paper made one-sided::

    p = n . x_s - wall_x                               (the penetration)
    f   = max(0, k_e p + b_e n . xd_s)   if p > 0,   else 0
    f_e = f n

so it pushes the slave back and never pulls it in; the wall is frictionless, so ``f_e``
lies along ``n``. The paper's wall is the plane ``x = wall_x`` (``n = [1, 0]``); a table
under a spatial arm, pushed down on, is ``n = [0, 0, -1]`` with the table ``wall_x``
below the start. ``f_e`` is the force *on the slave* taken positive along ``n`` (the
wall pushes back, along ``-n``), entering eq. (2) as ``-J^T f_e``. Its stiffness and
damping are unknown to the controllers (the proposed one estimates them, eqs. 34-37).

For an axis normal (``[1, 0]``, ``[0, 0, -1]`` ...) every product below skips the zero
components, so the force along the paper's x wall is, bit for bit, what the wall along
x alone gives, whatever the other coordinates hold.
"""

import math
from collections import namedtuple

import numpy as np

from .._jit import inline_kernel, kernel

__all__ = ["Environment", "MODELS", "make_environment", "unit_normal", "normal_axis",
           "wall_force", "contact_force", "along_normal", "NORMAL_TOLERANCE"]

MODELS = ("wall", "free")
_WALL, _FREE = range(len(MODELS))

NORMAL_TOLERANCE = 1e-6
"""How far from 1 the length of a declared normal may be (it is then made exactly unit)."""

Environment = namedtuple("Environment", ["model", "wall_x", "ke", "be", "normal"])
Environment.__doc__ = """Parameters of the environment (see the module docstring):
``model`` (an index of :data:`MODELS`), ``wall_x`` (m along the normal), ``ke``
(N/m), ``be`` (N s/m), ``normal`` (unit vector of the task, into the wall)."""


def unit_normal(normal, l):
    """The wall's normal for an ``l``-coordinate task: ``normal`` checked and made exactly
    unit, or the x axis for ``None``. ``ValueError`` names what is wrong."""
    if normal is None:
        n = np.zeros(l)
        n[0] = 1.0
        return n
    n = np.asarray(normal, dtype=np.float64)
    if n.shape != (l,):
        raise ValueError(f"the wall normal {np.ravel(n).tolist()} has {n.size} entries for a "
                         f"task of {l} coordinates")
    if not np.all(np.isfinite(n)):
        raise ValueError(f"the wall normal {n.tolist()} is not finite")
    with np.errstate(over="ignore"):  # a huge entry: an infinite length, refused below
        length = float(np.linalg.norm(n))
    if abs(length - 1.0) > NORMAL_TOLERANCE:
        raise ValueError(f"the wall normal {n.tolist()} is not a unit vector (length "
                         f"{length:.6g})")
    return n / length


def normal_axis(normal):
    """``(axis, sign)`` when the wall's ``normal`` is a task axis (``sign * e_axis``), else
    None; ``None`` (no declared normal) is the x axis."""
    if normal is None:
        return 0, 1.0
    nonzero = [i for i, w in enumerate(normal) if w != 0.0]
    if len(nonzero) != 1:
        return None
    return nonzero[0], math.copysign(1.0, normal[nonzero[0]])


def make_environment(model="wall", wall_x=0.14, ke=30.0, be=1.0, normal=None, l=None):
    """The :data:`Environment` of these parameters (``normal``: see :func:`unit_normal`;
    ``l`` the task's coordinates, taken from ``normal`` when it is given, else 2)."""
    if model not in MODELS:
        raise ValueError(f"environment model must be one of {', '.join(MODELS)}")
    if l is None:
        l = 2 if normal is None else len(normal)
    return Environment(MODELS.index(model), float(wall_x), float(ke), float(be),
                       unit_normal(normal, l))


@kernel
def along_normal(env, v, start):
    """``n . v[start:start + l]``: a task vector's component along the wall's normal
    (``start`` picks a part of a longer vector, as the velocity of ``chi = [x, xd]``)."""
    n = env.normal
    acc = 0.0
    for i in range(min(n.shape[0], v.shape[0] - start)):
        if n[i] != 0.0:  # exact for an axis normal, whatever the other components hold
            acc += n[i] * v[start + i]
    return acc


@inline_kernel
def wall_force(env, x, xd):
    """The wall's push on the slave along its normal, >= 0.

    ``x``, ``xd``: displacement and velocity of the slave end effector along the normal
    (:func:`along_normal`).
    """
    if env.model == _WALL:
        penetration = x - env.wall_x
        if penetration > 0.0:
            f = env.ke * penetration + env.be * xd
            if f > 0.0:
                return f
    return 0.0


@inline_kernel
def contact_force(env, x_s, xd_s, out):
    """Force of the environment on the slave end effector (l,) into ``out``: the wall
    pushes along its normal, frictionless."""
    f = wall_force(env, along_normal(env, x_s, 0), along_normal(env, xd_s, 0))
    n = env.normal
    for i in range(out.shape[0]):  # a normal shorter than the task: zero beyond it
        out[i] = f * n[i] if i < n.shape[0] else 0.0
