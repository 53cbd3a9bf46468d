"""Differential-drive kinematics shared by the AGV program and the firmware simulator.

Frames: the odometry frame is fixed at the AGV's start pose (x forward, y
left, z up); the body frame moves with the AGV (x forward, between the two
wheels). ``v`` (m/s) is the body's forward speed, ``omega`` (rad/s) its yaw
rate (counter-clockwise positive); wheel speeds are the wheels' ground speeds
(m/s, forward positive), ``track_m`` the distance between the wheels' contact
points (m).
"""

from __future__ import annotations

import math


def ramp(x: float, target: float, step: float) -> float:
    """``x`` moved towards ``target`` by at most ``step`` (>= 0)."""
    return target if abs(target - x) <= step else x + math.copysign(step, target - x)


def wrap_angle(a: float) -> float:
    """``a`` (rad) wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def arc_step(x: float, y: float, theta: float, ds: float, dtheta: float) -> tuple[float, float, float]:
    """Pose (m, m, rad; odometry frame) after travelling ``ds`` (m) along an arc turning ``dtheta`` (rad).

    Exact for constant curvature, so it is exact for constant (v, omega) over a
    step and for the wheel displacements of one encoder interval.
    """
    if abs(dtheta) > 1e-9:
        r = ds / dtheta
        x += r * (math.sin(theta + dtheta) - math.sin(theta))
        y -= r * (math.cos(theta + dtheta) - math.cos(theta))
    else:
        x += ds * math.cos(theta + 0.5 * dtheta)
        y += ds * math.sin(theta + 0.5 * dtheta)
    return x, y, wrap_angle(theta + dtheta)


def wheel_speeds(v: float, omega: float, track_m: float) -> tuple[float, float]:
    """(left, right) wheel ground speeds (m/s) for body speed ``v`` (m/s) and yaw rate ``omega`` (rad/s)."""
    half = 0.5 * track_m * omega
    return v - half, v + half


def body_twist(v_left: float, v_right: float, track_m: float) -> tuple[float, float]:
    """Inverse of ``wheel_speeds``: (v m/s, omega rad/s) from the wheels' ground speeds (m/s)."""
    return 0.5 * (v_left + v_right), (v_right - v_left) / track_m
