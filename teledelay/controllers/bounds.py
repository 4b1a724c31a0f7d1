"""The envelope a controller half's inputs are held to: what
:meth:`~teledelay.controllers.ControllerHalf.step` refuses beyond finiteness.

A finite but absurd input (a packet of 1e20, a force sensor reading 1e308) corrupts a
half for good: its predictor, its filters and its adaptive estimates integrate it, and
every later command is off (issue 19: one packet of 1e20 and the slave commanded about
-3.2e20 N m for the 3000 samples that followed). Each element of what a half receives
declares its quantity with its field (:data:`teledelay.signals.QUANTITIES`); the bound of
each is the scenario's own envelope:

=========  ==================================================================  =====
quantity   bound on the magnitude of each element                              unit
=========  ==================================================================  =====
position   twice the larger reach of the two arms (a tip's displacement from   m
           its start pose; none for an arm with a prismatic joint)
velocity   ``simulation.max_speed``                                            m/s
force      ``simulation.max_force``                                            N
energy     ``sqrt(l) max_force max_speed duration``: all the power the          J
           envelope allows, over the whole run
wave       ``(b max_speed + max_force) / sqrt(2 b)``, ``b`` the wave            sqrt(W)
           impedance (``controller.wave_impedance``)
joint      none (finite only)
=========  ==================================================================  =====

The measurements: the force sensor within ``simulation.max_force``; the joints finite
only (no envelope is declared for them). An element of no declared quantity: finite
only.
"""

import math
from typing import NamedTuple

import numpy as np

__all__ = ["InputBounds", "input_bounds", "arm_reach"]


class InputBounds(NamedTuple):
    """Bounds on the magnitude of each element of a half's inputs (``inf``: none), and
    what each bound is, for the refusal's message.

    Attributes
    ----------
    measurements : ndarray, shape (width of the measurement layout,)
    received : ndarray, shape (width of the received packet,)
    why_measurements, why_received : tuple of str
    """

    measurements: np.ndarray
    received: np.ndarray
    why_measurements: tuple
    why_received: tuple


def arm_reach(arm):
    """The largest distance of an arm's tip from its base, m: the sum of the distances
    between consecutive joint origins and the tip (constant for revolute joints); inf
    for an arm with a prismatic joint."""
    from ..models.arms import joint_positions

    chain = getattr(getattr(arm.model, "model", None), "jtype", None)
    if chain is not None and np.any(np.asarray(chain) != 0):  # 0: REVOLUTE
        return math.inf
    points = joint_positions(arm.model, arm.q0)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def input_bounds(half, received_layout, setup, max_speed, max_force, duration):
    """The :class:`InputBounds` of ``half`` in a loop wired by
    :func:`teledelay.simulation.build_loop`: ``received_layout`` is the other half's
    ``sends`` (the quantities it declares), ``setup`` the :class:`LoopSetup`, and the
    envelope's ``max_speed`` (m/s), ``max_force`` (N) and the run's ``duration`` (s)."""
    reach = max(arm_reach(setup.master), arm_reach(setup.slave))
    b = setup.gains.get("wave_impedance")
    table = {
        "position": (2.0 * reach, f"{2.0 * reach:.3g} m, twice the arms' reach"),
        "velocity": (max_speed, f"{max_speed:g} m/s, simulation.max_speed"),
        "force": (max_force, f"{max_force:g} N, simulation.max_force"),
        "energy": (math.sqrt(setup.l) * max_force * max_speed * duration,
                   "the energy the envelope allows over the run"),
        "wave": ((math.inf, "none") if not b else
                 ((b * max_speed + max_force) / math.sqrt(2.0 * b),
                  "the wave of max_speed and max_force")),
    }
    free = (math.inf, "finite")
    rx = [table.get(q, free) for q in received_layout.quantities()]
    meas = []
    for name, width in half.measurements.items():
        meas += [table["force"] if name == "force" else free] * width
    return InputBounds(np.array([v for v, _ in meas], dtype=np.float64),
                       np.array([v for v, _ in rx], dtype=np.float64),
                       tuple(w for _, w in meas), tuple(w for _, w in rx))
