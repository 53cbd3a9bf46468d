"""Clutter around the block: primitives of random kind, size and colour, touching it or partly hiding it.

World frame (table, z up, table top at z = 0, m); a primitive's ``size`` is MuJoCo's
(box half-extents, cylinder radius and half-length, sphere radius), ``rgb`` 0..255
sRGB. The occluder's candidate positions are only proposed here; the generator keeps
the first one that the segmentation renders accept (``visibility``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.types import BoxTarget
from servo_app.bench.random_scenes.colour import _random_colour
from servo_app.bench.random_scenes.geometry import _resting_box, _rot_z
from servo_app.bench.random_scenes.params import RandomSceneParams


@dataclass
class _Geom:
    """A primitive of the scene: MuJoCo ``size``, centre ``pos`` and orientation ``R`` in the world (m)."""

    name: str
    kind: str  # box | cylinder | sphere
    size: tuple[float, float, float]  # MuJoCo size: box half-extents; cylinder (r, half-length); sphere (r)
    pos: np.ndarray
    R: np.ndarray
    rgb: np.ndarray  # 0..255
    radius_xy: float  # bounding circle on the table (m)
    role: str  # block | similar | other
    touching: bool = False
    occluder: bool = False
    floating: bool = False  # not resting on the table (an overhead bar)
    specular: float = 0.1
    shininess: float = 0.3
    candidates: list[np.ndarray] = field(default_factory=list)  # occluder positions to try


def _place_clutter(
    p: RandomSceneParams,
    target: BoxTarget,
    rng: np.random.Generator,
    block: _Geom,
    T_wc0: np.ndarray,
    has_block: bool,
    table_edge: bool,
    Rt: np.ndarray,
    centre: np.ndarray,
    half: float,
) -> list[_Geom]:
    """0-``max_clutter`` objects around the block: same-colour ones first, maybe one touching it,
    maybe one partly hiding it (its candidate positions are checked on the render)."""
    tgt = np.asarray(target.color_rgb, float)
    size = np.asarray(target.size, float)
    n = int(rng.integers(0, p.max_clutter + 1))
    kinds: list[str] = []
    if rng.random() < p.similar_probability:
        pool = ["cylinder", "small_box", "large_box", "plate", "ball"]
        kinds = [str(s) for s in rng.choice(pool, size=int(rng.integers(1, 3)), replace=False)]
    want_touch = rng.random() < p.touching_probability
    want_occ = has_block and rng.random() < p.occluder_probability
    n = min(max(n, len(kinds) + int(want_occ)), p.max_clutter)
    placed: list[tuple[np.ndarray, float]] = []

    def free(xy: np.ndarray, r: float) -> bool:
        on_table = not table_edge or float(Rt[:2, 0] @ (xy - centre[:2])) < half - r
        return on_table and all(np.linalg.norm(xy - q) > r + rq + 0.003 for q, rq in placed)

    out: list[_Geom] = []
    touching_done = False
    n_regular = n - int(want_occ)
    for i in range(n):
        similar = i < len(kinds)
        g = _primitive(rng, kinds[i] if similar else "other", tgt, size, f"clutter{i}")
        if i >= n_regular:  # the occluder, placed last
            _make_occluder(rng, g, block, T_wc0)
            if not g.floating:
                g.candidates = [c for c in g.candidates if free(c[:2], g.radius_xy)]
            if g.candidates:
                g.pos = g.candidates[0].copy()
                out.append(g)
            continue
        if want_touch and not touching_done and (similar or rng.random() < 0.4):
            touching_done = True
            if _place_touching(rng, g, block, size) and free(g.pos[:2], g.radius_xy):
                out.append(g)
                placed.append((g.pos[:2].copy(), g.radius_xy))
                continue
            g.touching = False
        for _ in range(40):
            gap = rng.uniform(0.005, 0.04) if rng.random() < 0.5 else rng.uniform(0.04, 0.22)
            ang = rng.uniform(-np.pi, np.pi)
            r = block.radius_xy + g.radius_xy + gap
            xy = block.pos[:2] + r * np.array([math.cos(ang), math.sin(ang)])
            if free(xy, g.radius_xy):
                g.pos[:2] = xy
                out.append(g)
                placed.append((xy.copy(), g.radius_xy))
                break
    return out


def _primitive(rng: np.random.Generator, kind: str, tgt: np.ndarray, size: np.ndarray, name: str) -> _Geom:
    """A clutter object resting on the table at the origin (moved by the caller)."""
    colour = tgt.copy() if rng.random() < 0.6 else np.clip(tgt + rng.uniform(-12, 12, 3), 0, 255)
    role = "similar"
    yaw = rng.uniform(-np.pi, np.pi)
    if kind == "other":
        role = "other"
        colour = _random_colour(rng)
        kind = str(rng.choice(["box", "box", "cylinder", "sphere", "same_size_box"]))
    if kind in ("small_box", "large_box", "plate", "box", "same_size_box"):
        if kind == "small_box":
            dims = rng.permutation(size) * rng.uniform(0.45, 0.8, 3)
        elif kind == "large_box":
            dims = rng.permutation(size) * rng.uniform(1.25, 1.9, 3)
        elif kind == "plate":
            dims = np.array([rng.uniform(0.08, 0.15), rng.uniform(0.06, 0.11), rng.uniform(0.005, 0.012)])
        elif kind == "same_size_box":
            dims = size.copy()
        else:
            dims = rng.uniform(0.02, 0.12, 3)
        if kind == "plate":
            R, hz = _rot_z(yaw), dims[2] / 2
        else:
            R, hz = _resting_box(rng, dims, yaw)
        half = dims / 2
        rxy = float(np.linalg.norm((np.abs(R) @ half)[:2]))
        return _Geom(
            name,
            "box",
            tuple(half),
            np.array([0.0, 0.0, hz]),
            R,
            colour,
            rxy,
            role,
            specular=rng.uniform(0.0, 0.4),
            shininess=rng.uniform(0.1, 0.6),
        )
    if kind == "cylinder":
        r = rng.uniform(0.015, 0.04)
        hl = rng.uniform(0.02, 0.06)
        if rng.random() < 0.7:  # upright
            R, hz, rxy = _rot_z(yaw), hl, r
        else:  # lying on its side
            R = _rot_z(yaw) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
            hz, rxy = r, math.hypot(r, hl)
        return _Geom(
            name,
            "cylinder",
            (r, hl, 0.0),
            np.array([0.0, 0.0, hz]),
            R,
            colour,
            rxy,
            role,
            specular=rng.uniform(0.0, 0.4),
            shininess=rng.uniform(0.1, 0.6),
        )
    r = rng.uniform(0.012, 0.045)  # ball / sphere
    return _Geom(
        name,
        "sphere",
        (r, 0.0, 0.0),
        np.array([0.0, 0.0, r]),
        np.eye(3),
        colour,
        r,
        role,
        specular=rng.uniform(0.0, 0.5),
        shininess=rng.uniform(0.1, 0.8),
    )


def _place_touching(rng: np.random.Generator, g: _Geom, block: _Geom, size: np.ndarray) -> bool:
    """Put ``g`` against one of the block's vertical faces (0-2 mm gap); False if it cannot."""
    Rb = block.R
    horiz = [i for i in range(3) if abs(Rb[2, i]) < 0.5]
    axis = int(rng.choice(horiz))
    other = next(i for i in horiz if i != axis)
    n = Rb[:, axis] * (1.0 if rng.random() < 0.5 else -1.0)
    t = Rb[:, other]
    gap = rng.uniform(0.0, 0.002)
    lateral = rng.uniform(-0.5, 0.5) * size[other]
    if g.kind == "box":  # flush with the face: its own horizontal edges along n and t
        half = np.asarray(g.size, float)
        vert = int(np.argmax(np.abs(g.R[2])))
        a, b = (float(half[i]) for i in range(3) if i != vert)
        if rng.random() < 0.5:
            a, b = b, a
        z = np.array([0.0, 0.0, 1.0])
        g.R = np.column_stack([n, np.cross(z, n), z])
        g.size = (a, b, float(half[vert]))
        g.radius_xy = math.hypot(a, b)
        d = size[axis] / 2 + a + gap
    elif (g.kind == "cylinder" and abs(g.R[2, 2]) > 0.5) or g.kind == "sphere":
        d = size[axis] / 2 + g.size[0] + gap
    else:
        return False
    g.pos[:2] = block.pos[:2] + d * n[:2] + lateral * t[:2]
    g.touching = True
    return True


def _make_occluder(rng: np.random.Generator, g: _Geom, block: _Geom, T_wc0: np.ndarray) -> None:
    """Make ``g`` something between the camera and the block, with candidate positions to try.

    Either a tall object standing next to the block on the camera's side (it hides the
    block only from oblique views) or an overhead bar (a cable, a gripper finger:
    a horizontal cylinder in the air) crossing the line of sight to the block's edge,
    tried from outside the silhouette inward.
    """
    g.occluder = True
    top = block.pos[2] + float(np.abs(block.R[2]) @ np.asarray(block.size))
    if rng.random() < 0.6:  # overhead bar
        radius = rng.uniform(0.005, 0.015)
        g.kind, g.size, g.floating = "cylinder", (radius, 0.15, 0.0), True
        ang = rng.uniform(-np.pi, np.pi)
        a = np.array([math.cos(ang), math.sin(ang), 0.0])
        axis = np.array([-a[1], a[0], 0.0])
        g.R = np.column_stack([a, np.cross(axis, a), axis])
        g.radius_xy = 0.15
        t = rng.uniform(0.35, 0.8)  # fraction of the way from the camera to the block's edge
        eye = T_wc0[:3, 3]
        for k in np.linspace(1.5, 0.6, 8):
            edge = np.array([*(block.pos[:2] + a[:2] * (block.radius_xy * k + radius)), top])
            g.candidates.append(eye + t * (edge - eye))
        return
    h = rng.uniform(0.05, 0.14)
    if g.kind == "box":
        a, b = rng.uniform(0.012, 0.04, 2)
        g.size, g.R = (a, b, h / 2), _rot_z(rng.uniform(-np.pi, np.pi))
        g.radius_xy = math.hypot(a, b)
    else:
        g.kind, g.size, g.R = "cylinder", (rng.uniform(0.012, 0.035), h / 2, 0.0), np.eye(3)
        g.radius_xy = g.size[0]
    g.pos[2] = h / 2
    to_cam = T_wc0[:2, 3] - block.pos[:2]
    if np.linalg.norm(to_cam) < 1e-3:
        to_cam = rng.normal(size=2)
    base = math.atan2(to_cam[1], to_cam[0])
    for _ in range(8):
        ang = base + rng.uniform(-1.2, 1.2)
        r = block.radius_xy + g.radius_xy + rng.uniform(0.003, 0.05)
        xy = block.pos[:2] + r * np.array([math.cos(ang), math.sin(ang)])
        g.candidates.append(np.array([xy[0], xy[1], h / 2]))
