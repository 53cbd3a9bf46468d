"""When the servo may move, must stop, or is done: the parameters of the loop's watchdogs.

``ControlCore`` (the 1 kHz side) and ``VisionWorker`` (the frame side) in
:mod:`servo_app.loop` enforce these; they live here, with the other control
stages, so the run configuration can be assembled from them.

* :class:`SafetyParams` (``servo.safety``): the recoverable holds -- a lost
  target, a stale measurement, a pose that jumped between frames;
* :class:`ConvergenceParams` (``servo.convergence``): when a static target
  counts as reached -- judged by :class:`ConvergenceMonitor` on the estimate's
  error averaged over several frames, with a hysteresis -- and
  :func:`passed_model_check`, which poses may count at all.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field, model_validator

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
    """``servo.convergence``: when the target counts as reached (m, rad; frames).

    The error judged is the *filtered* one: the mean of the target estimate's error vector
    ``(c*t_c, θu)`` over the last ``window_frames`` checked frames. Converged once its norms are
    within ``enter_fraction`` × both tolerances for ``settle_frames`` consecutive frames; no longer
    converged (moving target) once either exceeds ``exit_fraction`` × its tolerance.
    """

    translation_tol_m: Float = Field(0.0005, gt=0, le=0.05, description="translation error ‖c*t_c‖, m")
    rotation_tol_rad: Float = Field(math.radians(0.5), gt=0, le=0.2, description="rotation error |θu|, rad")
    settle_frames: Int = Field(
        3, ge=1, le=1000, description="consecutive frames within the enter threshold to call it converged"
    )
    window_frames: Int = Field(
        5, ge=1, le=1000, description="the error judged is the mean over this many frames (1 = no filter)"
    )
    enter_fraction: Float = Field(
        0.6,
        gt=0,
        le=1,
        description="converged when the filtered error is within this share of the tolerances",
    )
    exit_fraction: Float = Field(
        1.0, gt=0, le=10, description="no longer converged when the filtered error exceeds this share of one"
    )

    @model_validator(mode="after")
    def _hysteresis(self) -> ConvergenceParams:
        if self.exit_fraction < self.enter_fraction:
            raise ValueError(
                f"got exit_fraction = {self.exit_fraction} < enter_fraction = {self.enter_fraction}; "
                "expected exit_fraction >= enter_fraction (a hysteresis)"
            )
        return self

    def met(self, translation_error: float, rotation_error: float, fraction: float = 1.0) -> bool:
        """Both errors (m, rad) within ``fraction`` × the tolerances (NaN is never within)."""
        return (
            translation_error <= fraction * self.translation_tol_m
            and rotation_error <= fraction * self.rotation_tol_rad
        )

    def describe(self) -> str:
        return (
            f"{1e3 * self.translation_tol_m:.2f} mm / {math.degrees(self.rotation_tol_rad):.2f} deg "
            f"(entered at {self.enter_fraction:g}x on the mean of {self.window_frames} frames) "
            f"for {self.settle_frames} frames"
        )


class ConvergenceMonitor:
    """Convergence on the filtered error with a hysteresis (see :class:`ConvergenceParams`).

    Feed it one error vector ``e = (c*t_c (m), θu (rad))`` per checked frame (:meth:`update`);
    :meth:`reset` after a frame that cannot count (no pose, or an unchecked one).
    """

    def __init__(self, params: ConvergenceParams | None = None) -> None:
        self.params = params or ConvergenceParams()
        self._window: deque[np.ndarray] = deque(maxlen=self.params.window_frames)
        self._streak: list[float] = []
        self.converged = False
        self.since: float | None = None  # frame time of the first frame of the settling streak (s)
        self.filtered = (math.nan, math.nan)  # norms (m, rad) of the mean error of the window

    def reset(self) -> None:
        """Forget the window and the streak (the converged flag drops too)."""
        self._window.clear()
        self._streak.clear()
        self.converged = False
        self.since = None
        self.filtered = (math.nan, math.nan)

    def update(self, e: np.ndarray, t: float) -> str:
        """Add the error of the frame captured at ``t`` (s); returns ``"entered"``, ``"left"`` or ``""``."""
        p = self.params
        e = np.asarray(e, dtype=np.float64)
        if e.shape != (6,) or not np.all(np.isfinite(e)):
            self.reset()
            return ""
        self._window.append(e)
        m = np.mean(self._window, axis=0)
        self.filtered = (float(np.linalg.norm(m[:3])), float(np.linalg.norm(m[3:])))
        if self.converged:
            if not p.met(*self.filtered, p.exit_fraction):
                self.converged = False
                self._streak.clear()
                return "left"
            return ""
        if len(self._window) == p.window_frames and p.met(*self.filtered, p.enter_fraction):
            self._streak.append(float(t))
        else:
            self._streak.clear()
        if len(self._streak) >= p.settle_frames:
            self.converged = True
            self.since = self._streak[0]
            return "entered"
        return ""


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
