"""Intel RealSense SR300 RGB-D camera (librealsense 2.54 through ``pyrealsense2``).

librealsense 2.55 removed the SR300, so this backend needs
``pyrealsense2==2.54.2.5684`` (and the system library ``libusb-1.0-0``). It is
imported lazily in ``open()``/``find()``, never at module import.

Frames (``drivers.types.Frame``):

* ``color``: ``H x W x 3`` uint8 RGB (RGB8 stream).
* ``depth``: float32 metres (raw Z16 x the device's depth scale, 1/8 mm on an
  SR300), aligned to the colour stream with ``rs.align``; 0 (no return) and
  values outside ``[depth_min_m, depth_max_m]`` are NaN.
* ``intrinsics``: of the colour stream (the depth is registered to it). With
  ``align_to_color=False`` the colour is instead re-projected into the depth
  camera and the intrinsics are the depth stream's.
* ``index``: the device frame counter (made monotonic across playback loops),
  ``t_device``: the frame timestamp in seconds, ``t_host``: ``time.monotonic()``.

Hardware-free use: ``playback_file`` replays a ``.bag`` recorded by
``rs-record``/RealSense Viewer or written by :mod:`drivers.realsense_synth`.
Playback is not paced to the recording by default (``playback_real_time``),
so no frame is dropped; at the end of the file ``read()`` raises
:class:`EndOfStream` (a ``FrameTimeout``).

Supported modes (checked before anything opens; the live device has the last
word at ``open()``): depth Z16 640x480 at 30 or 60 fps (librealsense
``doc/camera_specs.md``: SR300 depth 30/60 fps, range 0.2-1.5 m); colour RGB8
at the UVC modes of the SR300 colour imager (up to 1080p30 and 720p60, product
brief): see ``SR300_COLOR_MODES``. Depth and colour run at the same ``fps``.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from drivers import errors
from drivers._lazy import require
from drivers.camera import DeviceReportedCamera
from drivers.device import BackendParams
from drivers.device_select import select_device
from drivers.types import DeviceInfo, DistortionModel, Frame, Intrinsics
from drivers.vendor_conflicts import pylon_libusb_loaded

log = logging.getLogger(__name__)

PIP_REQUIREMENT = "pyrealsense2==2.54.2.5684"

#: Product names (substring of ``camera_info.name``) handled by librealsense's SR300 class.
SR300_MODELS = ("SR300", "SR305")

#: (width, height) -> frame rates of the SR300 depth stream (Z16).
SR300_DEPTH_MODES: dict[tuple[int, int], tuple[int, ...]] = {(640, 480): (30, 60)}

#: (width, height) -> frame rates of the SR300 colour stream (RGB8, from YUY2).
SR300_COLOR_MODES: dict[tuple[int, int], tuple[int, ...]] = {
    (1920, 1080): (30,),
    (1280, 720): (30, 60),
    (960, 540): (30, 60),
    (848, 480): (30, 60),
    (640, 480): (30, 60),
    (640, 360): (30, 60),
    (424, 240): (30, 60),
    (320, 240): (30, 60),
    (320, 180): (30, 60),
}

#: librealsense distortion name -> our DistortionModel (rs "brown_conrady" is OpenCV's model).
_FROM_RS_MODEL: dict[str, DistortionModel] = {
    "none": "none",
    "brown_conrady": "brown_conrady",
    "inverse_brown_conrady": "inverse_brown_conrady",
}
_TO_RS_MODEL: dict[DistortionModel, str] = {
    "none": "none",
    "brown_conrady": "brown_conrady",
    "plumb_bob": "brown_conrady",
    "inverse_brown_conrady": "inverse_brown_conrady",
}


#: Wait slice while replaying a file (s): bounds how late the end of the file is noticed.
_PLAYBACK_POLL_S = 0.05
#: Once a playback file has been read to its end, its last framesets can still be in
#: librealsense's syncer and alignment threads; the file counts as drained only after this
#: long without a frameset (s). On a loaded machine 50 ms lost the last frames.
_PLAYBACK_DRAIN_S = 1.0


class EndOfStream(errors.FrameTimeout):
    """A playback file has no more frames (``playback_repeat=False``)."""


def load_pyrealsense2() -> ModuleType:
    """Import ``pyrealsense2`` or raise ``errors.BackendUnavailable`` saying what to install."""
    if "pyrealsense2" not in sys.modules and pylon_libusb_loaded():
        raise errors.BackendUnavailable(
            "backend 'sr300': pyrealsense2 cannot be imported after pylon has enumerated cameras in this "
            "process (pylon's bundled libusb makes librealsense crash on load). Open/find the sr300 "
            "camera before the basler one, or use drivers.basler, which imports pyrealsense2 first."
        )
    return require(
        "pyrealsense2",
        pip=PIP_REQUIREMENT,
        backend="sr300",
        system_hint="install the Debian package libusb-1.0-0",
    )


# -- conversions (pure, shared with drivers.realsense_synth) -----------------------------------
def intrinsics_from_rs(ri: Any) -> Intrinsics:
    """``rs.intrinsics`` -> ``Intrinsics`` (pixels; float32 values widened exactly)."""
    name = ri.model.name
    coeffs = tuple(float(c) for c in ri.coeffs)
    if name not in _FROM_RS_MODEL:
        if any(coeffs):
            raise errors.DriverError(
                f"sr300: distortion model '{name}' is not supported by drivers.Intrinsics "
                f"(supported: {sorted(_FROM_RS_MODEL)})"
            )
        name = "none"
    return Intrinsics(
        fx=float(ri.fx),
        fy=float(ri.fy),
        cx=float(ri.ppx),
        cy=float(ri.ppy),
        width=int(ri.width),
        height=int(ri.height),
        model=_FROM_RS_MODEL[name],
        coeffs=coeffs,
    )


def intrinsics_to_rs(rs: ModuleType, intr: Intrinsics) -> Any:
    """``Intrinsics`` -> ``rs.intrinsics`` (at most 5 coefficients, OpenCV order)."""
    if len(intr.coeffs) > 5 and any(intr.coeffs[5:]):
        raise ValueError(f"librealsense stores 5 distortion coefficients, got {len(intr.coeffs)}")
    ri = rs.intrinsics()
    ri.width, ri.height = int(intr.width), int(intr.height)
    ri.fx, ri.fy, ri.ppx, ri.ppy = float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    ri.model = getattr(rs.distortion, _TO_RS_MODEL[intr.model])
    ri.coeffs = [float(c) for c in (tuple(intr.coeffs) + (0.0,) * 5)[:5]]
    return ri


def depth_to_metres(raw: np.ndarray, scale_m: float, min_m: float, max_m: float) -> np.ndarray:
    """Z16 units -> float32 metres; 0 and values outside ``[min_m, max_m]`` become NaN.

    The range test is done in depth units with a 1/1000-unit tolerance, so a
    float32 depth scale (0.000125 is stored as 0.00012500000594) does not turn
    a depth of exactly ``max_m`` into NaN.
    """
    lo, hi = min_m / scale_m - 1e-3, max_m / scale_m + 1e-3
    depth = raw.astype(np.float32) * np.float32(scale_m)
    depth[(raw == 0) | (raw < lo) | (raw > hi)] = np.nan
    return depth


def _stop_pipeline(pipe: Any, playback: Any = None) -> None:
    """Stop a pipeline; a non-real-time playback is switched to real time first.

    librealsense can deadlock (and spin its reader threads at 100 % CPU) in
    ``pipeline.stop()`` while a non-real-time playback blocks on a full queue
    (reported several times against librealsense). Switching the playback back to
    real-time pacing before ``stop()`` lets the reader drain (``pause()`` itself
    can time out after 10 s in non-real-time mode, librealsense #12518).
    """
    if playback is not None:
        try:
            playback.set_real_time(True)
            while pipe.poll_for_frames():  # release what the reader already queued
                pass
        except RuntimeError as exc:
            log.debug("sr300: playback real-time before stop: %s", exc)
    try:
        pipe.stop()
    except RuntimeError as exc:  # already stopped / device gone: nothing left to release
        log.debug("sr300: pipeline stop: %s", exc)


def is_sr300(model: str) -> bool:
    """True for product names librealsense 2.54 drives with its SR300 class."""
    return any(m in model for m in SR300_MODELS)


def _device_info(rs: ModuleType, dev: Any, **extra: str) -> DeviceInfo:
    def get(key: Any) -> str:
        return str(dev.get_info(key)) if dev.supports(key) else ""

    for key in ("product_id", "product_line", "usb_type_descriptor"):
        value = get(getattr(rs.camera_info, key))
        if value:
            extra[key] = value
    return DeviceInfo(
        backend="sr300",
        model=get(rs.camera_info.name),
        serial=get(rs.camera_info.serial_number),
        firmware=get(rs.camera_info.firmware_version),
        extra=extra,
    )


class _MonotonicIndex:
    """Device frame numbers made strictly increasing (playback loops and resets restart them)."""

    def __init__(self) -> None:
        self._offset = 0
        self._last = -1

    def __call__(self, number: int) -> int:
        index = number + self._offset
        if index <= self._last:
            self._offset += self._last - index + 1
            index = self._last + 1
        self._last = index
        return index


class SR300Camera(DeviceReportedCamera):
    """Intel RealSense SR300: aligned colour + metric depth, factory intrinsics.

    Call ``read()``/``latest()`` from one thread (librealsense buffers in its own).
    """

    backend_name: ClassVar[str] = "sr300"
    has_depth = True
    hardware: ClassVar[bool] = True

    class Params(BackendParams):
        """Config keys of the ``sr300`` camera backend (SI units)."""

        serial: str | None = Field(None, description="serial number; None = the first attached SR300")
        width: int = Field(640, gt=0, description="colour stream width (pixels); also the Frame size")
        height: int = Field(480, gt=0, description="colour stream height (pixels)")
        fps: int = Field(30, gt=0, description="frame rate of both streams (frames/s)")
        depth_width: int = Field(640, gt=0, description="depth stream width (pixels)")
        depth_height: int = Field(480, gt=0, description="depth stream height (pixels)")
        depth_min_m: float = Field(0.2, ge=0.0, description="nearer depth is invalid (NaN), metres")
        depth_max_m: float = Field(1.5, gt=0.0, description="farther depth is invalid (NaN), metres")
        align_to_color: bool = Field(
            True, description="register depth to colour (True) or colour to depth (False)"
        )
        playback_file: Path | None = Field(None, description="replay this .bag instead of a live device")
        playback_real_time: bool = Field(
            False, description="pace playback to the recording (may drop frames); False = every frame"
        )
        playback_repeat: bool = Field(False, description="loop the playback file forever")
        frames_queue_size: int | None = Field(
            None, ge=1, le=32, description="librealsense frame pool per sensor (frames); None = default"
        )
        laser_power: float | None = Field(
            None, ge=0.0, description="projector power in SR300 units (0 = off .. 16); None = leave"
        )
        allow_other_models: bool = Field(
            False, description="accept a non-SR300 RealSense (librealsense 2.54 is pinned for the SR300)"
        )

        @model_validator(mode="after")
        def _check(self) -> SR300Camera.Params:
            if self.depth_min_m >= self.depth_max_m:
                raise ValueError(
                    f"depth_min_m ({self.depth_min_m} m) must be < depth_max_m ({self.depth_max_m} m)"
                )
            if self.playback_file is None and not self.allow_other_models:
                _check_mode("colour", SR300_COLOR_MODES, self.width, self.height, self.fps)
                _check_mode("depth", SR300_DEPTH_MODES, self.depth_width, self.depth_height, self.fps)
            return self

    params: Params

    def __init__(self, params: BackendParams | None = None, context: Any = None) -> None:
        super().__init__(params, context)
        self._rs: ModuleType | None = None
        self._pipe: Any = None
        self._align: Any = None
        self._playback: Any = None
        self._played = 0  # framesets delivered since the playback (re)started
        self._empty_replays_left = 0  # an empty non-repeating pass may be played once more
        self._device: Any = None
        self._ctx: Any = None
        self._removed = threading.Event()
        self._info: DeviceInfo | None = None
        self._intrinsics: Intrinsics | None = None
        self._depth_scale = 0.0
        self._index = _MonotonicIndex()
        self._last_key: tuple[int, float] | None = None
        self._cfg: Any = None

    # -- discovery ---------------------------------------------------------------------------
    @classmethod
    def find(cls) -> list[DeviceInfo]:
        """Every attached RealSense device ([] when none); open() accepts only SR300s."""
        rs = load_pyrealsense2()
        return [_device_info(rs, d) for d in rs.context().query_devices()]

    # -- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        rs = self._rs = load_pyrealsense2()
        p = self.params
        self._removed.clear()
        self._played, self._empty_replays_left = 0, 1
        self._index = _MonotonicIndex()
        self._last_key = None
        self._ctx = rs.context()
        cfg = rs.config()
        if p.playback_file is not None:
            path = Path(p.playback_file)
            if not path.is_file():
                raise errors.DeviceNotFound(f"sr300: playback file '{path}' does not exist")
            # Looping is done here (restart at the end) rather than by librealsense's
            # repeat_playback, whose syncer drops framesets at every wrap.
            cfg.enable_device_from_file(str(path), repeat_playback=False)
            # index -1, size 0x0, fps 0 = "whatever the file holds" (the 2-arg overload
            # (stream, format) is taken as (stream, index) by pybind11).
            cfg.enable_stream(rs.stream.depth, -1, 0, 0, rs.format.z16, 0)
            cfg.enable_stream(rs.stream.color, -1, 0, 0, rs.format.rgb8, 0)
        else:
            serial = self._select_live(rs).serial
            cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.depth, p.depth_width, p.depth_height, rs.format.z16, p.fps)
            cfg.enable_stream(rs.stream.color, p.width, p.height, rs.format.rgb8, p.fps)
        pipe = rs.pipeline(self._ctx)
        try:
            profile = self._start(rs, pipe, cfg)
        except RuntimeError as exc:
            raise errors.DriverError(self._start_error(exc)) from exc
        try:
            self._configure(rs, p, profile)
        except BaseException:
            _stop_pipeline(pipe, profile.get_device().as_playback() if p.playback_file else None)
            raise
        self._pipe, self._cfg = pipe, cfg

    def _start(self, rs: ModuleType, pipe: Any, cfg: Any) -> Any:
        """``pipe.start(cfg)``; a playback device gets its pacing *before* it starts.

        Setting ``set_real_time(False)`` only after ``start`` (as librealsense's
        examples do) loses or mismatches the first 1-3 framesets in ~20% of runs;
        the pipeline reuses the context's playback device that ``cfg.resolve``
        returns, so it can be configured first (30/30 complete here).
        """
        p = self.params
        if p.playback_file is not None:
            resolved = cfg.resolve(rs.pipeline_wrapper(pipe))
            dev = resolved.get_device()
            # Everything that can reject a file is checked before the pipeline starts:
            # stopping a non-real-time playback right after start can deadlock inside
            # librealsense while holding the GIL (seen here: a non-SR300 file, a size mismatch).
            info = _device_info(rs, dev)
            if not p.allow_other_models and not is_sr300(info.model):
                raise errors.DeviceNotFound(_not_sr300_message(info.model, info.serial, p.playback_file))
            self._check_file_modes(
                p,
                resolved.get_stream(rs.stream.color).as_video_stream_profile(),
                resolved.get_stream(rs.stream.depth).as_video_stream_profile(),
            )
            pre = dev.as_playback()
            pre.set_real_time(p.playback_real_time)
        profile = pipe.start(cfg)
        if p.playback_file is not None:
            profile.get_device().as_playback().set_real_time(p.playback_real_time)
        return profile

    def _select_live(self, rs: ModuleType) -> DeviceInfo:
        p = self.params
        found = [_device_info(rs, d) for d in self._ctx.query_devices()]
        accept = None if p.allow_other_models else (lambda d: is_sr300(d.model))
        if p.serial is None and accept is not None and found and not any(accept(d) for d in found):
            raise errors.DeviceNotFound(_not_sr300_message(found[0].model, found[0].serial))
        dev = select_device(found, backend="sr300", serial=p.serial, accept=accept, what="RealSense SR300")
        if not p.allow_other_models and not is_sr300(dev.model):
            raise errors.DeviceNotFound(_not_sr300_message(dev.model, dev.serial))
        return dev

    def _configure(self, rs: ModuleType, p: SR300Camera.Params, profile: Any) -> None:
        device = profile.get_device()
        self._device = device
        if p.playback_file is not None:
            self._playback = device.as_playback()
            # model and modes were checked before start (_start)
            self._info = _device_info(rs, device, playback_file=str(Path(p.playback_file).resolve()))
        else:
            self._playback = None
            self._info = _device_info(rs, device)
            self._ctx.set_devices_changed_callback(self._on_devices_changed)
            self._set_live_options(rs, p, device)
        self._depth_scale = float(device.first_depth_sensor().get_depth_scale())
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        depth = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        target = color if p.align_to_color else depth
        self._intrinsics = intrinsics_from_rs(target.get_intrinsics())
        self._align = rs.align(rs.stream.color if p.align_to_color else rs.stream.depth)

    def _check_file_modes(self, p: SR300Camera.Params, color: Any, depth: Any) -> None:
        """Explicitly configured sizes/fps must match what the playback file holds."""
        have = {
            "width": color.width(),
            "height": color.height(),
            "fps": color.fps(),
            "depth_width": depth.width(),
            "depth_height": depth.height(),
        }
        bad = [
            f"{k}={getattr(p, k)} (file has {v})"
            for k, v in have.items()
            if k in p.model_fields_set and getattr(p, k) != v
        ]
        if bad:
            raise errors.DriverError(
                f"sr300: playback file '{p.playback_file}' does not match the config: {', '.join(bad)}"
            )

    def _set_live_options(self, rs: ModuleType, p: SR300Camera.Params, device: Any) -> None:
        for sensor in device.query_sensors():
            if p.frames_queue_size is not None and sensor.supports(rs.option.frames_queue_size):
                sensor.set_option(rs.option.frames_queue_size, float(p.frames_queue_size))
        if p.laser_power is not None:
            sensor = device.first_depth_sensor()
            if not sensor.supports(rs.option.laser_power):
                raise errors.DriverError(
                    f"sr300: {self._info.model if self._info else 'device'} has no laser_power option"
                )
            rng = sensor.get_option_range(rs.option.laser_power)
            if not rng.min <= p.laser_power <= rng.max:
                raise errors.DriverError(f"sr300: laser_power {p.laser_power} outside [{rng.min}, {rng.max}]")
            sensor.set_option(rs.option.laser_power, float(p.laser_power))

    def _start_error(self, exc: Exception) -> str:
        p = self.params
        if p.playback_file is not None:
            return f"sr300: cannot play '{p.playback_file}' (needs Z16 depth + RGB8 colour): {exc}"
        return (
            f"sr300: cannot start depth {p.depth_width}x{p.depth_height} Z16 + colour "
            f"{p.width}x{p.height} RGB8 at {p.fps} fps: {exc}"
        )

    def _on_devices_changed(self, event: Any) -> None:
        try:
            if self._device is not None and event.was_removed(self._device):
                self._removed.set()
        except RuntimeError:  # the device handle itself is gone
            self._removed.set()

    def _close(self) -> None:
        pipe, self._pipe, self._cfg = self._pipe, None, None
        playback = self._playback
        self._align = self._playback = self._device = None
        try:
            if pipe is not None:
                _stop_pipeline(pipe, playback)
        finally:
            self._ctx = None

    # -- information ---------------------------------------------------------------------------
    @property
    def depth_scale(self) -> float:
        """Metres per Z16 unit reported by the device (valid once open)."""
        self._require_open()
        return self._depth_scale

    # -- frames --------------------------------------------------------------------------------
    def _read(self, timeout: float) -> Frame:
        deadline = time.monotonic() + timeout
        while True:
            self._check_alive()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._raise_no_frame(timeout)
            fs = self._wait(remaining)
            if fs is None:
                if self._restart_if_looping():
                    continue
                self._raise_no_frame(timeout)
            frame = self._to_frame(fs)
            if frame is not None:
                self._played += 1
                return frame

    def _latest(self) -> Frame | None:
        self._check_alive()
        newest = None
        while True:
            try:
                fs = self._pipe.poll_for_frames()
            except RuntimeError as exc:
                raise errors.DeviceDisconnected(f"sr300: {exc}") from exc
            if not fs:
                break
            if fs.size() >= 2:
                newest = fs
        if newest is None:
            self._restart_if_looping()
            return None
        return self._to_frame(newest)

    def _restart_if_looping(self) -> bool:
        """At the end of a playback file with ``playback_repeat``: start it over.

        Without it, a pass that delivered no frameset at all is played once more: on a loaded
        machine librealsense occasionally drops every frameset of a short non-real-time playback
        (seen about once in 12 passes of a 6-frame file at load 5).
        """
        p = self.params
        if not self._ended():
            return False
        if not p.playback_repeat:
            if self._played > 0 or self._empty_replays_left <= 0:
                return False
            self._empty_replays_left -= 1
            log.warning("sr300: playback of '%s' gave no frames; playing it once more", p.playback_file)
        self._played = 0
        self._pipe.stop()
        self._device = self._start(self._pyrealsense2(), self._pipe, self._cfg).get_device()
        self._playback = self._device.as_playback()
        return True

    def _wait(self, remaining: float) -> Any:
        """Next frameset, or None after ``remaining`` seconds (or at the end of a playback file).

        Playback is waited for in short slices so the end of the file is noticed
        promptly instead of after the caller's whole timeout: once the file has been read
        to its end, ``_PLAYBACK_DRAIN_S`` without a frameset means drained.
        """
        deadline = time.monotonic() + remaining
        drained_at: float | None = None  # when the file counts as drained, once it has ended
        try:
            while True:
                if drained_at is None and self._ended():
                    drained_at = time.monotonic() + _PLAYBACK_DRAIN_S
                if drained_at is not None:
                    fs = self._pipe.poll_for_frames()
                    if fs:
                        return fs
                now = time.monotonic()
                left = deadline - now
                if left <= 0 or (drained_at is not None and now >= drained_at):
                    return None  # the caller's timeout, or ended and nothing more came: drained
                step = min(left, _PLAYBACK_POLL_S) if self._playback is not None else left
                ok, fs = self._pipe.try_wait_for_frames(max(1, int(step * 1000)))
                if ok:
                    return fs
        except RuntimeError as exc:
            raise errors.DeviceDisconnected(f"sr300: librealsense stopped delivering frames: {exc}") from exc

    def _pyrealsense2(self) -> ModuleType:
        """The ``pyrealsense2`` module imported by ``open()``."""
        if self._rs is None:
            raise errors.DeviceNotOpen("sr300: camera is not open; call open() or use 'with'")
        return self._rs

    def _ended(self) -> bool:
        if self._playback is None:
            return False
        return bool(self._playback.current_status() == self._pyrealsense2().playback_status.stopped)

    def _check_alive(self) -> None:
        if self._removed.is_set():
            raise errors.DeviceDisconnected(
                f"sr300: camera serial {self._info.serial if self._info else '?'} was removed"
            )

    def _raise_no_frame(self, timeout: float) -> None:
        self._check_alive()
        if self._ended():
            raise EndOfStream(f"sr300: end of playback file '{self.params.playback_file}'")
        raise errors.FrameTimeout(f"sr300: no frameset within {timeout:.3f} s")

    def _to_frame(self, fs: Any) -> Frame | None:
        """Aligned Frame from a frameset, or None for an incomplete one (first/after a jump)."""
        if fs.size() < 2:
            return None
        t_host = time.monotonic()
        p = self.params
        aligned = self._align.process(fs)
        depth_f = aligned.get_depth_frame()
        color_f = aligned.get_color_frame()
        if not depth_f or not color_f:
            return None
        ref = color_f if p.align_to_color else depth_f
        key = (int(ref.get_frame_number()), float(ref.get_timestamp()))
        if key == self._last_key:  # playback loops re-deliver the last frameset once
            return None
        self._last_key = key
        raw = np.asanyarray(depth_f.get_data())
        color = np.array(np.asanyarray(color_f.get_data()), dtype=np.uint8, copy=True)
        intr = self._intrinsics
        assert intr is not None
        if color.shape[:2] != (intr.height, intr.width) or raw.shape != color.shape[:2]:
            log.warning("sr300: dropping frameset with unexpected size %s / %s", color.shape, raw.shape)
            return None
        return Frame(
            color=color,
            depth=depth_to_metres(raw, self._depth_scale, p.depth_min_m, p.depth_max_m),
            intrinsics=intr,
            index=self._index(key[0]),
            t_host=t_host,
            t_device=key[1] / 1000.0,
        )


def _check_mode(what: str, modes: dict[tuple[int, int], tuple[int, ...]], w: int, h: int, fps: int) -> None:
    if (w, h) not in modes:
        listed = ", ".join(f"{a}x{b}" for a, b in modes)
        raise ValueError(f"SR300 {what} stream has no {w}x{h} mode; supported: {listed}")
    if fps not in modes[(w, h)]:
        raise ValueError(f"SR300 {what} {w}x{h} runs at {modes[(w, h)]} fps, not {fps}")


def _not_sr300_message(model: str, serial: str, source: str | Path | None = None) -> str:
    where = f"playback file '{source}' was recorded from" if source else "the attached device is"
    return (
        f"sr300: librealsense 2.54 is pinned for the SR300, but {where} '{model}' (serial {serial}). "
        "Use its own backend/librealsense version, or set allow_other_models: true to try anyway."
    )


__all__ = [
    "SR300_COLOR_MODES",
    "SR300_DEPTH_MODES",
    "EndOfStream",
    "SR300Camera",
    "depth_to_metres",
    "intrinsics_from_rs",
    "intrinsics_to_rs",
    "is_sr300",
]
