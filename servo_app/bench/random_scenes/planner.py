"""A scene's plan: everything drawn from its seed before MuJoCo builds it (pure numpy).

``_Planner.plan`` draws, from the scene stream (seed), in a fixed order: intrinsics,
the block's rest, the table (texture from its own stream), the camera and its per-frame
step, clutter, lights, the colour camera's and the depth sensor's draws. World frame =
table frame (z up, table top at z = 0, m); camera = OpenCV optical frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.transforms import make_T
from drivers.types import BoxTarget, Intrinsics
from servo_app.bench.random_scenes.camera_path import _draw_intrinsics, _place_camera
from servo_app.bench.random_scenes.clutter import _Geom, _place_clutter
from servo_app.bench.random_scenes.colour_camera import ColourDraw, _draw_colour
from servo_app.bench.random_scenes.depth_sensor import DepthDraw, _draw_depth
from servo_app.bench.random_scenes.geometry import _RESTS, _rot_z
from servo_app.bench.random_scenes.lighting import _draw_lights, _Light
from servo_app.bench.random_scenes.params import _SCENE, _TEXTURE, RandomSceneParams
from servo_app.bench.random_scenes.textures import table_texture


@dataclass
class _Plan:
    """Everything drawn for one scene before it is built (world frame, m; camera = optical frame)."""

    seed: int
    family: str
    has_block: bool
    K: Intrinsics
    T_world_object: np.ndarray  # where the block is (or would be)
    block: _Geom
    texture: np.ndarray
    texture_info: dict
    table_yaw: float
    table_centre: np.ndarray
    table_half: float
    table_edge: bool
    table_specular: float
    clutter: list[_Geom]
    lights: list[_Light]
    ambient: float
    colour: ColourDraw
    colour_meta: dict
    depth: DepthDraw
    T_world_camera0: np.ndarray
    velocity: tuple[np.ndarray, np.ndarray]  # per-frame (translation m, rotation vector rad), camera frame


class _Planner:
    """Draws a scene's plan from its seed (pure numpy; see the package docstring)."""

    def __init__(self, params: RandomSceneParams, target: BoxTarget) -> None:
        self.p = params
        self.target = target

    def plan(self, seed: int, family: str, has_block: bool) -> _Plan:
        """Everything about scene ``seed`` that does not need the renderer (world frame, m)."""
        p = self.p
        rng = np.random.default_rng([_SCENE, int(seed)])
        K = _draw_intrinsics(p, rng)
        size = np.asarray(self.target.size, float)
        # block on one of its faces at a random yaw
        cum = np.cumsum([w for _, _, w in _RESTS])
        R_rest, vert, _ = _RESTS[min(int(np.searchsorted(cum, rng.random() * cum[-1])), len(_RESTS) - 1)]
        yaw = rng.uniform(-np.pi, np.pi)
        R_block = _rot_z(yaw) @ R_rest
        T_wo = make_T(R_block, [0.0, 0.0, size[vert] / 2])
        horiz = [i for i in range(3) if i != vert]
        block = _Geom(
            "target_block",
            "box",
            tuple(size / 2),
            T_wo[:3, 3].copy(),
            R_block,
            np.asarray(self.target.color_rgb, float),
            float(np.linalg.norm(size[horiz]) / 2),
            "block",
            specular=rng.uniform(0.0, 0.25),
            shininess=rng.uniform(0.2, 0.6),
        )
        # table
        texture, tex_info = table_texture(np.random.default_rng([_TEXTURE, int(seed)]), family)
        table_yaw = rng.uniform(-np.pi, np.pi)
        table_edge = rng.random() < p.table_edge_probability
        half = 1.5
        Rt = _rot_z(table_yaw)
        if table_edge:
            e = rng.uniform(0.12, 0.35)
            centre = -Rt[:, 0] * (half - e)
        else:
            centre = Rt @ np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), 0.0])
        centre[2] = 0.0
        # camera and its servo-like drift
        T_wc0 = _place_camera(p, rng, K, T_wo, size)
        v_dir = rng.normal(size=3)
        w_dir = rng.normal(size=3)
        v = v_dir / np.linalg.norm(v_dir) * rng.uniform(*p.step_mm) * 1e-3
        w = w_dir / np.linalg.norm(w_dir) * math.radians(p.step_deg) * rng.uniform(0.6, 1.4)
        # clutter
        clutter = _place_clutter(p, self.target, rng, block, T_wc0, has_block, table_edge, Rt, centre, half)
        lights, ambient, light_level, kelvin_mean = _draw_lights(p, rng)
        colour, colour_meta, exposure = _draw_colour(p, rng, K, light_level, lights, ambient)
        for lt in lights:  # exposure scales the light before the sensor saturates (the render clips)
            lt.diffuse = lt.diffuse * exposure
            lt.specular *= exposure
        ambient *= exposure
        depth = _draw_depth(p, rng)
        return _Plan(
            seed=int(seed),
            family=family,
            has_block=has_block,
            K=K,
            T_world_object=T_wo,
            block=block,
            texture=texture,
            texture_info=tex_info,
            table_yaw=table_yaw,
            table_centre=centre,
            table_half=half,
            table_edge=table_edge,
            table_specular=rng.uniform(0.02, 0.4),
            clutter=clutter,
            lights=lights,
            ambient=ambient,
            colour=colour,
            colour_meta=colour_meta | {"kelvin_mean": round(kelvin_mean, 0)},
            depth=depth,
            T_world_camera0=T_wc0,
            velocity=(v, w),
        )
