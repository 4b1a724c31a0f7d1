"""One side of the package's own plant as a device: :class:`SimulatedArm`."""

import numpy as np

from .._jit import bind
from ..controllers.base import make_meas
from ..plants.rigid import make_rigid_arm, rigid_advance, rigid_command, rigid_sense
from .base import Device, DeviceLimits, DeviceState

__all__ = ["SimulatedArm"]


class SimulatedArm(Device):
    """One side of the package's own plant: the simulator's arm, with the hand or the wall.

    It is the rigid-arm plant (:mod:`teledelay.plants.rigid`) of its side, with its own
    data: :meth:`read`, :meth:`command` and :meth:`advance` run the plant's own kernels
    (RK4, ``simulation.substeps`` steps per period), so its numbers are those of the
    simulation, bit for bit. It integrates only its own arm.

    Parameters
    ----------
    loop : teledelay.simulation.Loop
        The wired loop (:func:`teledelay.simulation.build_loop`).
    side : {"master", "slave"}
    """

    def __init__(self, loop, side):
        model, arm = loop.side(side)
        self.side = side
        self.plant = make_rigid_arm(model, arm.q0)
        self.dt = float(model.dt)
        self.n_joints = int(arm.n)
        self.task_dim = int(loop.setup.l)
        self._meas = make_meas(self.n_joints, self.task_dim)
        self._x, self._xd = np.zeros(self.task_dim), np.zeros(self.task_dim)
        self._k = 0
        self._sensed = -1  # the sample the plant's tip and force were last sensed at
        self._tau = np.zeros(self.n_joints)
        # the plant's kernels typed once, on this arm's own state and buffers
        self._kernels = None
        env = loop.envelope
        self.limits = DeviceLimits(np.full(self.n_joints, np.inf), float(env.max_force),
                                   float(env.max_speed))

    @property
    def time(self):
        """The device's own time, s: ``k dt`` after ``k`` calls of :meth:`advance`."""
        return self._k * self.dt

    def read(self, t):
        if abs(t - self.time) > 0.5 * self.dt:
            raise RuntimeError(f"read at t = {t!r} s, but the simulated arm is at "
                               f"{self.time!r} s (advance it in lockstep)")
        m = self._meas
        self._sense()
        return DeviceState(m.q.copy(), m.qd.copy(), m.qdd.copy(), self._x.copy(),
                           self._xd.copy(), m.force.copy())

    def _bound(self):
        if self._kernels is None:
            p, t = self.plant, float(self.time)
            self._kernels = (bind(rigid_sense, p, t, self._meas, self._x, self._xd),
                             bind(rigid_command, p, self._tau, self._meas),
                             bind(rigid_advance, p, t))
        return self._kernels

    def _sense(self):
        self._bound()[0](self.plant, float(self.time), self._meas, self._x, self._xd)
        self._sensed = self._k

    def command(self, tau):
        # the accelerometer right after the torque update, at the present state: sensed
        # first when no read came since the last advance
        if self._sensed != self._k:
            self._sense()
        self._tau[:] = tau  # the kernel's own buffer (the caller's array is checked by it)
        self._bound()[1](self.plant, self._tau, self._meas)

    def advance(self, dt):
        if abs(dt - self.dt) > 1e-12 * self.dt:
            raise ValueError(f"a simulated arm advances by its period {self.dt!r} s, "
                             f"not {dt!r}")
        self._bound()[2](self.plant, float(self.time))
        self._k += 1

    def prepare(self):
        """Compile (or load) the plant's kernels on a copy of the state."""
        copy = make_rigid_arm(self.plant.model, self.plant.data.y[:self.n_joints])
        meas = make_meas(self.n_joints, self.task_dim)
        rigid_sense(copy, 0.0, meas, np.zeros(self.task_dim), np.zeros(self.task_dim))
        rigid_command(copy, np.zeros(self.n_joints), meas)
        rigid_advance(copy, 0.0)
