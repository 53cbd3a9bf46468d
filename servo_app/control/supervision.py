"""When the servo may move, must stop, or is done: the parameters of the loop's watchdogs.

``ControlCore`` (the 1 kHz side) and ``VisionWorker`` (the frame side) in
:mod:`servo_app.loop` enforce these; they live here, with the other control
stages, so the run configuration can be assembled from them.

* :class:`SafetyParams` (``servo.safety``): the recoverable holds -- a lost
  target, a stale measurement, a pose that jumped between frames;
* :class:`ConvergenceParams` (``servo.convergence``): when a static target
  counts as reached.
"""

from __future__ import annotations

import math

from pydantic import Field

from servo_app.params import Float, Int, StageParams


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
