"""Abstract joint-velocity-controlled arm.

The servo stack streams joint velocities at the control rate (1 kHz on a
Panda) through ``command_velocity``; every sample has already been
jerk-limited by the smoother. The backend enforces limits again as a last
line of defence and raises ``LimitViolation`` instead of moving.
"""

from __future__ import annotations

import abc

import numpy as np

from drivers.device import Device
from drivers.errors import LimitViolation, RobotError
from drivers.types import RobotLimits, RobotState


class Robot(Device):
    """A serial arm commanded in joint velocity (rad/s)."""

    @property
    @abc.abstractmethod
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    @abc.abstractmethod
    def limits(self) -> RobotLimits: ...

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def control_period(self) -> float:
        """Seconds between two ``command_velocity`` calls the device expects."""
        return 1e-3

    def state(self) -> RobotState:
        """Latest measured joint state."""
        self._require_open()
        return self._state()

    def command_velocity(self, dq: np.ndarray) -> None:
        """Send one joint-velocity sample (rad/s, length ``n_joints``).

        Raises:
            RobotError: the arm is in an error state (call ``recover()``).
            LimitViolation: ``dq`` is non-finite or over a velocity limit;
                nothing is sent and the arm enters its error state.
        """
        self._require_open()
        dq = np.asarray(dq, dtype=np.float64)
        if dq.shape != (self.n_joints,):
            raise ValueError(f"dq must have shape ({self.n_joints},), got {dq.shape}")
        err = self.error()
        if err is not None:
            raise RobotError(f"{type(self).__name__} is in error state ({err}); call recover()")
        if not np.all(np.isfinite(dq)):
            self._set_error("non_finite_command")
            raise LimitViolation(f"non-finite joint velocity command {dq}")
        over = np.abs(dq) > self.limits.dq_max * (1 + 1e-9)
        if np.any(over):
            j = int(np.argmax(over))
            self._set_error("joint_velocity_violation")
            raise LimitViolation(
                f"joint {self.joint_names[j]} velocity {dq[j]:+.4f} rad/s exceeds "
                f"limit {self.limits.dq_max[j]:.4f} rad/s"
            )
        self._command_velocity(dq)

    @abc.abstractmethod
    def stop(self) -> None:
        """Bring the arm to rest with a jerk-limited deceleration; blocks until stopped."""

    @abc.abstractmethod
    def error(self) -> str | None:
        """Current error name (libfranka style), or ``None`` when healthy."""

    @abc.abstractmethod
    def recover(self) -> None:
        """Clear a recoverable error state (like ``franka::Robot::automaticErrorRecovery``)."""

    @abc.abstractmethod
    def _state(self) -> RobotState: ...

    @abc.abstractmethod
    def _command_velocity(self, dq: np.ndarray) -> None: ...

    @abc.abstractmethod
    def _set_error(self, name: str) -> None:
        """Enter the error state ``name`` (used by the base-class safety checks)."""
