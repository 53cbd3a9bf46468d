"""Odometry of a differential-drive AGV from its two wheel encoders.

Frames and units as in ``drivers.agv_kinematics``: the pose (x, y m, theta rad)
is in the odometry frame fixed at the start pose; v (m/s), omega (rad/s) in
the body frame. Encoder counts are signed steps, forward positive.
"""

from __future__ import annotations

from collections import deque

from drivers.agv_kinematics import arc_step, body_twist


class WheelOdometer:
    """Integrates encoder step counts into a pose and measures wheel speeds over a time window.

    Args:
        metres_per_step: ground distance (m) of one encoder step.
        track_m: distance between the wheels' contact points (m).
        window_s: the measured speeds are the mean over the last ``window_s`` s.
    """

    def __init__(self, metres_per_step: float, track_m: float, window_s: float = 0.1) -> None:
        self.metres_per_step = metres_per_step
        self.track_m = track_m
        self.window_s = window_s
        self.x = self.y = self.theta = 0.0
        self.wheel_v: tuple[float, float] = (0.0, 0.0)  # measured (left, right) ground speeds, m/s
        self._steps: tuple[int, int] | None = None
        self._history: deque[tuple[float, float, float]] = deque()  # (t, left m, right m), cumulative

    @property
    def twist(self) -> tuple[float, float]:
        """Measured (v m/s, omega rad/s)."""
        return body_twist(*self.wheel_v, self.track_m)

    def update(self, t: float, steps_left: int, steps_right: int) -> None:
        """Take the encoders' cumulative counts at time ``t`` (s, non-decreasing)."""
        if self._steps is None:
            self._steps = (steps_left, steps_right)
            self._history.append((t, 0.0, 0.0))
            return
        dl = (steps_left - self._steps[0]) * self.metres_per_step
        dr = (steps_right - self._steps[1]) * self.metres_per_step
        self._steps = (steps_left, steps_right)
        self.x, self.y, self.theta = arc_step(
            self.x, self.y, self.theta, 0.5 * (dl + dr), (dr - dl) / self.track_m
        )
        _, left, right = self._history[-1]
        self._history.append((t, left + dl, right + dr))
        while len(self._history) > 2 and t - self._history[1][0] >= self.window_s:
            self._history.popleft()
        t0, l0, r0 = self._history[0]
        if t > t0:
            self.wheel_v = ((left + dl - l0) / (t - t0), (right + dr - r0) / (t - t0))
