"""The scene's camera: its intrinsics, its first pose looking at the block, its servo-like trajectory.

Poses are ``T_world_camera`` (4x4 float64, m): world = table frame (z up), camera =
OpenCV optical frame (x right, y down, z forward); intrinsics in pixels. Step k of a
trajectory draws its jitter from its own stream (seed, k), so a prefix never depends
on the length asked for.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from drivers.transforms import R_from_thetau, invert, look_at, make_T
from drivers.types import BoxTarget, Intrinsics
from servo_app.bench.random_scenes.geometry import _inside, _rotation_onto_z
from servo_app.bench.random_scenes.params import _TRAJECTORY, RandomSceneParams

if TYPE_CHECKING:
    from servo_app.bench.random_scenes.planner import _Plan


def _draw_intrinsics(p: RandomSceneParams, rng: np.random.Generator) -> Intrinsics:
    """Pinhole intrinsics of the scene: fx in ``p.fx_px``, fy within 0.2 % of it, principal point
    within ``p.principal_offset_px`` of the image centre (px)."""
    fx = rng.uniform(*p.fx_px)
    fy = fx * (1.0 + rng.uniform(-0.002, 0.002))
    cx = (p.width - 1) / 2 + rng.uniform(-1, 1) * p.principal_offset_px
    cy = (p.height - 1) / 2 + rng.uniform(-1, 1) * p.principal_offset_px
    return Intrinsics(fx, fy, cx, cy, p.width, p.height)


def _place_camera(
    p: RandomSceneParams, rng: np.random.Generator, K: Intrinsics, T_wo: np.ndarray, size: np.ndarray
) -> np.ndarray:
    """``T_world_camera`` looking at the block from the distance/tilt ranges, block in view."""
    c = T_wo[:3, 3]
    margin = (1.0 - p.central_fraction) / 2
    for _ in range(200):
        d = rng.uniform(*p.distance_m)
        tilt = math.radians(rng.uniform(0.0, p.max_tilt_deg))
        az = rng.uniform(-np.pi, np.pi)
        eye = c + d * np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
        T = look_at(eye, c, rng.uniform(-np.pi, np.pi))
        u = rng.uniform(margin, 1.0 - margin) * p.width
        v = rng.uniform(margin, 1.0 - margin) * p.height
        ray = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
        T[:3, :3] = T[:3, :3] @ _rotation_onto_z(ray)  # R ray = R0 e_z: the block centre at (u, v)
        T_co = invert(T) @ T_wo
        if _inside(T_co, size, K, p.border_px, p.distance_m):
            return T
    raise RuntimeError("no camera pose keeps the block inside the image")  # pragma: no cover


def _trajectory(p: RandomSceneParams, target: BoxTarget, plan: _Plan, n: int) -> list[np.ndarray]:
    """``T_world_camera`` of steps 0..n-1: a roughly constant servo step in the camera frame.

    Step k's jitter comes from its own stream, and the step reverses when it would push
    the block out of the image, so a prefix never depends on ``n``.
    """
    size = np.asarray(target.size, float)
    T = plan.T_world_camera0
    out = [T]
    v, w = plan.velocity
    sign = 1.0
    for k in range(1, n):
        rng = np.random.default_rng([_TRAJECTORY, plan.seed, k])
        jt = rng.normal(0.0, 0.3e-3, 3)
        jw = rng.normal(0.0, math.radians(0.1), 3)
        for attempt in range(2):
            Tn = T @ make_T(R_from_thetau(sign * w + jw), sign * v + jt)
            if attempt == 1 or _inside(
                invert(Tn) @ plan.T_world_object, size, plan.K, p.border_px, p.distance_m
            ):
                break
            sign = -sign
        T = Tn
        out.append(T)
    return out
