"""Serial arms from URDF files: :func:`load_chain` and the :class:`SerialArm` model.

A URDF is parsed by Pinocchio (``pinocchio.buildModelFromUrdf``, kinematics and
inertias only, no meshes), the joints that do not move are locked with
``pinocchio.buildReducedModel`` and what is left must be a serial chain of
one-degree-of-freedom revolute or prismatic joints; it becomes the flat arrays of a
:class:`~teledelay.models.chain.ChainModel` and the inertial parameter vector ``theta``
(10 per body, Pinocchio's ``toDynamicParameters`` order) for the compiled kernels of
:mod:`.chain`. Pinocchio is needed only here, when a model is loaded: the kernels and
:class:`SerialArm` run without it.

``source`` is a URDF path, the name of a robot shipped with this package
(:data:`PACKAGE_ROBOTS`: ``"paper_two_link"``, ``"planar_3link"``) or of one shipped
by the ``example-robot-data`` distribution (:data:`EXAMPLE_ROBOTS`, e.g. ``"panda"``).

Refusals
    A URDF that cannot be a physical serial arm is refused with one line naming the link
    or joint (a :class:`ValueError`, ``"source: link 'link2' has a negative mass (-1)"``),
    before Pinocchio reads it: :func:`check_urdf` reads the XML itself (Pinocchio drops
    what it cannot parse, e.g. a NaN mass, and hides whether a link had an ``<inertial>``),
    see there for the masses and inertias accepted. What urdfdom (Pinocchio's URDF parser)
    writes to the C++ standard error while it reads is captured, not shown, and its
    reason (``malformed XML at line 30 (XML_ERROR_MISMATCHED_ELEMENT ...)``) is the end
    of the one line.
"""

import difflib
import importlib.metadata
import math
import os
import pathlib
import re
import sys
import tempfile
import xml.etree.ElementTree as ElementTree
from collections import namedtuple

import numpy as np

from ..extras import install_hint
from .chain import (N_BODY_PARAMETERS, PRISMATIC, REVOLUTE, base_parameters_map, base_to_full,
                    chain_base_regressor, chain_forward_dynamics, chain_forward_kinematics,
                    chain_inverse_dynamics, chain_jacobian, chain_jacobian_dot_qd,
                    chain_mass_matrix, chain_regressor, full_to_base, make_chain, make_work,
                    task_rows)

__all__ = ["load_chain", "LoadedChain", "SerialArm", "robot_path", "check_urdf", "EXAMPLE_ROBOTS",
           "collision_shapes", "CollisionShape",
           "PACKAGE_ROBOTS", "MIN_LINK_MASS", "INERTIA_RTOL", "AXIS_MIN_NORM",
           "MASS_MATRIX_RCOND"]

_ROBOTS_DIR = pathlib.Path(__file__).resolve().parent.parent / "robots"

PACKAGE_ROBOTS = {
    "paper_two_link": "paper_two_link.urdf",
    "planar_3link": "planar_3link.urdf",
}
"""Robots shipped in ``teledelay/robots/``: name -> file."""

EXAMPLE_ROBOTS = {
    "panda": "robots/panda_description/urdf/panda.urdf",
    "ur3": "robots/ur_description/urdf/ur3_robot.urdf",
    "ur5": "robots/ur_description/urdf/ur5_robot.urdf",
    "ur10": "robots/ur_description/urdf/ur10_robot.urdf",
    "xarm7": "robots/xarm_description/urdf/xarm7.urdf",
    "z1": "robots/z1_description/urdf/z1.urdf",
    "so100": "robots/so_arm_description/urdf/so100.urdf",
    "so101": "robots/so_arm_description/urdf/so101.urdf",
    "kinova": "robots/kinova_description/robots/kinova.urdf",
    "talos_left_arm": "robots/talos_data/robots/talos_left_arm.urdf",
    "finger_edu": "robots/finger_edu_description/robots/finger_edu.urdf",
    "double_pendulum": "robots/double_pendulum_description/urdf/double_pendulum.urdf",
}
"""Robots of ``example-robot-data``: name -> path inside its ``share/example-robot-data`` folder."""

# Pinocchio joint models that can move in a chain: shortname -> (type, axis, bounded).
# The axis None means "read it from the joint model" (the unaligned ones).
_JOINTS = {
    "JointModelRX": (REVOLUTE, (1.0, 0.0, 0.0), True),
    "JointModelRY": (REVOLUTE, (0.0, 1.0, 0.0), True),
    "JointModelRZ": (REVOLUTE, (0.0, 0.0, 1.0), True),
    "JointModelRevoluteUnaligned": (REVOLUTE, None, True),
    "JointModelRUBX": (REVOLUTE, (1.0, 0.0, 0.0), False),
    "JointModelRUBY": (REVOLUTE, (0.0, 1.0, 0.0), False),
    "JointModelRUBZ": (REVOLUTE, (0.0, 0.0, 1.0), False),
    "JointModelRevoluteUnboundedUnaligned": (REVOLUTE, None, False),
    "JointModelPX": (PRISMATIC, (1.0, 0.0, 0.0), True),
    "JointModelPY": (PRISMATIC, (0.0, 1.0, 0.0), True),
    "JointModelPZ": (PRISMATIC, (0.0, 0.0, 1.0), True),
    "JointModelPrismaticUnaligned": (PRISMATIC, None, True),
}

LoadedChain = namedtuple("LoadedChain", ["model", "theta", "joint_names", "lower", "upper"])
LoadedChain.__doc__ = """What :func:`load_chain` returns.

model : ChainModel
theta : (10 n,) the URDF's inertial parameters, Pinocchio's ``toDynamicParameters`` order
    per body, about the joint-frame origin, in the joint frame (locked bodies merged in).
joint_names : tuple of str, the moving joints in chain order.
lower, upper : (n,) position limits (rad or m); ``-inf`` / ``inf`` where there is none.
"""


def _example_robot_data_share():
    try:
        files = importlib.metadata.files("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return None
    for f in files or ():
        s = str(f).replace("\\", "/")
        if s.endswith("panda_description/urdf/panda.urdf"):
            return pathlib.Path(f.locate()).resolve().parents[3]
    return None


def robot_path(source):
    """The URDF file of ``source``: a path, or a name of :data:`PACKAGE_ROBOTS` or
    :data:`EXAMPLE_ROBOTS`.

    Raises
    ------
    ValueError
        If ``source`` is neither an existing file nor a known name (or example-robot-data
        is not installed).
    """
    if isinstance(source, str) and source in PACKAGE_ROBOTS:
        return _ROBOTS_DIR / PACKAGE_ROBOTS[source]
    if isinstance(source, str) and source in EXAMPLE_ROBOTS:
        share = _example_robot_data_share()
        if share is None:
            raise ValueError(f"source: {source!r} needs the example-robot-data distribution, "
                             "which is not installed")
        path = share / EXAMPLE_ROBOTS[source]
        if not path.is_file():
            raise ValueError(f"source: {source!r} is not in this example-robot-data ({path})")
        return path
    try:
        path = pathlib.Path(source)
    except TypeError:
        raise ValueError(f"source must be a URDF path or a robot name, got {source!r}") from None
    if not path.is_file():
        names = ", ".join(sorted(PACKAGE_ROBOTS) + sorted(EXAMPLE_ROBOTS))
        raise ValueError(f"source: {str(source)!r} is neither a URDF file nor a known robot "
                         f"({names})")
    return path


def _import_pinocchio():
    try:
        import pinocchio
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError(f"loading a URDF needs pinocchio ({install_hint('robots')})") from None
    return pinocchio


def _first_line(exc):
    text = str(exc).strip().splitlines()
    return text[-1].strip() if text else type(exc).__name__


MIN_LINK_MASS = 1e-6
"""The smallest mass, kg, of a link that a joint moves (see :func:`check_urdf`)."""

INERTIA_RTOL = 1e-6
"""How far, relative to the largest principal moment, a link's principal moments of
inertia may fall below zero or break the triangle inequality (see :func:`check_urdf`)."""

_MOVING_TYPES = ("revolute", "continuous", "prismatic")
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")

AXIS_MIN_NORM = 1e-12
"""The smallest norm of a moving joint's ``<axis>``; a shorter one is a zero axis (its
direction is rounding noise), see :func:`check_urdf`."""

URDFInfo = namedtuple("URDFInfo", ["mimic", "xml_error", "tree"])
URDFInfo.__doc__ = """What :func:`check_urdf` returns.

mimic : dict, joint name -> the joint its ``<mimic>`` follows.
xml_error : str or None, why Python's XML parser could not read the file (then nothing
    was checked; urdfdom's own reason is preferred when it refuses the file too).
tree : the links and joints read (None when nothing was checked), for the checks of the
    bodies a chosen chain moves (:func:`load_chain`).
"""

_Tree = namedtuple("_Tree", ["links", "kind", "axis", "parent_joint", "child_of", "children"])
# links: the <link> elements in file order; kind: joint -> type; axis: joint -> <axis> or
# None; parent_joint: link -> the joint whose child it is; child_of: joint -> its child
# link; children: link -> the joints whose parent it is.


def _number(text):
    """``text`` as a float, or None when it is not a number."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _vector(text):
    """Three floats of a URDF ``"x y z"`` attribute, or None when it is not three numbers."""
    parts = str(text).split()
    values = [_number(v) for v in parts]
    if len(values) != 3 or any(v is None for v in values):
        return None
    return np.array(values)


def _binary_byte(data):
    """``(offset, byte)`` of the first byte no XML text has (a control character other
    than tab, line feed and carriage return: NUL, ...), or None."""
    found = re.search(rb"[\x00-\x08\x0b\x0c\x0e-\x1f]", data)
    return None if found is None else (found.start(), data[found.start()])


def _local(tag):
    """An element tag without its namespace: ``{http://...}robot`` -> ``robot``."""
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else tag


def check_urdf(path, joints=None, lock=None):
    """Refuse a URDF that no physical serial arm can have, naming the link or joint.

    Reads the file with :mod:`xml.etree.ElementTree` (Pinocchio silently drops an
    ``<inertial>`` it cannot parse and does not say whether a link had one; XML
    namespaces are ignored, as urdfdom ignores them) and refuses, with a one-line
    :class:`ValueError` starting ``"source: "``:

    * a binary file (``not an XML file (binary: byte 0x00 at offset 3)``);
    * a link or joint defined twice; a closed loop: a link that is the child of two
      joints (a URDF is a tree), or joints whose parent links lead back round to their
      own child (these, which urdfdom refuses or misreads, over the whole file);

    and, for the joints that move (``joints``: by default every joint that is not
    ``fixed``; :func:`load_chain` passes the chain it moves) and the links they carry
    (the child link of each moving joint and every link below it: what a locked or fixed
    joint welds to a moving body enters its dynamics; a link no moving joint carries,
    such as a sensor on a mobile base or the other arm, is not checked; the inertia tensor
    of a link that only prismatic joints carry, which translates and never turns, neither:
    PR2's ``sensor_mount_link`` on its torso lift):

    * a revolute, continuous or prismatic joint whose ``<axis>`` is not finite or zero
      (of norm below :data:`AXIS_MIN_NORM`, 1e-12); also a locked joint named in
      ``lock`` (its value turns about that axis);
    * a link a moving joint moves (it is the joint's child) without ``<inertial>``;
    * a mass that is absent, not a number, not finite or negative; the mass of a link a
      moving joint moves below :data:`MIN_LINK_MASS` (1e-6 kg);
    * an inertia with a missing or non-finite entry, a negative moment, principal moments
      below zero (not positive definite) or breaking the triangle inequality (each at
      most the sum of the other two), by more than :data:`INERTIA_RTOL` of the largest;
      an inertia on a link of zero mass.

    The lower bound on masses. A link a joint moves is a body: its mass must be finite
    and at least :data:`MIN_LINK_MASS` = 1e-6 kg (a milligram, far below any part an
    actuator moves; the lightest moving link of the example-robot-data arms weighs 12 g).
    Below it the mass matrix is a sum of terms some of which are 1e-6 of the others or
    less (1e-300 underflows), and the run only blows up later, looking like the
    controller's fault. A mass of exactly zero, or a tiny one, is accepted only on a link
    welded to a body (by a ``fixed`` or a locked joint): a massless frame such as
    ``tool0`` or ``panda_hand_tcp``, which only adds its mass to the body it is welded to
    (so101's ``gripper_frame_link`` weighs 1e-9 kg); a massless frame also needs no
    inertia (zeros or no ``<inertial>``). Principal moments of exactly zero (a thin rod, a
    point mass: finger_edu's lower link) are the limit of a real body and accepted; a
    negative one is not. That the bodies a joint carries have some inertia about its axis
    (a nonsingular mass matrix) is checked by :func:`load_chain` on the built chain.

    Also collected, for :func:`load_chain` to refuse when the joint moves: the
    ``<mimic>`` joints (teledelay moves every joint independently).

    Parameters
    ----------
    path : str or path
    joints : sequence of str, optional
        The joints that move (default: every joint that is not ``fixed``); ``()`` checks
        the structure only.
    lock : iterable of str, optional
        Locked joints held away from zero, whose axes are checked too.

    Returns
    -------
    URDFInfo
        ``(mimic, xml_error, tree)``; a file that is not XML or whose root is not
        ``<robot>`` is not checked here (urdfdom says why, see :func:`load_chain`).
    """
    def refuse(text):
        raise ValueError(f"source: {text}")

    try:
        data = pathlib.Path(path).read_bytes()
    except OSError as exc:
        return URDFInfo({}, f"cannot read the file ({exc.strerror or exc})", None)
    binary = _binary_byte(data)
    if binary is not None:
        refuse(f"cannot read URDF {str(path)!r}: not an XML file (binary: byte "
               f"0x{binary[1]:02x} at offset {binary[0]})")
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as exc:
        return URDFInfo({}, f"malformed XML ({exc})", None)
    for element in root.iter():  # <robot xmlns="..."> names every tag {ns}tag
        element.tag = _local(element.tag)
    if root.tag != "robot":
        return URDFInfo({}, None, None)

    for tag in ("link", "joint"):
        seen = set()
        for element in root.findall(tag):
            name = element.get("name")
            if name is not None and name in seen:
                refuse(f"{tag} {name!r} is defined twice")
            seen.add(name)
    parents = {}  # child link -> the joints that have it as their child
    parent_of = {}  # joint -> its parent link
    child_of = {}
    children = {}
    kind_of = {}
    axis_of = {}
    mimic = {}
    for joint in root.findall("joint"):
        name = joint.get("name")
        kind = joint.get("type")
        kind_of[name] = kind
        axis_of[name] = joint.find("axis")
        child, parent = joint.find("child"), joint.find("parent")
        if child is not None and child.get("link") is not None:
            parents.setdefault(child.get("link"), []).append(name)
            child_of[name] = child.get("link")
        if parent is not None and parent.get("link") is not None:
            parent_of[name] = parent.get("link")
            children.setdefault(parent.get("link"), []).append(name)
        follows = joint.find("mimic")
        if follows is not None and kind in _MOVING_TYPES + ("floating", "planar"):
            mimic[name] = follows.get("joint")
    for link, joints_ in parents.items():
        if len(joints_) > 1:
            count = {2: "two", 3: "three"}.get(len(joints_), str(len(joints_)))
            refuse(f"link {link!r} is the child of {count} joints "
                   f"({', '.join(repr(j) for j in joints_)}): a closed loop, and a URDF must "
                   "be a tree")
    for link in parents:  # every link now has one parent joint: walk up from each
        walked, at = [], link
        while at in parents:
            joint = parents[at][0]
            if joint in walked:
                loop = walked[walked.index(joint):]
                refuse(f"joint{'s' if len(loop) > 1 else ''} "
                       f"{', '.join(repr(j) for j in loop)} form{'' if len(loop) > 1 else 's'} "
                       f"a closed loop (through link {at!r}): a URDF must be a tree")
            walked.append(joint)
            at = parent_of.get(joint)
    tree = _Tree(root.findall("link"), kind_of, axis_of,
                 {link: js[0] for link, js in parents.items()}, child_of, children)
    if joints is None:
        joints = [name for name, kind in kind_of.items() if kind != "fixed"]
    _check_bodies(tree, joints, lock)
    return URDFInfo(mimic, None, tree)


def _check_axis(tree, name):
    kind = tree.kind.get(name)
    axis = tree.axis.get(name)
    if kind not in _MOVING_TYPES or axis is None:
        return
    text = axis.get("xyz", "1 0 0")
    xyz = _vector(text)
    if xyz is None:
        return  # urdfdom's refusal
    if not np.all(np.isfinite(xyz)):
        raise ValueError(f"source: joint {name!r} has an axis that is not finite "
                         f"(<axis xyz=\"{text}\"/>)")
    scale = float(np.max(np.abs(xyz)))  # scaled first: the squares of 1e-300 underflow
    norm = scale * float(np.linalg.norm(xyz / scale)) if scale > 0.0 else 0.0
    if norm < AXIS_MIN_NORM:
        size = "" if norm == 0.0 else f", of norm {norm:.3g} < {AXIS_MIN_NORM:g}"
        raise ValueError(f"source: joint {name!r} has a zero axis (<axis xyz=\"{text}\"/>"
                         f"{size}): a {kind} joint needs a direction")


def _carried(tree, moving):
    """The links the ``moving`` joints carry (each one's child link and every link below):
    link -> whether one of them turns it (a revolute or continuous joint above it; a link
    only prismatic joints carry translates, and its rotational inertia is in no equation
    of motion)."""
    moving = set(moving)
    carried = {}
    stack = [(tree.child_of[j], tree.kind[j] != "prismatic") for j in moving
             if j in tree.child_of]
    while stack:
        link, turns = stack.pop()
        if carried.get(link) is True or (link in carried and not turns):
            continue
        carried[link] = turns
        stack.extend((tree.child_of[j], turns or (j in moving and tree.kind[j] != "prismatic"))
                     for j in tree.children.get(link, ()) if j in tree.child_of)
    return carried


def _check_bodies(tree, joints, lock=None):
    """The checks of :func:`check_urdf` on the moving ``joints`` and the links they carry."""
    moving = [j for j in joints if j in tree.kind]  # an unknown name: load_chain's refusal
    for name in moving + [j for j in (lock or ()) if j in tree.kind]:
        _check_axis(tree, name)
    moving_set = set(moving)
    carried = _carried(tree, moving)

    for link in tree.links:
        name = link.get("name")
        if name not in carried:
            continue
        joint = tree.parent_joint.get(name)
        moved = joint in moving_set
        _check_inertial(name, link.find("inertial"), joint if moved else None, carried[name])


def _check_inertial(name, inertial, joint, turns=True):
    """The mass and inertia of link ``name``, which the moving ``joint`` moves (None: a
    link welded to a moving body); its inertia tensor only if a joint ``turns`` it."""
    def refuse(text):
        raise ValueError(f"source: {text}")

    moved = joint is not None
    if inertial is None:
        if moved:
            refuse(f"link {name!r} has no <inertial>: a link that joint {joint!r} moves "
                   "needs a mass and an inertia")
        return
    origin = inertial.find("origin")
    if origin is not None:
        for attr in ("xyz", "rpy"):
            if origin.get(attr) is None:
                continue
            v = _vector(origin.get(attr))
            if v is None or not np.all(np.isfinite(v)):
                refuse(f"link {name!r} has an <inertial> origin {attr}=\"{origin.get(attr)}\" "
                       "that is not three finite numbers")
    mass_element = inertial.find("mass")
    text = mass_element.get("value") if mass_element is not None else None
    if text is None:
        refuse(f"link {name!r} has an <inertial> without a mass (<mass value=\"...\"/>)")
    mass = _number(text)
    if mass is None or not math.isfinite(mass):
        refuse(f"link {name!r} has a mass that is not a finite number ({text.strip()!r})")
    if mass < 0.0:
        refuse(f"link {name!r} has a negative mass ({mass:g})")
    if moved and mass < MIN_LINK_MASS:
        refuse(f"link {name!r} has a mass of {mass:g} kg, below {MIN_LINK_MASS:g} kg: a link "
               f"that joint {joint!r} moves must weigh at least that")
    element = inertial.find("inertia")
    if not turns:  # translated only: its inertia tensor never enters the dynamics
        return
    if element is None:
        if mass > 0.0:
            refuse(f"link {name!r} has a mass but no <inertia>")
        return
    entries = {}
    for key in _INERTIA_KEYS:
        value = _number(element.get(key))
        if value is None or not math.isfinite(value):
            what = "no" if element.get(key) is None else f"a non-finite {element.get(key)!r}"
            refuse(f"link {name!r} has {what} {key} in its <inertia>")
        entries[key] = value
    matrix = np.array([[entries["ixx"], entries["ixy"], entries["ixz"]],
                       [entries["ixy"], entries["iyy"], entries["iyz"]],
                       [entries["ixz"], entries["iyz"], entries["izz"]]])
    if mass == 0.0:
        if np.any(matrix != 0.0):
            refuse(f"link {name!r} has an inertia but a mass of zero")
        return
    moments = np.linalg.eigvalsh(matrix)
    tol = INERTIA_RTOL * max(float(np.max(np.abs(moments))), 0.0)
    for key in ("ixx", "iyy", "izz"):
        if entries[key] < -tol:
            refuse(f"link {name!r} has a negative moment of inertia ({key} = {entries[key]:g})")
    shown = ", ".join(f"{v:.6g}" for v in moments)
    if moments[0] < -tol:
        refuse(f"link {name!r} has an inertia that is not positive definite (principal "
               f"moments {shown})")
    if moments[2] > moments[0] + moments[1] + tol:
        refuse(f"link {name!r} has principal moments of inertia {shown} that break the "
               f"triangle inequality ({moments[2]:.6g} > {moments[0]:.6g} + "
               f"{moments[1]:.6g})")


def _quiet_call(func, *args):
    """``func(*args)`` with file descriptor 2 (where C++ writes its errors) sent to a
    temporary file: ``(result, exception or None, what was written)``.

    The redirect is of the process's file descriptor 2, not of ``sys.stderr``: while
    ``func`` runs, whatever any thread of the process writes to the standard error goes
    to the temporary file (and comes back in ``what was written``, not on the terminal).
    It is undone in a ``finally``, whatever ``func`` raises (KeyboardInterrupt too); if it
    cannot be made (no descriptor 2, no temporary file, ``dup2`` failing), ``func`` runs
    with the standard error left as it is, and nothing of it is lost.
    """
    def plain():
        try:
            return func(*args), None, ""
        except Exception as exc:  # noqa: BLE001 - handed back to the caller
            return None, exc, ""

    try:
        sys.stderr.flush()
    except (AttributeError, OSError, ValueError):  # pragma: no cover - no usable stderr
        pass
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no file descriptor 2 at all
        return plain()
    try:
        sink = tempfile.TemporaryFile()
    except OSError:  # pragma: no cover - no temporary directory
        os.close(saved)
        return plain()
    with sink:
        try:
            try:
                os.dup2(sink.fileno(), 2)
            except OSError:
                return plain()  # fd 2 untouched (restored below all the same)
            try:
                result, error = func(*args), None
            except Exception as exc:  # noqa: BLE001 - handed back to the caller
                result, error = None, exc
        finally:
            try:
                os.dup2(saved, 2)
            finally:
                os.close(saved)
        sink.seek(0)
        text = sink.read().decode("utf-8", "replace")
    return result, error, text


_XML_ERROR = re.compile(r"Error=(XML_\w+)\s+ErrorID=\d+\s+\(0x[0-9a-fA-F]+\)\s+"
                        r"Line number=(\d+)(?::\s*(.*))?")
_GENERIC = ("joint xml is not initialized correctly",)


def _parser_reason(text):
    """urdfdom's error lines (``Error:   ...``, each followed by ``at line N in
    file.cpp``) as one line, the XML errors of tinyxml2 made readable."""
    reasons = []
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("Error:"):
            continue
        msg = line[len("Error:"):].strip()
        xml = _XML_ERROR.search(msg)
        if xml:
            name, number, detail = xml.groups()
            if name == "XML_ERROR_EMPTY_DOCUMENT":
                msg = "the file is empty (XML_ERROR_EMPTY_DOCUMENT)"
            else:
                msg = (f"malformed XML at line {number} ({name}"
                       f"{': ' + detail.strip() if detail else ''})")
        msg = msg.split(".  ", 1)[0].strip().rstrip(".")
        if msg and msg not in reasons and msg not in _GENERIC:
            reasons.append(msg)
    return "; ".join(reasons)


def _read_model(pin, path):
    """Pinocchio's model of the URDF at ``path``, checked first by :func:`check_urdf`;
    ``(model, URDFInfo)`` or a one-line ValueError."""
    info = check_urdf(path, joints=())  # the structure: the bodies once the chain is known
    model, error, noise = _quiet_call(pin.buildModelFromUrdf, str(path))
    reason = _parser_reason(noise)
    if error is not None:
        raise ValueError(f"source: cannot read URDF {str(path)!r}: "
                         f"{reason or info.xml_error or _first_line(error)}")
    if info.xml_error is not None:  # urdfdom read what Python's XML parser could not
        raise ValueError(f"source: cannot read URDF {str(path)!r}: {info.xml_error}")
    return model, info, reason


_DROPPED = re.compile(r"Could not parse inertial element for Link \[([^\]]*)\]")


def _check_moving_bodies(info, reason, moving, lock, path):
    """The checks of :func:`check_urdf` on the ``moving`` joints and the links they carry
    (``lock``: the locked joints held away from zero); then a link among them whose
    ``<inertial>`` urdfdom dropped (``reason``) and check_urdf let by."""
    if info.tree is None:  # pragma: no cover - urdfdom read what is not a <robot>
        return
    _check_bodies(info.tree, moving, lock)
    carried = _carried(info.tree, moving)
    dropped = [m for m in _DROPPED.findall(reason) if m in carried]
    if dropped:  # pragma: no cover - check_urdf refuses every inertial urdfdom drops
        raise ValueError(f"source: cannot read URDF {str(path)!r}: {reason}")


_FRAME_RANK = {"BODY": 0, "OP_FRAME": 1, "FIXED_JOINT": 2, "JOINT": 3}


def _frame_id(model, name):
    """The index of the frame ``name`` (None if there is none): when a link and a joint
    share the name (z1's ``gripperStator``), the link's frame."""
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if not ids:
        return None
    return min(ids, key=lambda i: (_FRAME_RANK.get(str(model.frames[i].type).rsplit(".", 1)[-1],
                                                   len(_FRAME_RANK)), i))


def _no_frame(model, tip, label):
    """The refusal of an unknown tip: the frames of the links (and operational frames)
    the moving joints carry, the names nearest ``tip`` first."""
    names = []
    for f in model.frames:
        kind = str(f.type).rsplit(".", 1)[-1]
        if f.parentJoint > 0 and kind in ("BODY", "OP_FRAME") and f.name not in names:
            names.append(f.name)
    near = difflib.get_close_matches(tip, names, n=len(names) or 1)
    ordered = near + [n for n in names if n not in near]
    listing = ", ".join(ordered) if ordered else "none"
    return ValueError(f"tip: no frame {tip!r} in {label}; the frames of its moving chain: "
                      f"{listing}")


def load_chain(source, tip, joints=None, lock=None, task="xyz", gravity=None):
    """A :class:`ChainModel` and its inertial parameters from a URDF.

    Parameters
    ----------
    source : str or path
        URDF path or robot name (see :func:`robot_path`).
    tip : str
        Name of a frame of the (reduced) model, fixed to the last moving joint (e.g.
        ``"panda_hand_tcp"``, ``"panda_link8"``, ``"tip"``): the end effector is its origin.
    joints : sequence of str, optional
        The moving joints. Default: the joints on the path from the base to ``tip``.
        Every other joint is locked.
    lock : mapping of str to float, optional
        Angle (rad) or position (m) of locked joints, by name; a locked joint not named
        here is locked at Pinocchio's neutral configuration (zero). Only 1-DOF joints
        take a value.
    task : str or sequence of int
        The end-effector coordinates kept, ``"xyz"`` (default), ``"xy"``, ...
    gravity : array_like (3,), optional
        Gravity in the base frame, m/s^2; default the URDF/Pinocchio one ``[0, 0, -9.81]``.

    Returns
    -------
    LoadedChain
        ``(model, theta, joint_names, lower, upper)``. Joint limits that are absent
        (continuous joints, or a URDF ``<limit>`` without ``lower``/``upper``, which
        Pinocchio reads as ``lower == upper == 0``) are infinite.

    Raises
    ------
    ValueError
        One line naming the offending input: ``source`` (unknown, unreadable, a link or
        joint no physical arm has: :func:`check_urdf`; a ``<mimic>`` joint that moves),
        ``tip`` (unknown frame, not on the last moving joint), ``joints`` (unknown,
        repeated, not a serial chain, not a 1-DOF revolute/prismatic joint),
        ``lock`` (unknown joint, a moving joint, not finite), ``gravity``, ``task``, or
        the URDF itself (non-finite placements or inertias, inconsistent limits).
    """
    pin = _import_pinocchio()
    path = robot_path(source)
    full, info, reason = _read_model(pin, path)
    label = f"{source}" if not isinstance(source, pathlib.Path) else str(source)
    if not isinstance(tip, str):
        raise ValueError(f"tip must be a frame name, got {tip!r}")
    rows = task_rows(task)
    if gravity is None:
        g = np.array(full.gravity.linear, dtype=np.float64)
    else:
        try:
            g = np.array(gravity, dtype=np.float64).reshape(3)
        except (TypeError, ValueError):
            raise ValueError(f"gravity must be a 3-vector, got {gravity!r}") from None
        if not np.all(np.isfinite(g)):
            raise ValueError(f"gravity must be finite, got {g.tolist()}")

    moving, moving_names, q_ref, locked = _moving_and_locked(
        pin, full, info, reason, path, label, tip, joints, lock)
    try:
        model = pin.buildReducedModel(full, locked, q_ref) if locked else full
    except (RuntimeError, ValueError) as exc:  # pragma: no cover - pinocchio's own refusals
        raise ValueError(f"source: cannot lock the joints of {label}: {_first_line(exc)}") from None

    tip_id = _frame_id(model, tip)
    if tip_id is None:
        raise _no_frame(model, tip, label)
    n = model.njoints - 1
    subspaces = None
    jtype = np.empty(n, dtype=np.int64)
    axis = np.empty((n, 3))
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    theta = np.empty(N_BODY_PARAMETERS * n)
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    joint_names = tuple(model.names[1:])
    for i in range(1, model.njoints):
        name = model.names[i]
        if model.parents[i] != i - 1:
            raise ValueError(f"joints: {name!r} hangs from {model.names[model.parents[i]]!r}, "
                             f"not from {model.names[i - 1]!r}: the moving joints "
                             f"{list(joint_names)} are not a serial chain")
        jm = model.joints[i]
        kind = jm.shortname()
        if kind not in _JOINTS or jm.nv != 1:
            raise ValueError(f"joints: {name!r} is a {kind}; only 1-DOF revolute or prismatic "
                             "joints can move")
        jt, ax, bounded = _JOINTS[kind]
        if ax is None:  # unaligned: the joint's motion subspace (linear, angular) is the axis
            if subspaces is None:
                data = model.createData()
                pin.forwardKinematics(model, data, pin.neutral(model))
                subspaces = [np.array(d.S, dtype=np.float64).reshape(6) for d in data.joints]
            ax = subspaces[i][3:] if jt == REVOLUTE else subspaces[i][:3]
        jtype[i - 1] = jt
        axis[i - 1] = ax
        placement = model.jointPlacements[i]
        rot[i - 1] = placement.rotation
        pos[i - 1] = placement.translation
        theta[N_BODY_PARAMETERS * (i - 1):N_BODY_PARAMETERS * i] = (
            model.inertias[i].toDynamicParameters())
        if bounded:
            lo = float(model.lowerPositionLimit[jm.idx_q])
            hi = float(model.upperPositionLimit[jm.idx_q])
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise ValueError(f"joints: {name!r} has position limits [{lo}, {hi}] in {label}")
            if lo < hi:
                lower[i - 1], upper[i - 1] = lo, hi
    frame = model.frames[tip_id]
    if frame.parentJoint != n:
        where = (f"joint {model.names[frame.parentJoint]!r}" if frame.parentJoint > 0
                 else "the base")
        raise ValueError(f"tip: frame {tip!r} is fixed to {where}, not to the last moving "
                         f"joint {joint_names[-1]!r}")
    for label_, values in (("joint placements", np.concatenate([rot.ravel(), pos.ravel()])),
                           ("inertias", theta),
                           ("tip placement", np.concatenate([frame.placement.rotation.ravel(),
                                                             frame.placement.translation]))):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"source: {label} has non-finite {label_}")
    # after the chain checks: a mimic pair that is no serial chain is refused as such
    for follower, leader in info.mimic.items():
        # the leader moves: the follower (moving on its own, or locked) would not follow
        # it. A follower that moves while its leader is locked is a joint of its own
        # (test_chain's Panda finger, panda_finger_joint2, with panda_finger_joint1 locked).
        if leader in moving_names and follower in full.names[1:]:
            raise ValueError(f"source: joint {follower!r} mimics joint {leader!r} (<mimic>), "
                             "and teledelay moves every joint on its own: lock both, or "
                             "remove the <mimic>")
    chain = make_chain(jtype, axis, rot, pos, frame.placement.rotation,
                       frame.placement.translation, g, rows)
    _check_mass_matrix(chain, theta, jtype, joint_names, lower, upper)
    return LoadedChain(chain, theta, joint_names, lower, upper)


def _moving_and_locked(pin, full, info, reason, path, label, tip, joints, lock):
    """Which joints of ``full`` move and which are locked, at which values: ``(moving,
    moving_names, q_ref, locked)`` (the joint indices, their names, the configuration
    locked joints are held at, the locked indices), with the refusals of
    :func:`load_chain` for ``tip``, ``joints`` and ``lock``."""
    names = list(full.names)  # index 0 is the universe
    if joints is None:
        fid = _frame_id(full, tip)
        if fid is None:
            raise _no_frame(full, tip, label)
        j = full.frames[fid].parentJoint
        path_ids = []
        while j > 0:
            path_ids.append(j)
            j = full.parents[j]
        moving = sorted(path_ids)
        if not moving:
            raise ValueError(f"tip: frame {tip!r} is fixed to the base of {label}")
    else:
        if isinstance(joints, str):
            joints = [joints]
        moving = []
        for name in joints:
            if name not in names[1:]:
                raise ValueError(f"joints: no joint {name!r} in {label}")
            jid = names.index(name)
            if jid in moving:
                raise ValueError(f"joints: {name!r} is listed twice")
            moving.append(jid)
        if not moving:
            raise ValueError("joints: at least one joint must move")
        moving.sort()
    moving_names = {names[j] for j in moving}
    lock = {} if lock is None else dict(lock)
    q_ref = pin.neutral(full)
    for name, value in lock.items():
        if name not in names[1:]:
            raise ValueError(f"lock: no joint {name!r} in {label}")
        jid = names.index(name)
        if jid in moving:
            raise ValueError(f"lock: joint {name!r} moves (it is in joints), it cannot be locked")
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"lock: {name!r} must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"lock: {name!r} must be finite, got {value!r}")
        jm = full.joints[jid]
        kind = jm.shortname()
        if jm.nq == 1 and jm.nv == 1:
            q_ref[jm.idx_q] = value
        elif kind in _JOINTS and jm.nq == 2:  # unbounded revolute: (cos, sin)
            q_ref[jm.idx_q] = math.cos(value)
            q_ref[jm.idx_q + 1] = math.sin(value)
        else:
            raise ValueError(f"lock: joint {name!r} is a {kind}; only 1-DOF joints take a value")
    _check_moving_bodies(info, reason, [names[j] for j in moving],
                         [name for name, value in lock.items() if float(value) != 0.0], path)
    locked = [j for j in range(1, full.njoints) if j not in moving]
    return moving, moving_names, q_ref, locked


CollisionShape = namedtuple("CollisionShape", ["body", "link", "rot", "pos", "kind", "size",
                                               "mesh", "scale"])
CollisionShape.__doc__ = """One ``<collision>`` element of a URDF, placed on the chain of
:func:`load_chain` (what :func:`collision_shapes` returns).

body : int, the chain body that carries it (the body moved by joint ``body``, its frame
    joint frame ``body``), or -1 for the base.
link : str, the URDF link it belongs to (a locked link rides on the body it is locked to).
rot, pos : (3, 3), (3,), its placement in that body's joint frame.
kind : ``"mesh"``, ``"box"``, ``"sphere"``, ``"cylinder"`` or ``"capsule"``.
size : tuple of float, the half sizes of a box, the radius of a sphere, the radius and
    half length of a cylinder or capsule (empty for a mesh).
mesh : str or None, the mesh file as resolved (``package://`` URIs looked up).
scale : (3,) the mesh's scale.
"""

_FCL_SHAPES = {"Box": "box", "Sphere": "sphere", "Cylinder": "cylinder", "Capsule": "capsule"}


def _package_dirs(path):
    """Where ``package://`` URIs of the URDF at ``path`` are looked up: the share folder
    of example-robot-data (its URDFs name ``package://example-robot-data/...``), then the
    URDF's folder and every folder above it."""
    dirs = []
    share = _example_robot_data_share()
    if share is not None:
        dirs.append(str(share.parent))
    folder = pathlib.Path(path).resolve().parent
    dirs.extend(str(d) for d in (folder, *folder.parents))
    return dirs


def collision_shapes(source, tip, joints=None, lock=None):
    """The URDF's collision geometry on the chain :func:`load_chain` builds from the same
    ``source``, ``tip``, ``joints`` and ``lock`` (the same moving joints, the locked links
    riding on the body they are locked to).

    Read by Pinocchio (``buildGeomFromUrdf`` with the collision geometry, reduced by
    ``buildReducedModel`` with the same locked joints and values), so the placements are
    those of the chain's joint frames. Meshes are loaded to be found; a mesh that cannot
    be found or read is refused.

    Returns
    -------
    list of CollisionShape

    Raises
    ------
    ValueError
        ``"source: ..."`` when a collision element cannot be read (a missing mesh, a
        geometry Pinocchio has no shape for), and the refusals of :func:`load_chain`.
    """
    pin = _import_pinocchio()
    path = robot_path(source)
    full, info, reason = _read_model(pin, path)
    label = f"{source}" if not isinstance(source, pathlib.Path) else str(source)
    _, _, q_ref, locked = _moving_and_locked(pin, full, info, reason, path, label, tip,
                                             joints, lock)
    geometry, error, _ = _quiet_call(
        lambda: pin.buildGeomFromUrdf(full, str(path), pin.GeometryType.COLLISION,
                                      package_dirs=_package_dirs(path)))
    if error is not None:
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        said = [line.removeprefix("message:").strip() for line in lines
                if line.startswith("message:")]  # coal's mesh loader: what it could not do
        raise ValueError(f"source: cannot read the collision geometry of {label}: "
                         f"{(said or lines or [type(error).__name__])[0]}")
    model = full
    if locked:
        model, geometry = pin.buildReducedModel(full, geometry, locked, q_ref)
    shapes = []
    for obj in geometry.geometryObjects:
        shape = obj.geometry
        kind = _FCL_SHAPES.get(type(shape).__name__)
        if kind == "box":
            size = tuple(float(v) for v in shape.halfSide)
        elif kind == "sphere":
            size = (float(shape.radius),)
        elif kind in ("cylinder", "capsule"):
            size = (float(shape.radius), float(shape.halfLength))
        elif obj.meshPath and obj.meshPath not in ("BOX", "SPHERE", "CYLINDER", "CAPSULE"):
            kind, size = "mesh", ()
        else:
            raise ValueError(f"source: the collision geometry {obj.name!r} of {label} is a "
                             f"{type(shape).__name__}, which has no shape here")
        link = model.frames[obj.parentFrame].name
        shapes.append(CollisionShape(
            int(obj.parentJoint) - 1, link, np.array(obj.placement.rotation, dtype=np.float64),
            np.array(obj.placement.translation, dtype=np.float64), kind, size,
            obj.meshPath if kind == "mesh" else None,
            np.array(obj.meshScale, dtype=np.float64)))
    return shapes


MASS_MATRIX_RCOND = 1e-12
"""The smallest eigenvalue of an arm's mass matrix, relative to its largest, below which
the matrix is singular (see :func:`load_chain`)."""


def _check_mass_matrix(chain, theta, jtype, joint_names, lower, upper):
    """Refuse a chain whose mass matrix is singular, naming the joint whose column is
    degenerate: the bodies it carries have no inertia about its axis (a revolute joint:
    zero moment about the axis through the joint of all the bodies after it, e.g. a
    point mass on the axis; a prismatic joint: no mass after it), and the forward
    dynamics divides by zero at once. Checked at the neutral pose (zero clipped into the
    limits) and at a generic pose (fixed pseudo-random angles within the limits): only a
    matrix singular at both is refused, so a posture that is singular by accident of
    geometry (two axes aligned over point masses) does not refuse an arm that is
    regular everywhere else."""
    n = jtype.shape[0]
    work = make_work(chain)
    rng = np.random.default_rng(12345)
    generic = rng.uniform(-math.pi, math.pi, n)
    finite = np.isfinite(lower) & np.isfinite(upper)
    share = rng.uniform(0.2, 0.8, n)
    generic[finite] = lower[finite] + share[finite] * (upper[finite] - lower[finite])
    generic[~finite & (jtype == PRISMATIC)] *= 0.1 / math.pi
    found = None
    for q in (np.clip(np.zeros(n), lower, upper), generic):
        M = np.empty((n, n))
        chain_mass_matrix(chain, work, theta, q, M)
        if not np.all(np.isfinite(M)):  # pragma: no cover - theta and placements are finite
            return
        values, vectors = np.linalg.eigh(M)
        top = float(np.max(np.abs(values)))
        if top > 0.0 and values[0] > MASS_MATRIX_RCOND * top:
            return
        if found is None:
            found = (values[0], top, int(np.argmax(np.abs(vectors[:, 0]))))
    smallest, top, j = found
    what = ("no inertia about its axis (a revolute joint: the moment about its axis of "
            "every body after it is zero)" if jtype[j] == REVOLUTE
            else "no mass (a prismatic joint: every body after it weighs nothing)")
    raise ValueError(f"source: joint {joint_names[j]!r} moves {what}: the mass matrix is "
                     f"singular (smallest eigenvalue {smallest:.3g}, largest {top:.3g})")


class SerialArm:
    """A serial arm of revolute/prismatic joints, the counterpart of
    :class:`~teledelay.models.arm.TwoLinkArm` for any chain (built from a URDF with
    :meth:`from_urdf`).

    The joint coordinates are the URDF's (relative) joint angles/positions and the
    generalised forces are the joint torques/forces. The task position is the base-frame
    position of the tip frame's origin, the ``task`` coordinates of it.

    Inertial parameters: :meth:`regressor` and :meth:`parameters` are the **base** (identifiable)
    set of :func:`~teledelay.models.chain.base_parameters_map`, ``p`` of them
    (``base_columns`` into the full vector, ``base_beta`` the regrouping), which is what
    an estimator runs on; :meth:`full_regressor` and :meth:`full_parameters` are the
    ``10 n`` per-body parameters (Pinocchio's ``toDynamicParameters`` order). Both
    satisfy ``regressor(q, qd, qdd) @ parameters() == inverse_dynamics(q, qd, qdd)``.

    Attributes: ``model`` (the ChainModel, for the kernels of :mod:`.chain`),
    ``n_joints``, ``n_task``, ``n_parameters``, ``joint_names``, ``lower``/``upper``
    (position limits, infinite where there is none), ``base_columns``, ``base_beta``.
    The instance owns one kernel workspace: it is not safe to call from several threads
    at once.

    Parameters
    ----------
    model : ChainModel
    theta : array_like (10 n,)
        Full inertial parameters.
    joint_names : sequence of str, optional
    lower, upper : array_like (n,), optional
        Position limits (default none, infinite).
    rng : seed or Generator, optional
        For the base-parameter map (default seed 0, reproducible).
    """

    def __init__(self, model, theta, joint_names=None, lower=None, upper=None, rng=None):
        n = model.jtype.shape[0]
        self.model = model
        self.source, self.tip = None, None  # set by from_urdf
        self.n_joints = n
        self.n_task = model.task.shape[0]
        self._work = make_work(model)
        self._theta = _checked("theta", theta, N_BODY_PARAMETERS * n)
        self.joint_names = (tuple(joint_names) if joint_names is not None
                            else tuple(f"joint{i + 1}" for i in range(n)))
        if len(self.joint_names) != n:
            raise ValueError(f"joint_names must have {n} names, got {len(self.joint_names)}")
        self.lower = (np.full(n, -np.inf) if lower is None
                      else _checked("lower", lower, n, allow_inf=True))
        self.upper = (np.full(n, np.inf) if upper is None
                      else _checked("upper", upper, n, allow_inf=True))
        if np.any(self.lower > self.upper):
            raise ValueError("lower must not exceed upper")
        self.base_columns, self.base_beta = base_parameters_map(model, rng)
        self._theta_base = full_to_base(self._theta, self.base_columns, self.base_beta)

    @classmethod
    def from_urdf(cls, source, tip, joints=None, task="xyz", gravity=None, lock=None):
        """The arm of :func:`load_chain` (same arguments and refusals)."""
        loaded = load_chain(source, tip, joints=joints, lock=lock, task=task, gravity=gravity)
        arm = cls(loaded.model, loaded.theta, loaded.joint_names, loaded.lower, loaded.upper)
        arm.source, arm.tip = source, tip
        return arm

    def __repr__(self):
        return (f"SerialArm(n_joints={self.n_joints}, task={self.model.task.tolist()}, "
                f"n_parameters={self.n_parameters}, joints={list(self.joint_names)})")

    @property
    def n_parameters(self):
        """Number of base parameters ``p``."""
        return int(self.base_columns.size)

    @property
    def neutral(self):
        """The zero configuration clipped into the joint limits (a copy)."""
        return np.clip(np.zeros(self.n_joints), self.lower, self.upper)

    # -- parameters

    def parameters(self):
        """The ``p`` base parameters (a copy)."""
        return self._theta_base.copy()

    def full_parameters(self):
        """The ``10 n`` full inertial parameters (a copy)."""
        return self._theta.copy()

    def base_parameters(self, theta_full):
        """The base parameters of a full parameter vector ``theta_full``."""
        return full_to_base(_checked("theta_full", theta_full, self._theta.size),
                            self.base_columns, self.base_beta)

    def full_from_base(self, theta_base):
        """A full vector with base parameters ``theta_base`` (zero off the base columns),
        whose dynamics are those of ``theta_base``."""
        return base_to_full(_checked("theta_base", theta_base, self.n_parameters),
                            self.base_columns, self._theta.size)

    # -- dynamics

    def regressor(self, q, qd, qdd):
        """Base regressor ``Y`` (n, p): ``Y @ parameters() == inverse_dynamics(q, qd, qdd)``."""
        out = np.empty((self.n_joints, self.n_parameters))
        chain_base_regressor(self.model, self._work, self.base_columns, self._q(q, "q"),
                             self._q(qd, "qd"), self._q(qdd, "qdd"), out)
        return out

    def full_regressor(self, q, qd, qdd):
        """Full regressor (n, 10 n): ``@ full_parameters() == inverse_dynamics(q, qd, qdd)``."""
        out = np.empty((self.n_joints, self._theta.size))
        chain_regressor(self.model, self._work, self._q(q, "q"), self._q(qd, "qd"),
                        self._q(qdd, "qdd"), out)
        return out

    def inverse_dynamics(self, q, qd, qdd):
        """``M(q) qdd + C(q, qd) qd + g(q)`` (n,)."""
        out = np.empty(self.n_joints)
        chain_inverse_dynamics(self.model, self._work, self._theta, self._q(q, "q"),
                               self._q(qd, "qd"), self._q(qdd, "qdd"), out)
        return out

    def bias_torque(self, q, qd):
        """``C(q, qd) qd + g(q)`` (n,)."""
        return self.inverse_dynamics(q, qd, np.zeros(self.n_joints))

    def gravity_torque(self, q):
        """``g(q)`` (n,): the joint forces that hold the arm at rest at ``q``."""
        zero = np.zeros(self.n_joints)
        return self.inverse_dynamics(q, zero, zero)

    def energy(self, q, qd):
        """Kinetic plus potential energy, J; zero potential with every centre of mass at
        the height of the base origin (``V = -sum_j m_j g . c_j``)."""
        q, qd = self._q(q, "q"), self._q(qd, "qd")
        M = self.mass_matrix(q)  # leaves the frame placements in the workspace
        w = self._work
        body = self._theta.reshape(self.n_joints, N_BODY_PARAMETERS)
        first_moments = (body[:, 0, None] * w.p
                         + np.einsum("jab,jb->ja", w.R, body[:, 1:4]))  # m c in the base frame
        return float(0.5 * qd @ M @ qd - first_moments.sum(axis=0) @ self.model.gravity)

    def mass_matrix(self, q):
        """``M(q)`` (n, n)."""
        out = np.empty((self.n_joints, self.n_joints))
        chain_mass_matrix(self.model, self._work, self._theta, self._q(q, "q"), out)
        return out

    def forward_dynamics(self, q, qd, tau):
        """``qdd = M(q)^-1 (tau - C(q, qd) qd - g(q))`` (n,), ``tau`` the total joint force."""
        out = np.empty(self.n_joints)
        chain_forward_dynamics(self.model, self._work, self._theta, self._q(q, "q"),
                               self._q(qd, "qd"), self._q(tau, "tau"), out)
        return out

    # -- kinematics

    def forward_kinematics(self, q):
        """Task position of the end effector (l,), base frame, m."""
        out = np.empty(self.n_task)
        chain_forward_kinematics(self.model, self._work, self._q(q, "q"), out)
        return out

    def jacobian(self, q):
        """End-effector Jacobian (l, n): ``xd = J(q) qd``."""
        out = np.empty((self.n_task, self.n_joints))
        chain_jacobian(self.model, self._work, self._q(q, "q"), out)
        return out

    def jacobian_dot_qd(self, q, qd):
        """The drift ``Jdot(q, qd) qd`` (l,) of ``xdd = J qdd + Jdot qd``."""
        out = np.empty(self.n_task)
        chain_jacobian_dot_qd(self.model, self._work, self._q(q, "q"), self._q(qd, "qd"), out)
        return out

    def inverse_kinematics(self, x, q0=None, posture=None, tol=1e-9, max_iterations=200):
        """Joint positions that put the end effector at the task point ``x``.

        Damped least squares (Levenberg-Marquardt, the damping adapted to progress) from
        ``q0`` (default :attr:`neutral`; clipped into the limits) until the task error is
        below ``tol``. When the arm is redundant for the task (``n > l``) the joints are then
        pulled towards ``posture`` (default ``q0``) in the null space of the Jacobian
        (gradient projection, the task error corrected at every step) and the result is
        polished to ``tol`` again: a solution near ``posture``, not merely the first one
        met. Joints stay within finite position limits: a joint at its limit that a step
        would push further out is frozen for that step.

        Raises
        ------
        ValueError
            ``"out of reach"`` if the task error does not come below ``tol`` (1e-9 m),
            from ``q0``.
        """
        n, l = self.n_joints, self.n_task
        target = _checked("x", x, l)
        q = self.neutral if q0 is None else self._q(q0, "q0")
        q = np.clip(q, self.lower, self.upper)
        rest = q.copy() if posture is None else self._q(posture, "posture")
        q, e, err = self._ik_reach(target, q, tol, max_iterations)
        if err >= tol:
            raise ValueError(f"x = {target.tolist()} is out of reach (closest task error "
                             f"{err:.3g} m)")
        if n <= l:
            return q
        J = np.empty((l, n))
        alpha = 0.5
        slack = 1e-3 * (1.0 + float(np.linalg.norm(target)))
        for _ in range(max_iterations):
            chain_jacobian(self.model, self._work, q, J)
            pull = alpha * (rest - q)
            size = float(np.linalg.norm(pull))
            if size > 0.2:
                pull *= 0.2 / size
            dq, moved = self._ik_step(J, e, 1e-12, pull, q)
            q_new = np.clip(q + dq, self.lower, self.upper)
            e_new = self._ik_error(target, q_new)
            err_new = float(np.linalg.norm(e_new))
            if err_new <= max(err, slack):
                q, e, err = q_new, e_new, err_new
                if moved < 1e-10:
                    break
            else:
                alpha *= 0.5
                if alpha < 1e-4:
                    break
        q_fin, _, err_fin = self._ik_reach(target, q, tol, max_iterations)
        if err_fin >= tol:  # pragma: no cover - the posture pass stays near a solution
            raise ValueError(f"x = {target.tolist()} is out of reach (closest task error "
                             f"{err_fin:.3g} m)")
        return q_fin

    def _ik_error(self, target, q):
        fk = np.empty(self.n_task)
        chain_forward_kinematics(self.model, self._work, q, fk)
        return target - fk

    def _ik_reach(self, target, q, tol, max_iterations):
        """Levenberg-Marquardt on the task error from ``q``: ``(q, e, |e|)``."""
        n = self.n_joints
        J = np.empty((self.n_task, n))
        e = self._ik_error(target, q)
        err = float(np.linalg.norm(e))
        lam = 1e-2
        zero = np.zeros(n)
        for _ in range(max_iterations):
            if err < tol:
                break
            chain_jacobian(self.model, self._work, q, J)
            dq, _ = self._ik_step(J, e, lam, zero, q)
            size = float(np.linalg.norm(dq))
            if size > 1.0:
                dq *= 1.0 / size
            q_new = np.clip(q + dq, self.lower, self.upper)
            e_new = self._ik_error(target, q_new)
            err_new = float(np.linalg.norm(e_new))
            if err_new < err:
                q, e, err = q_new, e_new, err_new
                lam = max(lam / 3.0, 1e-12)
            else:
                lam *= 4.0
                if lam > 1e6:
                    break
        return q, e, err

    def _ik_step(self, J, e, lam, pull, q):
        """A damped least-squares step towards ``e`` plus ``pull`` projected on the null
        space of the Jacobian, and the size of that projection. Joints at a limit that
        the step pushes outwards are frozen and the step recomputed."""
        n = self.n_joints
        free = np.ones(n, dtype=bool)
        for _ in range(n + 1):
            Jf = J * free
            U, s, Vt = np.linalg.svd(Jf, full_matrices=False)
            top = float(s[0]) if s.size else 0.0
            damp = lam * max(1.0, top)
            keep = s > 1e-10 * max(top, 1e-300)
            gain = np.where(keep, s / (s * s + damp * damp + 1e-300), 0.0)
            dq = Vt.T @ (gain * (U.T @ e))
            Vr = Vt[keep]
            null = (pull - Vr.T @ (Vr @ pull)) * free
            dq += null
            push = free & (((q <= self.lower) & (dq < 0)) | ((q >= self.upper) & (dq > 0)))
            if not push.any():
                break
            free &= ~push
        return dq, float(np.linalg.norm(null))

    def _q(self, a, name):
        return _checked(name, a, self.n_joints)


def _checked(name, a, size, allow_inf=False):
    try:
        out = np.array(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape ({size},)") from None
    if out.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {out.shape}")
    ok = ~np.isnan(out) if allow_inf else np.isfinite(out)
    if not np.all(ok):
        raise ValueError(f"{name} must be finite, got {out.tolist()}")
    return out
