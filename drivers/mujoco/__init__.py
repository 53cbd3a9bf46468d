"""MuJoCo simulation backends: one world (Panda + cameras + AGV + block) shared by three drivers.

Modules (none imports ``mujoco`` at import time except the model builders,
which only ``SimWorld`` loads):

* ``world``: ``WorldParams`` (the ``sim:`` config section) and ``SimWorld``;
* ``camera`` / ``robot`` / ``agv``: backends ``MujocoCamera`` / ``MujocoRobot`` /
  ``MujocoAGV`` (registry name ``mujoco``), built as ``Backend(params, context)``
  and sharing ``context.shared("mujoco.world", ...)`` through ``backend.SimWorldDevice``;
* ``truth``: ground truth for tests and benchmarks (``world.truth``);
* ``cameras`` (camera models, intrinsics <-> MuJoCo), ``depth_noise``,
  ``gl`` (headless GL choice), ``panda_mjcf`` (URDF -> MjSpec), ``scene``,
  ``renderer`` (GL thread), ``params``.
"""
