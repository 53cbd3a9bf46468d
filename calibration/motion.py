"""Moving the arm between calibration poses through the ``drivers.Robot`` interface.

:func:`move_to` streams one joint-velocity sample per control period along a
ruckig rest-to-rest trajectory (position interface) to the goal, at a
fraction of the arm's velocity/acceleration/jerk limits, so every sample
meets the Panda's rate limits; then it holds still (zero velocity) for
``settle_s`` so the camera sees a stationary scene, and trims the remaining
error with a short joint-space P-controller (velocity-, acceleration- and
jerk-limited like the rest) when the arm lags its command (MuJoCo servos).

With a simulated clock (mock robot, MuJoCo lockstep) each command advances
simulated time and nothing sleeps; against a real-time clock the loop paces
itself on ``time.monotonic()``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from drivers.robot import Robot

__all__ = ["MoveResult", "is_realtime", "move_to"]


@dataclass(frozen=True)
class MoveResult:
    """Where the arm ended (rad), how far from the goal (rad, max over joints), time (s), samples sent."""

    q: np.ndarray
    error_rad: float
    duration_s: float
    n_commands: int


def is_realtime(robot: Robot) -> bool:
    """True when ``robot`` runs on the wall clock (commands must be paced at its control period)."""
    clock = getattr(robot, "clock", None)
    if clock is not None and hasattr(clock, "simulated"):
        return not bool(clock.simulated)
    world = getattr(robot, "world", None)
    if world is not None and hasattr(world, "lockstep"):
        return not bool(world.lockstep)
    return True


class _Pacer:
    def __init__(self, period: float, realtime: bool) -> None:
        self.period, self.realtime = period, realtime
        self.next = time.monotonic() + period

    def wait(self) -> None:
        if not self.realtime:
            return
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self.next += self.period


def move_to(
    robot: Robot,
    q_goal: np.ndarray,
    *,
    speed_factor: float = 0.2,
    settle_s: float = 0.3,
    tolerance_rad: float = 2e-3,
    max_trim_s: float = 2.0,
) -> MoveResult:
    """Drive ``robot`` to ``q_goal`` (rad) and stop there (see module doc).

    Raises ``drivers.errors.RobotError`` from the robot (the arm is then in its
    error state) and ``ValueError`` for a goal outside the joint limits.
    """
    if not 0.0 < speed_factor <= 1.0:
        raise ValueError(f"speed_factor must be in (0, 1], got {speed_factor}")
    lim = robot.limits.scaled(speed_factor)
    q_goal = np.asarray(q_goal, dtype=np.float64)
    if q_goal.shape != (robot.n_joints,):
        raise ValueError(f"q_goal must have shape ({robot.n_joints},), got {q_goal.shape}")
    if np.any(q_goal < lim.q_min) or np.any(q_goal > lim.q_max):
        raise ValueError(f"goal {np.round(q_goal, 4).tolist()} is outside the joint limits")
    dt = robot.control_period
    n = robot.n_joints
    pacer = _Pacer(dt, is_realtime(robot))
    state = robot.state()
    otg, inp, out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
    inp.current_position = state.q.tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = q_goal.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = lim.dq_max.tolist()
    inp.max_acceleration = lim.ddq_max.tolist()
    inp.max_jerk = lim.dddq_max.tolist()
    sent = 0
    t0 = time.monotonic()
    while True:
        res = otg.update(inp, out)
        if res not in (Result.Working, Result.Finished):
            raise ValueError(f"ruckig could not plan the move ({res})")
        dq = np.zeros(n) if res == Result.Finished else np.asarray(out.new_velocity, dtype=np.float64)
        pacer.wait()
        robot.command_velocity(dq)
        sent += 1
        if res == Result.Finished:
            break
        out.pass_to_input(inp)
    sent += _hold(robot, pacer, settle_s)
    sent += _trim(robot, pacer, q_goal, lim, tolerance_rad, max_trim_s)
    q = robot.state().q
    return MoveResult(q, float(np.max(np.abs(q - q_goal))), time.monotonic() - t0, sent)


def _hold(robot: Robot, pacer: _Pacer, seconds: float) -> int:
    zero = np.zeros(robot.n_joints)
    k = round(seconds / robot.control_period)
    for _ in range(k):
        pacer.wait()
        robot.command_velocity(zero)
    return k


def _trim(robot: Robot, pacer: _Pacer, q_goal: np.ndarray, lim, tol: float, max_s: float) -> int:
    """Joint P-control on the remaining error, through ruckig's velocity interface (rate-limited)."""
    q = robot.state().q
    if np.max(np.abs(q - q_goal)) <= tol:
        return 0
    n, dt = robot.n_joints, robot.control_period
    otg, inp, out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)

    inp.control_interface = ControlInterface.Velocity
    inp.current_position = q.tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.max_acceleration = lim.ddq_max.tolist()
    inp.max_jerk = lim.dddq_max.tolist()
    inp.target_acceleration = [0.0] * n
    gain, sent = 2.0, 0  # 1/s
    for _ in range(round(max_s / dt)):
        q = robot.state().q
        err = q_goal - q
        if np.max(np.abs(err)) <= tol and np.max(np.abs(inp.current_velocity)) < 1e-3:
            break
        inp.target_velocity = np.clip(gain * err, -lim.dq_max, lim.dq_max).tolist()
        res = otg.update(inp, out)
        if res not in (Result.Working, Result.Finished):
            break
        dq = np.clip(np.asarray(out.new_velocity, dtype=np.float64), -lim.dq_max, lim.dq_max)
        pacer.wait()
        robot.command_velocity(dq)
        sent += 1
        out.pass_to_input(inp)
    # Come to rest within the limits.
    inp.target_velocity = [0.0] * n
    while True:
        res = otg.update(inp, out)
        done = res == Result.Finished
        dq = np.zeros(n) if done else np.asarray(out.new_velocity, dtype=np.float64)
        pacer.wait()
        robot.command_velocity(dq)
        sent += 1
        if done or res != Result.Working:
            break
        out.pass_to_input(inp)
    return sent
