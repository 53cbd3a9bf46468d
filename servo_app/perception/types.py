"""Output of every pose estimator: ``ObjectPose`` = pose + quality record."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

log = logging.getLogger(__name__)

#: ``target.symmetry``: which equivalent pose of the symmetric block an estimator reports
#: (``servo_app.perception.symmetry_choice``).
SymmetryMode = Literal["nearest_previous", "nearest_desired", "none"]


@dataclass(frozen=True)
class PoseQuality:
    """How trustworthy an estimate is, and why it failed when it did.

    Attributes:
        found: False when no pose could be estimated (then ``reason`` says why).
        reason: short machine-friendly reason when not found (e.g. ``"empty_mask"``,
            ``"no_valid_depth"``, ``"icp_diverged"``), free text after a colon.
        inliers: number of points/pixels supporting the estimate.
        fitness: fraction of model points with a correspondence (open3d fitness), 0..1.
        rmse: inlier RMSE in metres (point registration) or pixels (planar), NaN if n/a.
        mask_area: pixels in the target mask.
        symmetry: which equivalent pose of a symmetric block was chosen and why.
        timings_ms: per-stage wall time in milliseconds.
        scale: the block size factor that best explains the depth and the silhouette
            (1 = the nominal block; NaN when not checked): far from 1 means the
            intrinsics or the depth scale disagree with the block's known size.
        depth_scale: what the depth read against the truth, measured by the block's
            height above its support plane (NaN when not measured); the pose is
            already corrected for it.
    """

    found: bool
    reason: str = ""
    inliers: int = 0
    fitness: float = 0.0
    rmse: float = float("nan")
    mask_area: int = 0
    symmetry: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    scale: float = float("nan")
    depth_scale: float = float("nan")


@dataclass(frozen=True)
class ObjectPose:
    """Pose of the target in the camera optical frame.

    ``T_camera_object`` is a finite 4x4 float64 matrix (metres) when
    ``quality.found`` is True and ``None`` otherwise -- never a NaN pose.
    ``t_frame`` is the host timestamp (s, ``time.monotonic``) of the frame it came from.

    ``base_offset`` (end-point measurement of a fixed camera that sees both the tool and the
    goal, :mod:`servo_app.endpoint.estimator`): a finite 4x4 whose rotation is the goal's
    orientation in the base frame (``R_base_goal``) and whose translation is
    ``p_goal - p_tool`` measured by vision in the base frame (m). The servo loop then takes the
    tool position from FK and adds this offset (``VisionWorker``), so a calibration error of
    the fixed camera cancels to first order. ``T_camera_object`` then holds the same
    measurement in the tool frame with base-aligned axes (``[R_base_goal, p_goal - p_tool]``).
    None for an ordinary (camera-frame) pose.
    """

    T_camera_object: np.ndarray | None
    quality: PoseQuality
    t_frame: float = 0.0
    base_offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.quality.found:
            T = self.T_camera_object
            if T is None or np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("a found ObjectPose needs a finite 4x4 T_camera_object")
            B = self.base_offset
            if B is not None and (np.shape(B) != (4, 4) or not np.all(np.isfinite(B))):
                raise ValueError("base_offset must be a finite 4x4 matrix")
        elif self.T_camera_object is not None or self.base_offset is not None:
            raise ValueError("a not-found ObjectPose must have T_camera_object=None and base_offset=None")

    @property
    def found(self) -> bool:
        return self.quality.found

    @staticmethod
    def not_found(reason: str, t_frame: float = 0.0, **quality: object) -> ObjectPose:
        """A "not found" result with a reason (never raises, never a pose)."""
        return ObjectPose(None, PoseQuality(found=False, reason=reason, **quality), t_frame)  # type: ignore[arg-type]

    def with_timings(self, timings_ms: dict[str, float], t_frame: float | None = None) -> ObjectPose:
        """Copy with ``quality.timings_ms`` set (ms, rounded to 1 us) and ``t_frame`` if given."""
        rounded = {k: round(float(v), 3) for k, v in timings_ms.items()}
        return ObjectPose(
            self.T_camera_object,
            replace(self.quality, timings_ms=rounded),
            self.t_frame if t_frame is None else t_frame,
            self.base_offset,
        )


def guarded(what: str, step: Callable[[dict[str, float]], ObjectPose]) -> tuple[ObjectPose, dict[str, float]]:
    """Run one estimation ``step(timings)``; (its pose, the stage timings it recorded in ms).

    An exception is logged and becomes ``not_found("internal_error: ...")``: a bad frame
    never escapes an estimator into a control loop.
    """
    timings: dict[str, float] = {}
    try:
        return step(timings), timings
    except Exception as exc:
        log.exception("%s failed", what)
        return ObjectPose.not_found(f"internal_error: {type(exc).__name__}: {exc}"), timings


@dataclass(frozen=True)
class BlobObservation:
    """A partial observation of the target: its colour blob in the image, when no full pose is needed
    or none could be found (image coordinates in px, OpenCV convention; depth in m).

    Attributes:
        u, v: centroid of the blob's pixels (px).
        area_px: pixels in the blob (at full resolution).
        bbox: ``(u_min, v_min, u_max, v_max)`` of the blob (px, inclusive).
        touches_border: the blob comes within the finder's border margin of the image edge (the
            block is probably cut by the image border).
        depth_m: median valid depth of the blob's pixels (m), NaN without depth (colour-only
            camera, or the block nearer than the camera's minimum range).
        width, height: image size (px).
    """

    u: float
    v: float
    area_px: int
    bbox: tuple[int, int, int, int]
    touches_border: bool
    depth_m: float = float("nan")
    width: int = 0
    height: int = 0
