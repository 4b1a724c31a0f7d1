"""The MuJoCo slave's former home: its names, from :mod:`teledelay.plants.mujoco`.

The MuJoCo back-end is one module, :mod:`teledelay.plants.mujoco` (the model writers,
the device and the compiled plant, for the two-link slave and any URDF slave); this
module keeps the names scripts imported from here.
"""

from ..plants.mujoco import (IMPEDANCE, INTEGRATOR, INTEGRATORS, MJ_MINVAL, ROD_AXIAL_INERTIA,
                             TIP_RADIUS, MujocoArm, MujocoSlave, MujocoSlaveArm, MujocoURDFArm,
                             chain_mjcf, check_slave_arm, check_urdf_slave, mujoco_device,
                             rendered_wall, require_mujoco, slave_mjcf, to_absolute,
                             to_relative, unit_normal, wall_geom, wall_solref)

__all__ = ["MujocoArm", "MujocoSlave", "MujocoSlaveArm", "MujocoURDFArm", "slave_mjcf",
           "chain_mjcf", "wall_geom", "wall_solref", "rendered_wall", "unit_normal",
           "mujoco_device", "IMPEDANCE", "TIP_RADIUS", "INTEGRATOR", "INTEGRATORS",
           "MJ_MINVAL", "require_mujoco", "check_slave_arm", "check_urdf_slave",
           "ROD_AXIAL_INERTIA", "to_absolute", "to_relative"]
