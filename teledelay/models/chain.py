"""Rigid-body algorithms for a serial chain of revolute and prismatic joints.

The second arm model of the package, beside the closed form of :mod:`.arm`: any serial
chain of ``n`` one-degree-of-freedom joints (a 7-joint Panda, a planar three-link arm,
the paper's two-link arm written with relative angles), held in flat arrays and run by
compiled kernels that allocate nothing, so that a simulation loop can call them many
times per control sample. :mod:`.urdf` builds the arrays from a URDF file.

Model
-----
:class:`ChainModel` holds the geometry only (plain contiguous arrays, see its
docstring): joint ``i`` (``0 <= i < n``) is moved by ``q[i]`` and its parent is joint
``i - 1``, or the base for ``i = 0``. The placement of joint frame ``i`` in the base
frame is::

    T_i(q) = T_{i-1}(q) * (rot[i], pos[i]) * motion_i(q[i])

where ``motion_i`` is a rotation by ``q[i]`` about ``axis[i]`` (revolute) or a
translation by ``q[i] axis[i]`` (prismatic), both expressed in joint frame ``i``. The end
effector is the origin of the tip frame ``T_n(q) * (tip_rot, tip_pos)``; the task
coordinates are its base-frame coordinates ``task`` (e.g. ``[0, 1]`` for "xy").
``n = model.jtype.shape[0]`` and ``l = model.task.shape[0]``: the sizes are the shapes.

Inertial parameters
-------------------
They are not in the model: a separate vector ``theta`` (``10 n``) holds, for each body
``i`` (the body moved by joint ``i``, expressed in joint frame ``i``), Pinocchio's
``Inertia.toDynamicParameters()`` order::

    theta[10 i : 10 i + 10] = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

with ``c`` the centre of mass and ``I`` the inertia tensor about the *origin of the
joint frame* (``I = I_c + m (|c|^2 E - c c^T)``; ``I_xy`` is the tensor entry, not the
negated product of inertia). So the same kernels run the plant with the true
parameters and a controller with estimated ones. The joint-space dynamics depend on
``theta`` only through the base parameters of :func:`base_parameters_map`; any ``theta``
with the same base parameters (for instance :func:`base_to_full` of them) gives the same
torques, mass matrix and accelerations.

Algorithms
----------
Every kernel works in the base frame. A forward pass gives each joint frame's rotation
and origin and its joint axis; a second one, where motion matters, the angular velocity
and acceleration of each body and the classical acceleration of each frame origin
(gravity enters as a base acceleration ``-g``). On top of them:

* inverse dynamics: Newton-Euler about each frame origin, forces summed back to the
  base (RNEA), ``tau_i = axis_i . moment_i`` (revolute) or ``axis_i . force_i``;
* regressor: the same equations, linear in each body's ten parameters, one column at a
  time, projected on the joint axes of the body and its ancestors;
* mass matrix: composite-rigid-body algorithm in base coordinates (each body's spatial
  inertia taken about the base origin, so that composites are plain sums);
* forward dynamics: ``M(q) qdd = tau - h(q, qd)`` with ``h`` from the inverse dynamics at
  ``qdd = 0`` and an in-place Cholesky factorisation of ``M`` on the workspace. A mass
  matrix that is not positive definite (non-physical parameters) gives NaN, which the
  simulator's divergence check catches.

All kernels are ``algorithm(model, work, ..., out)``: they write into ``out`` and into the
preallocated :class:`ChainWork` of :func:`make_work`, never allocate, and compile once
for every chain (the sizes are run-time values) as long as the arrays handed to them are
C-contiguous float64 (int64 for ``columns``); another layout compiles a new
specialisation. A workspace belongs to one caller at a time: every call overwrites it.

The kernels are :func:`~teledelay._jit.inline_kernel`: a compiled caller inlines them.
Like every kernel of the loop they are compiled without numba's reference counting
(:mod:`teledelay._jit`), which cost more than the dynamics when the two dozen arrays of
``model`` and ``work`` were counted at every call. Called from Python the kernels are
ordinary compiled functions, one compilation each for every chain.
"""

from collections import namedtuple

import numpy as np

from .._jit import inline_kernel

__all__ = [
    "ChainModel",
    "ChainWork",
    "REVOLUTE",
    "PRISMATIC",
    "N_BODY_PARAMETERS",
    "make_chain",
    "make_work",
    "task_rows",
    "chain_forward_kinematics",
    "chain_jacobian",
    "chain_jacobian_dot_qd",
    "chain_kinematics",
    "chain_inverse_dynamics",
    "chain_regressor",
    "chain_base_regressor",
    "chain_mass_matrix",
    "chain_forward_dynamics",
    "base_parameters_map",
    "full_to_base",
    "base_to_full",
    "RANK_TOLERANCE",
]

REVOLUTE = 0
PRISMATIC = 1
N_BODY_PARAMETERS = 10

# Relative tolerance on the diagonal of R in the pivoted QR of the stacked regressor:
# a parameter combination is identifiable when |R_kk| > RANK_TOLERANCE * |R_00|.
RANK_TOLERANCE = 1e-10

ChainModel = namedtuple("ChainModel", ["jtype", "axis", "rot", "pos", "tip_rot", "tip_pos",
                                       "gravity", "task"])
ChainModel.__doc__ = """Geometry of a serial chain of ``n`` joints (see the module docstring).

Fields (all C-contiguous, float64 unless said otherwise)

jtype : int64 (n,)
    ``REVOLUTE`` (0) or ``PRISMATIC`` (1).
axis : (n, 3)
    Unit joint axis in its own joint frame.
rot, pos : (n, 3, 3), (n, 3)
    Placement of joint frame ``i`` in joint frame ``i - 1`` (the base for ``i = 0``) at
    ``q[i] = 0``: a point ``x_i`` of frame ``i`` is ``rot[i] @ x_i + pos[i]`` in frame ``i - 1``.
tip_rot, tip_pos : (3, 3), (3,)
    Placement of the tip frame in the last joint frame; the end effector is its origin.
gravity : (3,)
    Gravity acceleration in the base frame, m/s^2 (e.g. ``[0, 0, -9.81]``).
task : int64 (l,)
    The base-frame coordinates of the end effector that make the task vector
    (``[0, 1]`` for "xy", ``[0, 1, 2]`` for "xyz").
"""

ChainWork = namedtuple("ChainWork", ["R", "p", "z", "w", "wd", "v", "a", "inert", "S", "cols",
                                     "M", "b", "Y", "tip", "s3"])
ChainWork.__doc__ = """Preallocated workspace of the chain kernels (made by :func:`make_work`).

After a call, ``R[i]``, ``p[i]``, ``z[i]`` hold the base-frame rotation, origin and joint
axis of joint frame ``i``, ``S[i]`` its spatial axis about the base origin and ``tip`` the
end-effector position (all three coordinates); the other arrays are scratch.
"""


def task_rows(task):
    """The ``task`` index array of a task name: ``"xy"`` -> ``[0, 1]``, ``"xyz"`` -> ``[0, 1, 2]``.

    Any non-empty string of distinct letters among x, y, z is accepted (``"xz"``,
    ``"y"``, ...), in that order; so is a sequence of distinct indices in 0..2.
    """
    if isinstance(task, str):
        letters = task.strip().lower()
        if not letters or any(c not in "xyz" for c in letters) or len(set(letters)) != len(letters):
            raise ValueError(f"task must be distinct letters among 'xyz', got {task!r}")
        return np.array(["xyz".index(c) for c in letters], dtype=np.int64)
    try:
        rows = np.array(task, dtype=np.int64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"task must be a string like 'xyz' or indices in 0..2, "
                         f"got {task!r}") from None
    if rows.size == 0 or rows.size != np.unique(rows).size or rows.min() < 0 or rows.max() > 2:
        raise ValueError(f"task must be distinct indices in 0..2, got {task!r}")
    return rows


def make_chain(jtype, axis, rot, pos, tip_rot, tip_pos, gravity, task="xyz"):
    """A validated :class:`ChainModel` from array-likes (axes are normalised).

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite value, an unknown joint type, a zero axis or a
        placement rotation that is not a rotation; the message names the argument.
    """
    jtype = np.array(jtype, dtype=np.int64).ravel()
    n = jtype.size
    if n == 0:
        raise ValueError("jtype: a chain needs at least one joint")
    if np.any((jtype != REVOLUTE) & (jtype != PRISMATIC)):
        raise ValueError("jtype must hold only REVOLUTE (0) or PRISMATIC (1), "
                         f"got {jtype.tolist()}")
    axis = _array("axis", axis, (n, 3))
    norms = np.linalg.norm(axis, axis=1)
    if np.any(norms < 1e-12):
        raise ValueError(f"axis: joint {int(np.argmin(norms))} has a zero axis")
    axis = np.ascontiguousarray(axis / norms[:, None])
    rot = _array("rot", rot, (n, 3, 3))
    pos = _array("pos", pos, (n, 3))
    tip_rot = _array("tip_rot", tip_rot, (3, 3))
    tip_pos = _array("tip_pos", tip_pos, (3,))
    gravity = _array("gravity", gravity, (3,))
    for name, mats in (("rot", rot), ("tip_rot", tip_rot[None])):
        for k, r in enumerate(mats):
            if (np.abs(r @ r.T - np.eye(3)).max() > 1e-9 or np.linalg.det(r) < 0):
                where = f" of joint {k}" if name == "rot" else ""
                raise ValueError(f"{name}{where} is not a rotation matrix")
    return ChainModel(jtype, axis, rot, pos, tip_rot, tip_pos, gravity, task_rows(task))


def _array(name, value, shape):
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape {shape}") from None
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return np.ascontiguousarray(a)


def make_work(model):
    """The preallocated :class:`ChainWork` for ``model`` (one per caller)."""
    n = model.jtype.shape[0]
    z = np.zeros
    return ChainWork(R=z((n, 3, 3)), p=z((n, 3)), z=z((n, 3)), w=z((n, 3)), wd=z((n, 3)),
                     v=z((n, 3)), a=z((n, 3)), inert=z((n, 10)), S=z((n, 6)), cols=z((10, 6)),
                     M=z((n, n)), b=z(n),
                     Y=z((n, N_BODY_PARAMETERS * n)), tip=z(3), s3=z(3))


# --------------------------------------------------------------------------- kinematics


@inline_kernel
def _placements(model, work, q):
    """The forward pass of positions: for every joint frame its rotation ``work.R``,
    origin ``work.p``, joint axis ``work.z`` and spatial axis ``work.S`` about the base
    origin, all in the base frame, and the end effector ``work.tip``."""
    R, p, zz, S = work.R, work.p, work.z, work.S
    rot = model.rot
    n = model.jtype.shape[0]
    # parent (the base at i = 0)
    P00, P01, P02, P10, P11, P12, P20, P21, P22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px, py, pz = 0.0, 0.0, 0.0
    for i in range(n):
        e0, e1, e2 = model.axis[i, 0], model.axis[i, 1], model.axis[i, 2]
        # B = R_parent @ rot[i]
        r00, r01, r02 = rot[i, 0, 0], rot[i, 0, 1], rot[i, 0, 2]
        r10, r11, r12 = rot[i, 1, 0], rot[i, 1, 1], rot[i, 1, 2]
        r20, r21, r22 = rot[i, 2, 0], rot[i, 2, 1], rot[i, 2, 2]
        B00 = P00 * r00 + P01 * r10 + P02 * r20
        B01 = P00 * r01 + P01 * r11 + P02 * r21
        B02 = P00 * r02 + P01 * r12 + P02 * r22
        B10 = P10 * r00 + P11 * r10 + P12 * r20
        B11 = P10 * r01 + P11 * r11 + P12 * r21
        B12 = P10 * r02 + P11 * r12 + P12 * r22
        B20 = P20 * r00 + P21 * r10 + P22 * r20
        B21 = P20 * r01 + P21 * r11 + P22 * r21
        B22 = P20 * r02 + P21 * r12 + P22 * r22
        # joint axis in the base frame (a rotation about the axis leaves it in place)
        ux = B00 * e0 + B01 * e1 + B02 * e2
        uy = B10 * e0 + B11 * e1 + B12 * e2
        uz = B20 * e0 + B21 * e1 + B22 * e2
        # origin: p_parent + R_parent @ pos[i] (+ axis q for a prismatic joint)
        o0, o1, o2 = model.pos[i, 0], model.pos[i, 1], model.pos[i, 2]
        rx = P00 * o0 + P01 * o1 + P02 * o2
        ry = P10 * o0 + P11 * o1 + P12 * o2
        rz = P20 * o0 + P21 * o1 + P22 * o2
        # branch-free in the joint type: a prismatic joint is a revolute one at angle 0
        # plus a slide (rev = 1 revolute, 0 prismatic)
        rev = 1.0 - model.jtype[i]
        slide = q[i] * model.jtype[i]
        rx += ux * slide
        ry += uy * slide
        rz += uz * slide
        c = np.cos(q[i] * rev)
        s = np.sin(q[i] * rev)
        # C = B @ G with G the rotation by the angle about the axis (Rodrigues:
        # G = c E + s [e]x + (1 - c) e e^T)
        k = 1.0 - c
        G00 = c + k * e0 * e0
        G01 = k * e0 * e1 - s * e2
        G02 = k * e0 * e2 + s * e1
        G10 = k * e1 * e0 + s * e2
        G11 = c + k * e1 * e1
        G12 = k * e1 * e2 - s * e0
        G20 = k * e2 * e0 - s * e1
        G21 = k * e2 * e1 + s * e0
        G22 = c + k * e2 * e2
        C00 = B00 * G00 + B01 * G10 + B02 * G20
        C01 = B00 * G01 + B01 * G11 + B02 * G21
        C02 = B00 * G02 + B01 * G12 + B02 * G22
        C10 = B10 * G00 + B11 * G10 + B12 * G20
        C11 = B10 * G01 + B11 * G11 + B12 * G21
        C12 = B10 * G02 + B11 * G12 + B12 * G22
        C20 = B20 * G00 + B21 * G10 + B22 * G20
        C21 = B20 * G01 + B21 * G11 + B22 * G21
        C22 = B20 * G02 + B21 * G12 + B22 * G22
        R[i, 0, 0] = C00
        R[i, 0, 1] = C01
        R[i, 0, 2] = C02
        R[i, 1, 0] = C10
        R[i, 1, 1] = C11
        R[i, 1, 2] = C12
        R[i, 2, 0] = C20
        R[i, 2, 1] = C21
        R[i, 2, 2] = C22
        P00, P01, P02, P10, P11, P12, P20, P21, P22 = C00, C01, C02, C10, C11, C12, C20, C21, C22
        zz[i, 0] = ux
        zz[i, 1] = uy
        zz[i, 2] = uz
        px += rx
        py += ry
        pz += rz
        p[i, 0] = px
        p[i, 1] = py
        p[i, 2] = pz
        # spatial axis about the base origin, angular (0:3) and linear (3:6) parts:
        # (u, p x u) revolute, (0, u) prismatic
        sl = 1.0 - rev
        S[i, 0] = rev * ux
        S[i, 1] = rev * uy
        S[i, 2] = rev * uz
        S[i, 3] = rev * (py * uz - pz * uy) + sl * ux
        S[i, 4] = rev * (pz * ux - px * uz) + sl * uy
        S[i, 5] = rev * (px * uy - py * ux) + sl * uz
    # tip
    t0, t1, t2 = model.tip_pos[0], model.tip_pos[1], model.tip_pos[2]
    work.tip[0] = px + P00 * t0 + P01 * t1 + P02 * t2
    work.tip[1] = py + P10 * t0 + P11 * t1 + P12 * t2
    work.tip[2] = pz + P20 * t0 + P21 * t1 + P22 * t2


@inline_kernel
def motion_pass(model, work, qd, qdd, acceleration, gravity):
    """The forward pass of velocities and accelerations, after ``_placements``: angular
    velocity ``work.w`` and acceleration ``work.wd`` of every body, velocity ``work.v``
    and classical acceleration ``work.a`` of every frame origin, base frame.

    ``acceleration``: use ``qdd`` (else ``qdd = 0``); ``gravity``: add the base
    acceleration ``-g`` to every ``work.a`` (what Newton-Euler with gravity needs).
    """
    p, zz, w, wd, v, a = work.p, work.z, work.w, work.wd, work.v, work.a
    n = model.jtype.shape[0]
    wx, wy, wz = 0.0, 0.0, 0.0
    dx, dy, dz = 0.0, 0.0, 0.0
    vx, vy, vz = 0.0, 0.0, 0.0
    ax, ay, az = 0.0, 0.0, 0.0
    if gravity:
        ax, ay, az = -model.gravity[0], -model.gravity[1], -model.gravity[2]
    qx, qy, qz = 0.0, 0.0, 0.0  # origin of the parent frame
    for i in range(n):
        ux, uy, uz = zz[i, 0], zz[i, 1], zz[i, 2]
        rev = 1.0 - model.jtype[i]
        sl = 1.0 - rev
        # r = p_i - p_parent, fixed in the parent for a revolute joint:
        # a_i = a_p + wd_p x r + w_p x (w_p x r)  (+ 2 w_p x u qd + u qdd, prismatic)
        rx, ry, rz = p[i, 0] - qx, p[i, 1] - qy, p[i, 2] - qz
        qx, qy, qz = p[i, 0], p[i, 1], p[i, 2]
        cx = dy * rz - dz * ry
        cy = dz * rx - dx * rz
        cz = dx * ry - dy * rx
        sx = wy * rz - wz * ry
        sy = wz * rx - wx * rz
        sz = wx * ry - wy * rx
        ax += cx + (wy * sz - wz * sy)
        ay += cy + (wz * sx - wx * sz)
        az += cz + (wx * sy - wy * sx)
        vx += sx
        vy += sy
        vz += sz
        qdi = qd[i]
        qddi = qdd[i] if acceleration else 0.0
        # revolute: wd_i = wd_p + w_p x u qd + u qdd, w_i = w_p + u qd
        # prismatic: a_i += 2 w_p x u qd + u qdd, v_i += u qd
        cx = wy * uz - wz * uy
        cy = wz * ux - wx * uz
        cz = wx * uy - wy * ux
        dx += rev * (cx * qdi + ux * qddi)
        dy += rev * (cy * qdi + uy * qddi)
        dz += rev * (cz * qdi + uz * qddi)
        ax += sl * (2.0 * cx * qdi + ux * qddi)
        ay += sl * (2.0 * cy * qdi + uy * qddi)
        az += sl * (2.0 * cz * qdi + uz * qddi)
        wx += rev * ux * qdi
        wy += rev * uy * qdi
        wz += rev * uz * qdi
        vx += sl * ux * qdi
        vy += sl * uy * qdi
        vz += sl * uz * qdi
        w[i, 0] = wx
        w[i, 1] = wy
        w[i, 2] = wz
        wd[i, 0] = dx
        wd[i, 1] = dy
        wd[i, 2] = dz
        v[i, 0] = vx
        v[i, 1] = vy
        v[i, 2] = vz
        a[i, 0] = ax
        a[i, 1] = ay
        a[i, 2] = az


@inline_kernel
def tip_jacobian(model, work, out):
    """``out`` (l, n) = the task rows of the tip's linear Jacobian, after ``_placements``."""
    n = model.jtype.shape[0]
    l = model.task.shape[0]
    tip = work.tip
    for j in range(n):
        ux, uy, uz = work.z[j, 0], work.z[j, 1], work.z[j, 2]
        rev = 1.0 - model.jtype[j]
        sl = 1.0 - rev
        dx = tip[0] - work.p[j, 0]
        dy = tip[1] - work.p[j, 1]
        dz = tip[2] - work.p[j, 2]
        # revolute u x (tip - p_j), prismatic u
        jx = rev * (uy * dz - uz * dy) + sl * ux
        jy = rev * (uz * dx - ux * dz) + sl * uy
        jz = rev * (ux * dy - uy * dx) + sl * uz
        for r in range(l):
            c = model.task[r]
            out[r, j] = jx if c == 0 else (jy if c == 1 else jz)


@inline_kernel
def _tip_motion(model, work, xd, acc):
    """Tip velocity into ``xd`` and classical acceleration into ``acc`` (task rows), after
    ``motion_pass``."""
    n = model.jtype.shape[0]
    l = model.task.shape[0]
    m = n - 1
    rx = work.tip[0] - work.p[m, 0]
    ry = work.tip[1] - work.p[m, 1]
    rz = work.tip[2] - work.p[m, 2]
    wx, wy, wz = work.w[m, 0], work.w[m, 1], work.w[m, 2]
    dx, dy, dz = work.wd[m, 0], work.wd[m, 1], work.wd[m, 2]
    sx = wy * rz - wz * ry
    sy = wz * rx - wx * rz
    sz = wx * ry - wy * rx
    vx = work.v[m, 0] + sx
    vy = work.v[m, 1] + sy
    vz = work.v[m, 2] + sz
    ax = work.a[m, 0] + (dy * rz - dz * ry) + (wy * sz - wz * sy)
    ay = work.a[m, 1] + (dz * rx - dx * rz) + (wz * sx - wx * sz)
    az = work.a[m, 2] + (dx * ry - dy * rx) + (wx * sy - wy * sx)
    for r in range(l):
        c = model.task[r]
        xd[r] = vx if c == 0 else (vy if c == 1 else vz)
        acc[r] = ax if c == 0 else (ay if c == 1 else az)


@inline_kernel
def chain_forward_kinematics(model, work, q, out):
    """End-effector position, task coordinates (l,), base frame, into ``out``."""
    _placements(model, work, q)
    for r in range(model.task.shape[0]):
        out[r] = work.tip[model.task[r]]


@inline_kernel
def chain_jacobian(model, work, q, out):
    """End-effector Jacobian ``d x / d q`` (l, n) into ``out`` (``xd = J qd``)."""
    _placements(model, work, q)
    tip_jacobian(model, work, out)


@inline_kernel
def chain_jacobian_dot_qd(model, work, q, qd, out):
    """The drift term ``Jdot(q, qd) qd`` (l,) of ``xdd = J qdd + Jdot qd`` into ``out``."""
    _placements(model, work, q)
    motion_pass(model, work, qd, qd, False, False)
    _tip_motion(model, work, work.s3, out)


@inline_kernel
def chain_kinematics(model, work, q, qd, x, xd, J, jdqd):
    """All of the end effector in one pass: position ``x`` (l,), velocity ``xd`` (l,),
    Jacobian ``J`` (l, n) and drift ``jdqd = Jdot qd`` (l,)."""
    _placements(model, work, q)
    motion_pass(model, work, qd, qd, False, False)
    for r in range(model.task.shape[0]):
        x[r] = work.tip[model.task[r]]
    tip_jacobian(model, work, J)
    _tip_motion(model, work, xd, jdqd)


# --------------------------------------------------------------------------- dynamics


@inline_kernel
def world_inertia(model, work, theta):
    """Each body's parameters in base axes, about its own frame origin, into ``work.inert``:
    ``[m, h (3), I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with ``h = R (m c)`` and
    ``I = R I_local R^T``. Needs ``work.R`` (after ``_placements``)."""
    n = model.jtype.shape[0]
    out = work.inert
    R = work.R
    for j in range(n):
        R00, R01, R02 = R[j, 0, 0], R[j, 0, 1], R[j, 0, 2]
        R10, R11, R12 = R[j, 1, 0], R[j, 1, 1], R[j, 1, 2]
        R20, R21, R22 = R[j, 2, 0], R[j, 2, 1], R[j, 2, 2]
        o = 10 * j
        m = theta[o]
        hx, hy, hz = theta[o + 1], theta[o + 2], theta[o + 3]
        Ixx, Ixy, Iyy = theta[o + 4], theta[o + 5], theta[o + 6]
        Ixz, Iyz, Izz = theta[o + 7], theta[o + 8], theta[o + 9]
        out[j, 0] = m
        out[j, 1] = R00 * hx + R01 * hy + R02 * hz
        out[j, 2] = R10 * hx + R11 * hy + R12 * hz
        out[j, 3] = R20 * hx + R21 * hy + R22 * hz
        # T = R I (rows a), then (T R^T)_ab = sum_k T_ak R_bk
        T00 = R00 * Ixx + R01 * Ixy + R02 * Ixz
        T01 = R00 * Ixy + R01 * Iyy + R02 * Iyz
        T02 = R00 * Ixz + R01 * Iyz + R02 * Izz
        T10 = R10 * Ixx + R11 * Ixy + R12 * Ixz
        T11 = R10 * Ixy + R11 * Iyy + R12 * Iyz
        T12 = R10 * Ixz + R11 * Iyz + R12 * Izz
        T20 = R20 * Ixx + R21 * Ixy + R22 * Ixz
        T21 = R20 * Ixy + R21 * Iyy + R22 * Iyz
        T22 = R20 * Ixz + R21 * Iyz + R22 * Izz
        out[j, 4] = T00 * R00 + T01 * R01 + T02 * R02
        out[j, 5] = T00 * R10 + T01 * R11 + T02 * R12
        out[j, 6] = T10 * R10 + T11 * R11 + T12 * R12
        out[j, 7] = T00 * R20 + T01 * R21 + T02 * R22
        out[j, 8] = T10 * R20 + T11 * R21 + T12 * R22
        out[j, 9] = T20 * R20 + T21 * R21 + T22 * R22


@inline_kernel
def newton_euler(model, work, out):
    """Joint forces ``out`` (n,) of the motion in ``work`` (after ``motion_pass``)
    with the inertias of ``world_inertia``: Newton-Euler about each frame origin,
    summed from the tip to the base."""
    n = model.jtype.shape[0]
    I = work.inert
    fx, fy, fz = 0.0, 0.0, 0.0  # force of the child subtree on the current body
    tx, ty, tz = 0.0, 0.0, 0.0  # its moment about the child frame origin
    for j in range(n - 1, -1, -1):
        m = I[j, 0]
        hx, hy, hz = I[j, 1], I[j, 2], I[j, 3]
        wx, wy, wz = work.w[j, 0], work.w[j, 1], work.w[j, 2]
        dx, dy, dz = work.wd[j, 0], work.wd[j, 1], work.wd[j, 2]
        ax, ay, az = work.a[j, 0], work.a[j, 1], work.a[j, 2]
        # F = m a + wd x h + w x (w x h)
        sx = wy * hz - wz * hy
        sy = wz * hx - wx * hz
        sz = wx * hy - wy * hx
        Fx = m * ax + (dy * hz - dz * hy) + (wy * sz - wz * sy)
        Fy = m * ay + (dz * hx - dx * hz) + (wz * sx - wx * sz)
        Fz = m * az + (dx * hy - dy * hx) + (wx * sy - wy * sx)
        # N = I wd + w x (I w) + h x a
        Iwx = I[j, 4] * wx + I[j, 5] * wy + I[j, 7] * wz
        Iwy = I[j, 5] * wx + I[j, 6] * wy + I[j, 8] * wz
        Iwz = I[j, 7] * wx + I[j, 8] * wy + I[j, 9] * wz
        Nx = (I[j, 4] * dx + I[j, 5] * dy + I[j, 7] * dz + (wy * Iwz - wz * Iwy)
              + (hy * az - hz * ay))
        Ny = (I[j, 5] * dx + I[j, 6] * dy + I[j, 8] * dz + (wz * Iwx - wx * Iwz)
              + (hz * ax - hx * az))
        Nz = (I[j, 7] * dx + I[j, 8] * dy + I[j, 9] * dz + (wx * Iwy - wy * Iwx)
              + (hx * ay - hy * ax))
        # the child's force and moment, moved to this origin (nothing at the last body:
        # f = 0 there, whatever r)
        jn = j + 1 if j + 1 < n else j
        rx = work.p[jn, 0] - work.p[j, 0]
        ry = work.p[jn, 1] - work.p[j, 1]
        rz = work.p[jn, 2] - work.p[j, 2]
        tx += ry * fz - rz * fy
        ty += rz * fx - rx * fz
        tz += rx * fy - ry * fx
        fx += Fx
        fy += Fy
        fz += Fz
        tx += Nx
        ty += Ny
        tz += Nz
        ux, uy, uz = work.z[j, 0], work.z[j, 1], work.z[j, 2]
        rev = 1.0 - model.jtype[j]
        out[j] = (rev * (ux * tx + uy * ty + uz * tz)
                  + (1.0 - rev) * (ux * fx + uy * fy + uz * fz))


@inline_kernel
def crba(model, work, M):
    """Mass matrix ``M`` (n, n) after ``_placements`` and ``world_inertia``.

    Each body's spatial inertia is taken about the base origin (mass ``m``, first moment
    ``c = m p + h``, inertia ``I_0 = I + (m |p|^2 + 2 p.h) E - (m p p^T + p h^T + h p^T)``),
    the composites are sums from the tip, and ``M_ij = S_i . (Ic_j S_j)`` for ``i <= j``
    with the joint's spatial axis ``S = (u, p x u)`` (revolute) or ``(0, u)`` (prismatic)."""
    n = model.jtype.shape[0]
    I = work.inert
    S = work.S
    m = 0.0
    cx, cy, cz = 0.0, 0.0, 0.0
    Jxx, Jxy, Jyy, Jxz, Jyz, Jzz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for j in range(n - 1, -1, -1):
        mj = I[j, 0]
        hx, hy, hz = I[j, 1], I[j, 2], I[j, 3]
        px, py, pz = work.p[j, 0], work.p[j, 1], work.p[j, 2]
        diag = mj * (px * px + py * py + pz * pz) + 2.0 * (px * hx + py * hy + pz * hz)
        m += mj
        cx += mj * px + hx
        cy += mj * py + hy
        cz += mj * pz + hz
        Jxx += I[j, 4] + diag - (mj * px * px + 2.0 * px * hx)
        Jxy += I[j, 5] - (mj * px * py + px * hy + hx * py)
        Jyy += I[j, 6] + diag - (mj * py * py + 2.0 * py * hy)
        Jxz += I[j, 7] - (mj * px * pz + px * hz + hx * pz)
        Jyz += I[j, 8] - (mj * py * pz + py * hz + hy * pz)
        Jzz += I[j, 9] + diag - (mj * pz * pz + 2.0 * pz * hz)
        ox, oy, oz = S[j, 0], S[j, 1], S[j, 2]
        lx, ly, lz = S[j, 3], S[j, 4], S[j, 5]
        # momentum of the composite moving with S: H = I_0 o + c x l, P = m l + o x c
        Hx = Jxx * ox + Jxy * oy + Jxz * oz + (cy * lz - cz * ly)
        Hy = Jxy * ox + Jyy * oy + Jyz * oz + (cz * lx - cx * lz)
        Hz = Jxz * ox + Jyz * oy + Jzz * oz + (cx * ly - cy * lx)
        Px = m * lx + (oy * cz - oz * cy)
        Py = m * ly + (oz * cx - ox * cz)
        Pz = m * lz + (ox * cy - oy * cx)
        for i in range(j + 1):
            val = (S[i, 0] * Hx + S[i, 1] * Hy + S[i, 2] * Hz
                   + S[i, 3] * Px + S[i, 4] * Py + S[i, 5] * Pz)
            M[i, j] = val
            M[j, i] = val


@inline_kernel
def chain_inverse_dynamics(model, work, theta, q, qd, qdd, out):
    """Joint forces ``tau = M(q) qdd + C(q, qd) qd + g(q)`` (n,) into ``out`` (RNEA),
    with gravity ``model.gravity``."""
    _placements(model, work, q)
    motion_pass(model, work, qd, qdd, True, True)
    world_inertia(model, work, theta)
    newton_euler(model, work, out)


@inline_kernel
def chain_mass_matrix(model, work, theta, q, out):
    """Joint-space inertia ``M(q)`` (n, n) into ``out`` (CRBA)."""
    _placements(model, work, q)
    world_inertia(model, work, theta)
    crba(model, work, out)


@inline_kernel
def chain_forward_dynamics(model, work, theta, q, qd, tau, out):
    """Joint accelerations ``qdd = M(q)^-1 (tau - C(q, qd) qd - g(q))`` (n,) into ``out``.

    ``tau`` is the total joint force, external forces (``J^T f``) included. One forward
    pass serves the bias (Newton-Euler at ``qdd = 0``) and the mass matrix (CRBA); the
    Cholesky factor of ``M`` overwrites ``work.M`` (the reciprocals of its diagonal on
    the diagonal).
    """
    n = model.jtype.shape[0]
    M, b = work.M, work.b
    _placements(model, work, q)
    motion_pass(model, work, qd, qd, False, True)
    world_inertia(model, work, theta)
    newton_euler(model, work, b)
    crba(model, work, M)
    for i in range(n):
        b[i] = tau[i] - b[i]
    cholesky_forward(M, b, out)
    cholesky_backward(M, out)


@inline_kernel
def cholesky_forward(M, r, out):
    """Cholesky factor ``M = L L^T`` of a symmetric positive definite ``M`` (n, n) in its
    lower triangle, ``1 / L_jj`` on the diagonal, and the forward solve ``L y = r`` into
    ``out``."""
    n = M.shape[0]
    for j in range(n):
        s = M[j, j]
        y = r[j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
            y -= M[j, k] * out[k]
        d = 1.0 / np.sqrt(s)
        M[j, j] = d
        out[j] = y * d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s * d


@inline_kernel
def cholesky_backward(M, out):
    """The backward solve ``L^T x = y`` in place in ``out``, after ``cholesky_forward``."""
    n = M.shape[0]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= M[k, i] * out[k]
        out[i] = s * M[i, i]


# --------------------------------------------------------------------------- regressor


@inline_kernel
def _regressor(model, work, out):
    """Full regressor ``out`` (n, 10 n) of the motion in ``work`` (after ``motion_pass``
    with gravity): column ``10 j + k`` is the joint-force vector of body ``j`` with
    parameter ``k`` set to one and all others zero."""
    n = model.jtype.shape[0]
    cols = work.cols
    R = work.R
    for j in range(n):
        R00, R01, R02 = R[j, 0, 0], R[j, 0, 1], R[j, 0, 2]
        R10, R11, R12 = R[j, 1, 0], R[j, 1, 1], R[j, 1, 2]
        R20, R21, R22 = R[j, 2, 0], R[j, 2, 1], R[j, 2, 2]
        wx, wy, wz = work.w[j, 0], work.w[j, 1], work.w[j, 2]
        dx, dy, dz = work.wd[j, 0], work.wd[j, 1], work.wd[j, 2]
        ax, ay, az = work.a[j, 0], work.a[j, 1], work.a[j, 2]
        # mass: F = a, N = 0
        cols[0, 0] = ax
        cols[0, 1] = ay
        cols[0, 2] = az
        cols[0, 3] = 0.0
        cols[0, 4] = 0.0
        cols[0, 5] = 0.0
        # first moment along local axis k (base-frame direction e = R[:, k]):
        # F = wd x e + w x (w x e), N = e x a
        for k in range(3):
            ex, ey, ez = R[j, 0, k], R[j, 1, k], R[j, 2, k]
            sx = wy * ez - wz * ey
            sy = wz * ex - wx * ez
            sz = wx * ey - wy * ex
            cols[1 + k, 0] = (dy * ez - dz * ey) + (wy * sz - wz * sy)
            cols[1 + k, 1] = (dz * ex - dx * ez) + (wz * sx - wx * sz)
            cols[1 + k, 2] = (dx * ey - dy * ex) + (wx * sy - wy * sx)
            cols[1 + k, 3] = ey * az - ez * ay
            cols[1 + k, 4] = ez * ax - ex * az
            cols[1 + k, 5] = ex * ay - ey * ax
        # inertia: local angular velocity and acceleration, N_local = I wd + w x (I w)
        lwx = R00 * wx + R10 * wy + R20 * wz
        lwy = R01 * wx + R11 * wy + R21 * wz
        lwz = R02 * wx + R12 * wy + R22 * wz
        ldx = R00 * dx + R10 * dy + R20 * dz
        ldy = R01 * dx + R11 * dy + R21 * dz
        ldz = R02 * dx + R12 * dy + R22 * dz
        # N_local = L(wd) + w x L(w) for each inertia parameter (order xx xy yy xz yz zz),
        # first in the joint frame, then rotated to the base frame
        cols[4, 3] = ldx
        cols[4, 4] = lwx * lwz
        cols[4, 5] = -lwx * lwy
        cols[5, 3] = ldy - lwx * lwz
        cols[5, 4] = ldx + lwy * lwz
        cols[5, 5] = lwx * lwx - lwy * lwy
        cols[6, 3] = -lwy * lwz
        cols[6, 4] = ldy
        cols[6, 5] = lwx * lwy
        cols[7, 3] = ldz + lwx * lwy
        cols[7, 4] = lwz * lwz - lwx * lwx
        cols[7, 5] = ldx - lwy * lwz
        cols[8, 3] = lwy * lwy - lwz * lwz
        cols[8, 4] = ldz - lwx * lwy
        cols[8, 5] = ldy + lwx * lwz
        cols[9, 3] = lwy * lwz
        cols[9, 4] = -lwx * lwz
        cols[9, 5] = ldz
        for k in range(4, 10):
            nx, ny, nz = cols[k, 3], cols[k, 4], cols[k, 5]
            cols[k, 0] = 0.0
            cols[k, 1] = 0.0
            cols[k, 2] = 0.0
            cols[k, 3] = R00 * nx + R01 * ny + R02 * nz
            cols[k, 4] = R10 * nx + R11 * ny + R12 * nz
            cols[k, 5] = R20 * nx + R21 * ny + R22 * nz
        # project on joint i <= j: revolute tau_i = u_i . N + (u_i x (p_j - p_i)) . F,
        # prismatic tau_i = u_i . F
        o = 10 * j
        for i in range(j + 1):
            ux, uy, uz = work.z[i, 0], work.z[i, 1], work.z[i, 2]
            rev = 1.0 - model.jtype[i]
            sl = 1.0 - rev
            rx = work.p[j, 0] - work.p[i, 0]
            ry = work.p[j, 1] - work.p[i, 1]
            rz = work.p[j, 2] - work.p[i, 2]
            sx = rev * (uy * rz - uz * ry) + sl * ux
            sy = rev * (uz * rx - ux * rz) + sl * uy
            sz = rev * (ux * ry - uy * rx) + sl * uz
            mx, my, mz = rev * ux, rev * uy, rev * uz
            for k in range(10):
                out[i, o + k] = (sx * cols[k, 0] + sy * cols[k, 1] + sz * cols[k, 2]
                                 + mx * cols[k, 3] + my * cols[k, 4] + mz * cols[k, 5])
        for i in range(j + 1, n):
            for k in range(10):
                out[i, o + k] = 0.0


@inline_kernel
def chain_regressor(model, work, q, qd, qdd, out):
    """Full joint-torque regressor (n, 10 n) into ``out``: ``out @ theta`` is
    :func:`chain_inverse_dynamics` (gravity included), as Pinocchio's
    ``computeJointTorqueRegressor``."""
    _placements(model, work, q)
    motion_pass(model, work, qd, qdd, True, True)
    _regressor(model, work, out)


@inline_kernel
def chain_base_regressor(model, work, columns, q, qd, qdd, out):
    """The base regressor (n, p) into ``out``: the full regressor's ``columns``
    (from :func:`base_parameters_map`), so that ``out @ theta_base`` is the inverse
    dynamics."""
    _placements(model, work, q)
    motion_pass(model, work, qd, qdd, True, True)
    Y = work.Y
    _regressor(model, work, Y)
    n = model.jtype.shape[0]
    for i in range(n):
        for c in range(columns.shape[0]):
            out[i, c] = Y[i, columns[c]]


# --------------------------------------------------------------------------- base parameters


def base_parameters_map(model, rng=None, samples=None):
    """A base (identifiable) parameter set of ``model``, found numerically.

    The full regressor ``Y`` (n, 10 n) is evaluated at ``samples`` random states
    (revolute angles uniform in [-pi, pi], prismatic positions, velocities and
    accelerations standard normal; ``rng`` a seed or Generator, default seed 0 so the
    map is reproducible) and stacked into ``W``. A QR factorisation of ``W`` with column
    pivoting (``scipy.linalg.qr(pivoting=True)``) gives its rank ``p``: the number of
    diagonal entries with ``|R_kk| > RANK_TOLERANCE * |R_00|`` (``RANK_TOLERANCE = 1e-10``;
    on the robots of the tests the retained entries are above 2e-2 of the largest and
    the dropped ones below 1e-15, so the rank is not a close call). The first ``p`` pivots, sorted, are ``columns``; the other
    columns (``others``, in increasing order) are written on them by least squares,
    ``W[:, others] = W[:, columns] @ beta``.

    Returns
    -------
    columns : int64 (p,)
        Indices of the base parameters in the full vector.
    beta : (p, 10 n - p)
        With ``others = np.setdiff1d(np.arange(10 n), columns)``::

            Y[:, columns] @ theta_base == Y @ theta   for every state,
            theta_base = theta[columns] + beta @ theta[others]

        (:func:`full_to_base`). Gravity is part of the model: the map is that of
        ``model.gravity``.
    """
    from scipy.linalg import qr

    n = model.jtype.shape[0]
    p_full = N_BODY_PARAMETERS * n
    rng = np.random.default_rng(0 if rng is None else rng)
    if samples is None:
        samples = max(40, 4 * p_full // n + 20)
    work = make_work(model)
    W = np.empty((samples * n, p_full))
    Y = np.empty((n, p_full))
    for s in range(samples):
        q = np.where(model.jtype == REVOLUTE, rng.uniform(-np.pi, np.pi, n), rng.standard_normal(n))
        chain_regressor(model, work, q, rng.standard_normal(n), rng.standard_normal(n), Y)
        W[s * n:(s + 1) * n] = Y
    _, R, piv = qr(W, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    if diag[0] == 0.0:
        raise ValueError("model: the regressor is zero (no parameter acts on the joints)")
    rank = int(np.sum(diag > RANK_TOLERANCE * diag[0]))
    columns = np.sort(piv[:rank]).astype(np.int64)
    others = np.setdiff1d(np.arange(p_full), columns)
    beta = np.linalg.lstsq(W[:, columns], W[:, others], rcond=None)[0]
    beta[np.abs(beta) < 1e-12] = 0.0
    return columns, np.ascontiguousarray(beta)


def full_to_base(theta, columns, beta):
    """Base parameters ``theta[columns] + beta @ theta[others]`` of a full vector ``theta``."""
    theta = np.asarray(theta, dtype=np.float64)
    others = np.setdiff1d(np.arange(theta.size), columns)
    return theta[columns] + beta @ theta[others]


def base_to_full(theta_base, columns, n_full):
    """A full vector with the base parameters ``theta_base``: ``theta_base`` at ``columns``,
    zero elsewhere. Its dynamics (torques, mass matrix, accelerations) are those of any
    full vector with these base parameters, so the full-parameter kernels run on an
    estimate of the base parameters through it (its per-body inertias need not be
    physical)."""
    theta = np.zeros(int(n_full))
    theta[np.asarray(columns)] = np.asarray(theta_base, dtype=np.float64)
    return theta
