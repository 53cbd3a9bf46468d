"""Abstract camera: one interface for RGB-D and planar cameras.

A backend implements ``_open``, ``_close``, ``info``, ``_read`` and optionally
``_latest`` (default: non-blocking read of whatever is ready) and ``find``.
All frames follow ``drivers.types.Frame``: RGB uint8 (or mono), depth float32
metres with NaN for invalid pixels, intrinsics of the colour stream.
"""

from __future__ import annotations

import abc

from drivers.device import Device
from drivers.errors import FrameTimeout
from drivers.types import Frame, Intrinsics


class Camera(Device):
    """A colour (optionally depth) camera."""

    #: True when frames carry aligned metric depth.
    has_depth: bool = False

    def read(self, timeout: float = 1.0) -> Frame:
        """Block until the next new frame (at most ``timeout`` seconds).

        Raises:
            FrameTimeout: nothing arrived in time.
            DeviceDisconnected: the device went away.
        """
        self._require_open()
        if timeout <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        return self._read(timeout)

    def latest(self) -> Frame | None:
        """The newest frame not yet returned, or ``None``; never blocks."""
        self._require_open()
        return self._latest()

    @property
    @abc.abstractmethod
    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the colour stream (valid once open)."""

    @abc.abstractmethod
    def _read(self, timeout: float) -> Frame: ...

    def _latest(self) -> Frame | None:
        try:
            return self._read(1e-3)
        except FrameTimeout:
            return None
