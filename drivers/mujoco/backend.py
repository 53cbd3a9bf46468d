"""``SimWorldDevice``: the lifecycle the MuJoCo backends share (attach to the run's one ``SimWorld``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.device import Device
from drivers.errors import DeviceNotOpen

if TYPE_CHECKING:
    from drivers.mujoco.world import SimWorld


class SimWorldDevice(Device):
    """Base of the MuJoCo backends: a device of the ``SimWorld`` shared through the ``BackendContext``.

    ``open()`` attaches to ``drivers.mujoco.world.shared_world(context)`` (the
    first backend to open builds it, the last one to close stops its threads),
    then calls :meth:`_on_attach`; if that raises, the world is detached again.
    ``close()`` calls :meth:`_on_detach` (the device is still attached and may use
    its world, e.g. to finish a stop), then detaches.
    """

    _world: SimWorld | None = None

    @property
    def world(self) -> SimWorld | None:
        """The shared ``SimWorld`` (valid once open)."""
        return self._world

    def _sim(self) -> SimWorld:
        """The shared ``SimWorld``; raises ``DeviceNotOpen`` before ``open()`` / after ``close()``."""
        if self._world is None:
            raise DeviceNotOpen(f"{type(self).__name__} is not open; call open() or use 'with'")
        return self._world

    def _open(self) -> None:
        from drivers.mujoco.world import shared_world

        world = shared_world(self.context)
        world.attach(self)
        try:
            self._on_attach(world)
        except BaseException:
            world.detach(self)
            raise
        self._world = world

    def _close(self) -> None:
        world = self._world
        if world is None:
            return
        try:
            self._on_detach(world)  # still attached: the device may use its world until it returns
        finally:
            self._world = None
            world.detach(self)

    def _on_attach(self, world: SimWorld) -> None:
        """Set up on ``world`` just attached to (before the device counts as open); default: nothing."""

    def _on_detach(self, world: SimWorld) -> None:
        """Leave ``world`` safe (stop motion, close streams) before detaching; default: nothing."""
