"""Other physics engines for the slave arm and its environment.

``[slave] engine = "mujoco"`` simulates the slave arm and the wall with MuJoCo
(``pip install 'teledelay[mujoco]'``): the model, and the arm as a
:class:`~teledelay.devices.Device`, are :mod:`teledelay.engines.mujoco_slave`
(:class:`~teledelay.engines.mujoco_slave.MujocoArm`); the compiled plant the simulator
runs on the same MuJoCo model and data is :mod:`teledelay.plants.mujoco`. The master
side keeps the package's own plant.
"""
