"""Abstract camera: one interface for RGB-D and planar cameras.

A backend implements ``_open``, ``_close``, ``info``, ``_read`` and optionally
``_latest`` (default: non-blocking read of whatever is ready) and ``find``.
All frames follow ``drivers.types.Frame``: RGB uint8 (or mono), depth float32
metres with NaN for invalid pixels, intrinsics of the colour stream.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

from drivers.device import BackendParams, Device
from drivers.errors import FrameTimeout
from drivers.types import DeviceInfo, Frame, Intrinsics


@dataclass(frozen=True)
class CameraCapabilities:
    """What a camera backend delivers with given parameters (known before it opens).

    Attributes:
        has_depth: frames carry aligned metric depth (an RGB-D camera).
        hardware: the backend talks to a real device (not a simulation or a mock).
        images_any_scene: it images whatever is in front of it -- a calibration board
            included (a real or emulated camera), not only a scene of its own (mock, MuJoCo).
    """

    has_depth: bool
    hardware: bool = False
    images_any_scene: bool = True


class Camera(Device):
    """A colour (optionally depth) camera.

    Capabilities are declared by each backend class (:meth:`capabilities`,
    :meth:`colour_only_params`), so callers never keep lists of backend names.
    """

    #: True when frames carry aligned metric depth (instances may refine it from their params).
    has_depth: bool = False
    #: True for backends that talk to a real device.
    hardware: ClassVar[bool] = False

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        """What this backend delivers with ``params`` (its validated ``Params``); never opens anything."""
        return CameraCapabilities(has_depth=bool(cls.has_depth), hardware=cls.hardware)

    @classmethod
    def colour_only_params(cls, params: BackendParams | None = None) -> dict[str, Any] | None:
        """Parameter overrides that make this backend a colour-only (planar) camera.

        ``{}`` when it already is one, ``None`` when it cannot be one (an RGB-D device).
        """
        return {} if not cls.capabilities(params).has_depth else None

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


class DeviceReportedCamera(Camera):
    """Base of hardware cameras whose identity and intrinsics are read from the device in ``_open``.

    The backend's ``_open`` stores ``self._info`` and ``self._intrinsics``
    (pixels, of the stream frames are delivered in); ``info()`` and
    ``intrinsics`` then serve them while the camera is open.
    """

    _info: DeviceInfo | None = None
    _intrinsics: Intrinsics | None = None

    def info(self) -> DeviceInfo:
        self._require_open()
        assert self._info is not None, f"{type(self).__name__}._open did not set _info"
        return self._info

    @property
    def intrinsics(self) -> Intrinsics:
        self._require_open()
        assert self._intrinsics is not None, f"{type(self).__name__}._open did not set _intrinsics"
        return self._intrinsics
