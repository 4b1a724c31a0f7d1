"""Any :class:`~teledelay.devices.Device` as a plant of the schedule, driven from Python.

``plant_sense`` is the device's :meth:`~teledelay.devices.Device.read` at ``t_k``
(its accelerometer, the ``qdd`` read right after the last command, comes with it; a
device without one gets the backward difference of ``qd``), ``plant_command`` its
:meth:`~teledelay.devices.Device.command`, ``plant_advance`` its
:meth:`~teledelay.devices.Device.advance` by one period. A schedule over a device plant
runs as Python (:func:`teledelay.schedule.run_devices`): its other blocks are the
compiled kernels the simulator runs.
"""

import numpy as np

from ..devices.base import check_reading
from .base import register_plant

__all__ = ["DevicePlant"]


class DevicePlant:
    """A device seen as a plant: ``DevicePlant(device, dt, who="the slave device")``.

    Each reading is checked (:func:`~teledelay.devices.base.check_reading`): one that
    is not a :class:`~teledelay.devices.DeviceState` of the device's shapes raises
    :class:`~teledelay.devices.base.DeviceFault`, its message starting with ``who``.
    """

    def __init__(self, device, dt, who="the device"):
        self.device = device
        self.dt = float(dt)
        self.last_qd = None
        self.who = str(who)


def device_sense(p, t, meas, x, xd):
    s = p.device.read(t)
    check_reading(s, meas.q.shape[0], x.shape[0], p.who)
    meas.q[:] = s.q
    meas.qd[:] = s.qd
    if s.qdd is not None:
        meas.qdd[:] = s.qdd
    elif p.last_qd is not None:
        meas.qdd[:] = (np.asarray(s.qd) - p.last_qd) / p.dt
    p.last_qd = np.array(s.qd, dtype=np.float64)
    meas.force[:] = s.force
    x[:] = s.x
    xd[:] = s.xd


def device_command(p, tau, meas):
    p.device.command(tau)


def device_advance(p, t):
    p.device.advance(p.dt)


register_plant(DevicePlant, device_sense, device_command, device_advance)
