"""Mock RGB-D (or planar) camera: ray-cast renders of the target box.

The scene -- the target box at ``T_camera_box``, an optional table plane,
optional distractor boxes, a background colour -- is rendered exactly by
``drivers.mock.render.BoxRenderer`` with the configured pinhole intrinsics
(default: a nominal SR300-like 640x480 colour stream, fx = fy = 617 px,
principal point at the image centre; not a calibration of any unit). Depth is
aligned to colour by construction.

Depth pipeline per frame (mimics a structured-light sensor):
``z`` (render) -> NaN outside ``[min_range, max_range]`` after adding noise of
std ``depth_noise_at_1m * z**2`` -> raw integer units of ``depth_unit`` m
(0 = no data; ``depth_unit`` 0 keeps float) -> ``zero`` depth faults -> raw 0
becomes NaN, others ``raw * depth_unit`` -> ``nan`` depth faults.

Timing (see ``drivers.frame_clock``): frame ``i`` is captured at clock time
``t_open + i / fps`` and stamped ``t_device = i / fps``;
``t_host = time.monotonic()`` at delivery (or the mock clock's time with
``host_timestamps: clock``). With the default simulated clock:

* ``read(timeout)`` returns the next frame not yet delivered, advancing the
  clock to its capture time ("blocking"), or -- if the clock has already
  passed later frames -- the newest captured one (older ones are lost, so
  ``index`` jumps, as with a one-slot frame queue). If the frame would come
  later than ``timeout``, the clock advances by ``timeout`` and
  ``FrameTimeout`` is raised.
* ``latest()`` never advances the clock: it returns the newest frame captured
  by now that was not yet delivered, else ``None``. Something else must move
  the clock between calls (robot commands, ``agv.step``, ``camera.clock.sleep``,
  or ``read``); on a fresh clock only frame 0 is available.

Faults (``faults:`` / ``camera.faults``, see ``drivers.faults``): a dropped
frame is never delivered (index gap); a timed-out frame makes that
``read`` advance the clock by ``timeout`` and raise ``FrameTimeout`` (or that
``latest`` return ``None``) once -- it is then delivered late if no newer frame
was captured meanwhile; ``zero`` depth faults hit the raw depth (delivered as
NaN), ``nan`` faults the metric depth; after a disconnect every ``read`` and
``latest`` raises ``DeviceDisconnected`` until ``faults.reconnect()``.

Noise is drawn from ``default_rng([seed, frame_index])``: the same seed and
index give the same frame, whatever the call order.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, Field, model_validator

from drivers.camera import Camera, CameraCapabilities
from drivers.device import BackendContext, BackendParams, FixedIdentity
from drivers.errors import FrameTimeout
from drivers.faults import CameraFaultInjector, CameraFaultParams
from drivers.frame_clock import ClockParam, FrameSchedule, shared_clock
from drivers.intrinsics_file import PinholeParams
from drivers.mock.render import (
    DEFAULT_AMBIENT,
    DEFAULT_LIGHT_DIR,
    BoxRenderer,
    Render,
    Scene,
    SceneBox,
    ScenePlane,
)
from drivers.transforms import T_from_xyz_rpy, make_T, validate_T
from drivers.types import DEFAULT_TARGET, DeviceInfo, Frame, Intrinsics

MODEL_RGBD = "Mock RGB-D camera (ray-cast box)"
MODEL_PLANAR = "Mock planar camera (ray-cast box)"
FIRMWARE = "mock-render-1"
DEFAULT_SERIAL = "mock-camera-0"


# -- param types ---------------------------------------------------------------
def _pose_rows(value: Any) -> Any:
    """Accept a 4x4 matrix (nested lists/array) or ``{xyz: [m], rpy: [rad]}``; return 4 row tuples."""
    if isinstance(value, Mapping):
        extra = set(value) - {"xyz", "rpy"}
        if extra or "xyz" not in value:
            raise ValueError(
                f"pose mapping needs keys 'xyz' (m) and optional 'rpy' (rad), got {sorted(value)}"
            )
        xyz = np.asarray(value["xyz"], dtype=np.float64)
        rpy = np.asarray(value.get("rpy", (0.0, 0.0, 0.0)), dtype=np.float64)
        if xyz.shape != (3,) or rpy.shape != (3,):
            raise ValueError(
                f"pose xyz and rpy must have 3 numbers each, got {xyz.tolist()} / {rpy.tolist()}"
            )
        value = T_from_xyz_rpy(xyz, rpy)
    try:
        T = validate_T(value, "pose")
    except (TypeError, ValueError) as exc:  # TypeError/ValueError from np.asarray on ragged input
        raise ValueError(str(exc)) from None
    return tuple(tuple(float(v) for v in row) for row in T)


#: A rigid pose (metres, radians): 4x4 matrix or ``{xyz, rpy}`` (R = Rz(yaw) Ry(pitch) Rx(roll)).
PoseParam = Annotated[tuple[tuple[float, float, float, float], ...], BeforeValidator(_pose_rows)]
Channel = Annotated[int, Field(ge=0, le=255)]
RGBParam = tuple[Channel, Channel, Channel]
PositiveLength = Annotated[float, Field(gt=0.0)]


def pose_matrix(rows: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """A validated ``PoseParam`` as a 4x4 float64 array."""
    return np.array(rows, dtype=np.float64)


class TableParams(BackendParams):
    """A table plane (z = 0 of its frame, normal +z)."""

    color: RGBParam = Field((110, 110, 110), description="sRGB colour of the table.")
    T_camera_plane: PoseParam | None = Field(
        None,
        description="Plane frame in the camera frame; None = the target box rests on it (follows the box).",
    )
    extent: tuple[PositiveLength, PositiveLength] | None = Field(
        None, description="Full size (m) along plane x, y around its origin; None = infinite."
    )


class DistractorParams(BackendParams):
    """A non-target box in the scene."""

    size: tuple[PositiveLength, PositiveLength, PositiveLength] = Field(
        ..., description="Edge lengths x, y, z (m)."
    )
    color: RGBParam = Field(..., description="sRGB colour.")
    T_camera_box: PoseParam = Field(..., description="Pose of its centre frame in the camera frame.")


#: Default target pose: 0.45 m in front, top face towards the camera, tilted so two faces show.
DEFAULT_T_CAMERA_BOX = {"xyz": (0.0, 0.0, 0.45), "rpy": (2.8, 0.0, 0.4)}


class MockCameraParams(PinholeParams):
    """Config keys of the ``mock`` camera (m, rad, s, px); pinhole keys as ``PinholeParams``."""

    fps: float = Field(30.0, gt=0, description="Frame rate (frames/s) of the capture schedule.")
    depth: bool = Field(True, description="Deliver aligned metric depth (False = planar camera).")
    mono: bool = Field(False, description="Deliver H x W uint8 luma instead of RGB.")
    box_size: tuple[PositiveLength, PositiveLength, PositiveLength] = Field(
        DEFAULT_TARGET.size, description="Target box edge lengths x, y, z (m)."
    )
    box_color: RGBParam = Field(DEFAULT_TARGET.color_rgb, description="Target box sRGB colour.")
    T_camera_box: PoseParam = Field(
        DEFAULT_T_CAMERA_BOX, validate_default=True, description="Target box pose in the camera frame."
    )
    table: TableParams | None = Field(None, description="Optional table plane.")
    distractors: tuple[DistractorParams, ...] = Field((), description="Other boxes in the scene.")
    background: RGBParam = Field((40, 40, 40), description="Colour where nothing is hit.")
    light_dir: tuple[float, float, float] = Field(
        DEFAULT_LIGHT_DIR, description="Direction towards the light, camera frame (normalised)."
    )
    ambient: float = Field(DEFAULT_AMBIENT, ge=0.0, le=1.0, description="Ambient share of the shading.")
    depth_noise_at_1m: float = Field(
        0.0, ge=0.0, description="Depth noise std at 1 m (m); std(z) = this * z^2."
    )
    depth_unit: float = Field(
        0.000125, ge=0.0, description="Depth quantisation step (m); SR300 = 1/8 mm; 0 = no quantisation."
    )
    min_range: float = Field(0.0, ge=0.0, description="Nearer depth is invalid (NaN) (m).")
    max_range: float = Field(3.0, gt=0.0, description="Farther depth is invalid (NaN) (m).")
    color_noise_std: float = Field(0.0, ge=0.0, description="Gaussian colour noise std (0-255 units).")
    seed: int = Field(0, description="Seed of the depth and colour noise.")
    clock: ClockParam = "sim"
    host_timestamps: Literal["monotonic", "clock"] = Field(
        "monotonic", description="Frame.t_host source: time.monotonic() or the mock clock."
    )
    serial: str = Field(DEFAULT_SERIAL, description="Serial number reported by info().")
    faults: CameraFaultParams = Field(default_factory=CameraFaultParams, description="Fault injection.")

    @model_validator(mode="after")
    def _check(self) -> MockCameraParams:
        if not self.min_range < self.max_range:
            raise ValueError(f"min_range {self.min_range} m must be < max_range {self.max_range} m")
        if self.depth_unit > 0 and self.max_range / self.depth_unit > 65535:
            raise ValueError(
                f"max_range {self.max_range} m does not fit 16-bit raw depth with depth_unit "
                f"{self.depth_unit} m (max {65535 * self.depth_unit:.3f} m)"
            )
        if not np.any(self.light_dir):
            raise ValueError("light_dir must not be the zero vector")
        return self


def raw_depth_to_metres(raw: np.ndarray, depth_unit: float) -> np.ndarray:
    """Raw sensor depth -> float32 metres, raw 0 ("no data") -> NaN.

    ``depth_unit`` = metres per raw unit; 0 means ``raw`` is already metres.
    """
    scale = depth_unit if depth_unit > 0 else 1.0
    out = raw.astype(np.float32) * np.float32(scale)
    out[raw == 0] = np.nan
    return out


# -- the backend -------------------------------------------------------------------
class MockCamera(FixedIdentity, Camera):
    """Synthetic RGB-D camera looking at the target box (see module doc).

    Extra API for tests: ``set_box_pose``, ``set_distractor_pose``, ``scene()``,
    ``faults`` (a ``CameraFaultInjector``), ``clock``, and ``last_render`` (the
    noise-free ``Render`` -- depth, labels, face ids -- of the last frame).
    """

    backend_name = "mock"
    device_model = MODEL_RGBD
    default_serial = DEFAULT_SERIAL
    firmware = FIRMWARE
    has_depth = True
    Params = MockCameraParams
    params: MockCameraParams

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        depth = params.depth if isinstance(params, MockCameraParams) else True
        return CameraCapabilities(has_depth=depth, images_any_scene=False)

    @classmethod
    def colour_only_params(cls, params: BackendParams | None = None) -> dict[str, Any] | None:
        return {"depth": False}

    def __init__(self, params: MockCameraParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: MockCameraParams = self.params
        p = self._p
        self.has_depth = self.capabilities(p).has_depth
        self._intr = p.intrinsics()
        self._renderer = BoxRenderer(self._intr, p.light_dir, p.ambient)
        self.faults = CameraFaultInjector(p.faults)
        self.clock = shared_clock(p.clock, self.context)
        self._T_camera_box = pose_matrix(p.T_camera_box)
        self._distractor_poses = [pose_matrix(d.T_camera_box) for d in p.distractors]
        self._cache: Render | None = None
        self._schedule = FrameSchedule(p.fps, 0.0)
        self._next = 0
        self._delivered = 0
        self.last_render: Render | None = None

    # -- scene -------------------------------------------------------------------
    @property
    def T_camera_box(self) -> np.ndarray:
        """Current target pose in the camera frame (copy)."""
        return self._T_camera_box.copy()

    def set_box_pose(self, T_camera_box: np.ndarray) -> None:
        """Move the target box (takes effect from the next frame)."""
        self._T_camera_box = validate_T(T_camera_box, "T_camera_box").copy()
        self._cache = None

    def set_distractor_pose(self, i: int, T_camera_box: np.ndarray) -> None:
        """Move distractor ``i`` (order of the ``distractors`` param)."""
        if not 0 <= i < len(self._distractor_poses):
            raise IndexError(f"distractor {i} does not exist ({len(self._distractor_poses)} configured)")
        self._distractor_poses[i] = validate_T(T_camera_box, f"distractor {i} pose").copy()
        self._cache = None

    def scene(self) -> Scene:
        """The scene as it would be rendered now (box 0 = target)."""
        p = self._p
        boxes = [SceneBox(p.box_size, p.box_color, self._T_camera_box)]
        boxes += [
            SceneBox(d.size, d.color, T) for d, T in zip(p.distractors, self._distractor_poses, strict=True)
        ]
        plane = None
        if p.table is not None:
            if p.table.T_camera_plane is not None:
                T_plane = pose_matrix(p.table.T_camera_plane)
            else:
                T_plane = self._T_camera_box @ make_T(np.eye(3), (0.0, 0.0, -p.box_size[2] / 2))
            plane = ScenePlane(T_plane, p.table.color, p.table.extent)
        return Scene(boxes=tuple(boxes), plane=plane, background=p.background)

    def render(self) -> Render:
        """Noise-free render of the current scene (cached until the scene changes)."""
        if self._cache is None:
            self._cache = self._renderer.render(self.scene())
        return self._cache

    # -- Device / Camera -------------------------------------------------------
    @property
    def intrinsics(self) -> Intrinsics:
        return self._intr

    def info(self) -> DeviceInfo:
        p = self._p
        return replace(
            super().info(),
            model=MODEL_RGBD if p.depth else MODEL_PLANAR,
            extra={"resolution": f"{p.width}x{p.height}", "fps": f"{p.fps:g}", "clock": p.clock},
        )

    def _serial(self) -> str:
        return self._p.serial

    def _open(self) -> None:
        self._schedule = FrameSchedule(self._p.fps, self.clock.now())
        self._next = 0
        self._delivered = 0

    def _close(self) -> None:
        self._cache = None

    def _read(self, timeout: float) -> Frame:
        self.faults.check_connected(self._delivered)
        now = self.clock.now()
        deadline = now + timeout
        i = max(self._next, self._schedule.newest_captured(now))
        while self._schedule.capture_time(i) <= deadline and self.faults.is_dropped(i):
            i += 1
        if self._schedule.capture_time(i) > deadline:
            self.clock.sleep_until(deadline)
            raise FrameTimeout(f"mock camera: no frame within {timeout:g} s (next capture at frame {i})")
        if self.faults.take_timeout(i):
            self.clock.sleep_until(deadline)
            raise FrameTimeout(f"mock camera: frame {i} timed out after {timeout:g} s (fault injection)")
        self.clock.sleep_until(self._schedule.capture_time(i))
        return self._deliver(i)

    def _latest(self) -> Frame | None:
        self.faults.check_connected(self._delivered)
        i = self._schedule.newest_captured(self.clock.now())
        while i >= self._next and self.faults.is_dropped(i):
            i -= 1
        if i < self._next or self.faults.take_timeout(i):
            return None
        return self._deliver(i)

    # -- frame synthesis -----------------------------------------------------
    def _deliver(self, index: int) -> Frame:
        p = self._p
        render = self.render()
        rng = np.random.default_rng([p.seed, index])
        depth = self._depth(render.depth, index, rng) if p.depth else None
        color = self._color(render.color, rng)
        self._next = index + 1
        self._delivered += 1
        self.last_render = render
        t_host = time.monotonic() if p.host_timestamps == "monotonic" else self.clock.now()
        return Frame(
            color=color,
            depth=depth,
            intrinsics=self._intr,
            index=index,
            t_host=t_host,
            t_device=self._schedule.t_device(index),
        )

    def _depth(self, z_true: np.ndarray, index: int, rng: np.random.Generator) -> np.ndarray:
        p = self._p
        z = z_true.copy()
        if p.depth_noise_at_1m > 0:
            z += rng.standard_normal(z.shape, dtype=np.float32) * np.float32(p.depth_noise_at_1m) * z * z
        with np.errstate(invalid="ignore"):
            z[~((z >= p.min_range) & (z <= p.max_range) & (z > 0))] = np.nan
        faults = self.faults.depth_faults(index)
        if p.depth_unit > 0:
            raw = np.nan_to_num(np.rint(z / np.float32(p.depth_unit)), nan=0.0).astype(np.uint16)
        else:
            raw = np.nan_to_num(z, nan=0.0)
        self.faults.apply_raw_depth(raw, index, faults)
        depth = raw_depth_to_metres(raw, p.depth_unit)
        return self.faults.apply_metric_depth(depth, index, faults)

    def _color(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        p = self._p
        img = rgb
        if p.color_noise_std > 0:
            noisy = rgb.astype(np.float32) + rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(
                p.color_noise_std
            )
            img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if p.mono:
            luma = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
            return np.clip(np.rint(luma), 0, 255).astype(np.uint8)
        return img.copy()
