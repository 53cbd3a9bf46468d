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
    """Reading frames failed (timeout, disconnect)."""


class EndReason(_Vocabulary):
    """Why a run ended (a terminal stop; the detail string says more)."""

    CONVERGED = "converged"
    MAX_TIME = "max_time"
    SIGNAL = "signal"
    INTERNAL_ERROR = "internal_error"
    ROBOT_ERROR = "robot_error"


class EventKind(_Vocabulary):
    """Kinds of run-log events."""

    STOP = "stop"
    RESUME = "resume"
    TERMINAL = "terminal"
    NOTE = "note"
    CONVERGED = "converged"
    ROBOT_ERROR = "robot_error"


class CheckLevel(_Vocabulary):
    """Outcome of one pre-flight check."""

    OK = "ok"
    WARNING = "warning"
    ERROR = "error"
