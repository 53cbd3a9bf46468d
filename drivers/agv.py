"""Abstract target carrier: a differential-drive AGV commanded in (v, omega).

Status contract (``AGV.status()``, every backend returns an ``AGVLinkStatus``):

* ``link_ok``: the AGV can be commanded now. False while the link is down
  (``link_fault`` says why) and before a serial AGV's handshake completed.
* ``link_fault``: why ``link_ok`` is False, one of ``LINK_FAULTS`` (None when up).
  The same name is also in ``faults``.
* ``faults``: every active fault by name: the link fault, the AGV's own
  faults (``watchdog``, ``estop``, ``motor``, ``low_battery``/``battery_low``,
  ``battery_empty``, ...) and injected ones (mock). ``ADVISORY_FAULTS`` are
  informational; any other name means the AGV is not following commands.
* ``stopped_by_link_loss``: True from a link loss until the next motion
  ``command()``: the AGV was brought to rest because of the loss and stays
  there; motion never resumes by itself when the link comes back.
* ``link_losses`` / ``last_link_fault``: how many losses so far, and the
  reason of the latest one (kept after the link is back, for the run record).
* ``battery_v`` (V), ``battery_frac`` ([0, 1]; None when the AGV does not
  measure it), ``last_rx_age`` (s since the last valid message).

A motion command (``v`` or ``omega`` non-zero) while ``link_ok`` is False
raises ``DeviceDisconnected`` on backends with a link (serial, mock) and sends
nothing; ``stop()`` is always accepted.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

from drivers.device import Device
from drivers.types import AGVOdometry, AGVStatus

#: ``link_fault`` names: ``disconnected`` (the line is gone), ``link_timeout`` (no valid
#: sentence for the link timeout), ``ack_timeout`` (the AGV stopped acknowledging the host),
#: ``agv_watchdog`` (the AGV's watchdog stopped it while the host wanted motion),
#: ``no_session`` (no completed protocol handshake, e.g. the AGV rebooted),
#: ``version_mismatch`` (the AGV speaks another protocol version), ``link_lost`` (mock).
LINK_FAULTS: tuple[str, ...] = (
    "disconnected",
    "link_timeout",
    "ack_timeout",
    "agv_watchdog",
    "no_session",
    "version_mismatch",
    "link_lost",
)

#: Faults that do not stop the AGV or change its motion.
ADVISORY_FAULTS: frozenset[str] = frozenset({"battery_low", "low_battery", "rx_errors", "command_clamped"})


@dataclass(frozen=True)
class AGVLinkStatus(AGVStatus):
    """``AGVStatus`` plus the link state every AGV backend reports (see the module doc)."""

    link_fault: str | None = None
    stopped_by_link_loss: bool = False
    link_losses: int = 0
    last_link_fault: str | None = None


class AGV(Device):
    """A planar mobile base carrying the target block."""

    #: Largest |v| (m/s) and |omega| (rad/s) accepted by ``command``.
    v_max: float = 0.5
    omega_max: float = 2.0

    def command(self, v: float, omega: float) -> None:
        """Set forward speed ``v`` (m/s) and yaw rate ``omega`` (rad/s) in the AGV's body frame.

        Values beyond ``v_max`` / ``omega_max`` or non-finite raise ``ValueError``
        and nothing is sent. A motion command while the link is down raises
        ``DeviceDisconnected`` (see the module doc).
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
        """Command zero speed (always accepted while open)."""
        self._require_open()
        self._command(0.0, 0.0)

    def odometry(self) -> AGVOdometry:
        self._require_open()
        return self._odometry()

    def status(self) -> AGVLinkStatus:
        """Health and link state (fields in the module doc)."""
        self._require_open()
        return self._status()

    @abc.abstractmethod
    def _command(self, v: float, omega: float) -> None: ...

    @abc.abstractmethod
    def _odometry(self) -> AGVOdometry: ...

    @abc.abstractmethod
    def _status(self) -> AGVLinkStatus: ...
