"""Abstract joint-velocity-controlled arm, with a lifecycle that separates "connected" from "may move".

Lifecycle (as ros2_control's hardware components)::

    open()        connected and readable: state(), limits, info(); commands are refused (NotActive)
    activate()    commands allowed: command_velocity() may move the arm
    deactivate()  jerk-limited stop to rest, then commands are refused again
    close()       deactivates first, then disconnects

``deactivate()`` (and so ``close()``) stops the arm whether or not it is still
active: a stop cut short by an exception leaves an inactive arm that may still
move, and the next ``deactivate()`` or ``close()`` brings it to rest.

Pre-flight checks and dry runs work on an open, inactive arm, so no code path
of theirs can move it. The servo stack streams joint velocities at the control
rate (1 kHz on a Panda) through ``command_velocity``; every sample has already
been jerk-limited by the smoother. The backend enforces limits again as a last
line of defence and raises ``LimitViolation`` instead of moving.
"""

from __future__ import annotations

import abc
import logging
from typing import ClassVar

import numpy as np

from drivers.device import Device
from drivers.errors import DriverError, LimitViolation, NotActive, RobotError
from drivers.types import RobotLimits, RobotState

log = logging.getLogger(__name__)


class Robot(Device):
    """A serial arm commanded in joint velocity (rad/s)."""

    #: True for backends that drive a real arm (stricter config and pre-flight rules apply).
    hardware: ClassVar[bool] = False

    _active: bool = False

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

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def is_active(self) -> bool:
        """True between :meth:`activate` and :meth:`deactivate`: commands are accepted."""
        return self._active

    def activate(self) -> None:
        """Allow commands (the arm may move from now on). Idempotent.

        Raises:
            DeviceNotOpen: the arm is not open.
            RobotError: the arm is in an error state (call ``recover()`` first).
        """
        self._require_open()
        if self._active:
            return
        err = self.error()
        if err is not None:
            raise RobotError(
                f"{type(self).__name__} is in error state ({err}); call recover() before activate()"
            )
        self._activate()
        self._active = True

    def deactivate(self) -> None:
        """Jerk-limited stop to rest, then refuse commands. Idempotent; a no-op when not open.

        The stop runs even when the arm is no longer active (``stop()`` of an arm at
        rest does nothing), so an earlier stop cut short is finished here.
        """
        if not self.is_open:
            self._active = False
            return
        was_active = self._active
        try:
            self.stop()
        finally:
            self._active = False
            if was_active:
                self._deactivate()

    def close(self) -> None:
        """Deactivate (stop), then release the device. Idempotent; never raises for the stop.

        A failing stop is logged: callers that must know deactivate explicitly first.
        """
        try:
            self.deactivate()
        except DriverError as exc:
            log.warning("%s: stop before close failed: %s", type(self).__name__, exc)
        finally:
            super().close()

    # -- reading and commanding ------------------------------------------------------------------
    def state(self) -> RobotState:
        """Latest measured joint state (works while inactive)."""
        self._require_open()
        return self._state()

    def command_velocity(self, dq: np.ndarray) -> None:
        """Send one joint-velocity sample (rad/s, length ``n_joints``).

        Raises:
            NotActive: the arm is open but not activated; nothing is sent.
            RobotError: the arm is in an error state (call ``recover()``).
            LimitViolation: ``dq`` is non-finite or over a velocity limit;
                nothing is sent and the arm enters its error state.
        """
        self._require_open()
        if not self._active:
            raise NotActive(
                f"{type(self).__name__} is open but not active; call activate() before commanding"
            )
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

    # -- to implement ------------------------------------------------------------------------
    def _activate(self) -> None:
        """Prepare for motion (e.g. start a robot-clocked control loop); default: nothing."""

    def _deactivate(self) -> None:
        """Release motion resources after the stop; default: nothing."""

    @abc.abstractmethod
    def _state(self) -> RobotState: ...

    @abc.abstractmethod
    def _command_velocity(self, dq: np.ndarray) -> None: ...

    @abc.abstractmethod
    def _set_error(self, name: str) -> None:
        """Enter the error state ``name`` (used by the base-class safety checks)."""
