"""``MujocoAGV`` (backend ``mujoco``): the simulated differential-drive AGV; ``PathDrive``: its path.

``command(v, omega)`` sets the target; the world ramps to it within
``sim.agv.accel_max`` / ``alpha_max`` and drives the chassis along its
heading. Odometry is the exact pose relative to the start pose (the odometry
frame, ``T_base_odom = sim.agv.start``; no drift model), ``t`` on the world
clock. ``v_max`` / ``omega_max`` come from ``sim.agv``. Truth (pose in the
base frame): ``world.truth.agv_pose()``.

:class:`PathDrive` runs ``drivers.mujoco.agv_path.PathFollower`` on an open AGV
through its public interface only (``odometry()`` in, ``command()`` out), so
the moving target follows ``sim.agv.path``.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from drivers.agv import AGV, AGVLinkStatus
from drivers.device import BackendParams, FixedIdentity
from drivers.mujoco.agv_path import FollowerCommand, PathFollower
from drivers.mujoco.backend import SimWorldDevice
from drivers.types import AGVOdometry

if TYPE_CHECKING:
    from drivers.mujoco.params import AGVParams
    from drivers.mujoco.world import SimWorld

_log = logging.getLogger(__name__)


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


class PathDrive:
    """Drives ``agv`` along ``params.path`` (``sim.agv``) from the moment it is made.

    Call :meth:`update` at least every ``params.path.period`` s (the lockstep
    driver calls it every 1 ms control period): it reads the odometry, and
    once per period sends the follower's ``(v, omega)``, held until the next.
    Times are the odometry's (the AGV's clock, s).

    Args:
        agv: an open AGV whose odometry frame is ``params.start`` in the base frame.
        params: ``sim.agv`` (path, start, chassis, limits, keep-out).
        speed: cruise speed (m/s); default ``params.path.speed``.
    """

    def __init__(self, agv: AGV, params: AGVParams, speed: float | None = None) -> None:
        self.agv = agv
        self.follower = PathFollower(params, speed)
        self.period = params.path.period
        self.t0: float | None = None
        self._t_next = -1.0
        self.last: FollowerCommand | None = None

    @property
    def stop_reason(self) -> str | None:
        """Why the AGV was stopped short of the keep-out disc, else None."""
        return self.follower.stop_reason

    def update(self) -> FollowerCommand | None:
        """Send the next command if a period has passed (returns it), else None."""
        odo = self.agv.odometry()
        if self.t0 is None:
            self.t0 = self._t_next = odo.t
        if odo.t < self._t_next - 1e-9:
            return None
        self._t_next += self.period * max(1, int((odo.t - self._t_next + 1e-9) // self.period) + 1)
        was_stopped = self.follower.stop_reason is not None
        cmd = self.follower.command(odo.t - self.t0, (odo.x, odo.y, odo.theta), odo.v, self.period, odo.omega)
        if cmd.stopped and not was_stopped:
            _log.warning("%s", self.follower.stop_reason)
        self.agv.command(cmd.v, cmd.omega)
        self.last = cmd
        return cmd
