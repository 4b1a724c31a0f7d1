"""The slave's environment: free space, or a wall normal to x.

The wall stands at ``wall_x`` (displacement of the slave end effector from its start
pose, m) and is a unilateral spring-damper, eq. (4) of the paper made one-sided::

    p = x_s - wall_x
    f_e = max(0, k_e p + b_e xd_s)   if p > 0,   else 0

so it pushes the slave back and never pulls it in; the wall is frictionless, so
``f_e`` has no y component. ``f_e`` is the force *on the slave* taken positive when
the wall pushes back, entering eq. (2) as ``-J^T f_e``. Its stiffness and damping are
unknown to the controllers (the proposed one estimates them, eqs. 34-37).
"""

from collections import namedtuple

from .._jit import inline_kernel, kernel

__all__ = ["Environment", "MODELS", "make_environment", "contact_force", "contact_force_xy"]

MODELS = ("wall", "free")
_WALL, _FREE = range(len(MODELS))

Environment = namedtuple("Environment", ["model", "wall_x", "ke", "be"])
Environment.__doc__ = "Parameters of the environment (see the module docstring)."


def make_environment(model="wall", wall_x=0.14, ke=30.0, be=1.0):
    if model not in MODELS:
        raise ValueError(f"environment model must be one of {', '.join(MODELS)}")
    return Environment(MODELS.index(model), float(wall_x), float(ke), float(be))


@inline_kernel
def contact_force_xy(env, x, xd):
    """Force of the environment on the slave end effector, ``(f_x, f_y)``.

    ``x``, ``xd``: displacement and velocity of the slave end effector along x.
    """
    if env.model == _WALL:
        penetration = x - env.wall_x
        if penetration > 0.0:
            f = env.ke * penetration + env.be * xd
            if f > 0.0:
                return f, 0.0
    return 0.0, 0.0


@kernel
def contact_force(env, x_s, xd_s, out):
    """:func:`contact_force_xy` for array arguments, into ``out`` (2,)."""
    out[0], out[1] = contact_force_xy(env, x_s[0], xd_s[0])
