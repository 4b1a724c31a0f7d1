"""What every controller provides: two halves behind one interface.

A controller of the bilateral loop is a pair of *halves*, one beside each arm. Each
half is a block with declared inputs, outputs and state:

- inputs: the sample index ``k``; its arm's measurements ``meas``, a :data:`Meas` named
  tuple of arrays (:data:`teledelay.signals.MEASUREMENTS`: joint positions ``q``,
  velocities ``qd``, the accelerometer ``qdd`` read right after the previous torque
  update, all ``n``, and the force sensor ``force``, ``l``: the hand force ``f_h`` on
  the master, the contact force ``f_e`` on the slave); the packet ``rx`` it holds from
  the other side, laid out as it declares in ``receives``, and the sample index
  ``rx_step`` that packet was sent at;
- outputs: the joint torque ``tau`` (n), the end-effector control force ``force`` (l)
  that the trace records (``f_m`` or ``f_s``), the packet ``tx`` it sends, laid out as
  it declares in ``sends``, and ``log``, its internal signals, laid out as it declares
  in a :class:`~teledelay.signals.SignalLayout`;
- state: a named tuple of arrays, updated in place; parameters: a named tuple, which
  holds the offsets of every field the kernel reads or writes (``params.rx``,
  ``params.tx``, ``params.log``: computed from the declarations, never written by
  hand); :func:`put` writes a field.

The step of a half is a compiled kernel ``step(params, state, io)``: its inputs and
outputs travel as one bundle, a :data:`Step` named tuple of the fields above, which the
kernel reads by name (``io.meas``, ``io.tx``); a field every half gets is a field of
:data:`Step` and of the engine that fills it, not an argument of every kernel. Kernels
register against their state type with :func:`register_half`; :func:`half_step` then
calls the right one, in the compiled simulation loop (resolved at compile time) and
from Python alike.
"""

from collections import namedtuple
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba.core import types
from numba.extending import overload

from .._jit import bind, kernel, loop_kernel
from ..signals import MEASUREMENTS, Layout, SignalLayout, measurement_layout

__all__ = ["ControllerHalf", "Measurements", "Command", "ControllerSpec", "LoopSetup",
           "register_half", "half_step", "Step", "Meas", "make_meas", "check_packets", "put"]

Meas = namedtuple("Meas", MEASUREMENTS)
Meas.__doc__ = """A half's measurements, one array per field of
:data:`teledelay.signals.MEASUREMENTS` (q, qd, qdd: n; force: l)."""


Step = namedtuple("Step", ["k", "meas", "rx", "rx_step", "tau", "force", "tx", "log"])
Step.__doc__ = """A half's inputs and outputs for one sample, the one argument of its step
after its parameters and state. Inputs: the sample index ``k`` (int), the measurements
``meas`` (:data:`Meas`), the packet ``rx`` held from the other side and the sample index
``rx_step`` it was sent at (int, -1 before any); outputs, written by the step: the joint
torque ``tau`` (n), the end-effector control force ``force`` (l), the packet ``tx`` and
the ``log`` of internal signals."""


def make_meas(n, l):
    """Zeroed :data:`Meas` buffers for an ``n``-joint arm and an ``l``-coordinate task."""
    layout = measurement_layout(n, l)
    return Meas(*(np.zeros(layout[name]) for name in MEASUREMENTS))


@kernel
def put(out, offset, values):
    """``out[offset:offset + len(values)] = values``: a field of a packet or of the log,
    ``offset`` from the half's declared layout (``p.tx.chi_m``, ``p.log.fe_hat``)."""
    for j in range(values.shape[0]):
        out[offset + j] = values[j]


_KERNELS = {}
INT64_MIN = -2**63  # the kernels take their sample indices as int64


def register_half(state_type, step_kernel):
    """Declare ``step_kernel`` as the step of the halves whose state is ``state_type``."""
    _KERNELS[state_type] = step_kernel


def half_step(params, state, io):
    """Run one sample of a controller half (dispatch on the type of ``state``); ``io``
    is its :data:`Step`."""
    _KERNELS[type(state)](params, state, io)


@overload(half_step)
def _half_step_compiled(params, state, io):
    if not isinstance(state, types.BaseNamedTuple):
        return None
    step_kernel = _KERNELS.get(state.instance_class)
    if step_kernel is None:
        return None

    def impl(params, state, io):
        step_kernel(params, state, io)

    return impl


@loop_kernel(keyed_by=("teledelay.controllers",))
def _step_from_python(params, state, k, meas, rx, rx_step, tau, force, tx, log):
    # the bundle is made in compiled code: handed from Python, a Step of nested named
    # tuples cost 1.7 us more per call to type and unbox than its fields one by one
    half_step(params, state, Step(k, meas, rx, rx_step, tau, force, tx, log))


class ControllerHalf:
    """One side of a controller: its parameters, its state and its step.

    The simulator runs exactly :meth:`step`'s kernel, on the same state, so a half
    can be driven one sample at a time from Python (for a real loop or a test) and
    gives what the simulation gives.

    Attributes
    ----------
    side : {"master", "slave"}
    params, state : named tuples of arrays and numbers
    sends, receives : Layout
        The packet this half sends and the one it reads from the other side: ordered
        mappings field name -> width, in packet order.
    tx_width : int
        Length of the packet this half sends (``sum(sends.values())``).
    rest_packet : ndarray
        What the other side holds before anything has arrived (this half at rest).
    log : SignalLayout
        The internal signals written to ``log`` each sample, by field (the kernels
        write them at the offsets ``params.log`` of this layout).
    signals : tuple of str
        Their column names in the trace, in ``log`` order.
    n, l : int
        Joints of its arm, coordinates of the task.
    local : LocalState or None
        The state of the local controller the half drives its arm through
        (:mod:`teledelay.controllers.local`, inside ``state``): its count of samples the
        device limit saturated, the torque its local law adapts on
        (:meth:`torque_applied`), its robot-parameter estimate (:meth:`robot_parameters`).
    diagnostics : mapping of str to callable, optional
        Counters the half declares beyond the local controller's, each read by calling
        it with no argument (an int): the adaptive master's ``predictor_dropped_maps``.
        :meth:`diagnostics` gives them all.
    """

    def __init__(self, side, params, state, sends, receives, n, l, signals=(),
                 rest_packet=None, local=None, diagnostics=None):
        if type(state) not in _KERNELS:
            raise TypeError(f"no step kernel registered for {type(state).__name__}")
        self.side = side
        self.params = params
        self.state = state
        self.sends = sends if isinstance(sends, Layout) else Layout(sends)
        self.receives = receives if isinstance(receives, Layout) else Layout(receives)
        self.tx_width = self.sends.width
        self.rx_width = self.receives.width
        self.n, self.l = int(n), int(l)
        self.measurements = measurement_layout(self.n, self.l)
        self.log = (signals if isinstance(signals, SignalLayout)
                    else SignalLayout.scalars(signals))
        self.signals = self.log.columns
        self.rest_packet = (np.zeros(self.tx_width) if rest_packet is None
                            else np.asarray(rest_packet, dtype=np.float64))
        if self.rest_packet.shape != (self.tx_width,):
            raise ValueError(f"rest packet of {self.rest_packet.shape} for a packet of "
                             f"{self.tx_width} ({self.sends!r})")
        self.local = local
        self._diagnostics = dict(diagnostics or {})
        self.k = 0
        if type(state) not in _KERNELS:
            raise ValueError(f"no step kernel is registered for the state type "
                             f"{type(state).__qualname__} (register_half)")
        # the inputs of a sample, one buffer (checked at once): the measurements, then
        # the received packet; the kernel's buffers are views of it
        mw = self.measurements.width
        self._flat = np.zeros(mw + self.rx_width)
        self._views()
        self._inputs = tuple((name, self.measurements.slice(name), self.measurements[name])
                             for name in MEASUREMENTS) + (
            ("received", slice(mw, mw + self.rx_width), self.rx_width),)
        self._tau = np.zeros(self.n)
        self._force = np.zeros(self.l)
        self._tx = np.zeros(self.tx_width)
        self._log = np.zeros(max(self.log.width, 1))
        self._entry = None  # (params, state, the step's compiled entry), see step_raw
        self.bounds = None  # InputBounds, set by bound_inputs (build_loop does)
        self._limit = np.full(self._flat.size, _LARGEST)  # |input| <= limit: one test

    def bound_inputs(self, bounds):
        """Hold every later :meth:`step` to ``bounds`` (an
        :class:`~teledelay.controllers.bounds.InputBounds`; None: finiteness only). A
        loop wired by :func:`teledelay.simulation.build_loop` has its halves bounded by
        the scenario's envelope (:mod:`teledelay.controllers.bounds`)."""
        if bounds is not None and (bounds.measurements.shape != (self.measurements.width,)
                                   or bounds.received.shape != (self.rx_width,)):
            raise ValueError(f"bounds of {bounds.measurements.shape} and "
                             f"{bounds.received.shape} for a half measuring "
                             f"{self.measurements.width} and receiving {self.rx_width}")
        self.bounds = bounds
        self._limit = np.full(self._flat.size, _LARGEST)
        if bounds is not None:  # inf (no bound) as the largest float: NaN and inf fail it
            self._limit[:] = np.minimum(np.concatenate([bounds.measurements,
                                                        bounds.received]), _LARGEST)

    def refusal(self, received):
        """None when the packet ``received`` (a float64 vector of the received width) is
        finite and within the half's bounds, else the one line :meth:`step` would refuse
        it with: what a station checks a packet with before its channel keeps it."""
        if (np.abs(received) <= self._limit[self.measurements.width:]).all():
            return None
        bad = np.nonzero(~np.isfinite(received))[0]
        if bad.size:
            return (f"received: non-finite value {float(received[bad[0]])!r} at index "
                    f"{int(bad[0])}")
        b = self.bounds
        return _beyond("received", received, b.received, b.why_received, self.receives)

    def _views(self):
        """The kernel's input buffers as views of the one checked buffer."""
        self._meas = Meas(*(self._flat[self.measurements.slice(name)]
                            for name in MEASUREMENTS))
        self._rx = self._flat[self.measurements.width:]

    def __setstate__(self, state):
        # a copy (copy.deepcopy, pickle) copies each array on its own: the views are
        # made again on the copy's buffer, and the compiled entry is typed again
        self.__dict__.update(state)
        self._views()
        self._entry = None

    def diagnostics(self):
        """The half's counters so far, ``{name: int}``: ``saturated_samples`` (samples whose
        commanded end-effector force the arm's ``max_force`` limited; 0 without a limit)
        and those the half declared (``diagnostics=``)."""
        out = {"saturated_samples": 0 if self.local is None else int(self.local.saturated[0])}
        out.update({name: int(read()) for name, read in self._diagnostics.items()})
        return out

    @property
    def saturated_samples(self):
        """``diagnostics()["saturated_samples"]``."""
        return self.diagnostics()["saturated_samples"]

    @property
    def dropped_predictor_maps(self):
        """How many maps the stamped predictor queue dropped because no newer packet came
        for longer than its capacity (``controller.use_stamps``; 0 for the fixed window
        and for halves without a predictor): the prediction then starts later than
        the held packet's stamp."""
        return self.diagnostics().get("predictor_dropped_maps", 0)

    def torque_applied(self, tau):
        """Tell the half that ``tau`` was applied this sample instead of its command (a
        station's watchdog holding the arm): its local law adapts on the torque the arm
        got (the regressor's ``y = tau + ...`` of the next sample)."""
        if self.local is not None:
            self.local.prev_tau[:] = tau

    def robot_parameters(self):
        """The half's current estimate of its arm's parameters (the controller's model,
        adapted or fixed), or None without a local controller: what a station's gravity
        hold uses. The array is the half's own, updated in place."""
        return None if self.local is None else self.local.est.theta

    def decode(self, packet):
        """A packet this half sent or received, as ``{field: array}``.

        Decoded by this half's ``sends`` layout when it has that width, else by its
        ``receives`` (a half's two packets may have the same width: then ``sends``).
        """
        packet = np.asarray(packet, dtype=np.float64)
        layout = self.sends if packet.shape == (self.tx_width,) else self.receives
        return layout.decode(packet)

    def step(self, measurements):
        """Run one sample and return the :class:`Command`.

        ``measurements`` is a :class:`Measurements` (or any object with its fields):
        ``q``, ``qd``, ``qdd`` (accelerometer read right after the previous torque
        update), ``force`` (the force sensor), ``received`` (the packet held from the
        other side) and ``received_step`` (the sample index it was sent at). The sample
        index of this call is :attr:`k`, counted from 0 by the half itself.

        Everything is checked before the kernel runs (widths, real and finite values
        within the half's :attr:`bounds`, a stamp before the current sample); a refused
        sample raises ``ValueError`` naming the field and leaves the half as it was: the
        next good sample goes on as if the refused one had never come. The arrays of the
        command are the half's own buffers, overwritten by the next call: copy them to
        keep them.
        """
        m = measurements
        flat = self._flat  # the inputs' buffer only: no state of the half is in it
        for name, sl, width in self._inputs:
            a = getattr(m, name, None)
            if type(a) is np.ndarray and a.shape == (width,) and a.dtype.kind in "biuf":
                flat[sl] = a
            else:  # a list, a wrong shape or type: converted, or refused naming the field
                flat[sl] = _finite_vector(m, name, width)
        if not (np.abs(flat) <= self._limit).all():  # non-finite, or beyond the envelope
            self._refuse(m)
        received_step = _sample_index(m, self.k)
        # everything is checked before the kernel runs: a refused sample leaves the half
        # exactly as it was
        self.step_raw(self.k, self._meas, self._rx, received_step)
        self.k += 1
        return Command(self._tau, self._force, self._tx, self._log[:len(self.signals)])

    def _refuse(self, m):
        """Raise the ValueError of the first input that is not finite, or beyond the
        envelope, naming it (the slow path of :meth:`step`)."""
        for name, sl, width in self._inputs:
            _finite_vector(m, name, width)
        b = self.bounds  # every input finite: then one is beyond a bound, and there are some
        for name, sl, width in self._inputs[:-1]:
            said = _beyond(name, self._flat[sl], b.measurements[sl], b.why_measurements[sl])
            if said:
                raise ValueError(said)
        raise ValueError(self.refusal(self._rx))

    def step_raw(self, k, meas, rx, rx_step):
        """The kernel itself, unchecked: ``meas`` a :data:`Meas`, writes the buffers.

        Called with the half's own buffers (``self._meas``, ``self._rx``, as
        :meth:`step` does), it calls the kernel's compiled entry, typed once for this
        half's parameters and state (:func:`teledelay._jit.bind`: 5 us a sample against
        19 us through numba's dispatch); with any other arrays, the dispatcher.
        """
        args = (self.params, self.state, int(k), meas, rx, int(rx_step), self._tau,
                self._force, self._tx, self._log)
        if meas is not self._meas or rx is not self._rx:
            _step_from_python(*args)
            return
        entry = self._entry
        if entry is None or entry[0] is not self.params or entry[1] is not self.state:
            entry = self._entry = (self.params, self.state, bind(_step_from_python, *args))
        entry[2](*args)


def check_packets(master, slave):
    """Refuse two halves whose packets do not match, naming the fields."""
    for sender, receiver, direction in ((master, slave, "forward"), (slave, master, "backward")):
        if dict(sender.sends) != dict(receiver.receives):
            raise ValueError(f"{direction} packet: the {sender.side} sends {sender.sends!r} "
                             f"but the {receiver.side} expects {receiver.receives!r}")


def _finite_vector(measurements, name, width):
    """``measurements.<name>`` as a contiguous float64 vector of ``width`` finite numbers.

    Raises ``ValueError`` naming the field otherwise (wrong length or shape, complex,
    not numeric, NaN or infinite). ``width=None`` accepts any length.
    """
    try:
        value = getattr(measurements, name)
    except AttributeError:
        raise ValueError(f"{name}: missing from the measurements") from None
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        kind = "complex" if a.dtype.kind == "c" else f"of type {a.dtype}"
        raise ValueError(f"{name}: expected real numbers, got values {kind}")
    if a.ndim != 1 or (width is not None and a.shape[0] != width):
        want = f"{width} values" if width is not None else "a vector"
        raise ValueError(f"{name}: expected {want}, got shape {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite value {float(a[~np.isfinite(a)][0])!r} at index "
                         f"{int(np.nonzero(~np.isfinite(a))[0][0])}")
    return a


_LARGEST = np.finfo(np.float64).max


def _beyond(name, value, bound, why, layout=None):
    """None when ``|value| <= bound`` element by element, else the refusal's line
    naming the first element beyond (by its field of ``layout`` when given) and its
    bound (``why``: what each element's bound is, in words)."""
    out = ~(np.abs(value) <= bound)
    if not out.any():
        return None
    i = int(np.nonzero(out)[0][0])
    where = f"{name}[{i}]"
    if layout is not None:
        for field in layout:
            sl = layout.slice(field)
            if sl.start <= i < sl.stop:
                where = f"{name} {field}[{i - sl.start}]"
    return (f"{where}: {float(value[i])!r} is beyond the envelope (|value| <= {why[i]}); "
            "the sample is refused, the half left as it was")


def _sample_index(measurements, k):
    """``received_step`` as a 64-bit int before sample ``k`` (negative: the rest packet),
    or ``ValueError``."""
    step = getattr(measurements, "received_step", None)
    if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)):
        raise ValueError(f"received_step: expected an integer sample index, got {step!r}")
    step = int(step)
    if step >= k:
        raise ValueError(f"received_step: {step} is not before the current sample {k} "
                         "(a packet is received at least one sample after it is sent)")
    if step < INT64_MIN:  # the kernels take an int64 (a negative stamp: the rest packet)
        raise ValueError(f"received_step: {step} is below the smallest 64-bit integer "
                         "(a negative stamp means the rest packet: nothing received yet)")
    return step


class Measurements(NamedTuple):
    """What a controller half reads each sample (see :meth:`ControllerHalf.step`)."""

    q: object
    qd: object
    qdd: object
    force: object
    received: object
    received_step: int


class Command(NamedTuple):
    """What a controller half gives each sample.

    tau : joint torques to hold over the next period
    force : the end-effector control force the trace records (f_m or f_s)
    packet : what to send to the other side
    signals : the half's internal signals, named by ``ControllerHalf.signals``
    """

    tau: np.ndarray
    force: np.ndarray
    packet: np.ndarray
    signals: np.ndarray


@dataclass
class LoopSetup:
    """Everything a controller needs to build its halves for one run.

    Built by :func:`teledelay.simulation.build_loop` from a validated scenario; the
    controller's own gains are in ``gains``, the arms are
    :class:`~teledelay.models.arm_setup.ArmSetup` (``setup.master.n``, ``.x0``, ...) and
    ``l`` is the task's number of coordinates (2 or 3), the same for both.
    """

    dt: float
    n_steps: int
    forward_delay_steps: int  # as the controller assumes them (controller.assumed_*)
    backward_delay_steps: int
    impedance_m: float
    impedance_b: float
    master: object
    slave: object
    environment: object
    l: int = 2
    gains: dict = field(default_factory=dict)
    channel_forward_steps: int = 0  # the channel's nominal (mean) delays
    channel_backward_steps: int = 0
    max_forward_steps: int = 0  # the oldest packet the receiver ever holds
    max_backward_steps: int = 0


@dataclass(frozen=True)
class ControllerSpec:
    """A controller as the rest of the program sees it.

    ``keys`` are its gains (``[controller]`` keys of a scenario), ``build(setup)``
    returns ``(master_half, slave_half)``, ``check(setup)`` returns warnings (strings)
    about the chosen gains, ``cost_per_sample(d)`` (optional) the wall time of one
    control sample of the whole loop for a round trip of ``d`` samples, for controllers
    whose cost grows with the delay.
    """

    name: str
    description: str
    keys: tuple
    build: object
    check: object = None
    reference: str = ""
    # seconds per control sample on the reference machine, as a function of the round
    # trip d (samples) the controller predicts over: for the run-time estimate
    cost_per_sample: object = None

    def key(self, name):
        for k in self.keys:
            if k.name == name:
                return k
        return None
