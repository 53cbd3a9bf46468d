"""Abstract target carrier: a differential-drive AGV commanded in (v, omega)."""

from __future__ import annotations

import abc

from drivers.device import Device
from drivers.types import AGVOdometry, AGVStatus


class AGV(Device):
    """A planar mobile base carrying the target block."""

    #: Largest |v| (m/s) and |omega| (rad/s) accepted by ``command``.
    v_max: float = 0.5
    omega_max: float = 2.0

    def command(self, v: float, omega: float) -> None:
        """Set forward speed ``v`` (m/s) and yaw rate ``omega`` (rad/s).

        Values beyond ``v_max`` / ``omega_max`` or non-finite raise ``ValueError``
        and nothing is sent.
        """
        self._require_open()
        v, omega = float(v), float(omega)
        if not (abs(v) <= self.v_max and abs(omega) <= self.omega_max):
            raise ValueError(
                f"AGV command v={v} m/s, omega={omega} rad/s outside "
                f"|v|<={self.v_max}, |omega|<={self.omega_max} (or not finite)"
            )
        self._command(v, omega)

    def stop(self) -> None:
        """Command zero speed."""
        self._require_open()
        self._command(0.0, 0.0)

    def odometry(self) -> AGVOdometry:
        self._require_open()
        return self._odometry()

    def status(self) -> AGVStatus:
        self._require_open()
        return self._status()

    @abc.abstractmethod
    def _command(self, v: float, omega: float) -> None: ...

    @abc.abstractmethod
    def _odometry(self) -> AGVOdometry: ...

    @abc.abstractmethod
    def _status(self) -> AGVStatus: ...
