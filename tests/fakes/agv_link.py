"""The reference AGV firmware on a real pseudo-terminal, for the ``agv-serial`` tests.

``FirmwareOnPty`` is what the ``agv_firmware`` fixture (``tests/drivers/conftest.py``)
yields: the simulator on the pty master, the slave path for ``SerialAGV``, and a
``RecordingLink`` that keeps every byte the host wrote, so a test can check
what did (and did not) go over the wire.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from drivers import agv_protocol as proto
from drivers.agv_firmware_sim import AGVFirmwareSim, ByteLink, PtyPair
from drivers.agv_serial import SerialAGV

#: Firmware watchdog of the test AGV (s): no valid host sentence for this long -> it stops.
FIRMWARE_WATCHDOG_S = 0.75


def serial_agv_params(port: str, **kw: Any) -> SerialAGV.Params:
    """``SerialAGV.Params`` for the test link: 50 ms heartbeat, 0.6 s link timeout (load may stall 0.2 s)."""
    base = {"port": port, "heartbeat_s": 0.05, "link_timeout_s": 0.6, "connect_timeout_s": 2.0}
    return SerialAGV.Params(**(base | kw))


class RecordingLink:
    """A ``ByteLink`` that passes everything through and keeps a copy of what the host sent."""

    def __init__(self, inner: ByteLink) -> None:
        self._inner = inner
        self._rx = bytearray()
        self._lock = threading.Lock()

    def read_available(self, timeout_s: float) -> bytes:
        data = self._inner.read_available(timeout_s)
        if data:
            with self._lock:
                self._rx += data
        return data

    def write(self, data: bytes) -> None:
        self._inner.write(data)

    def close(self) -> None:
        self._inner.close()

    def received(self) -> bytes:
        """Every byte the firmware has read from the host so far."""
        with self._lock:
            return bytes(self._rx)

    def host_sentences(self) -> list[proto.Message | proto.FrameError]:
        """Everything the host sent so far, decoded (malformed input as ``FrameError``)."""
        return proto.SentenceDecoder(accept=proto.HOST_TO_AGV).feed(self.received())


@dataclass
class FirmwareOnPty:
    """The firmware simulator running on a pty master; ``path`` is the slave for ``SerialAGV``."""

    sim: AGVFirmwareSim
    pty: PtyPair
    link: RecordingLink

    @property
    def path(self) -> str:
        return self.pty.path
