"""Declared signals: packets, measurements and trace rows as ordered named fields.

A :class:`Layout` is an ordered mapping of field names to widths. Every signal that
crosses a block boundary is one: what a controller half sends and expects to receive
(its packets), what it measures (its :data:`MEASUREMENTS`), and the row the simulator
records each sample (:func:`trace_layout`). Offsets are computed from the declaration,
once, and handed to the compiled kernels as a named tuple of integers
(:meth:`Layout.offsets`), so that no index is ever written by hand::

    >>> backward = Layout([("chi_s", 4), ("f_e", 2)])
    >>> backward.width, backward.offset("f_e")
    (6, 4)
    >>> backward.offsets().f_e
    4
    >>> sorted(backward.decode([0.1, 0.2, 0, 0, 1.5, 0]))
    ['chi_s', 'f_e']

Trace columns follow one naming scheme for the planar and the spatial task alike
(python-control's named signals): positions ``xm, ym, zm``, forces ``fhx, fhy, fhz``,
velocities ``vxm, vym, vzm``, joint angles ``qm1 .. qmn``.
"""

from collections import namedtuple
from collections.abc import Mapping

import numpy as np

__all__ = ["Layout", "SignalLayout", "MEASUREMENTS", "measurement_layout", "AXES",
           "task_axes", "trace_layout", "TraceLayout", "named_offsets", "chi_layout",
           "QUANTITIES", "chi_quantities"]

AXES = "xyz"

QUANTITIES = ("position", "velocity", "force", "energy", "wave", "joint")
"""What an element of a packet is, declared with its field (``Layout([(name, width,
quantity)])``): a task position from the start pose (m), a task velocity (m/s), a force
(N), an energy (J), a wave variable (sqrt(W)), a joint coordinate (rad or m). The bound
each is held to when a half receives it: :mod:`teledelay.controllers.bounds`."""


def chi_quantities(l):
    """The quantities of ``chi = [x, xd]`` (:func:`chi_layout`): ``l`` positions, then
    ``l`` velocities."""
    return ("position",) * l + ("velocity",) * l


class Layout(Mapping):
    """An ordered set of named fields with widths.

    Parameters
    ----------
    fields : iterable of (str, int) or (str, int, quantity), or mapping
        Field names (Python identifiers) and their widths (>= 0), in order; optionally
        what each element is (one of :data:`QUANTITIES` for the whole field, or a tuple
        of one per element; :meth:`quantities`).
    """

    def __init__(self, fields=()):
        items = list(fields.items() if isinstance(fields, Mapping) else fields)
        self._widths = {}
        self._offsets = {}
        self._quantities = {}
        offset = 0
        for item in items:
            name, width, quantity = (tuple(item) + (None,))[:3]
            if not str(name).isidentifier():
                raise ValueError(f"layout field {name!r}: not an identifier")
            if name in self._widths:
                raise ValueError(f"layout field {name!r}: declared twice")
            width = int(width)
            if width < 0:
                raise ValueError(f"layout field {name!r}: negative width {width}")
            self._widths[name] = width
            self._offsets[name] = offset
            if quantity is not None:
                each = (quantity,) * width if isinstance(quantity, str) else tuple(quantity)
                if len(each) != width or not set(each) <= set(QUANTITIES):
                    raise ValueError(f"layout field {name!r}: quantities {quantity!r} are not "
                                     f"{width} of {', '.join(QUANTITIES)}")
                self._quantities[name] = each
            offset += width
        self.width = offset

    def quantities(self):
        """What each element of a vector of this layout is: a tuple of ``width`` entries,
        each one of :data:`QUANTITIES` or None where the field declared none."""
        return tuple(q for name, w in self._widths.items()
                     for q in self._quantities.get(name, (None,) * w))

    def __getitem__(self, name):
        return self._widths[name]

    def __iter__(self):
        return iter(self._widths)

    def __len__(self):
        return len(self._widths)

    def __repr__(self):
        return "Layout(" + ", ".join(f"{k}={w}" for k, w in self._widths.items()) + ")"

    def offset(self, name):
        """Index of the first element of field ``name``."""
        return self._offsets[name]

    def slice(self, name):
        """The slice of field ``name`` in a vector of this layout."""
        start = self._offsets[name]
        return slice(start, start + self._widths[name])

    def offsets(self, type_name="Offsets"):
        """A named tuple ``field -> offset`` for the compiled kernels."""
        return named_offsets(type_name, {k: self._offsets[k] for k in self._widths})

    def single_field_offsets(self, type_name, alias):
        """The offset of this layout's one field under the name ``alias``: for a kernel
        that reads (or writes) a one-field packet whichever field it is, as both halves
        of a symmetric scheme do (``chi_m`` one way, ``chi_s`` the other, both ``chi``)."""
        if len(self) != 1:
            raise ValueError(f"{self!r} has {len(self)} fields, not one")
        return named_offsets(type_name, {alias: self.offset(next(iter(self)))})

    def decode(self, vector):
        """``{field: array}`` of a vector of this layout (copies)."""
        v = np.asarray(vector, dtype=np.float64)
        if v.shape != (self.width,):
            raise ValueError(f"expected a vector of {self.width} values ({self!r}), got shape "
                             f"{v.shape}")
        return {name: v[self.slice(name)].copy() for name in self._widths}

    def encode(self, values):
        """The vector of this layout holding ``values`` (a mapping field -> array)."""
        out = np.zeros(self.width)
        missing = set(self._widths) - set(values)
        if missing:
            raise ValueError(f"missing field(s) {', '.join(sorted(missing))} of {self!r}")
        for name, value in values.items():
            if name not in self._widths:
                raise ValueError(f"{name!r} is not a field of {self!r}")
            out[self.slice(name)] = np.asarray(value, dtype=np.float64).reshape(self[name])
        return out


class SignalLayout(Layout):
    """The internal signals a controller half writes to ``log`` each sample.

    A :class:`Layout` whose fields also name their columns in the trace: a field of
    width ``w`` is ``w`` columns. A field may be empty (no columns): a half declares every
    field it can write, so that its kernels see one offsets type whatever the run's
    options, and writes only those the options fill::

        >>> log = SignalLayout([("fe_hat", ("fe_hat_x", "fe_hat_y")), ("xc_hat", ())])
        >>> log.columns, log.width, log.offsets().xc_hat
        (('fe_hat_x', 'fe_hat_y'), 2, 2)

    Parameters
    ----------
    fields : iterable of (str, tuple of str)
        Field names and the names of their columns, in order.
    """

    def __init__(self, fields=()):
        items = [(name, tuple(columns)) for name, columns in fields]
        super().__init__([(name, len(columns)) for name, columns in items])
        self.columns = tuple(c for _, columns in items for c in columns)
        self.field_columns = dict(items)
        if len(set(self.columns)) != len(self.columns):
            raise ValueError(f"signal columns named twice in {self!r}")

    @classmethod
    def scalars(cls, names):
        """One field of width 1 per name, each its own column."""
        return cls([(name, (name,)) for name in names])


def chi_layout(l):
    """The end-effector state ``chi = [x, xd]`` of the paper (``2 l``): position from the
    start pose, then velocity. Kernels index it with
    :func:`teledelay.controllers.local.xd_index`, checked against this declaration."""
    return Layout([("x", l), ("xd", l)])


_OFFSET_TYPES = {}
_SEPARATOR = "__"


def _offsets_type(type_name, fields):
    """One named tuple class per (name, fields): the compiled kernels see one type.

    The class is an attribute of this module under a name that spells its fields
    (``ForwardOffsets__chi_m__f_e``), made on first use, also by :func:`__getattr__`: the
    compile cache pickles the kernels' argument types, and a class that a new process
    can import by name is pickled by reference, so that it is the same type in every
    process (a class made anew in each process is pickled by value, never equals the
    cached one, and the loop would be compiled again by every run).
    """
    # the class's name joins the fields with the separator: no part may start or end
    # with "_", or the name would not split back into them
    if (not str(type_name).isidentifier() or _SEPARATOR in type_name
            or type_name.startswith("_") or type_name.endswith("_")):
        raise ValueError(f"offsets type name {type_name!r}: an identifier without "
                         f"{_SEPARATOR!r}, not starting or ending with '_'")
    for field in fields:
        if _SEPARATOR in field or field.startswith("_") or field.endswith("_"):
            raise ValueError(f"layout field {field!r}: must not start or end with '_' or "
                             f"hold {_SEPARATOR!r} to be handed to the kernels")
    key = (type_name, tuple(fields))
    if key not in _OFFSET_TYPES:
        # ``Name__a__b``; a type of no fields is ``Name__``, so that every name has the
        # separator :func:`__getattr__` recognises
        qualname = _SEPARATOR.join((type_name,) + key[1]) if key[1] else type_name + _SEPARATOR
        cls = namedtuple(type_name, key[1])
        cls.__qualname__ = qualname
        cls.__module__ = __name__
        globals()[qualname] = cls
        _OFFSET_TYPES[key] = cls
    return _OFFSET_TYPES[key]


def named_offsets(type_name, offsets):
    """A named tuple of integer offsets (a mapping field -> offset) for the kernels."""
    cls = _offsets_type(type_name, tuple(offsets))
    return cls(*(int(v) for v in offsets.values()))


def __getattr__(name):
    """The offsets classes by their pickled names (see :func:`_offsets_type`)."""
    parts = name.split(_SEPARATOR)
    if parts[1:] == [""] and parts[0].isidentifier():  # a type of no fields
        return _offsets_type(parts[0], ())
    if len(parts) >= 2 and all(p.isidentifier() for p in parts):
        return _offsets_type(parts[0], tuple(parts[1:]))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- measurements

MEASUREMENTS = ("q", "qd", "qdd", "force")
"""What a controller half reads each sample, in this order: joint positions, velocities,
the accelerometer read right after the previous torque update (all ``n``), and the
force sensor at the end effector (``l``): the hand force on the master, the contact
force on the slave."""


def measurement_layout(n, l):
    """The measurements of a half on an ``n``-joint arm with an ``l``-dimensional task."""
    return Layout([("q", n), ("qd", n), ("qdd", n), ("force", l)])


# --------------------------------------------------------------------------- the trace

def task_axes(l):
    """The names of the task coordinates: ``"xy"`` or ``"xyz"``."""
    if l not in (2, 3):
        raise ValueError(f"a task has 2 or 3 coordinates, not {l}")
    return AXES[:l]


class TraceLayout:
    """The row the simulator records each sample, and its column names.

    Groups, in order: ``t``; the end-effector positions ``xm`` (master) and ``xs``
    (slave); the forces ``fh``, ``fm``, ``fs``, ``fe``; the end-effector velocities
    ``vm``, ``vs``; the joint angles ``qm``, ``qs``. The first groups give exactly the
    contract's columns: ``t,xm,ym,xs,ys,fhx,...,fey`` for ``l = 2`` and
    ``t,xm,ym,zm,xs,ys,zs,fhx,fhy,fhz,...`` for ``l = 3``.
    """

    POSITIONS = ("xm", "xs")
    FORCES = ("fh", "fm", "fs", "fe")
    VELOCITIES = ("vm", "vs")

    def __init__(self, l, n_master, n_slave):
        axes = task_axes(l)
        self.l = l
        self.layout = Layout([("t", 1), ("xm", l), ("xs", l), ("fh", l), ("fm", l), ("fs", l),
                              ("fe", l), ("vm", l), ("vs", l), ("qm", n_master),
                              ("qs", n_slave)])
        names = {"t": ["t"]}
        for group in self.POSITIONS:  # xm -> xm, ym, zm
            names[group] = [a + group[1] for a in axes]
        for group in self.FORCES:  # fh -> fhx, fhy, fhz
            names[group] = [group + a for a in axes]
        for group in self.VELOCITIES:  # vm -> vxm, vym, vzm
            names[group] = ["v" + a + group[1] for a in axes]
        names["qm"] = [f"qm{i + 1}" for i in range(n_master)]
        names["qs"] = [f"qs{i + 1}" for i in range(n_slave)]
        self.columns = tuple(c for group in self.layout for c in names[group])
        self.contract = tuple(c for group in ("t",) + self.POSITIONS + self.FORCES
                              for c in names[group])
        self.width = self.layout.width

    def offsets(self):
        return self.layout.offsets("TraceOffsets")

    def group(self, name):
        return self.layout.slice(name)


def trace_layout(l, n_master, n_slave):
    """The :class:`TraceLayout` of a run."""
    return TraceLayout(l, n_master, n_slave)
