"""The loop's vocabularies: what a frame produced, why the arm holds, how a run ended, what was logged.

All are ``str`` enums: they compare equal to, and serialise as, their value
(``VisionStatus.OK == "ok"``, ``json.dumps`` writes ``"ok"``), so the run
record stays plain text while code compares members, never bare strings.
"""

from __future__ import annotations

from enum import Enum


class _Vocabulary(str, Enum):
    """A ``str`` enum that prints as its value."""

    def __str__(self) -> str:
        return self.value


class VisionStatus(_Vocabulary):
    """What one camera frame produced (:class:`~servo_app.loop.vision.VisionResult`)."""

    OK = "ok"
    """Measured and fused into the target estimate."""
    REACQUIRED = "reacquired"
    """Fused after a reset of the estimate: the control side restarts the law."""
    LOST = "lost"
    """No pose in this frame (the estimator's reason says why)."""
    JUMP = "jump"
    """A pose too far from the estimate's prediction: rejected, the arm holds."""
    REACQUIRING = "reacquiring"
    """A candidate after a jump, not fused until the next frame agrees."""
    OUTLIER = "outlier"
    """Inside the jump limits but outside the target filter's gate: not fused, no stop."""
    ERROR = "error"
    """The estimator raised or returned garbage; treated like LOST."""
    PARTIAL = "partial"
    """No full pose, but the block's colour blob (a partial observation): the image-based
    acquisition phase acts on it; otherwise (after the hand-over, or without acquisition)
    treated like LOST."""

    @property
    def fused(self) -> bool:
        return self in (VisionStatus.OK, VisionStatus.REACQUIRED)


class Hold(_Vocabulary):
    """A recoverable stop: the arm decelerates and waits until the cause clears."""

    LOST = "lost"
    """``servo.safety.lost_frames`` frames in a row without a pose."""
    STALE = "stale"
    """The newest fused pose is older than ``servo.safety.stale_frame_s``."""
    JUMP = "jump"
    """A pose jumped; until the target is re-acquired."""
    CAMERA = "camera"
    """Reading frames failed (timeout, disconnect), or no frame came for the camera-loss time."""
    AGV_LINK = "agv_link"
    """The AGV carrying the target is out of contact (``AGVStatus.link_ok`` false, or no status)."""
    AGV_FAULT = "agv_fault"
    """The AGV reports a fault that is not merely advisory (e-stop, motor, watchdog...)."""


class EndReason(_Vocabulary):
    """Why a run ended (a terminal stop; the detail string says more)."""

    CONVERGED = "converged"
    MAX_TIME = "max_time"
    SIGNAL = "signal"
    OUT_OF_REACH = "out_of_reach"
    """The desired flange position is farther from the shoulder than ``servo.mapping.workspace.reach_m``."""
    OUTSIDE_WORKSPACE = "outside_workspace"
    """At the desired pose the camera or the flange would be outside ``servo.mapping.workspace``."""
    INTERNAL_ERROR = "internal_error"
    ROBOT_ERROR = "robot_error"
    CAMERA_LOST = "camera_lost"
    """The camera failed for longer than ``stale_frame_s`` + the camera-loss grace."""
    PERCEPTION_FAILED = "perception_failed"
    """The perception process died more often than it may be restarted."""
    LOG_WRITE_ERROR = "log_write_error"
    """The run record could not be written (disk full, read-only, I/O error)."""


class RunFailure(_Vocabulary):
    """Why a run that reached its end still failed (the summary's ``failure``; exit status 1)."""

    TARGET_LOST = "target_lost"
    """Frames without the target exceeded ``run.max_lost_fraction``, or the target was lost at the end
    (the last ``servo.safety.lost_frames`` frames had no pose: the arm was holding for it)."""


class EventKind(_Vocabulary):
    """Kinds of run-log events."""

    STOP = "stop"
    RESUME = "resume"
    TERMINAL = "terminal"
    NOTE = "note"
    CONVERGED = "converged"
    ROBOT_ERROR = "robot_error"
    LOG_ERROR = "log_error"
    PERCEPTION_RESTART = "perception_restart"
    ACQUIRING = "acquiring"
    """The image-based acquisition phase started: the colour blob drives the camera."""
    HANDOVER = "handover"
    """The block is in view with a checked pose: the twist blends from the image phase to the law."""
    ACQUIRED = "acquired"
    """The pose law alone drives the camera (hand-over complete, or the whole block seen at once)."""
    UNCONVERGED = "unconverged"
    """The filtered error left the convergence tolerance again (moving target)."""


class CheckLevel(_Vocabulary):
    """Outcome of one pre-flight check."""

    OK = "ok"
    WARNING = "warning"
    ERROR = "error"
