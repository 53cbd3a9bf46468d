"""``MujocoAGV`` (backend ``mujoco``): the simulated differential-drive AGV.

``command(v, omega)`` sets the target; the world ramps to it within
``sim.agv.accel_max`` / ``alpha_max`` and drives the chassis along its
heading. Odometry is the exact pose relative to the start pose (no drift
model), ``t`` on the world clock. ``v_max`` / ``omega_max`` come from
``sim.agv``. Truth (pose in the base frame): ``world.truth.agv_pose()``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.agv import AGV
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceNotOpen
from drivers.types import AGVOdometry, AGVStatus, DeviceInfo

if TYPE_CHECKING:
    from drivers.mujoco.world import SimWorld


class MujocoAGVParams(BackendParams):
    """The ``mujoco`` AGV has no keys of its own: geometry and limits are in ``sim.agv``."""


class MujocoAGV(AGV):
    """The AGV of the simulated world (see module doc)."""

    backend_name = "mujoco"
    Params = MujocoAGVParams

    def __init__(self, params: MujocoAGVParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._world: SimWorld | None = None

    def _open(self) -> None:
        from drivers.mujoco.world import shared_world

        world = shared_world(self.context)
        world.attach(self)
        self.v_max = world.params.agv.v_max
        self.omega_max = world.params.agv.omega_max
        self._world = world

    def _close(self) -> None:
        world, self._world = self._world, None
        if world is not None:
            world.agv_command(0.0, 0.0)
            world.detach(self)

    def info(self) -> DeviceInfo:
        self._require_open()
        return DeviceInfo(
            backend=self.backend_name, model="differential-drive AGV (MuJoCo)", serial="sim-agv"
        )

    @classmethod
    def find(cls) -> list[DeviceInfo]:
        return [
            DeviceInfo(backend=cls.backend_name, model="differential-drive AGV (MuJoCo)", serial="sim-agv")
        ]

    @property
    def world(self) -> SimWorld | None:
        """The shared ``SimWorld`` (valid once open)."""
        return self._world

    def _sim(self) -> SimWorld:
        """The shared ``SimWorld``; raises ``DeviceNotOpen`` before ``open()`` / after ``close()``."""
        if self._world is None:
            raise DeviceNotOpen("MujocoAGV is not open; call open() or use 'with'")
        return self._world

    def _command(self, v: float, omega: float) -> None:
        self._sim().agv_command(v, omega)

    def _odometry(self) -> AGVOdometry:
        world = self._sim()
        x, y, th, v, w = world.agv_odometry()
        return AGVOdometry(x=x, y=y, theta=th, v=v, omega=w, t=world.now())

    def _status(self) -> AGVStatus:
        return AGVStatus(battery_v=None, battery_frac=None, faults=(), link_ok=True, last_rx_age=0.0)
