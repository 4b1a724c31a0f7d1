"""Other physics engines for the slave arm and its environment.

``[slave] engine = "mujoco"`` simulates the slave arm (the paper's two-link arm or any
URDF arm) and the wall with MuJoCo (``pip install 'teledelay[mujoco]'``). The back-end
is one module, :mod:`teledelay.plants.mujoco`: the model, the arm as a
:class:`~teledelay.devices.Device` (:class:`~teledelay.plants.mujoco.MujocoArm`,
:class:`~teledelay.plants.mujoco.MujocoURDFArm`) and the compiled plant the simulator
runs on the same MuJoCo model and data. :mod:`teledelay.engines.mujoco_slave` keeps its
names where scripts imported them. The master side keeps the package's own plant.
"""
