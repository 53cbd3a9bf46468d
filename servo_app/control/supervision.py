"""When the servo may move, must stop, or is done: the parameters of the loop's watchdogs.

``ControlCore`` (the 1 kHz side) and ``VisionWorker`` (the frame side) in
:mod:`servo_app.loop` enforce these; they live here, with the other control
stages, so the run configuration can be assembled from them.

* :class:`SafetyParams` (``servo.safety``): the recoverable holds -- a lost
  target, a stale measurement, a pose that jumped between frames;
* :class:`ConvergenceParams` (``servo.convergence``): when a static target
  counts as reached -- and :func:`passed_model_check`, which poses may count
  at all.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pydantic import Field

from servo_app.params import Float, Int, StageParams

if TYPE_CHECKING:
    from servo_app.perception.types import PoseQuality


class SafetyParams(StageParams):
    """``servo.safety``: every one of these is a jerk-limited stop (hold) until the cause clears."""

    stale_frame_s: Float = Field(0.1, gt=0, le=5, description="stop when the newest pose is older, s")
    lost_frames: Int = Field(
        2, ge=1, le=1000, description="stop after this many consecutive frames without a pose"
    )
    pose_jump_m: Float = Field(
        0.05, gt=0, le=1, description="reject a pose that jumps farther than this from the estimate, m"
    )
    pose_jump_rad: Float = Field(
        0.5, gt=0, le=math.pi, description="reject a pose that turns farther than this from the estimate, rad"
    )


class ConvergenceParams(StageParams):
    """``servo.convergence``: the pose error must stay within both tolerances for ``settle_frames`` frames."""

    translation_tol_m: Float = Field(0.0005, gt=0, le=0.05, description="translation error ‖c*t_c‖, m")
    rotation_tol_rad: Float = Field(math.radians(0.5), gt=0, le=0.2, description="rotation error |θu|, rad")
    settle_frames: Int = Field(
        3, ge=1, le=1000, description="consecutive frames within the tolerances to call it converged"
    )

    def met(self, translation_error: float, rotation_error: float) -> bool:
        """Both errors (m, rad) within the tolerances (NaN is never within)."""
        return translation_error <= self.translation_tol_m and rotation_error <= self.rotation_tol_rad

    def describe(self) -> str:
        return (
            f"{1e3 * self.translation_tol_m:.2f} mm / {math.degrees(self.rotation_tol_rad):.2f} deg "
            f"for {self.settle_frames} frames"
        )


def passed_model_check(quality: PoseQuality | None) -> bool:
    """Whether a measured pose may count towards convergence: the estimator's model check passed it.

    An estimator reports ``found`` only once its model check accepted the fit
    (for the block estimators: silhouette, fitness, RMSE, depth support and
    size, ``servo_app/perception/model_check.py``). Its quality record must
    also carry what that check measured: at least one supporting inlier, a
    fitness in (0, 1], and size factors (``scale``, ``depth_scale``;
    unitless) that are either unmeasured (NaN) or finite and positive. A pose
    without a quality record (``None``), not found, or with any of these
    missing never counts: "converged" is never declared on an unchecked pose.
    """
    if quality is None or not quality.found:
        return False
    if quality.inliers < 1 or not 0.0 < quality.fitness <= 1.0:
        return False
    return all(math.isnan(x) or (math.isfinite(x) and x > 0.0) for x in (quality.scale, quality.depth_scale))
