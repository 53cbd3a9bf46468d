"""Mock joint-velocity arm (Panda limits by default) that checks and records everything.

Time model: the arm runs on a mock clock (``drivers.frame_clock``; shared by
the mocks of one ``BackendContext``). Each executed ``command_velocity(dq)``
is one control period ``dt`` (1 ms): ``q += dq * dt``, and with the default
simulated clock the clock advances by ``dt``. Samples are what count: the
finite differences below always use ``dt``, whatever else moved the clock.

Checks per sample, libfranka style (names are the libfranka error names):

* ``joint_velocity_violation`` / ``non_finite_command``: raised by the base
  class before the sample reaches the arm; recorded here too.
* ``joint_motion_generator_velocity_discontinuity``: ``|dq_k - dq_{k-1}| / dt``
  over ``ddq_max``; ``joint_motion_generator_acceleration_discontinuity``: the
  second difference over ``dddq_max``. With ``discontinuity: raise`` (default)
  the sample is refused, the arm enters the error state and ``LimitViolation``
  is raised; with ``record`` the sample executes and the violation is only
  recorded.
* ``joint_position_limits_violation``: the joint would leave ``[q_min, q_max]``;
  it stops at the limit, the arm enters the error state, ``LimitViolation``.

An error state (from a check or ``faults``) stops the arm at once (``dq = 0``,
a ``"reflex"`` history sample); every ``command_velocity`` raises
``RobotError`` until ``recover()``, after which the arm is at rest.

``stop()`` (and so ``deactivate()`` / ``close()``) decelerates to zero with the
jerk-limited stop every robot backend uses (``drivers.ruckig_velocity.Deceleration``)
within ``stop_scale`` x (acceleration, jerk) limits, one history sample
(``"stop"``) per control period, the last one exactly zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from drivers.device import BackendContext, BackendParams, FixedIdentity
from drivers.errors import LimitViolation, RobotError
from drivers.faults import RobotFaultInjector, RobotFaultParams
from drivers.frame_clock import ClockParam, shared_clock
from drivers.robot import Robot
from drivers.ruckig_velocity import Deceleration, VelocityStep
from drivers.types import PANDA_JOINT_NAMES, PANDA_LIMITS, PANDA_Q_READY, RobotLimits, RobotState

VELOCITY_DISCONTINUITY = "joint_motion_generator_velocity_discontinuity"
ACCELERATION_DISCONTINUITY = "joint_motion_generator_acceleration_discontinuity"
POSITION_LIMITS = "joint_position_limits_violation"
VELOCITY_LIMIT = "joint_velocity_violation"

#: Longest a stop may take (s); a ruckig stop within a Panda's limits ends well under 1 s.
STOP_BOUND_S = 10.0

DEFAULT_SERIAL = "mock-robot-0"
FIRMWARE = "mock-arm-1"


def _floats(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in a)


#: The limits a mock arm may not exceed: the Panda's, per key (unit for messages).
_PANDA_CAPS = {
    "dq_max": (PANDA_LIMITS.dq_max, "rad/s"),
    "ddq_max": (PANDA_LIMITS.ddq_max, "rad/s^2"),
    "dddq_max": (PANDA_LIMITS.dddq_max, "rad/s^3"),
}


def check_within_panda(key: str, values: tuple[float, ...], joint_names: tuple[str, ...] | None) -> None:
    """Refuse velocity / acceleration / jerk limits above the Panda's (``key``: ``dq_max``...).

    A 7-joint arm is compared joint by joint (J1..J7); an arm with another
    number of joints against the Panda's largest value of that limit.

    Raises:
        ValueError: one line naming the key, the entry, its value and the Panda's.
    """
    caps, unit = _PANDA_CAPS[key]
    for i, value in enumerate(values):
        cap = float(caps[i]) if len(values) == len(caps) else float(np.max(caps))
        if value > cap:
            joint = f" ({joint_names[i]})" if joint_names is not None and i < len(joint_names) else ""
            raise ValueError(
                f"{key}[{i}]{joint} = {value:g} {unit} is above the Panda's {cap:g} {unit}; "
                "the mock arm may not be faster than a Panda"
            )


class MockRobotParams(BackendParams):
    """Config keys of the ``mock`` robot (rad, rad/s, rad/s^2, rad/s^3, s); defaults = Panda.

    Velocity, acceleration and jerk limits may be lower than the Panda's, never
    higher (the servo stack scales its smoother to the robot's limits).
    """

    joint_names: tuple[str, ...] = Field(PANDA_JOINT_NAMES, description="Joint names, base to flange.")
    q_min: tuple[float, ...] = Field(_floats(PANDA_LIMITS.q_min), description="Lower position limits (rad).")
    q_max: tuple[float, ...] = Field(_floats(PANDA_LIMITS.q_max), description="Upper position limits (rad).")
    dq_max: tuple[float, ...] = Field(_floats(PANDA_LIMITS.dq_max), description="Velocity limits (rad/s).")
    ddq_max: tuple[float, ...] = Field(
        _floats(PANDA_LIMITS.ddq_max), description="Acceleration limits (rad/s^2)."
    )
    dddq_max: tuple[float, ...] = Field(_floats(PANDA_LIMITS.dddq_max), description="Jerk limits (rad/s^3).")
    q0: tuple[float, ...] = Field(_floats(PANDA_Q_READY), description="Initial joint positions (rad).")
    control_period: float = Field(1e-3, gt=0.0, description="Seconds per command sample.")
    discontinuity: Literal["raise", "record"] = Field(
        "raise", description="On an acceleration/jerk violation: error state + raise, or only record."
    )
    limit_tolerance: float = Field(
        1e-6,
        ge=0.0,
        le=1e-3,
        description="Relative slack on the acceleration/jerk checks (float round-off; at most 1e-3).",
    )
    stop_scale: float = Field(
        0.9, gt=0.0, le=1.0, description="Fraction of the acceleration/jerk limits that stop() uses."
    )
    clock: ClockParam = "sim"
    serial: str = Field(DEFAULT_SERIAL, description="Serial number reported by info().")
    faults: RobotFaultParams = Field(default_factory=RobotFaultParams, description="Fault injection.")

    @field_validator("dq_max", "ddq_max", "dddq_max")
    @classmethod
    def _within_panda(cls, values: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
        assert info.field_name is not None
        check_within_panda(info.field_name, values, info.data.get("joint_names"))
        return values

    @model_validator(mode="after")
    def _check(self) -> MockRobotParams:
        n = len(self.joint_names)
        for name in ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max", "q0"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{name} has {len(getattr(self, name))} entries, expected {n} (one per joint)"
                )
        limits = self.limits()  # raises ValueError on inconsistent limits
        q0 = np.asarray(self.q0)
        if np.any(q0 < limits.q_min) or np.any(q0 > limits.q_max):
            raise ValueError(f"q0 {list(self.q0)} is outside the position limits")
        return self

    def limits(self) -> RobotLimits:
        return RobotLimits(
            q_min=np.asarray(self.q_min, dtype=float),
            q_max=np.asarray(self.q_max, dtype=float),
            dq_max=np.asarray(self.dq_max, dtype=float),
            ddq_max=np.asarray(self.ddq_max, dtype=float),
            dddq_max=np.asarray(self.dddq_max, dtype=float),
        )


@dataclass(frozen=True)
class Violation:
    """One limit violation: libfranka name, sample index, clock time, worst joint, value vs limit."""

    name: str
    k: int
    t: float
    joint: int
    value: float
    limit: float
    raised: bool


@dataclass(frozen=True)
class RobotHistory:
    """Every sample the arm executed, in order (N rows).

    ``kind`` per row: ``"initial"`` (state at open / after recover), ``"command"``,
    ``"stop"``, ``"reflex"`` (error state entered: dq set to 0).
    """

    t: np.ndarray  # (N,) s
    q: np.ndarray  # (N, n) rad
    dq: np.ndarray  # (N, n) rad/s
    kind: np.ndarray  # (N,) str
    dt: float

    @property
    def ddq(self) -> np.ndarray:
        """(N-1, n) finite-difference accelerations (rad/s^2)."""
        return np.diff(self.dq, axis=0) / self.dt

    @property
    def dddq(self) -> np.ndarray:
        """(N-2, n) finite-difference jerks (rad/s^3)."""
        return np.diff(self.dq, n=2, axis=0) / self.dt**2

    def __len__(self) -> int:
        return len(self.t)


class MockRobot(FixedIdentity, Robot):
    """Deterministic joint-velocity arm (see module doc).

    Extra API for tests: ``history()``, ``violations``, ``error_log``,
    ``faults`` (a ``RobotFaultInjector``), ``clock``, ``commands_executed``.
    """

    backend_name = "mock"
    device_model = "Mock arm (Panda limits)"
    default_serial = DEFAULT_SERIAL
    firmware = FIRMWARE
    Params = MockRobotParams
    params: MockRobotParams

    def __init__(self, params: MockRobotParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: MockRobotParams = self.params
        p = self._p
        self._limits = p.limits()
        self._names = tuple(p.joint_names)
        self._dt = p.control_period
        self.clock = shared_clock(p.clock, self.context)
        self.faults = RobotFaultInjector(p.faults)
        self.violations: list[Violation] = []
        self.error_log: list[tuple[float, str]] = []
        self.commands_executed = 0
        self._error: str | None = None
        self._q = np.asarray(p.q0, dtype=np.float64).copy()
        self._dq = np.zeros(self.n_joints)
        self._ddq = np.zeros(self.n_joints)  # last finite-difference acceleration
        self._rows: list[tuple[float, np.ndarray, np.ndarray, str]] = []
        self._reached_backend = False

    # -- properties ----------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> RobotLimits:
        return self._limits

    @property
    def control_period(self) -> float:
        return self._dt

    def _serial(self) -> str:
        return self._p.serial

    # -- lifecycle -----------------------------------------------------------
    def _open(self) -> None:
        if not self._rows:
            self._record("initial")

    def _close(self) -> None:
        pass

    # -- history ---------------------------------------------------------------
    def _record(self, kind: str) -> None:
        self._rows.append((self.clock.now(), self._q.copy(), self._dq.copy(), kind))

    def history(self) -> RobotHistory:
        """All samples so far as arrays (see ``RobotHistory``)."""
        n = self.n_joints
        if not self._rows:
            empty = np.zeros((0, n))
            return RobotHistory(np.zeros(0), empty, empty.copy(), np.zeros(0, dtype=str), self._dt)
        t, q, dq, kind = zip(*self._rows, strict=True)
        return RobotHistory(np.array(t), np.array(q), np.array(dq), np.array(kind), self._dt)

    # -- errors ------------------------------------------------------------------
    def error(self) -> str | None:
        if self._error is None and self._is_open:
            name = self.faults.due_error(None, self.clock.now())
            if name is not None:
                self._set_error(name)
        return self._error

    def _set_error(self, name: str) -> None:
        if self._error is None:
            self._error = name
            self.error_log.append((self.clock.now(), name))
            if np.any(self._dq != 0):
                self._dq = np.zeros(self.n_joints)
                self._record("reflex")
            self._ddq = np.zeros(self.n_joints)

    def recover(self) -> None:
        """Clear the error state; the arm is at rest afterwards."""
        self._require_open()
        if self._error is not None:
            self._error = None
            self._dq = np.zeros(self.n_joints)
            self._ddq = np.zeros(self.n_joints)
            self._record("initial")

    def _violation(self, name: str, joint: int, value: float, limit: float, raised: bool) -> Violation:
        v = Violation(name, len(self._rows), self.clock.now(), joint, value, limit, raised)
        self.violations.append(v)
        return v

    # -- motion ----------------------------------------------------------------
    def command_velocity(self, dq: np.ndarray) -> None:
        """Execute one sample (see ``Robot.command_velocity``); records base-class limit violations too."""
        self._reached_backend = False
        try:
            super().command_velocity(dq)
        except LimitViolation:
            if not self._reached_backend:  # refused by the base-class velocity / finiteness check
                arr = np.asarray(dq, dtype=np.float64)
                over = np.where(np.isfinite(arr), np.abs(arr) - self._limits.dq_max, np.inf)
                j = int(np.argmax(over))
                self._violation(
                    self._error or VELOCITY_LIMIT, j, float(arr[j]), float(self._limits.dq_max[j]), True
                )
            raise

    def _command_velocity(self, dq: np.ndarray) -> None:
        self._reached_backend = True
        name = self.faults.due_error(self.commands_executed, self.clock.now())
        if name is not None:
            self._set_error(name)
            raise RobotError(f"mock robot: {name} (fault injection at command {self.commands_executed})")
        self._step(dq, "command")

    def _step(self, dq: np.ndarray, kind: str) -> None:
        """Check one sample against the limits, then integrate it for one period."""
        lim, dt, tol = self._limits, self._dt, 1.0 + self._p.limit_tolerance
        ddq = (dq - self._dq) / dt
        dddq = (ddq - self._ddq) / dt
        refuse = None
        for name, value, limit in (
            (VELOCITY_DISCONTINUITY, ddq, lim.ddq_max),
            (ACCELERATION_DISCONTINUITY, dddq, lim.dddq_max),
        ):
            ratio = np.abs(value) / limit
            if np.any(ratio > tol):
                j = int(np.argmax(ratio))
                raised = self._p.discontinuity == "raise"
                self._violation(name, j, float(value[j]), float(limit[j]), raised)
                if raised and refuse is None:
                    refuse = (name, j, value[j], limit[j])
        if refuse is not None:
            name, j, value, limit = refuse
            self._set_error(name)
            raise LimitViolation(
                f"{name}: joint {self._names[j]} {value:+.1f} exceeds {limit:.1f} "
                f"({'rad/s^2' if name == VELOCITY_DISCONTINUITY else 'rad/s^3'}) at sample {len(self._rows)}"
            )
        q_new = self._q + dq * dt
        out = (q_new < lim.q_min) | (q_new > lim.q_max)
        if np.any(out):
            j = int(np.argmax(out))
            q_clamped = np.clip(q_new, lim.q_min, lim.q_max)
            self._violation(POSITION_LIMITS, j, float(q_new[j]), float(q_clamped[j]), True)
            self._q = q_clamped
            self._advance()
            self._dq = dq.copy()
            self._record(kind)
            self._set_error(POSITION_LIMITS)
            raise LimitViolation(
                f"{POSITION_LIMITS}: joint {self._names[j]} reached {q_clamped[j]:+.4f} rad "
                f"(limits [{lim.q_min[j]:+.4f}, {lim.q_max[j]:+.4f}])"
            )
        self._q = q_new
        self._ddq = ddq
        self._dq = dq.copy()
        self._advance()
        self._record(kind)
        self.commands_executed += kind == "command"

    def _advance(self) -> None:
        if self.clock.simulated:
            self.clock.sleep(self._dt)

    def _state(self) -> RobotState:
        err = self.error()
        return RobotState(q=self._q.copy(), dq=self._dq.copy(), t=self.clock.now(), error=err)

    def stop(self) -> None:
        """Jerk-limited deceleration to rest (ruckig velocity interface); no-op at rest or in error."""
        self._require_open()
        if self.error() is not None or not np.any(self._dq):
            return
        s, lim = self._p.stop_scale, self._limits
        planner = VelocityStep(lim.dq_max, lim.ddq_max * s, lim.dddq_max * s, self._dt)
        try:
            for dq in Deceleration(planner, self._dq, self._ddq, max_duration_s=STOP_BOUND_S):
                self._step(dq, "stop")
        except RuntimeError as exc:  # ruckig could not plan, or the stop outlasted its bound
            raise RobotError(f"mock robot: the stop failed: {exc}") from exc
