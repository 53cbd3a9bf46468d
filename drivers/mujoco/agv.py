"""``MujocoAGV`` (backend ``mujoco``): the simulated differential-drive AGV.

``command(v, omega)`` sets the target; the world ramps to it within
``sim.agv.accel_max`` / ``alpha_max`` and drives the chassis along its
heading. Odometry is the exact pose relative to the start pose (no drift
model), ``t`` on the world clock. ``v_max`` / ``omega_max`` come from
``sim.agv``. Truth (pose in the base frame): ``world.truth.agv_pose()``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.agv import AGV, AGVLinkStatus
from drivers.device import BackendParams, FixedIdentity
from drivers.mujoco.backend import SimWorldDevice
from drivers.types import AGVOdometry

if TYPE_CHECKING:
    from drivers.mujoco.world import SimWorld


class MujocoAGVParams(BackendParams):
    """The ``mujoco`` AGV has no keys of its own: geometry and limits are in ``sim.agv``."""


class MujocoAGV(SimWorldDevice, FixedIdentity, AGV):
    """The AGV of the simulated world (see module doc)."""

    backend_name = "mujoco"
    device_model = "differential-drive AGV (MuJoCo)"
    default_serial = "sim-agv"
    Params = MujocoAGVParams

    def _on_attach(self, world: SimWorld) -> None:
        self.v_max = world.params.agv.v_max
        self.omega_max = world.params.agv.omega_max

    def _on_detach(self, world: SimWorld) -> None:
        world.agv_command(0.0, 0.0)

    def _command(self, v: float, omega: float) -> None:
        self._sim().agv_command(v, omega)

    def _odometry(self) -> AGVOdometry:
        world = self._sim()
        x, y, th, v, w = world.agv_odometry()
        return AGVOdometry(x=x, y=y, theta=th, v=v, omega=w, t=world.now())

    def _status(self) -> AGVLinkStatus:
        return AGVLinkStatus(battery_v=None, battery_frac=None, faults=(), link_ok=True, last_rx_age=0.0)
