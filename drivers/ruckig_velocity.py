"""Ruckig's velocity interface, shared by every jerk-limited joint-velocity generator.

Ruckig's velocity interface plans a profile from the current (velocity,
acceleration) to a target (velocity, acceleration) within acceleration and
jerk limits; positions are integrated along but never limited, and the
velocity limit is *not* enforced (callers keep their targets inside it).

* :func:`velocity_input`: the ``ruckig.InputParameter`` set-up itself;
* :class:`VelocityStep`: one re-planned step per control cycle (the Franka
  backends' stream follower, the stops below);
* :class:`Deceleration`: the jerk-limited stop to rest, one sample per cycle.
  Every robot backend stops with it: the Franka backends inside their 1 kHz
  loop (``drivers.velocity_follower``), the MuJoCo and mock arms in ``stop()``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import ruckig
from numpy.typing import ArrayLike

#: A profile whose every joint is below this speed (rad/s) ...
REST_VELOCITY = 1e-9
#: ... and below this acceleration (rad/s^2) is at rest; its velocity is then set to exact zero.
REST_ACCELERATION = 1e-6


def velocity_input(
    max_velocity: ArrayLike, max_acceleration: ArrayLike, max_jerk: ArrayLike
) -> ruckig.InputParameter:
    """A velocity-interface ``ruckig.InputParameter`` with one degree of freedom per limit entry.

    Args:
        max_velocity: per-joint velocity limits (rad/s).
        max_acceleration: per-joint acceleration limits (rad/s^2).
        max_jerk: per-joint jerk limits (rad/s^3).

    Returns:
        The input at rest at position 0 (rad) with a target of zero velocity and
        acceleration; callers set the current state and target they plan from.
    """
    v_max = np.asarray(max_velocity, dtype=float)
    n = len(v_max)
    inp = ruckig.InputParameter(n)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.max_velocity = v_max.tolist()
    inp.max_acceleration = np.asarray(max_acceleration, dtype=float).tolist()
    inp.max_jerk = np.asarray(max_jerk, dtype=float).tolist()
    inp.current_position = [0.0] * n
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    return inp


def at_rest(velocity: np.ndarray, acceleration: np.ndarray) -> bool:
    """True when every joint is below ``REST_VELOCITY`` (rad/s) and ``REST_ACCELERATION`` (rad/s^2)."""
    return bool(np.all(np.abs(velocity) < REST_VELOCITY) and np.all(np.abs(acceleration) < REST_ACCELERATION))


class VelocityStep:
    """One jerk-limited step per control cycle towards a target velocity, re-planned every cycle.

    Each :meth:`step` plans the time-optimal profile from the current state to
    the target and returns the state one cycle ``dt`` later, so a target that
    changes from cycle to cycle is followed without a jump. The current
    acceleration and the targets are clipped to the limits first, and the new
    velocity is clipped to ``max_velocity`` (ruckig's velocity interface does
    not enforce it). Over one cycle the finite-difference acceleration changes
    by at most ``max_jerk * dt`` from the acceleration the step started from.

    A joint whose target is rest and whose new state is below ``REST_VELOCITY``
    and ``REST_ACCELERATION`` is set exactly to rest (ruckig otherwise leaves
    residues such as 1e-138 rad/s that never reach zero); that moves its
    velocity by less than ``REST_VELOCITY``, once.

    Args:
        max_velocity: per-joint velocity limits (rad/s).
        max_acceleration: per-joint acceleration limits (rad/s^2).
        max_jerk: per-joint jerk limits (rad/s^3).
        dt: control cycle (s).
    """

    def __init__(
        self, max_velocity: ArrayLike, max_acceleration: ArrayLike, max_jerk: ArrayLike, dt: float
    ) -> None:
        self.max_velocity = np.asarray(max_velocity, dtype=float).copy()
        self.max_acceleration = np.asarray(max_acceleration, dtype=float).copy()
        self.max_jerk = np.asarray(max_jerk, dtype=float).copy()
        self.dt = float(dt)
        self.n = len(self.max_velocity)
        self._otg = ruckig.Ruckig(self.n, self.dt)
        self._inp = velocity_input(self.max_velocity, self.max_acceleration, self.max_jerk)
        self._out = ruckig.OutputParameter(self.n)

    def step(
        self,
        velocity: np.ndarray,
        acceleration: np.ndarray,
        target_velocity: np.ndarray,
        target_acceleration: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The state one cycle later: ``(velocity rad/s, instantaneous acceleration rad/s^2)``.

        Args:
            velocity: current joint velocities (rad/s).
            acceleration: current joint accelerations (rad/s^2).
            target_velocity: velocities to reach (rad/s).
            target_acceleration: accelerations to reach with them (rad/s^2; default zero). A target
                that cannot be reached is replaced by zero acceleration, which always can.

        Raises:
            RuntimeError: ruckig could not plan even towards zero acceleration.
        """
        a_max, v_max = self.max_acceleration, self.max_velocity
        inp, out = self._inp, self._out
        inp.current_velocity = np.asarray(velocity, dtype=float).tolist()
        inp.current_acceleration = np.clip(acceleration, -a_max, a_max).tolist()
        inp.target_velocity = np.clip(target_velocity, -v_max, v_max).tolist()
        a_target = np.zeros(self.n) if target_acceleration is None else target_acceleration
        inp.target_acceleration = np.clip(a_target, -a_max, a_max).tolist()
        result = self._otg.update(inp, out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            inp.target_acceleration = [0.0] * self.n
            result = self._otg.update(inp, out)
            if result not in (ruckig.Result.Working, ruckig.Result.Finished):
                raise RuntimeError(f"ruckig failed ({result}) from v={velocity}, a={acceleration}")
        v_new = np.clip(np.asarray(out.new_velocity, dtype=float), -v_max, v_max)
        a_new = np.clip(np.asarray(out.new_acceleration, dtype=float), -a_max, a_max)
        settled = (
            (np.asarray(inp.target_velocity) == 0.0)
            & (np.asarray(inp.target_acceleration) == 0.0)
            & (np.abs(v_new) < REST_VELOCITY)
            & (np.abs(a_new) < REST_ACCELERATION)
        )
        v_new[settled] = 0.0
        a_new[settled] = 0.0
        return v_new, a_new


class Deceleration:
    """The jerk-limited stop to rest from a moving state, one velocity sample per cycle.

    Iterating yields the samples (rad/s) of the time-optimal deceleration that
    ``planner`` allows; the last one is exactly zero on every joint (the
    profile is snapped to zero once it is below ``REST_VELOCITY`` /
    ``REST_ACCELERATION``). A state already at rest yields one zero sample if
    its velocity was not exactly zero, else nothing.

    Args:
        planner: the limits and cycle of the stop (rad/s, rad/s^2, rad/s^3, s).
        velocity: joint velocities when the stop starts (rad/s).
        acceleration: joint accelerations when the stop starts (rad/s^2); clipped to the
            planner's acceleration limit.
        max_duration_s: longest the stop may take (s); ``None``: no bound. A profile that is
            not at rest by then raises ``RuntimeError`` (a ruckig stop ends in well under a
            second at a Panda's limits, so this only guards against a planner fault).
    """

    def __init__(
        self,
        planner: VelocityStep,
        velocity: ArrayLike,
        acceleration: ArrayLike,
        max_duration_s: float | None = None,
    ) -> None:
        self._planner = planner
        self._v = np.array(velocity, dtype=float)
        self._a = np.array(acceleration, dtype=float)
        self._zero = np.zeros(planner.n)
        self._left = math.inf if max_duration_s is None else math.ceil(max_duration_s / planner.dt)
        self.done = at_rest(self._v, self._a) and not np.any(self._v)
        self.samples = 0

    def __iter__(self) -> Iterator[np.ndarray]:
        while not self.done:
            yield self.next()

    def next(self) -> np.ndarray:
        """The next sample (rad/s); ``done`` turns True with the final, exactly zero one.

        Raises:
            RuntimeError: called after ``done``, or the stop outlasted ``max_duration_s``.
        """
        if self.done:
            raise RuntimeError("the deceleration is already at rest")
        if self.samples >= self._left:
            raise RuntimeError(f"not at rest after {self.samples} cycles: v={self._v}, a={self._a}")
        self.samples += 1
        if not at_rest(self._v, self._a):
            self._v, self._a = self._planner.step(self._v, self._a, self._zero)
        if at_rest(self._v, self._a):
            self._v, self._a = self._zero.copy(), self._zero.copy()
            self.done = True
        return self._v.copy()
