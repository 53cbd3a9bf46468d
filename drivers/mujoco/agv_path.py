"""A path for the AGV to follow, its speed profile, and the controller that drives ``(v, omega)`` along it.

No MuJoCo import: the geometry, the profile and the controller work on plain
numbers and are tested alone; ``servo_app.loop.scene`` runs the controller
against the simulated AGV.

Frames (all planar, z up, m and rad):

* **base** = ``panda_link0`` (the world of the simulation); the robot base
  stands at its origin;
* **odom** = the AGV's odometry frame = its start pose ``sim.agv.start`` in the
  base frame, ``T_base_odom``; the AGV's odometry ``(x, y, theta)`` is its
  pose in this frame.

Every path is given in the odom frame and starts at its origin heading along
its +x axis (where the AGV stands at the start), so it moves with
``sim.agv.start``:

* ``line``: the segment of ``length`` along the start heading, centred on the
  start; the AGV drives forward to one end, then shuttles end to end (backing
  up on every other leg: a differential drive never turns in place on it);
* ``arc``: the circular arc of ``radius`` (> 0 curves left) and ``sweep``
  (rad) through the start, tangent to the start heading and centred on it;
  shuttled like the line;
* ``figure_eight``: a figure-eight of sinusoidal curvature whose crossing is
  the start, ``length`` tip to tip, leaving the crossing along the start
  heading and curving right first; driven forward lap after lap. The block
  turns with the AGV: its heading swings over 276 deg on each lobe.

The speed along the path (:class:`ShuttleProfile`, :class:`LoopProfile`) ramps
from and to rest with raised-cosine ramps of peak acceleration ``accel``
(finite jerk), cruising at ``speed`` in between. :class:`PathFollower` tracks
the profiled reference point with the Kanayama law (feed-forward ``v_r``,
``omega_r = v_r * curvature`` plus feedback on the error in the AGV's frame)
and stops the AGV (zero command: it decelerates at its own limit) as soon as
its chassis would come within ``keepout_radius`` of the robot base.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from drivers.mujoco.params import AGVParams, AGVPathParams

PathKind = Literal["line", "arc", "figure_eight"]


def wrap_angle(a: float) -> float:
    """``a`` (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class PathPoint:
    """A point of a path in the odom frame: position (m), heading (rad), signed curvature (1/m, > 0 left)."""

    x: float
    y: float
    heading: float
    curvature: float


# -- geometry ---------------------------------------------------------------------------------------
class PathGeometry(ABC):
    """A planar curve in the odom frame parametrised by arc length ``s`` (m); ``point(0)`` is the start.

    Open paths are defined on ``[s_min, s_max]`` (``s_min < 0 < s_max``); a closed
    path is periodic with period ``s_max - s_min`` (``s_min = 0``).
    """

    kind: PathKind
    closed: bool = False
    s_min: float
    s_max: float

    @abstractmethod
    def point(self, s: float) -> PathPoint:
        """The point at arc length ``s`` (m), clamped to the ends of an open path."""

    @property
    def length(self) -> float:
        """Arc length of the path (m): one lap of a closed path."""
        return self.s_max - self.s_min

    @property
    @abstractmethod
    def max_curvature(self) -> float:
        """Largest |curvature| on the path (1/m): the yaw rate is at most ``speed * max_curvature``."""

    def sample(self, step: float = 0.005) -> list[PathPoint]:
        """Points every ``step`` m or closer, both ends included."""
        n = max(2, math.ceil(self.length / step) + 1)
        return [self.point(float(s)) for s in np.linspace(self.s_min, self.s_max, n)]


class LinePath(PathGeometry):
    """The segment ``x in [-length/2, length/2]``, ``y = 0`` of the odom frame."""

    kind: PathKind = "line"

    def __init__(self, length: float) -> None:
        if not length > 0:
            raise ValueError(f"line length must be > 0 m, got {length}")
        self.s_min, self.s_max = -length / 2, length / 2

    @property
    def max_curvature(self) -> float:
        return 0.0

    def point(self, s: float) -> PathPoint:
        return PathPoint(min(max(s, self.s_min), self.s_max), 0.0, 0.0, 0.0)


class ArcPath(PathGeometry):
    """Arc of signed ``radius`` (m, > 0 left) through the origin tangent to +x, ``sweep`` rad about it."""

    kind: PathKind = "arc"

    def __init__(self, radius: float, sweep: float) -> None:
        if radius == 0 or not math.isfinite(radius):
            raise ValueError(f"arc radius must be a non-zero length (m), got {radius}")
        if not 0 < sweep < 2 * math.pi:
            raise ValueError(f"arc sweep must be in (0, 2 pi) rad, got {sweep}")
        self.radius = float(radius)
        half = abs(radius) * sweep / 2
        self.s_min, self.s_max = -half, half

    @property
    def max_curvature(self) -> float:
        return 1.0 / abs(self.radius)

    def point(self, s: float) -> PathPoint:
        s = min(max(s, self.s_min), self.s_max)
        r = self.radius
        th = s / r
        return PathPoint(r * math.sin(th), r * (1.0 - math.cos(th)), th, 1.0 / r)


#: First zero of the Bessel function J0: the heading amplitude that closes the figure-eight.
_J0_ZERO = 2.404825557695773
#: Tip-to-tip length of the figure-eight per metre of its lap.
_EIGHT_TIPS_PER_LAP = 0.374870764


class FigureEightPath(PathGeometry):
    """A figure-eight of sinusoidal curvature through the origin, ``length`` m tip to tip.

    Heading ``theta(s) = -A (1 - cos(2 pi s / P))`` with ``A`` the first zero of J0
    (so the curve closes), lap ``P = length / 0.3749``: it leaves the crossing along
    +x, curving right first, and the curvature ``-A (2 pi / P) sin(2 pi s / P)`` is
    smooth, zero at the crossing, at most ``2 pi A / P`` (the tightest radius is
    ``0.177 length``). The heading swings over ``2 A`` (276 deg) each lobe. Position is
    integrated into a table (trapezoid rule, 4096 steps per lap).
    """

    kind: PathKind = "figure_eight"
    closed = True

    def __init__(self, length: float, samples: int = 4096) -> None:
        if not length > 0:
            raise ValueError(f"figure-eight length must be > 0 m, got {length}")
        self.lap = length / _EIGHT_TIPS_PER_LAP
        s = np.linspace(0.0, self.lap, samples + 1)
        th = self._heading(s)
        ds = np.diff(s)
        self._s = s
        self._x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(th[1:]) + np.cos(th[:-1])) * ds)])
        self._y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(th[1:]) + np.sin(th[:-1])) * ds)])
        self.s_min, self.s_max = 0.0, self.lap

    def _heading(self, s: np.ndarray) -> np.ndarray:
        return -_J0_ZERO * (1.0 - np.cos(2 * math.pi * s / self.lap))

    @property
    def max_curvature(self) -> float:
        return 2 * math.pi * _J0_ZERO / self.lap

    def point(self, s: float) -> PathPoint:
        s = float(s) % self.lap
        w = 2 * math.pi / self.lap
        return PathPoint(
            float(np.interp(s, self._s, self._x)),
            float(np.interp(s, self._s, self._y)),
            -_J0_ZERO * (1.0 - math.cos(w * s)),
            -_J0_ZERO * w * math.sin(w * s),
        )


#: ``sim.agv.path.length`` when null, per kind (m): both fit the default start with the default keep-out.
DEFAULT_LENGTH: dict[str, float] = {"line": 0.24, "figure_eight": 0.36}


def build_path(p: AGVPathParams) -> PathGeometry:
    """The geometry of ``sim.agv.path``."""
    if p.kind == "arc":
        return ArcPath(p.radius, p.sweep)
    length = p.length if p.length is not None else DEFAULT_LENGTH[p.kind]
    if p.kind == "line":
        return LinePath(length)
    return FigureEightPath(length)


# -- speed profiles ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Move:
    """Rest-to-rest move over ``distance`` (m) at ``speed`` (m/s); raised-cosine ramps, peak ``accel``."""

    distance: float
    speed: float
    accel: float

    @property
    def cruise(self) -> float:
        """Top speed (m/s): ``speed``, or less when the move is too short to reach it."""
        return min(self.speed, math.sqrt(2 * self.accel * self.distance / math.pi))

    @property
    def ramp_s(self) -> float:
        """Duration of one ramp (s)."""
        return math.pi * self.cruise / (2 * self.accel)

    @property
    def duration(self) -> float:
        v, tr = self.cruise, self.ramp_s
        return 2 * tr + (self.distance - v * tr) / v

    def at(self, t: float) -> tuple[float, float, float]:
        """(distance m, speed m/s, acceleration m/s^2) ``t`` s after the start of the move."""
        v, tr = self.cruise, self.ramp_s
        w = math.pi / tr
        t_cruise = self.duration - 2 * tr
        if t <= 0:
            return 0.0, 0.0, 0.0
        if t < tr:
            return (
                0.5 * v * (t - math.sin(w * t) / w),
                0.5 * v * (1 - math.cos(w * t)),
                0.5 * v * w * math.sin(w * t),
            )
        if t < tr + t_cruise:
            return 0.5 * v * tr + v * (t - tr), v, 0.0
        tau = t - tr - t_cruise
        if tau >= tr:
            return self.distance, 0.0, 0.0
        d0 = 0.5 * v * tr + v * t_cruise
        return (
            d0 + 0.5 * v * (tau + math.sin(w * tau) / w),
            0.5 * v * (1 + math.cos(w * tau)),
            -0.5 * v * w * math.sin(w * tau),
        )


class SpeedProfile(ABC):
    """Reference arc length along a path as a function of time since the start of the motion."""

    @abstractmethod
    def state(self, t: float) -> tuple[float, float, float]:
        """(s m, ds/dt m/s, d2s/dt2 m/s^2) at ``t`` s after the start (at rest at s = 0 for t <= 0)."""


class ShuttleProfile(SpeedProfile):
    """Back and forth on ``[s_min, s_max]`` (``s_min < 0 < s_max``): first to ``s_max``, then end to end."""

    def __init__(self, s_min: float, s_max: float, speed: float, accel: float) -> None:
        if not (s_min < 0.0 < s_max and speed > 0 and accel > 0):
            raise ValueError("a shuttle needs s_min < 0 < s_max, speed > 0 and accel > 0")
        self.s_min, self.s_max = s_min, s_max
        self.first = _Move(s_max, speed, accel)
        self.leg = _Move(s_max - s_min, speed, accel)

    def state(self, t: float) -> tuple[float, float, float]:
        if t < self.first.duration:
            return self.first.at(t)
        k, tau = divmod(t - self.first.duration, self.leg.duration)
        d, v, a = self.leg.at(tau)
        if int(k) % 2 == 0:  # s_max -> s_min
            return self.s_max - d, -v, -a
        return self.s_min + d, v, a


class LoopProfile(SpeedProfile):
    """Forward for ever (closed paths): one ramp from rest, then ``speed``."""

    def __init__(self, speed: float, accel: float) -> None:
        if not (speed > 0 and accel > 0):
            raise ValueError("a loop needs speed > 0 and accel > 0")
        self.ramp = _Move(math.inf, speed, accel)

    def state(self, t: float) -> tuple[float, float, float]:
        m = self.ramp
        tr = m.ramp_s
        if t < tr:
            return m.at(t)
        return 0.5 * m.speed * tr + m.speed * (t - tr), m.speed, 0.0


def build_profile(path: PathGeometry, speed: float, accel: float) -> SpeedProfile:
    """The profile of ``path``: a loop for a closed path, else a shuttle between its ends."""
    if path.closed:
        return LoopProfile(speed, accel)
    return ShuttleProfile(path.s_min, path.s_max, speed, accel)


# -- keep-out -----------------------------------------------------------------------------------------
def compose_pose(
    T_a_b: tuple[float, float, float], T_b_c: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Planar ``T_a_c = T_a_b T_b_c`` for poses ``(x m, y m, theta rad)``."""
    x, y, th = T_a_b
    c, s = math.cos(th), math.sin(th)
    return x + c * T_b_c[0] - s * T_b_c[1], y + s * T_b_c[0] + c * T_b_c[1], th + T_b_c[2]


def chassis_distance(pose_base: tuple[float, float, float], size: tuple[float, float]) -> float:
    """Distance (m) in the table plane from the robot base (base origin) to the chassis rectangle.

    ``pose_base``: the AGV's pose in the base frame; ``size``: chassis length x width (m),
    centred on the AGV's origin. 0 when the base is under the chassis.
    """
    x, y, th = pose_base
    c, s = math.cos(th), math.sin(th)
    lx, ly = -(c * x + s * y), -(-s * x + c * y)  # the base origin in the AGV's frame
    return math.hypot(max(abs(lx) - size[0] / 2, 0.0), max(abs(ly) - size[1] / 2, 0.0))


def keepout_violation(
    start: tuple[float, float, float],
    size: tuple[float, float],
    keepout_radius: float,
    path: AGVPathParams | PathGeometry,
) -> str | None:
    """Why ``path`` would take the chassis into the keep-out disc (one line, names the keys), or None.

    Args:
        start: the AGV's start pose ``T_base_odom`` (x m, y m, theta rad), which places the path.
        size: chassis length x width (m).
        keepout_radius: the least chassis distance to the robot base allowed (m).
        path: ``sim.agv.path`` or its geometry; checked every 5 mm.
    """
    geom = path if isinstance(path, PathGeometry) else build_path(path)
    worst: tuple[float, tuple[float, float, float]] | None = None
    for pt in geom.sample():
        pose = compose_pose(start, (pt.x, pt.y, pt.heading))
        d = chassis_distance(pose, size)
        if worst is None or d < worst[0]:
            worst = (d, pose)
    assert worst is not None, "sample() returns at least the two ends"
    d, (xb, yb, _) = worst
    if d >= keepout_radius:
        return None
    return (
        f"got a {geom.kind} path (sim.agv.path) on which the AGV's chassis comes {d:.3f} m from the "
        f"robot base (AGV at x {xb:.3f}, y {yb:.3f} m); expected at least sim.agv.keepout_radius "
        f"{keepout_radius} m: move sim.agv.start or shrink the path"
    )


def yaw_rate_violation(path: AGVPathParams | PathGeometry, speed: float, omega_max: float) -> str | None:
    """Why ``speed`` (m/s) along ``path`` needs a yaw rate beyond ``omega_max`` (rad/s), or None."""
    geom = path if isinstance(path, PathGeometry) else build_path(path)
    omega = speed * geom.max_curvature
    if omega <= omega_max:
        return None
    return (
        f"got path.speed {speed} m/s on a {geom.kind} path whose tightest radius is "
        f"{1 / geom.max_curvature:.3f} m: {omega:.2f} rad/s of yaw rate; expected at most "
        f"sim.agv.omega_max {omega_max} rad/s: slow down or enlarge the path"
    )


# -- the controller ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class FollowerCommand:
    """One output of :class:`PathFollower`: the command (m/s, rad/s), the reference and the tracking error."""

    v: float
    omega: float
    reference: PathPoint
    s_ref: float
    error_along: float
    error_lateral: float
    error_heading: float
    stopped: bool


class PathFollower:
    """Kanayama tracking of a profiled path point; stops before the keep-out disc (see module doc).

    Args:
        agv: ``sim.agv`` (start pose = ``T_base_odom``, chassis size, limits, keep-out, gains).
        speed: cruise speed along the path (m/s); default ``agv.path.speed``.
    """

    def __init__(self, agv: AGVParams, speed: float | None = None) -> None:
        p = agv.path
        self.agv = agv
        self.path = build_path(p)
        self.speed = p.speed if speed is None else float(speed)
        if not 0 < self.speed <= agv.v_max:
            raise ValueError(f"path speed must be in (0, {agv.v_max}] m/s (sim.agv.v_max), got {self.speed}")
        problem = yaw_rate_violation(self.path, self.speed, agv.omega_max)
        if problem is not None:
            raise ValueError(problem)
        self.profile = build_profile(self.path, self.speed, p.accel)
        self.stop_reason: str | None = None

    def pose_base(self, odom: tuple[float, float, float]) -> tuple[float, float, float]:
        """The AGV's pose in the base frame from its odometry pose (odom frame)."""
        return compose_pose(self.agv.start, odom)

    def _would_enter_keepout(
        self, odom: tuple[float, float, float], v: float, omega: float, horizon_s: float
    ) -> float | None:
        """Chassis distance to the base (m) where the AGV would come to rest, if inside the keep-out.

        The braking point: one more ``horizon_s`` at ``v`` then braking at ``accel_max``, along the
        arc of the current yaw rate ``omega`` (its chord, at the mean heading).
        """
        a = self.agv
        brake = v * v / (2 * a.accel_max) + abs(v) * horizon_s
        turn = 0.0 if v == 0 else omega * brake / abs(v)
        x, y, th = self.pose_base(odom)
        mid = th + turn / 2
        ahead = (
            x + math.copysign(brake, v) * math.cos(mid),
            y + math.copysign(brake, v) * math.sin(mid),
            th + turn,
        )
        d = min(chassis_distance((x, y, th), a.size), chassis_distance(ahead, a.size))
        return d if d < a.keepout_radius else None

    def command(
        self,
        t: float,
        odom: tuple[float, float, float],
        v_meas: float,
        horizon_s: float = 0.0,
        omega_meas: float = 0.0,
    ) -> FollowerCommand:
        """The ``(v, omega)`` to send ``t`` s after the motion started.

        Args:
            t: time since the start of the motion (s); the reference is taken at ``t + horizon_s / 2``
                (the command is held for ``horizon_s``, the controller's period).
            odom: the AGV's odometry pose (x m, y m, theta rad), odom frame.
            v_meas: its measured forward speed (m/s), for the braking distance.
            horizon_s: how long the command is held (s).
            omega_meas: its measured yaw rate (rad/s), for the braking point's direction.
        """
        a, g = self.agv, self.agv.path
        s, ds, _ = self.profile.state(t + horizon_s / 2)
        ref = self.path.point(s)
        x, y, th = odom
        c, si = math.cos(th), math.sin(th)
        ex, ey = c * (ref.x - x) + si * (ref.y - y), -si * (ref.x - x) + c * (ref.y - y)
        eth = wrap_angle(ref.heading - th)
        if self.stop_reason is None:
            d = self._would_enter_keepout(odom, v_meas, omega_meas, horizon_s)
            if d is not None:
                self.stop_reason = (
                    f"AGV stopped: its chassis would come within {d:.3f} m of the robot base "
                    f"(keepout_radius {a.keepout_radius} m)"
                )
        if self.stop_reason is not None:
            return FollowerCommand(0.0, 0.0, ref, s, ex, ey, eth, True)
        v = ds * math.cos(eth) + g.k_along * ex
        omega = ds * ref.curvature + g.k_lateral * ds * ey + g.k_heading * math.sin(eth)
        v = min(max(v, -a.v_max), a.v_max)
        omega = min(max(omega, -a.omega_max), a.omega_max)
        return FollowerCommand(v, omega, ref, s, ex, ey, eth, False)
