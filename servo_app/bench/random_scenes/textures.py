"""Procedural table textures: woods, plain grey/white, patterns (``table_texture`` picks by family).

A texture is an HxWx3 uint8 sRGB tile of ``TEXTURE_PX`` texels, seamless, laid on the
table so that it covers ``TEXTURE_M`` m per tile (~1 mm per texel); texture x is the
wood grain. Every function draws from the ``rng`` it is given, in a fixed order.
"""

from __future__ import annotations

import cv2
import numpy as np

from servo_app.bench.random_scenes.colour import _random_colour
from servo_app.bench.random_scenes.params import FAMILIES

#: (light, dark) sRGB of each wood family before per-scene jitter (early and late wood).
WOOD_PALETTES: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "wood_brown": ((182, 116, 84), (122, 72, 50)),
    "wood_red_brown": ((166, 86, 62), (112, 54, 40)),
    "wood_pinkish": ((212, 136, 140), (176, 101, 111)),
    "wood_light": ((228, 200, 158), (196, 160, 112)),
}

#: Texture tile: pixels per side and the table length it covers (m): ~1 mm per texel.
TEXTURE_PX = 512
TEXTURE_M = 0.5


def periodic_noise(rng: np.random.Generator, size: int, cells_y: int, cells_x: int) -> np.ndarray:
    """``size`` x ``size`` float32 value noise in [0, 1], periodic in both directions.

    A ``cells_y`` x ``cells_x`` random lattice, wrap-padded and cubically interpolated at
    up to 8 samples per cell, then (wrap-padded again) linearly resized to ``size``; the
    tile is seamless. ``size`` should be a multiple of both cell counts.
    """
    g = rng.random((cells_y, cells_x)).astype(np.float32)
    ry, rx = min(size, 8 * cells_y), min(size, 8 * cells_x)
    sy, sx = ry // cells_y, rx // cells_x
    pad = 2
    big = cv2.resize(
        np.pad(g, pad, mode="wrap"),
        ((cells_x + 2 * pad) * sx, (cells_y + 2 * pad) * sy),
        interpolation=cv2.INTER_CUBIC,
    )
    tile = big[pad * sy : pad * sy + ry, pad * sx : pad * sx + rx]
    if (ry, rx) != (size, size):
        fy, fx = size // ry, size // rx
        wrapped = np.pad(tile, 1, mode="wrap")
        up = cv2.resize(wrapped, ((rx + 2) * fx, (ry + 2) * fy), interpolation=cv2.INTER_LINEAR)
        tile = up[fy : fy + size, fx : fx + size]
    lo, hi = float(tile.min()), float(tile.max())
    return (tile - lo) * np.float32(1.0 / max(hi - lo, 1e-6))


def _jitter_rgb(rng: np.random.Generator, rgb: np.ndarray, channel: float, brightness: float) -> np.ndarray:
    """``rgb`` with per-channel (std ``channel``) and overall (std ``brightness``) relative jitter."""
    c = np.asarray(rgb, dtype=np.float64) * (1.0 + channel * rng.standard_normal(3))
    return c * (1.0 + brightness * rng.standard_normal())


def wood_texture(rng: np.random.Generator, family: str, size: int = TEXTURE_PX) -> tuple[np.ndarray, dict]:
    """A wood table tile: planks along texture x (the grain), growth rings, streaks, knots, joints."""
    light0, dark0 = WOOD_PALETTES[family]
    gain = rng.uniform(0.88, 1.08)
    tint = 1.0 + 0.03 * rng.standard_normal(3)
    light = np.asarray(light0, float) * gain * tint
    dark = np.asarray(dark0, float) * gain * tint
    n_planks = int(rng.choice([1, 2, 2, 3, 4]))
    bounds = np.linspace(0, size, n_planks + 1).round().astype(int)
    x = np.arange(size, dtype=np.float32)[None, :]
    img = np.empty((size, size, 3), dtype=np.float32)
    streak = periodic_noise(rng, size, size // 2, 8)
    knots = 0
    for p in range(n_planks):
        y0, y1 = int(bounds[p]), int(bounds[p + 1])
        y = np.arange(y0, y1, dtype=np.float32)[:, None]
        warp = periodic_noise(rng, size, 8, 4)[y0:y1] * 2.0 - 1.0
        spacing = rng.uniform(4.0, 12.0)
        phase = (y + rng.uniform(6.0, 22.0) * warp + rng.uniform(0.0, spacing)) / spacing
        dark_knot = np.zeros_like(phase)
        for _ in range(int(rng.poisson(0.7))):
            knots += 1
            kx, ky = rng.uniform(0, size), rng.uniform(y0, y1)
            rx, ry = rng.uniform(8.0, 26.0), rng.uniform(4.0, 11.0)
            dx = (x - kx + size / 2) % size - size / 2  # periodic along the grain
            d = np.sqrt((dx / rx) ** 2 + ((y - ky) / ry) ** 2)
            w = np.exp(-(d**2) / 5.0)
            phase = phase * (1.0 - w) + w * d * rx / rng.uniform(2.5, 5.0)
            dark_knot = np.maximum(dark_knot, np.exp(-(d**2) * 1.5))
        ring = (0.5 + 0.5 * np.cos(2.0 * np.pi * phase)) ** rng.uniform(1.5, 4.0)
        t = np.clip(0.7 * ring + 0.3 * streak[y0:y1], 0.0, 1.0)[..., None]
        pl = _jitter_rgb(rng, light, 0.025, 0.06)
        pd = _jitter_rgb(rng, dark, 0.025, 0.06)
        hue = 1.0 + 0.04 * (periodic_noise(rng, size, 4, 2)[y0:y1, :, None] - 0.5)
        col = (pl * (1.0 - t) + pd * t) * hue
        col *= (1.0 - 0.45 * dark_knot)[..., None]
        img[y0:y1] = col
    for y in bounds[:-1]:  # plank joints; the tile's x edge is a butt joint
        img[int(y) : int(y) + 2] *= 0.55
    img[:, :1] *= 0.65
    return np.clip(img, 0, 255).astype(np.uint8), {"planks": n_planks, "knots": knots}


def plain_texture(rng: np.random.Generator, family: str, size: int = TEXTURE_PX) -> tuple[np.ndarray, dict]:
    """``grey`` (laminate, level 70-175) or ``white`` (205-245): a tint, mottling and fine speckle."""
    if family == "grey":
        level, mottle, fine, tint = rng.uniform(70, 175), 0.06, 0.04, 0.02
    else:
        level, mottle, fine, tint = rng.uniform(205, 245), 0.03, 0.02, 0.012
    base = level * (1.0 + tint * rng.standard_normal(3))
    m = 1.0 + mottle * (periodic_noise(rng, size, 16, 16) - 0.5) * 2.0
    f = 1.0 + fine * (periodic_noise(rng, size, 256, 256) - 0.5) * 2.0
    img = base[None, None, :] * (m * f)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8), {"level": round(float(level), 1)}


def patterned_texture(rng: np.random.Generator, size: int = TEXTURE_PX) -> tuple[np.ndarray, dict]:
    """Checker, stripes or tiles with grout, in 2-4 random colours, with a little noise."""
    kind = str(rng.choice(["checker", "stripes", "tiles"]))
    colours = [_random_colour(rng) for _ in range(int(rng.integers(2, 5)))]
    yy, xx = np.mgrid[0:size, 0:size]
    img = np.empty((size, size, 3), dtype=np.float32)
    if kind == "checker":
        n = int(rng.choice([4, 8, 16]))
        cell = size // n
        idx = ((yy // cell + xx // cell) % 2) + 2 * ((yy // (2 * cell) + xx // (2 * cell)) % 2)
        idx = idx % len(colours)
    elif kind == "stripes":
        n = int(rng.choice([4, 8, 16, 32]))
        period = size // n
        idx = (xx // period) % len(colours)
    else:
        n = int(rng.choice([4, 8]))
        cell = size // n
        tile_id = (yy // cell) * n + xx // cell
        idx = rng.integers(0, len(colours), n * n)[tile_id]
    pal = np.stack(colours).astype(np.float32)
    img[:] = pal[idx]
    if kind == "tiles":
        shade = (1.0 + 0.05 * rng.standard_normal(n * n)).astype(np.float32)[tile_id]
        img *= shade[..., None]
        grout = int(rng.integers(2, 6))
        g_rgb = np.full(3, rng.uniform(60, 220), dtype=np.float32)
        lines = ((yy % cell) < grout) | ((xx % cell) < grout)
        img[lines] = g_rgb
    img *= (1.0 + 0.03 * (periodic_noise(rng, size, 64, 64) - 0.5) * 2.0)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8), {"pattern": kind, "cells": n}


def table_texture(rng: np.random.Generator, family: str, size: int = TEXTURE_PX) -> tuple[np.ndarray, dict]:
    """The tile of ``family`` (see ``FAMILIES``) and what was drawn."""
    if family in WOOD_PALETTES:
        return wood_texture(rng, family, size)
    if family in ("grey", "white"):
        return plain_texture(rng, family, size)
    if family == "patterned":
        return patterned_texture(rng, size)
    raise ValueError(f"unknown scene family {family!r}; known: {', '.join(FAMILIES)}")
