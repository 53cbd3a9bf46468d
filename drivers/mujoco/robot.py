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

``stop()`` decelerates to rest with a ruckig velocity-interface profile
within ``stop_scale`` x the acceleration/jerk limits. Ground truth (FK, true
q) is on ``world.truth``, not here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import Field

from drivers.device import BackendContext, BackendParams, FixedIdentity
from drivers.errors import LimitViolation, RobotError
from drivers.mujoco.backend import SimWorldDevice
from drivers.robot import Robot
from drivers.types import PANDA_JOINT_NAMES, PANDA_LIMITS, RobotLimits, RobotState

if TYPE_CHECKING:
    from drivers.mujoco.world import SimWorld

POSITION_LIMITS = "joint_position_limits_violation"
REFLEX = "joint_reflex"
VELOCITY_DISCONTINUITY = "joint_motion_generator_velocity_discontinuity"
ACCELERATION_DISCONTINUITY = "joint_motion_generator_acceleration_discontinuity"


class MujocoRobotParams(BackendParams):
    """Config keys of the ``mujoco`` robot (servo gains and q0 are in ``sim.arm``)."""

    discontinuity: Literal["raise", "off"] = Field(
        "raise", description="raise: refuse samples whose acceleration/jerk exceed the Panda's; off: accept"
    )
    limit_tolerance: float = Field(1e-6, ge=0, description="relative slack on the acceleration/jerk checks")
    stop_scale: float = Field(0.9, gt=0, le=1, description="fraction of acc/jerk limits used by stop()")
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
        if np.any(bad):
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
        """Decelerate to rest (jerk-limited ruckig profile); returns when the command is zero."""
        self._require_open()
        if self._error is not None:
            return
        from ruckig import OutputParameter, Result, Ruckig

        from drivers.ruckig_velocity import velocity_input

        dt, lim, s = self.control_period, self.limits, self._p.stop_scale
        otg, out = Ruckig(7, dt), OutputParameter(7)
        inp = velocity_input(lim.dq_max, lim.ddq_max * s, lim.dddq_max * s)  # target: rest
        world = self._sim()
        inp.current_position = world.arm_reference().tolist()
        inp.current_velocity = self._prev.tolist()
        inp.current_acceleration = ((self._prev - self._prev2) / dt).tolist()
        next_t = time.monotonic()
        for _ in range(100000):
            res = otg.update(inp, out)
            self._send(np.asarray(out.new_velocity))
            out.pass_to_input(inp)
            if not world.lockstep:
                next_t += dt
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if res != Result.Working:
                break
        self._send(np.zeros(7))
