"""``LiveView``: what a servo run sees and does, logged to rerun as it happens (``rgbd-servo run --view``).

Per processed camera frame (the frames perception ran on), on the timelines
``run_time`` (s from the run start, on the run clock: sim time in lockstep, the
wall clock in real time) and ``frame`` (the camera's frame index):

==================================  =====================================================================
entity                              what (frames and units)
==================================  =====================================================================
``world``                           the robot base frame ``panda_link0`` (z up, m)
``world/robot``                     the arm: a line through the joint origins and each joint frame
                                    (joints 1-7 and the flange ``panda_link8``) as x/y/z axes (red,
                                    green, blue; 6 cm), from pinocchio FK at the frame's joint positions
``world/camera``                    the camera optical frame (OpenCV: x right, y down, z forward) as the
                                    servo has it: ``FK(q_frame) · T_flange_camera`` (hand-eye)
``world/camera/image``              its pinhole (intrinsics, px) with ``color`` (RGB), ``depth``
                                    (float32, m; NaN = invalid), ``mask`` (the estimator's segmentation,
                                    class 1 = target) and ``boundary`` (its outline, px) when the
                                    estimator exposes them (the RGB-D pipeline with ``keep_debug``)
``world/camera_desired``            the desired camera frame for the current target estimate:
                                    ``T_base_camera · (T_cdes_camera)⁻¹`` with ``T_cdes_camera`` from the
                                    PBVS error (t, θu) -- where the servo drives the camera
``world/target``                    the target estimate ``T_base_object`` (filtered, at the frame time)
                                    with the block's box
``world/target_true``               the simulator's true block pose (sim only): ``T_base_camera · T_true``
``plots/error/t_mm``                PBVS error translation ``t`` (x, y, z; mm) of the target estimate
``plots/error/thetau_deg``          PBVS error rotation ``θu`` (x, y, z; deg)
``plots/twist``                      the camera twist sent to the mapping, after the caps (camera frame;
                                    m/s and rad/s), as the 1 kHz side had it when the frame was processed
``plots/joints/dq_over_limit``      each joint's commanded velocity over its limit in the stream
                                    (``dq / dq_max``, the smoother's limits; ±1 drawn as ``±limit``)
``plots/latency_ms``                ``processing``: this frame's perception wall time (ms);
                                    ``applied``: capture to applied of the newest applied result (ms,
                                    run clock)
``events``                          the run's events as text-log markers: stops and holds (WARN),
                                    terminal stops and errors (ERROR), resumes and the rest (INFO)
==================================  =====================================================================

Nothing is logged from the 1 kHz thread and nothing the loop does waits for the view:
:meth:`LiveView.frame` (called by the vision step, right after perception) only gathers
references and a few small copies and queues them; one thread (``live-view``) logs them.
A full queue drops the frame (counted). A logging error or a viewer that went away
(:meth:`~servo_app.view.sinks.ViewSink.problem`) is reported once through ``warn``; the
view then stops logging and the run goes on.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
import pyarrow as pa  # type: ignore[import-untyped]  # no stubs; rerun-sdk depends on it
import rerun as rr
import rerun.blueprint as rrb

from drivers.transforms import invert
from drivers.types import Frame, Intrinsics
from servo_app.control import PandaKinematics
from servo_app.view.sinks import ViewSink

# -- entity paths ----------------------------------------------------------------------------------
WORLD = "world"
ROBOT = "world/robot"
CAMERA = "world/camera"
IMAGE = "world/camera/image"
COLOR = "world/camera/image/color"
DEPTH = "world/camera/image/depth"
MASK = "world/camera/image/mask"
BOUNDARY = "world/camera/image/boundary"
CAMERA_DESIRED = "world/camera_desired"
TARGET = "world/target"
TARGET_TRUE = "world/target_true"
ERROR_T = "plots/error/t_mm"
ERROR_R = "plots/error/thetau_deg"
TWIST = "plots/twist"
JOINTS = "plots/joints/dq_over_limit"
LATENCY = "plots/latency_ms"
EVENTS = "events"

#: Timelines: the run clock (s from the run start) and the camera's frame index.
TIMELINE_TIME = "run_time"
TIMELINE_FRAME = "frame"

#: Length of the drawn axes of a joint frame (m) and of the camera / desired / target frames (m).
JOINT_AXIS_M = 0.06
FRAME_AXIS_M = 0.08

_AXIS_COLORS = np.array([[230, 40, 40], [40, 200, 40], [50, 90, 240]], dtype=np.uint8)
_XYZ = ("x", "y", "z")
_XYZ_COLORS = [[230, 40, 40], [40, 170, 40], [50, 90, 240]]

#: Event kinds (``EventKind`` values) and their text-log level.
_EVENT_LEVELS = {
    "stop": "WARN",
    "terminal": "ERROR",
    "robot_error": "ERROR",
    "log_error": "ERROR",
    "perception_restart": "WARN",
    "unconverged": "WARN",
}


def blueprint() -> rrb.Blueprint:
    """The default layout: camera (colour + mask, depth) and the 3D scene left, the plots and events right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(
                        name="camera",
                        origin=IMAGE,
                        contents=["$origin", f"/{COLOR}", f"/{MASK}", f"/{BOUNDARY}"],
                    ),
                    rrb.Spatial2DView(name="depth", origin=IMAGE, contents=["$origin", f"/{DEPTH}"]),
                ),
                rrb.Spatial3DView(name="robot (base frame)", origin=WORLD),
                row_shares=[1, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="error t (mm)", origin=ERROR_T),
                rrb.TimeSeriesView(name="error θu (deg)", origin=ERROR_R),
                rrb.TimeSeriesView(name="camera twist (m/s, rad/s)", origin=TWIST),
                rrb.TimeSeriesView(name="joint velocity / limit", origin=JOINTS),
                rrb.TimeSeriesView(name="latency (ms)", origin=LATENCY),
                rrb.TextLogView(name="events", origin=EVENTS),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE_TIME),
        collapse_panels=True,
    )


@dataclass(frozen=True)
class ViewContext:
    """What the view needs besides the frames (fixed for a run).

    Attributes:
        kin: the arm's kinematics (this view's own instance: pinocchio Data is not shared).
        T_flange_camera: hand-eye transform (4x4, m).
        dq_max: per-joint velocity limits of the command stream (rad/s).
        target_size_m: the block's size (x, y, z; m), for its box; None = no box.
        depth_range_m: depth colour-map range (m).
    """

    kin: PandaKinematics
    T_flange_camera: np.ndarray
    dq_max: np.ndarray
    target_size_m: tuple[float, float, float] | None = None
    depth_range_m: tuple[float, float] = (0.1, 1.5)

    @classmethod
    def from_session(cls, session: Any) -> ViewContext:
        """From a ``ServoSession``: its kinematics (cloned), hand-eye, smoother limits and target size."""
        return cls(
            kin=session.kin.clone(),
            T_flange_camera=np.array(session.X, dtype=np.float64),
            dq_max=np.asarray(session.smoother.limits.dq_max, dtype=np.float64).copy(),
            target_size_m=tuple(float(v) for v in session.cfg.target.size_m),  # type: ignore[arg-type]
        )


@dataclass
class ViewItem:
    """One processed frame and what the loop had at that moment (what :meth:`FrameLogger.log` draws).

    Attributes:
        index: frame index; ``t``: its capture time, s from the run start (run clock).
        color, depth, intrinsics: the frame (RGB uint8; float32 m or None; px).
        q: joint positions the frame was processed with (rad).
        status, reason: the vision result's status and reason.
        e: PBVS error (6: m, rad) of the target estimate at the frame time, or None.
        T_base_object: the target estimate at the frame time (4x4, m), or None.
        processing_s: perception wall time of the frame (s).
        v_c: the camera twist after the caps (6: m/s, rad/s; camera frame), as the control side had it.
        dq: the last commanded joint velocities (rad/s).
        latency_s: capture to applied of the newest applied result (s, run clock), or None.
        mask: segmentation (H x W bool, full frame), or None; ``boundary``: (N, 2) u, v px, or None.
        fresh_debug: the estimator stored debug output for this frame (False: clear mask and boundary).
        T_true: the simulator's true ``T_camera_object`` (4x4, m), or None.
    """

    index: int
    t: float
    color: np.ndarray
    depth: np.ndarray | None
    intrinsics: Intrinsics
    q: np.ndarray
    status: str = ""
    reason: str = ""
    e: np.ndarray | None = None
    T_base_object: np.ndarray | None = None
    processing_s: float = 0.0
    v_c: np.ndarray | None = None
    dq: np.ndarray | None = None
    latency_s: float | None = None
    mask: np.ndarray | None = None
    boundary: np.ndarray | None = None
    fresh_debug: bool = False
    T_true: np.ndarray | None = None
    log_images: bool = True


@dataclass
class _Event:
    t: float
    kind: str
    detail: str


class FrameLogger:
    """Logs :class:`ViewItem` s and events to ``rec`` (synchronously; :class:`LiveView` runs it in a thread).

    Args:
        rec: the recording (``servo_app.view.sinks``).
        ctx: the run's fixed data.
        boundary: also log the estimator's outline as points (the mask overlay shows it already;
            about 0.3 ms more per frame).
        plot_every: send the time series every this many frames (one column batch per series:
            a log call costs about as much for one sample as for several); the plots trail the
            images by up to ``plot_every - 1`` frames. :meth:`flush_plots` sends the rest.
    """

    def __init__(
        self, rec: rr.RecordingStream, ctx: ViewContext, *, boundary: bool = False, plot_every: int = 3
    ) -> None:
        if plot_every < 1:
            raise ValueError(f"plot_every must be >= 1, got {plot_every}")
        self.rec = rec
        self.ctx = ctx
        self.boundary = boundary
        self.plot_every = int(plot_every)
        self._plots: dict[str, list[tuple[float, int, np.ndarray]]] = {}
        self._pending = 0
        self._colours: dict[tuple[int, int], tuple[pa.Array, pa.Array]] = {}
        self._intrinsics: Intrinsics | None = None
        self._had_debug = False
        self._images = _ImageFormats()
        self.frames = 0

    def setup(self) -> None:
        """The static part: layout, axes conventions, series names and colours, the block's boxes."""
        rec = self.rec
        rec.send_blueprint(blueprint())
        rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for path in (CAMERA, CAMERA_DESIRED, TARGET):
            rec.log(path, rr.TransformAxes3D(FRAME_AXIS_M), static=True)
        rec.log(MASK, rr.AnnotationContext([(1, "target", (255, 0, 200))]), static=True)
        rec.log(MASK, rr.SegmentationImage.from_fields(opacity=0.45), static=True)
        rec.log(DEPTH, rr.DepthImage.from_fields(meter=1.0, depth_range=self.ctx.depth_range_m), static=True)
        if self.ctx.target_size_m is not None:
            half = [0.5 * v for v in self.ctx.target_size_m]
            rec.log(f"{TARGET}/box", rr.Boxes3D(half_sizes=[half], colors=[(255, 140, 0)]), static=True)
            rec.log(
                f"{TARGET_TRUE}/box",
                rr.Boxes3D(
                    half_sizes=[half], colors=[(60, 200, 60)], fill_mode=rr.components.FillMode.MajorWireframe
                ),
                static=True,
            )
        for path in (ERROR_T, ERROR_R):
            rec.log(path, rr.SeriesLines(names=list(_XYZ), colors=_XYZ_COLORS), static=True)
        rec.log(
            TWIST,
            rr.SeriesLines(
                names=[f"v{n} (m/s)" for n in _XYZ] + [f"ω{n} (rad/s)" for n in _XYZ],
                colors=[*_XYZ_COLORS, [255, 140, 140], [140, 220, 140], [140, 170, 255]],
            ),
            static=True,
        )
        n = len(self.ctx.dq_max)
        joint_names = [f"joint {j + 1}" for j in range(n)] + ["+limit", "-limit"]
        joint_colors = [_joint_colour(j, n) for j in range(n)] + [[120, 120, 120], [120, 120, 120]]
        rec.log(JOINTS, rr.SeriesLines(names=joint_names, colors=joint_colors), static=True)
        rec.log(
            LATENCY,
            rr.SeriesLines(names=["processing", "applied"], colors=[[30, 120, 220], [220, 120, 30]]),
            static=True,
        )

    # -- per frame ------------------------------------------------------------------------------------
    def joint_frames(self, q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """(``T_base_joint_i`` for joints 1..n and the flange, ``T_base_flange``), 4x4 m, at ``q`` (rad)."""
        kin = self.ctx.kin
        pin.forwardKinematics(kin.model, kin.data, np.asarray(q, dtype=np.float64))
        flange = pin.updateFramePlacement(kin.model, kin.data, kin.frame_id).homogeneous.copy()
        frames = [kin.data.oMi[j].homogeneous.copy() for j in range(1, kin.model.njoints)]
        frames.append(flange)
        return frames, flange

    def _robot_colours(self, n_links: int, n_frames: int) -> pa.Array:
        """Arrow colours of the arm's arrows: grey links, then red/green/blue axes per frame (cached)."""
        return self._robot_style(n_links, n_frames)[0]

    def _robot_radii(self, n_links: int, n_frames: int) -> pa.Array:
        """Arrow radii of the arm's arrows (m): 6 mm links, thin axes (cached)."""
        return self._robot_style(n_links, n_frames)[1]

    def _robot_style(self, n_links: int, n_frames: int) -> tuple[pa.Array, pa.Array]:
        key = (n_links, n_frames)
        style = self._colours.get(key)
        if style is None:
            colours = np.concatenate(
                [np.tile([[160, 160, 170]], (n_links, 1)), np.tile(_AXIS_COLORS, (n_frames, 1))]
            ).astype(np.uint8)
            radii = np.concatenate([np.full(n_links, 0.006), np.full(3 * n_frames, 0.002)])
            probe = rr.Arrows3D(vectors=np.zeros((len(colours), 3)), colors=colours, radii=radii)
            style = (probe.colors.as_arrow_array(), probe.radii.as_arrow_array())  # type: ignore[union-attr]
            self._colours[key] = style
        return style

    def log(self, item: ViewItem) -> None:
        """Log one frame (see the module docstring). Raises what rerun raises."""
        rec = self.rec
        rec.set_time(TIMELINE_FRAME, sequence=int(item.index))
        rec.set_time(TIMELINE_TIME, duration=float(item.t))
        frames, T_b_f = self.joint_frames(item.q)
        T_b_c = T_b_f @ self.ctx.T_flange_camera
        # the arm, one batch of arrows: the links (joint origin to the next, grey) and each joint frame's axes
        points = np.array([np.zeros(3), *(T[:3, 3] for T in frames), T_b_c[:3, 3]])
        link_o, link_v = points[:-1], np.diff(points, axis=0)
        axes_o = np.repeat(np.array([T[:3, 3] for T in frames]), 3, axis=0)
        axes_v = np.concatenate([T[:3, :3].T * JOINT_AXIS_M for T in frames])
        rec.log(
            ROBOT,
            rr.Arrows3D.from_fields(
                origins=_vec3(np.concatenate([link_o, axes_o]), _VEC3_TYPE),
                vectors=_vec3(np.concatenate([link_v, axes_v]), _VEC3_TYPE),
                colors=self._robot_colours(len(link_o), len(frames)),
                radii=self._robot_radii(len(link_o), len(frames)),
            ),
        )
        rec.log(CAMERA, _transform(T_b_c))
        intr = item.intrinsics
        if intr != self._intrinsics:
            K = [[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]]
            rec.log(
                IMAGE,
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=[intr.width, intr.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.1,
                ),
            )
            self._intrinsics = intr
        if item.log_images:
            fast = self._images
            rec.log(COLOR, rr.Image.from_fields(buffer=_blob(item.color), format=fast.format_of(item.color)))
            if item.depth is not None:
                rec.log(
                    DEPTH,
                    rr.DepthImage.from_fields(
                        buffer=_blob(item.depth), format=fast.format_of(item.depth, depth=True)
                    ),
                )
        if item.fresh_debug and item.mask is not None:
            if item.log_images:
                m = _as_uint8(item.mask)
                rec.log(
                    MASK,
                    rr.SegmentationImage.from_fields(
                        buffer=_blob(m), format=self._images.format_of(m, segmentation=True)
                    ),
                )
            if self.boundary and item.boundary is not None and len(item.boundary):
                rec.log(BOUNDARY, rr.Points2D(item.boundary, radii=[0.8], colors=[(255, 230, 0)]))
            self._had_debug = True
        elif self._had_debug:  # no segmentation of this frame: do not leave the last one on it
            rec.log(MASK, rr.Clear(recursive=False))
            rec.log(BOUNDARY, rr.Clear(recursive=False))
            self._had_debug = False
        if item.T_base_object is not None:
            rec.log(TARGET, _transform(item.T_base_object))
        if item.T_true is not None:
            rec.log(TARGET_TRUE, _transform(T_b_c @ np.asarray(item.T_true)))
        if item.e is not None:
            e = np.asarray(item.e, dtype=np.float64)
            T_cdes_c = np.eye(4)
            T_cdes_c[:3, :3], T_cdes_c[:3, 3] = _rotation(e[3:]), e[:3]
            rec.log(CAMERA_DESIRED, _transform(T_b_c @ invert(T_cdes_c)))
            self._plot(ERROR_T, item, 1e3 * e[:3])
            self._plot(ERROR_R, item, np.degrees(e[3:]))
        if item.v_c is not None:
            self._plot(TWIST, item, np.asarray(item.v_c, dtype=np.float64))
        if item.dq is not None:
            frac = np.asarray(item.dq, dtype=np.float64) / self.ctx.dq_max
            self._plot(JOINTS, item, np.concatenate([frac, [1.0, -1.0]]))
        applied = math.nan if item.latency_s is None else 1e3 * item.latency_s
        self._plot(LATENCY, item, np.array([1e3 * item.processing_s, applied]))
        self._pending += 1
        if self._pending >= self.plot_every:
            self.flush_plots()
        self.frames += 1

    def _plot(self, path: str, item: ViewItem, values: np.ndarray) -> None:
        """Keep one sample of the time series ``path`` for the next :meth:`flush_plots`."""
        self._plots.setdefault(path, []).append((item.t, item.index, values))

    def flush_plots(self) -> None:
        """Send the kept time-series samples, one column batch per series (``rr.send_columns``)."""
        plots, self._plots, self._pending = self._plots, {}, 0
        for path, rows in plots.items():
            self.rec.send_columns(
                path,
                indexes=[
                    rr.TimeColumn(TIMELINE_TIME, duration=[r[0] for r in rows]),
                    rr.TimeColumn(TIMELINE_FRAME, sequence=[r[1] for r in rows]),
                ],
                columns=rr.Scalars.columns(scalars=np.array([r[2] for r in rows], dtype=np.float64)),
            )

    def log_events(self, events: Sequence[_Event]) -> None:
        """Log events (``t`` s from the run start) as text-log markers (``events``)."""
        for ev in events:
            self.rec.set_time(TIMELINE_TIME, duration=float(ev.t))
            level = _EVENT_LEVELS.get(ev.kind, "INFO")
            text = f"{ev.kind}: {ev.detail}" if ev.detail else ev.kind
            self.rec.log(EVENTS, rr.TextLog(text, level=level))


def _transform(T: np.ndarray) -> rr.Transform3D:
    """A rerun transform from a 4x4 pose (m) of the entity in its parent.

    The same as ``rr.Transform3D(translation=..., mat3x3=...)`` (a test checks it), built from
    Arrow arrays directly: rerun's own conversion costs ~0.1 ms a transform.
    """
    R = np.asarray(T[:3, :3], dtype=np.float32)
    return rr.Transform3D.from_fields(
        translation=_vec3(np.asarray(T[:3, 3]).reshape(1, 3), _VEC3_TYPE),
        mat3x3=pa.FixedSizeListArray.from_arrays(pa.array(R.T.reshape(-1)), type=_MAT3_TYPE),  # column-major
    )


def _rotation(thetau: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector θu (rad), Rodrigues' formula (numpy; scipy's costs 0.1 ms)."""
    theta = float(np.linalg.norm(thetau))
    if theta < 1e-12:
        return np.eye(3)
    k = np.asarray(thetau, dtype=np.float64) / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def _vec3(a: np.ndarray, type_: pa.DataType) -> pa.Array:
    """(N, 3) values (m) as rerun's Arrow array of 3-vectors (float32)."""
    flat = np.ascontiguousarray(a, dtype=np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat), type=type_)


#: Arrow types of rerun's 3-vectors and 3x3 matrices, as rerun builds them.
_VEC3_TYPE = rr.Transform3D(translation=[0.0, 0.0, 0.0]).translation.as_arrow_array().type  # type: ignore[union-attr]
_MAT3_TYPE = rr.Transform3D(mat3x3=np.eye(3)).mat3x3.as_arrow_array().type  # type: ignore[union-attr]


def _blob(a: np.ndarray) -> pa.Array:
    """An image buffer as rerun's blob array, sharing the array's memory (no copy).

    rerun's own conversion of an ``np.ndarray`` copies the pixels three times (~0.3 ms per
    640x480 image); an Arrow array of the buffer's datatype is taken as it is. The frame's
    arrays are never written after capture, so sharing them is safe.
    """
    flat = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    return pa.ListArray.from_arrays(pa.array([0, flat.size], pa.int32()), pa.array(flat), type=_BLOB_TYPE)


#: Arrow type of an image buffer (a blob: list of uint8), as rerun builds it.
_BLOB_TYPE = rr.Image(np.zeros((1, 1, 3), np.uint8)).buffer.as_arrow_array().type  # type: ignore[union-attr]


class _ImageFormats:
    """rerun image formats (Arrow arrays), built once per shape and dtype and reused for every frame."""

    def __init__(self) -> None:
        self._cache: dict[tuple[Any, ...], pa.Array] = {}

    def format_of(self, a: np.ndarray, *, depth: bool = False, segmentation: bool = False) -> pa.Array:
        key = (a.shape, a.dtype.str, depth, segmentation)
        fmt = self._cache.get(key)
        if fmt is None:
            probe = np.zeros(a.shape, a.dtype)
            arch: Any = (
                rr.DepthImage(probe)
                if depth
                else rr.SegmentationImage(probe)
                if segmentation
                else rr.Image(probe)
            )
            fmt = arch.format.as_arrow_array()
            self._cache[key] = fmt
        return fmt


def _as_uint8(mask: np.ndarray) -> np.ndarray:
    """A bool mask as uint8 class ids (a view, no copy, when it is C-contiguous)."""
    m = np.asarray(mask)
    if m.dtype == np.bool_ and m.flags.c_contiguous:
        return m.view(np.uint8)
    return m.astype(np.uint8)


def _joint_colour(j: int, n: int) -> list[int]:
    """A distinct colour for joint ``j`` of ``n`` (a hue wheel)."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(j / max(n, 1), 0.75, 0.9)
    return [int(255 * r), int(255 * g), int(255 * b)]


# ======================================================================================================
# The live view: queue + thread
# ======================================================================================================
@dataclass
class ViewStats:
    """What a live view did (the run summary's ``view``).

    Attributes:
        sink: what it logged to; ``web_url``: the web page, if served.
        frames: frames logged; ``dropped``: frames not logged because the queue was full.
        error: the logging error or viewer problem that stopped the view (None: none).
        log_ms_median: median CPU time of logging one frame, in the view thread (ms).
    """

    sink: str
    web_url: str | None = None
    frames: int = 0
    dropped: int = 0
    error: str | None = None
    log_ms_median: float | None = None
    log_ms: list[float] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, without the per-frame times."""
        return {
            "sink": self.sink,
            "web_url": self.web_url,
            "frames": self.frames,
            "dropped": self.dropped,
            "error": self.error,
            "log_ms_median": self.log_ms_median,
        }


class LiveView:
    """Logs a servo run to rerun from its own thread (see the module docstring).

    Args:
        sink: where to log (``servo_app.view.sinks``); closed by :meth:`close`.
        warn: called once with a one-line message when the view stops on an error.
        queue_frames: frames waiting to be logged before new ones are dropped.
        image_every: log the images of every n-th frame only (the rest of every frame).
        masks: ask the estimator for its segmentation (``keep_debug``) when it has one.
    """

    def __init__(
        self,
        sink: ViewSink,
        *,
        warn: Callable[[str], None] | None = None,
        queue_frames: int = 3,
        image_every: int = 1,
        masks: bool = True,
    ) -> None:
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.sink = sink
        self.warn = warn
        self.image_every = int(image_every)
        self.masks = masks
        self.stats = ViewStats(sink.description, sink.web_url)
        self.logger: FrameLogger | None = None
        self._session: Any = None
        self._estimator: Any = None
        self._last_debug: Any = None
        self._n_events = 0
        self._n_seen = 0
        self._failed = False
        self._closed = False
        self._queue: queue.Queue[ViewItem | None] = queue.Queue(maxsize=queue_frames)
        self._thread: threading.Thread | None = None

    @property
    def error(self) -> str | None:
        """Why the view stopped (None while it logs)."""
        return self.stats.error

    def attach(self, session: Any, ctx: ViewContext | None = None) -> None:
        """Follow ``session`` (a ``ServoSession``): its events, ``t0``, control-side state and estimator.

        Sends the static part, switches the estimator's segmentation output on (``keep_debug``, when
        it has one and ``masks``) and starts the view thread. A failure here is reported like one
        during the run (the run goes on without the view).
        """
        self._session = session
        est = getattr(session, "estimator", None)
        if self.masks and est is not None and hasattr(est, "keep_debug") and hasattr(est, "debug"):
            est.keep_debug = True
            self._estimator = est
            self._last_debug = est.debug
        try:
            self.logger = FrameLogger(self.sink.rec, ctx or ViewContext.from_session(session))
            self.logger.setup()
        except Exception as exc:
            self._fail(f"{type(exc).__name__}: {exc}")
            return
        self._thread = threading.Thread(target=self._loop, name="live-view", daemon=True)
        self._thread.start()

    # -- the vision step's side ---------------------------------------------------------------------
    def frame(self, frame: Frame, q: np.ndarray, t_frame: float, result: Any, T_true: Any = None) -> None:
        """Queue a processed frame with its joints (rad), capture time (s, run clock), ``VisionResult``
        and the simulator's true ``T_camera_object`` (or None).

        Never blocks and never raises: a full queue drops the frame, a stopped view ignores it.
        """
        if self._failed or self._closed or self._thread is None:
            return
        try:
            item = self._item(frame, q, t_frame, result, T_true)
        except Exception as exc:  # a malformed result must not reach the loop
            self._fail(f"{type(exc).__name__}: {exc}")
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1

    def _item(self, frame: Frame, q: np.ndarray, t_frame: float, result: Any, T_true: Any) -> ViewItem:
        s = self._session
        core = s.core
        est = getattr(result, "estimate", None)
        rows = s.log.rows
        latency = rows[-1].get("latency") if rows else None
        mask = boundary = None
        fresh = False
        if self._estimator is not None:
            dbg = self._estimator.debug
            fresh = dbg is not self._last_debug
            self._last_debug = dbg
            if fresh:
                mask, boundary = getattr(dbg, "mask", None), getattr(dbg, "boundary", None)
        v_c = getattr(core, "last_v_c_capped", None)
        dq = getattr(core, "last_dq", None)
        self._n_seen += 1
        return ViewItem(
            index=int(frame.index),
            t=float(t_frame) - float(s.t0),
            color=frame.color,
            depth=frame.depth,
            intrinsics=frame.intrinsics,
            q=np.array(q, dtype=np.float64),
            status=str(getattr(result, "status", "")),
            reason=str(getattr(result, "reason", "")),
            e=None if getattr(result, "e", None) is None else np.array(result.e, dtype=np.float64),
            T_base_object=None if est is None else np.array(est.T_base_object, dtype=np.float64),
            processing_s=float(getattr(result, "processing_s", 0.0)),
            v_c=None if v_c is None else np.array(v_c, dtype=np.float64),
            dq=None if dq is None else np.array(dq, dtype=np.float64),
            latency_s=None if latency is None else float(latency),
            mask=mask,
            boundary=boundary,
            fresh_debug=fresh,
            T_true=None if T_true is None else np.array(T_true, dtype=np.float64),
            log_images=(self._n_seen - 1) % self.image_every == 0,
        )

    # -- the view thread ----------------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._failed:
                continue  # keep draining so that the loop never waits
            problem = self.sink.problem()
            if problem is not None:
                self._fail(problem)
                continue
            try:
                c0 = time.thread_time()
                self._log_new_events()
                assert self.logger is not None
                self.logger.log(item)
                self.stats.log_ms.append(1e3 * (time.thread_time() - c0))
                self.stats.frames += 1
            except Exception as exc:
                self._fail(f"{type(exc).__name__}: {exc}")

    def _log_new_events(self) -> None:
        """Log the events the loop has posted since the last call (read from the session's list)."""
        if self.logger is None or self._session is None:
            return
        events = self._session.core.events
        n = len(events)
        if n <= self._n_events:
            return
        t0 = float(self._session.t0)
        new = [
            _Event(float(ev.t) - t0, str(getattr(ev.kind, "value", ev.kind)), str(ev.detail))
            for ev in events[self._n_events : n]
        ]
        self._n_events = n
        self.logger.log_events(new)

    def _fail(self, message: str) -> None:
        """Stop the view and say so once (the run goes on)."""
        if self._failed:
            return
        self._failed = True
        self.stats.error = message
        if self.warn is not None:
            with contextlib.suppress(Exception):  # the warning must not take the caller down either
                self.warn(f"live view stopped: {message}; the run goes on without it")

    def close(self, timeout_s: float = 5.0) -> ViewStats:
        """Log what is queued and the remaining events, then close the sink (idempotent). Never raises."""
        if self._closed:
            return self.stats
        self._closed = True
        if self._thread is not None:
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)
        if not self._failed and self.sink.problem() is None:
            try:
                self._log_new_events()
                if self.logger is not None:
                    self.logger.flush_plots()
            except Exception as exc:
                self._fail(f"{type(exc).__name__}: {exc}")
        try:
            self.sink.close()
        except Exception as exc:
            self.stats.error = self.stats.error or f"closing the view: {type(exc).__name__}: {exc}"
        if self.stats.log_ms:
            self.stats.log_ms_median = round(float(np.median(self.stats.log_ms)), 3)
        return self.stats
