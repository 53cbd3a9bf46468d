"""``ReplayCamera`` (backend ``replay``): a recorded MCAP file played back through the ``Camera`` interface.

The file is one written by ``rgbd-servo record`` (layout:
``servo_app.record.format``). Frames come back as recorded: colour, depth
(float32 m; the file holds 1 mm counts, so depth is within 0.5 mm of the
original), the recorded intrinsics, ``index`` and ``t_device`` (s). A file cut
by a crash plays up to the damage, with one ``RecordingDamaged`` warning per
open; a missing file, or one that is not MCAP, is ``DeviceNotFound`` naming it.

Params:

* ``file``: the ``.mcap`` recording (required; a relative path is taken from
  the working directory, like ``run.log_dir``).
* ``loop``: start again at the end (indices and ``t_device`` keep increasing:
  lap *k* adds *k* x (last index + 1) and *k* x (duration + one frame period)).
  Without it, a read past the last frame raises :class:`EndOfRecording`.
* ``pace``: deliver frames at the recorded rate (``t_device`` differences /
  ``speed``); off: each ``read`` returns the next frame at once (offline
  perception), and ``latest`` too.
* ``host_time``: ``recorded`` keeps ``t_host`` as recorded (the recording's own
  clock); ``delivery`` stamps ``time.monotonic()`` when the frame is delivered
  (for a live loop that checks frame ages).

``mcap`` and the Foxglove schema package are imported when the camera opens;
the file is decoded by ``servo_app.record.reader``, the one reader of the
format (imported then too, so ``import drivers`` stays free of it).
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from drivers._lazy import require
from drivers.camera import Camera, CameraCapabilities
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceNotOpen, FrameTimeout
from drivers.types import DeviceInfo, Frame, Intrinsics

#: The PyPI requirements the backend imports when it opens.
MCAP_PIP = "mcap==1.6.0"
SCHEMAS_PIP = "foxglove-schemas-protobuf==0.4.0"


class EndOfRecording(DeviceDisconnected):
    """The recording has no more frames (``loop`` is off)."""


class ReplayCameraParams(BackendParams):
    """Config keys of the ``replay`` camera."""

    file: Path = Field(description="the .mcap recording to play (from rgbd-servo record)")
    loop: bool = Field(False, description="start again at the end of the file")
    pace: bool = Field(False, description="deliver at the recorded rate; false = as fast as read")
    speed: float = Field(1.0, gt=0.0, le=100.0, description="pace factor (2 = twice as fast)")
    host_time: Literal["recorded", "delivery"] = Field(
        "recorded", description="t_host as recorded, or time.monotonic() at delivery"
    )


def _first_frame_info(path: Path) -> dict[str, Any] | None:
    """The first ``/camera/frame_info`` body of ``path`` (None if it cannot be read)."""
    try:
        from servo_app.record.reader import iter_messages

        messages = iter_messages(path, warn=False)
        try:
            for m in messages:
                if m.topic == "/camera/frame_info":
                    return dict(m.body)
        finally:
            messages.close()
    except (ImportError, OSError, ValueError):  # no mcap, no file, not an MCAP file
        return None
    return None


class ReplayCamera(Camera):
    """Plays a recording (see module doc)."""

    backend_name = "replay"
    Params = ReplayCameraParams
    params: ReplayCameraParams

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        """Depth if the recording's first frame has it (RGB-D assumed when the file cannot be read yet)."""
        has_depth = True
        if isinstance(params, ReplayCameraParams) and params.file.is_file():
            info = _first_frame_info(params.file)
            has_depth = bool(info.get("has_depth", True)) if info else True
        return CameraCapabilities(has_depth=has_depth, images_any_scene=False)

    @classmethod
    def colour_only_params(cls, params: BackendParams | None = None) -> dict[str, Any] | None:
        """A recording's frames are what they are: colour-only only if recorded so."""
        return {} if not cls.capabilities(params).has_depth else None

    def __init__(self, params: ReplayCameraParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: ReplayCameraParams = self.params
        self.has_depth = self.capabilities(self._p).has_depth  # known before open (the first frame)
        self._frames: Generator[Frame, None, None] | None = None
        self._next: Frame | None = None
        self._intrinsics: Intrinsics | None = None
        self._lap = 0
        self._lap_frames = 0
        self._first_index = 0  # index and t_device (s) of the file's first frame
        self._first_t = 0.0
        self._period = 0.0  # s between the file's first two frames
        self._index_offset = 0  # added to the recorded index / t_device (s) in later laps
        self._t_offset = 0.0
        self._last_index = -1
        self._last_t = 0.0
        self._t0_device: float | None = None  # t_device of the first frame of the file
        self._t0_wall = 0.0  # time.monotonic() when the first frame was due
        self._warned = False

    # -- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        require("mcap", pip=MCAP_PIP, backend=self.backend_name)
        require("foxglove_schemas_protobuf", pip=SCHEMAS_PIP, backend=self.backend_name)
        from servo_app.record.reader import check_recording

        try:
            check_recording(self._p.file)
        except (OSError, ValueError) as exc:  # missing, unreadable, not an MCAP file
            raise DeviceNotFound(f"replay: {exc}") from exc
        self._lap = 0
        self._index_offset, self._t_offset = 0, 0.0
        self._t0_device = None
        self._warned = False
        self._start_lap()
        self._next = self._pull()
        if self._next is None:
            raise DeviceNotFound(f"replay: {self._p.file} holds no complete camera frame")
        self._intrinsics = self._next.intrinsics
        self.has_depth = self._next.depth is not None

    def _close(self) -> None:
        if self._frames is not None:
            self._frames.close()  # closes the file
        self._frames = None
        self._next = None
        self._intrinsics = None

    def info(self) -> DeviceInfo:
        self._require_open()
        return DeviceInfo(
            backend=self.backend_name,
            model="MCAP recording",
            serial=self._p.file.name,
            firmware="",
            extra={"file": str(self._p.file)},
        )

    @property
    def intrinsics(self) -> Intrinsics:
        """The recorded intrinsics of the first frame (px; valid once open)."""
        self._require_open()
        if self._intrinsics is None:
            raise DeviceNotOpen("ReplayCamera is not open; intrinsics are known once open")
        return self._intrinsics

    # -- frames ----------------------------------------------------------------------------
    def _start_lap(self) -> None:
        from servo_app.record.reader import iter_frames

        # warn about damage on the first lap only (one warning per file)
        self._frames = iter_frames(self._p.file, warn=not self._warned)
        self._warned = True
        self._lap_frames = 0

    def _pull(self) -> Frame | None:
        """The next frame of the file (lap offsets applied), starting a new lap if looping."""
        assert self._frames is not None
        frame = next(self._frames, None)
        if frame is None and self._p.loop and self._lap_frames > 0:
            # the next lap continues the counters: one frame period after the last frame
            self._lap += 1
            self._index_offset = self._last_index + 1 - self._first_index
            self._t_offset = self._last_t + self._period - self._first_t
            self._start_lap()
            frame = next(self._frames, None)
        if frame is None:
            return None
        if self._lap == 0:
            if self._lap_frames == 0:
                self._first_index, self._first_t = frame.index, frame.t_device
            elif self._lap_frames == 1:
                self._period = max(frame.t_device - self._first_t, 0.0)
        self._lap_frames += 1
        out = replace(frame, index=frame.index + self._index_offset, t_device=frame.t_device + self._t_offset)
        self._last_index, self._last_t = out.index, out.t_device
        return out

    def _due(self, frame: Frame) -> float:
        """time.monotonic() at which ``frame`` is delivered when pacing."""
        if self._t0_device is None:
            self._t0_device = frame.t_device
            self._t0_wall = time.monotonic()
        return self._t0_wall + (frame.t_device - self._t0_device) / self._p.speed

    def _deliver(self) -> Frame:
        frame = self._next
        if frame is None:
            raise EndOfRecording(f"replay: end of {self._p.file}")
        self._next = self._pull()
        if self._p.host_time == "delivery":
            frame = replace(frame, t_host=time.monotonic())
        return frame

    def _read(self, timeout: float) -> Frame:
        if self._frames is None:
            raise DeviceNotOpen("ReplayCamera is not open")
        if self._next is None:
            raise EndOfRecording(f"replay: end of {self._p.file}")
        if self._p.pace:
            wait = self._due(self._next) - time.monotonic()
            if wait > timeout:
                time.sleep(timeout)
                raise FrameTimeout(f"replay: next frame due in {wait:.3f} s > timeout {timeout} s")
            if wait > 0:
                time.sleep(wait)
        return self._deliver()

    def _latest(self) -> Frame | None:
        if self._frames is None:
            raise DeviceNotOpen("ReplayCamera is not open")
        if self._next is None:
            raise EndOfRecording(f"replay: end of {self._p.file}")
        if not self._p.pace:
            return self._deliver()
        now = time.monotonic()
        if self._due(self._next) > now:
            return None
        frame = self._deliver()  # skip to the newest frame that is due (a one-slot queue)
        while self._next is not None and self._due(self._next) <= now:
            frame = self._deliver()
        return frame
