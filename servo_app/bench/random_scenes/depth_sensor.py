"""The SR300-like depth sensor: its per-scene draw, the IR projector's shadow and the depth artefacts.

Works on the renderer's exact metric z-depth (HxW float32, m, along the colour camera's
optical axis: OpenCV frame, x right, y down, z forward) and returns what the sensor
reads (HxW float32 m, NaN invalid), shifted by a whole-pixel misregistration against
the colour image. The projector sits ``baseline_m`` along camera +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import cv2
import numpy as np

from drivers.mujoco.depth_noise import (
    DepthNoiseParams,
    NormalBank,
    apply_depth_noise,
    edge_mask,
)
from servo_app.bench.random_scenes.params import RandomSceneParams


def ir_shadow_mask(
    z: np.ndarray, fx: float, baseline_m: float, side: int = 1, tol_px: float = 0.05
) -> np.ndarray:
    """HxW bool: pixels the IR projector cannot light (structured-light "shadow"; invalid depth).

    The projector sits ``baseline_m`` along camera ``side`` * x from the depth camera, its
    image plane parallel to the camera's, so each image row is an epipolar line. A
    surface point seen at column u with depth z (m) lies on projector column
    ``u - side * fx * b / z``; it is in shadow when a pixel further toward the projector
    (to its right for ``side`` = +1) maps to a projector column at or beyond it, i.e.
    something nearer blocks the projector's ray. The band lies beside foreground
    objects on the side away from the projector and is ``fx b (1/z_fg - 1/z_bg)`` px wide.
    Non-finite or non-positive depth counts as infinitely far.
    """
    zf = np.asarray(z, dtype=np.float32)
    zz = np.where(np.isfinite(zf) & (zf > 0), zf, np.float32(np.inf))
    up = np.float32(-side * fx * baseline_m) / zz
    up += np.arange(z.shape[1], dtype=np.float32)[None, :]
    shadow = np.zeros(z.shape, dtype=bool)
    if side > 0:  # blocked by something to the right: min of the columns beyond
        beyond = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
        shadow[:, :-1] = up[:, :-1] > beyond[:, 1:] + np.float32(tol_px)
    else:
        before = np.maximum.accumulate(up, axis=1)
        shadow[:, 1:] = up[:, 1:] < before[:, :-1] - np.float32(tol_px)
    return shadow


@dataclass(frozen=True)
class DepthDraw:
    """The depth sensor's per-scene draw (see ``RandomSceneParams``)."""

    scale_error: float  # depth reads (1 + scale_error) x the true depth
    noise: DepthNoiseParams  # axial noise and quantisation (edges and dropout off: done here)
    edge_threshold_m: float
    edge_dilate_px: int
    hole_fraction: float
    flying_fraction: float
    dropout: float
    dark_dropout: float
    baseline_m: float
    shift_px: tuple[int, int]  # (dx, dy) of the depth image against the colour image


def _draw_depth(p: RandomSceneParams, rng: np.random.Generator) -> DepthDraw:
    """The depth sensor's per-scene draw from the ranges of ``p`` (misregistration, noise, artefacts)."""
    mag = int(rng.integers(p.misregistration_px[0], p.misregistration_px[1] + 1))
    ang = rng.uniform(-np.pi, np.pi)
    dx, dy = round(mag * math.cos(ang)), round(mag * math.sin(ang))
    if max(abs(dx), abs(dy)) < p.misregistration_px[0]:
        dx = p.misregistration_px[0] * (1 if math.cos(ang) >= 0 else -1)
    k = rng.uniform(*p.depth_noise_scale)
    base = p.depth_noise
    noise = base.model_copy(
        update={
            "sigma_0": base.sigma_0 * k,
            "sigma_k": base.sigma_k * k,
            "edge_threshold": 1e6,  # edges are handled by sr300_depth
            "edge_dilate_px": 0,
            "dropout": 0.0,
        }
    )
    return DepthDraw(
        scale_error=rng.uniform(-p.depth_scale_error, p.depth_scale_error),
        noise=noise,
        edge_threshold_m=base.edge_threshold,
        edge_dilate_px=int(rng.integers(0, 2)),
        hole_fraction=rng.uniform(*p.edge_holes),
        flying_fraction=rng.uniform(*p.flying),
        dropout=rng.uniform(*p.dropout),
        dark_dropout=p.dark_dropout,
        baseline_m=p.ir_baseline_m,
        shift_px=(int(dx), int(dy)),
    )


def sr300_depth(
    z_true: np.ndarray,
    fx: float,
    draw: DepthDraw,
    rng: np.random.Generator,
    bank: NormalBank,
    grey: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, int]]:
    """SR300-like float32 depth (m, NaN invalid) from the renderer's exact z-depth ``z_true`` (m).

    Steps: scale error; depth-edge band (a jump > ``edge_threshold_m`` to a 4-neighbour,
    widened by ``edge_dilate_px``) split into holes, flying pixels (a depth between the
    local foreground and background) and valid pixels; IR shadow; axial noise
    ~ sigma_0 + k z^2 and quantisation (``apply_depth_noise``); the sensor range; random
    dropout and dropout on dark surfaces (``grey``: the rendered HxW uint8 grey level); then the
    image shift ``draw.shift_px``. Returns the depth and the pixel counts of each artefact.
    """
    z = np.asarray(z_true, dtype=np.float32) * np.float32(1.0 + draw.scale_error)
    h, w = z.shape
    band = edge_mask(z, draw.edge_threshold_m, draw.edge_dilate_px)
    idx = np.flatnonzero(band)
    r = rng.random(idx.size)
    holes = idx[r < draw.hole_fraction]
    fly = idx[(r >= draw.hole_fraction) & (r < draw.hole_fraction + draw.flying_fraction)]
    kernel = np.ones((5, 5), np.uint8)
    z_fg = cv2.erode(z, kernel).reshape(-1)[fly]
    z_bg = cv2.dilate(z, kernel).reshape(-1)[fly]
    z_mixed = z.copy()
    z_mixed.reshape(-1)[fly] = z_fg + rng.random(fly.size).astype(np.float32) * (z_bg - z_fg)
    invalid = ir_shadow_mask(z, fx, draw.baseline_m)
    n_shadow = int(np.count_nonzero(invalid))
    out = apply_depth_noise(z_mixed, draw.noise, rng, bank)
    invalid.reshape(-1)[holes] = True
    n_dropout = 0
    if draw.dropout > 0:
        drop = bank.sample((h, w)) > NormalDist().inv_cdf(1.0 - draw.dropout)
        n_dropout = int(np.count_nonzero(drop))
        invalid |= drop
    n_dark = 0
    if grey is not None and draw.dark_dropout > 0:
        dark = np.flatnonzero(grey < 31)
        if dark.size:
            p = draw.dark_dropout * (1.0 - grey.reshape(-1)[dark] / 31.0)
            lost = dark[rng.random(dark.size) < p]
            invalid.reshape(-1)[lost] = True
            n_dark = int(lost.size)
    out[invalid] = np.nan
    dx, dy = draw.shift_px
    shifted = np.full_like(out, np.nan)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    shifted[yd, xd] = out[ys, xs]
    stats = {
        "edge_band_px": int(idx.size),
        "edge_holes_px": int(holes.size),
        "flying_px": int(fly.size),
        "ir_shadow_px": n_shadow,
        "dropout_px": n_dropout,
        "dark_dropout_px": n_dark,
    }
    return shifted, stats
