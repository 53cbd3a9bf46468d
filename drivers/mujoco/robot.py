"""``MujocoRobot`` (backend ``mujoco``): the simulated Panda of the shared ``SimWorld``.

``command_velocity(dq)`` is one 1 ms control sample: the world's joint servos
track ``dq`` and its integral (see ``drivers.mujoco.world``). In lockstep it
also advances physics by one control period; in realtime the physics thread
holds the last sample until the next one.

libfranka-style checks per sample (error names as libfranka's); a failing
sample is not executed, the arm stops where it is and enters the error state
(``RobotError`` on every command until ``recover()``):

* ``joint_velocity_violation`` / ``non_finite_command``: base class;
* ``joint_position_limits_violation``: the reference would leave [q_min, q_max];
* ``joint_reflex``: the arm lags its integrated command by more than
  ``reflex_threshold`` (a collision, or a command beyond the torque limits);
* with ``discontinuity: raise`` (default): ``|dq_k - dq_{k-1}| / dt`` over
  ``ddq_max`` -> ``joint_motion_generator_velocity_discontinuity``, and the
  second difference over ``dddq_max`` ->
  ``joint_motion_generator_acceleration_discontinuity`` (relative slack
  ``limit_tolerance``). ``discontinuity: off`` accepts any step.

``stop()`` -- and so ``deactivate()`` and ``close()`` -- decelerates the
command to rest with the jerk-limited stop every robot backend uses
(``drivers.ruckig_velocity.Deceleration``, within ``stop_scale`` x the
acceleration/jerk limits), one sample per control period (lockstep: each
sample steps the simulation; realtime: paced on the wall clock), then steps or
waits until the simulated arm itself is at rest (|dq| < ``rest_velocity``),
all within ``stop_timeout_s``. ``close()`` of an arm whose stop was cut short
(an exception or Ctrl-C during ``deactivate()``) finishes it from the last
sample sent before letting go of the world. Only an error state holds the arm
at once (``SimWorld.arm_hold``), as a libfranka reflex does. Ground truth (FK,
true q) is on ``world.truth``, not here.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal, NoReturn

import numpy as np
from pydantic import Field

from drivers.device import BackendContext, BackendParams, FixedIdentity
from drivers.errors import DriverError, LimitViolation, RobotError
from drivers.mujoco.backend import SimWorldDevice
from drivers.robot import Robot
from drivers.ruckig_velocity import Deceleration, VelocityStep
from drivers.types import PANDA_JOINT_NAMES, PANDA_LIMITS, RobotLimits, RobotState

if TYPE_CHECKING:
    from drivers.mujoco.world import SimWorld

POSITION_LIMITS = "joint_position_limits_violation"
REFLEX = "joint_reflex"
VELOCITY_DISCONTINUITY = "joint_motion_generator_velocity_discontinuity"
ACCELERATION_DISCONTINUITY = "joint_motion_generator_acceleration_discontinuity"
STOP_TIMEOUT = "stop_timeout"

log = logging.getLogger(__name__)


class MujocoRobotParams(BackendParams):
    """Config keys of the ``mujoco`` robot (servo gains and q0 are in ``sim.arm``).

    The simulated arm always has the Panda's limits (``PANDA_LIMITS``); there is
    no key to raise them, and ``limit_tolerance`` is capped at 1e-3.
    """

    discontinuity: Literal["raise", "off"] = Field(
        "raise", description="raise: refuse samples whose acceleration/jerk exceed the Panda's; off: accept"
    )
    limit_tolerance: float = Field(
        1e-6, ge=0, le=1e-3, description="relative slack on the acceleration/jerk checks (at most 1e-3)"
    )
    stop_scale: float = Field(0.9, gt=0, le=1, description="fraction of acc/jerk limits used by stop()")
    stop_timeout_s: float = Field(
        2.0, gt=0, le=30, description="stop() brings command and arm to rest within this (s) or errs"
    )
    rest_velocity: float = Field(
        1e-3, gt=0, le=0.1, description="the simulated arm is at rest below this joint speed (rad/s)"
    )
    reflex_threshold: float = Field(
        0.05, gt=0, description="stop with joint_reflex when |q_ref - q| exceeds this (rad)"
    )


class MujocoRobot(SimWorldDevice, FixedIdentity, Robot):
    """The simulated Franka Panda (see module doc)."""

    backend_name = "mujoco"
    device_model = "Franka Panda (MuJoCo)"
    default_serial = "sim-panda"
    Params = MujocoRobotParams
    params: MujocoRobotParams

    def __init__(self, params: MujocoRobotParams | None = None, context: BackendContext | None = None):
        super().__init__(params, context)
        self._p: MujocoRobotParams = self.params
        self._error: str | None = None
        self._prev = np.zeros(7)
        self._prev2 = np.zeros(7)
        self._steps_per_sample = 1

    # -- identity / limits -------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return PANDA_JOINT_NAMES

    @property
    def limits(self) -> RobotLimits:
        return PANDA_LIMITS

    # -- lifecycle ---------------------------------------------------------------------
    def _on_attach(self, world: SimWorld) -> None:
        self._steps_per_sample = max(1, round(self.control_period / world.dt))
        self._prev[:] = 0.0
        self._prev2[:] = 0.0

    def _on_detach(self, world: SimWorld) -> None:
        if self._error is None and self._commanding_motion():
            try:  # a stop cut short before close(): finish it, jerk-limited, from the last sample sent
                self._come_to_rest(world)
            except DriverError as exc:
                log.warning("MujocoRobot: stop before close failed: %s", exc)
        world.arm_hold()

    # -- state / errors ------------------------------------------------------------------
    def _state(self) -> RobotState:
        world = self._sim()
        q, dq = world.arm_state()
        return RobotState(q=q, dq=dq, t=world.now(), error=self._error)

    def error(self) -> str | None:
        return self._error

    def _set_error(self, name: str) -> None:
        self._error = name
        self._prev[:] = 0.0
        self._prev2[:] = 0.0
        if self._world is not None:
            self._world.arm_hold()

    def recover(self) -> None:
        self._require_open()
        self._error = None
        self._prev[:] = 0.0
        self._prev2[:] = 0.0
        self._sim().arm_hold()

    # -- commands --------------------------------------------------------------------------
    def _check(self, dq: np.ndarray) -> None:
        world = self._sim()
        lag = world.arm_tracking_error()
        if lag > self._p.reflex_threshold:
            self._set_error(REFLEX)
            raise RobotError(
                f"joint_reflex: the arm lags its command by {lag:.3f} rad "
                f"(> {self._p.reflex_threshold} rad): collision or torque limit; call recover()"
            )
        lim, dt = self.limits, self.control_period
        q_next = world.arm_reference() + dq * (self._steps_per_sample * world.dt)
        self._refuse_if(
            (q_next < lim.q_min) | (q_next > lim.q_max),
            POSITION_LIMITS,
            lambda j: (
                f"joint {self.joint_names[j]} would reach {q_next[j]:+.4f} rad, outside "
                f"[{lim.q_min[j]:+.4f}, {lim.q_max[j]:+.4f}] rad"
            ),
        )
        if self._p.discontinuity == "off":
            return
        slack = 1.0 + self._p.limit_tolerance
        acc = (dq - self._prev) / dt
        self._refuse_if(
            np.abs(acc) > lim.ddq_max * slack,
            VELOCITY_DISCONTINUITY,
            lambda j: (
                f"joint {self.joint_names[j]} acceleration {acc[j]:+.2f} rad/s^2 exceeds "
                f"{lim.ddq_max[j]:.2f} rad/s^2 (velocity step between samples)"
            ),
        )
        jerk = (dq - 2.0 * self._prev + self._prev2) / dt**2
        self._refuse_if(
            np.abs(jerk) > lim.dddq_max * slack,
            ACCELERATION_DISCONTINUITY,
            lambda j: (
                f"joint {self.joint_names[j]} jerk {jerk[j]:+.1f} rad/s^3 exceeds "
                f"{lim.dddq_max[j]:.1f} rad/s^3"
            ),
        )

    def _refuse_if(self, bad: np.ndarray, error: str, message: Callable[[int], str]) -> None:
        """Refuse the sample if any joint is ``bad`` (bool per joint).

        Enters the error state ``error`` and raises ``LimitViolation(message(j))``
        for the first bad joint ``j``; does nothing when no joint is bad.
        """
        if bad.any():
            j = int(np.argmax(bad))
            self._set_error(error)
            raise LimitViolation(message(j))

    def _command_velocity(self, dq: np.ndarray) -> None:
        self._check(dq)
        self._send(dq)

    def _send(self, dq: np.ndarray) -> None:
        world = self._sim()
        world.arm_command(dq, steps=self._steps_per_sample if world.lockstep else 0)
        self._prev2[:] = self._prev
        self._prev[:] = dq

    def stop(self) -> None:
        """Decelerate to rest (jerk-limited); returns when the command is zero and the arm at rest.

        No-op in an error state (the arm is already held). Raises ``RobotError``
        (error state ``stop_timeout``, arm held) if the arm is not at rest within
        ``stop_timeout_s``.
        """
        self._require_open()
        if self._error is not None:
            return
        self._come_to_rest(self._sim())

    def _commanding_motion(self) -> bool:
        """True unless the last two samples sent are exact zeros (the command is at rest)."""
        return bool(np.any(self._prev) or np.any(self._prev2))

    def _deceleration(self) -> Deceleration:
        """The jerk-limited stop from the last two samples sent (``done`` already if they are at rest)."""
        p, dt, lim = self._p, self.control_period, self.limits
        planner = VelocityStep(lim.dq_max, lim.ddq_max * p.stop_scale, lim.dddq_max * p.stop_scale, dt)
        acceleration = (self._prev - self._prev2) / dt
        return Deceleration(planner, self._prev, acceleration, max_duration_s=p.stop_timeout_s)

    def _come_to_rest(self, world: SimWorld) -> None:
        """The stop: the command decelerates to zero, then the simulated arm settles, within the timeout.

        Every control period of the stop is one sample sent (the deceleration, then
        zeros while the arm settles): in lockstep each steps the simulation, in
        realtime each is paced on the wall clock. At most ``stop_timeout_s /
        control_period`` of them; past that the arm is held in the error state
        ``stop_timeout``.
        """
        p, dt = self._p, self.control_period
        budget = max(1, math.ceil(p.stop_timeout_s / dt))  # control periods
        pace = _Pacer(dt, world.lockstep)
        decel = self._deceleration()
        used = 0
        try:
            for dq in decel:
                self._send(dq)
                pace.wait()
                used += 1
        except RuntimeError as exc:  # the deceleration outlasted the whole budget
            self._stop_timeout(str(exc))
        zero = np.zeros(7)
        while used < budget:
            settled = float(np.max(np.abs(world.arm_state()[1]))) < p.rest_velocity
            if settled and not self._commanding_motion():
                return
            self._send(zero)  # the command at rest: the last two samples are exact zeros
            pace.wait()
            used += 1
        self._stop_timeout(f"{float(np.max(np.abs(world.arm_state()[1]))):.2g} rad/s")

    def _stop_timeout(self, detail: str) -> NoReturn:
        """Hold the arm in the error state ``stop_timeout`` and raise ``RobotError``."""
        self._set_error(STOP_TIMEOUT)
        raise RobotError(
            f"stop_timeout: the simulated arm is not at rest {self._p.stop_timeout_s} s after stop() "
            f"({detail}); it is held; call recover()"
        )


class _Pacer:
    """Waits out one control period ``dt`` (s) per call on the wall clock (realtime); no-op in lockstep."""

    def __init__(self, dt: float, lockstep: bool) -> None:
        self._dt, self._lockstep = dt, lockstep
        self._next = time.monotonic()

    def wait(self) -> None:
        if self._lockstep:
            return
        self._next += self._dt
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
