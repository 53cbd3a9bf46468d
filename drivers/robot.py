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

Two kinds of arm (``Robot.command_mode``):

``"velocity"`` (``Robot``)
    The device takes joint velocities (rad/s) once per ``control_period``
    (libfranka, the MuJoCo and mock arms). ``command_velocity`` is the only
    motion command.

``"position"`` (``PositionRobot``)
    The device takes joint position set-points (rad), e.g. hobby servos behind
    a pulse-width controller (``drivers.ssc32``). Such an arm still accepts the
    servo stack's velocity stream: ``command_velocity(dq)`` integrates each
    jerk-limited sample over one ``control_period`` into the set-point,
    ``q_set += dq * control_period`` (the integral ``q0 + dt * cumsum(stream)``
    the stack already uses for its position checks), refuses a set-point
    outside ``[q_min, q_max]`` and hands it to the device. So the loop keeps
    one smoother and drives either kind the same way, provided it calls at the
    arm's ``control_period``. ``command_position(q)`` is the native command
    for callers that hold positions: ``q`` is to be reached one
    ``control_period`` later, so a step is limited to ``dq_max * control_period``.
    ``stop()`` runs the same jerk-limited deceleration as every other backend
    (``drivers.ruckig_velocity.Deceleration``), integrated into set-points and
    paced on the wall clock, one per ``control_period``. A position arm
    without encoders reports its commanded set-point as ``state().q``.
"""

from __future__ import annotations

import abc
import logging
import time
from typing import ClassVar, Literal

import numpy as np

from drivers.device import BackendParams, Device
from drivers.errors import DriverError, LimitViolation, NotActive, RobotError
from drivers.types import RobotLimits, RobotState

log = logging.getLogger(__name__)

#: How an arm is commanded (see the module docstring).
CommandMode = Literal["velocity", "position"]

#: libfranka-style error names the base classes set.
VELOCITY_LIMIT = "joint_velocity_violation"
POSITION_LIMITS = "joint_position_limits_violation"
NON_FINITE = "non_finite_command"


class Robot(Device):
    """A serial arm driven by a joint-velocity stream (rad/s); ``command_mode`` says what the device takes."""

    #: True for backends that drive a real arm (stricter config and pre-flight rules apply).
    hardware: ClassVar[bool] = False
    #: ``"velocity"``: the device takes joint velocities; ``"position"``: set-points (``PositionRobot``).
    command_mode: ClassVar[CommandMode] = "velocity"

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

    @classmethod
    def control_period_of(cls, params: BackendParams | None) -> float:
        """``control_period`` of an arm built with ``params``, without building it (config checks)."""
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
        if not np.isfinite(dq).all():
            self._set_error(NON_FINITE)
            raise LimitViolation(f"non-finite joint velocity command {dq}")
        over = np.abs(dq) > self.limits.dq_max * (1 + 1e-9)
        if over.any():
            j = int(np.argmax(over))
            self._set_error(VELOCITY_LIMIT)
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


class PositionRobot(Robot):
    """An arm commanded in joint position set-points (rad) that also follows the velocity stream.

    See the module docstring. Subclasses implement :meth:`_command_position`
    (send one set-point; may decimate to the device's own rate), call
    :meth:`_reset_setpoint` when the set-point is known (on open, after a
    re-synchronisation), and may override :meth:`_end_of_stop` (make sure the
    final set-point reached the device). ``stop_scale`` is the fraction of the
    acceleration and jerk limits ``stop()`` decelerates with.
    """

    command_mode: ClassVar[CommandMode] = "position"
    #: Fraction of the acceleration / jerk limits used by ``stop()``.
    stop_scale: float = 0.9
    #: Longest a stop may take (s); a ruckig stop within an arm's limits ends well within it.
    stop_bound_s: float = 10.0

    _q_set: np.ndarray
    _dq_set: np.ndarray
    _ddq_set: np.ndarray

    def _reset_setpoint(self, q: np.ndarray) -> None:
        """Make ``q`` (rad) the current set-point, at rest."""
        self._q_set = np.array(q, dtype=np.float64)
        self._dq_set = np.zeros(len(self._q_set))
        self._ddq_set = np.zeros(len(self._q_set))

    @property
    def setpoint(self) -> np.ndarray:
        """The current joint set-point (rad): the last position handed to the device."""
        return self._q_set.copy()

    def command_position(self, q: np.ndarray) -> None:
        """Send one joint-position set-point (rad, length ``n_joints``), reached one ``control_period`` later.

        Raises:
            NotActive: the arm is open but not activated; nothing is sent.
            RobotError: the arm is in an error state (call ``recover()``).
            LimitViolation: ``q`` is non-finite, outside ``[q_min, q_max]`` or further from the
                current set-point than ``dq_max * control_period``; nothing is sent and the arm
                enters its error state.
        """
        q = self._check_command(q, "q")
        if not np.all(np.isfinite(q)):
            self._set_error(NON_FINITE)
            raise LimitViolation(f"non-finite joint position command {q}")
        dt = self.control_period
        step = np.abs(q - self._q_set) / dt
        over = step > self.limits.dq_max * (1 + 1e-9)
        if np.any(over):
            j = int(np.argmax(over))
            self._set_error(VELOCITY_LIMIT)
            raise LimitViolation(
                f"joint {self.joint_names[j]} set-point step {q[j] - self._q_set[j]:+.5f} rad in "
                f"{dt:g} s ({step[j]:.4f} rad/s) exceeds limit {self.limits.dq_max[j]:.4f} rad/s"
            )
        self._move_to(q, (q - self._q_set) / dt)

    def _check_command(self, x: np.ndarray, name: str) -> np.ndarray:
        """The checks every motion command shares: open, active, shape, no error state."""
        self._require_open()
        if not self._active:
            raise NotActive(
                f"{type(self).__name__} is open but not active; call activate() before commanding"
            )
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_joints,):
            raise ValueError(f"{name} must have shape ({self.n_joints},), got {x.shape}")
        err = self.error()
        if err is not None:
            raise RobotError(f"{type(self).__name__} is in error state ({err}); call recover()")
        return x

    def _command_velocity(self, dq: np.ndarray) -> None:
        """The velocity adapter: integrate ``dq`` (rad/s) over one period into the next set-point."""
        self._move_to(self._q_set + dq * self.control_period, dq)

    def _move_to(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Refuse a set-point outside the position limits, else send it and keep (q, dq, ddq)."""
        lim = self.limits
        out = (q < lim.q_min) | (q > lim.q_max)
        if np.any(out):
            j = int(np.argmax(out))
            self._set_error(POSITION_LIMITS)
            raise LimitViolation(
                f"{POSITION_LIMITS}: joint {self.joint_names[j]} set-point {q[j]:+.4f} rad is outside "
                f"[{lim.q_min[j]:+.4f}, {lim.q_max[j]:+.4f}] rad; nothing was sent"
            )
        self._command_position(q)  # raises on a device fault: the set-point stays the last one sent
        self._ddq_set = (dq - self._dq_set) / self.control_period
        self._dq_set = np.array(dq, dtype=np.float64)
        self._q_set = np.array(q, dtype=np.float64)

    def stop(self) -> None:
        """Jerk-limited deceleration to rest, one set-point per ``control_period`` of wall time.

        A no-op at rest or in an error state (the device then holds its last set-point).
        Set-points that would leave the position limits are clipped to them.

        Raises:
            RobotError: the deceleration could not be planned or outlasted ``stop_bound_s``.
            DriverError: the device failed while stopping (it holds its last set-point).
        """
        from drivers.ruckig_velocity import Deceleration, VelocityStep  # ruckig only when stopping

        self._require_open()
        if self.error() is not None or not np.any(self._dq_set):
            return
        lim, s, dt = self.limits, self.stop_scale, self.control_period
        planner = VelocityStep(lim.dq_max, lim.ddq_max * s, lim.dddq_max * s, dt)
        t_next = time.monotonic()
        try:
            for dq in Deceleration(planner, self._dq_set, self._ddq_set, max_duration_s=self.stop_bound_s):
                t_next += dt
                q = np.clip(self._q_set + dq * dt, lim.q_min, lim.q_max)
                self._command_position(q)
                self._ddq_set = (dq - self._dq_set) / dt
                self._dq_set, self._q_set = dq, q
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        except RuntimeError as exc:  # ruckig could not plan, or the stop outlasted its bound
            raise RobotError(f"{type(self).__name__}: the stop failed: {exc}") from exc
        self._ddq_set = np.zeros(self.n_joints)
        self._end_of_stop()

    # -- to implement ------------------------------------------------------------------------
    @abc.abstractmethod
    def _command_position(self, q: np.ndarray) -> None:
        """Hand one checked set-point (rad) to the device (it may send only every k-th one)."""

    def _end_of_stop(self) -> None:
        """After the last sample of a stop: make sure the device got the final set-point; default nothing."""
