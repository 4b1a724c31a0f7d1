"""The MuJoCo slave's former home: its names, from :mod:`teledelay.plants.mujoco`.

The MuJoCo back-end is one module, :mod:`teledelay.plants.mujoco` (the model writers,
the device and the compiled plant, for the two-link slave and any URDF slave); this
module keeps the names scripts imported from here.
"""

from ..plants.mujoco import (IMPEDANCE, INTEGRATOR, INTEGRATORS, ROD_AXIAL_INERTIA, TIP_RADIUS,
                             MujocoArm, MujocoSlave, check_slave_arm, require_mujoco, slave_mjcf,
                             wall_solref)

__all__ = ["MujocoArm", "MujocoSlave", "slave_mjcf", "wall_solref", "IMPEDANCE", "TIP_RADIUS",
           "INTEGRATOR", "INTEGRATORS", "require_mujoco", "check_slave_arm", "ROD_AXIAL_INERTIA"]
