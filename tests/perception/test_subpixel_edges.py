"""Sub-pixel sides from the colour image: an area-integrated edge is found between pixel centres."""

from __future__ import annotations

import cv2
import numpy as np

from servo_app.perception.components import largest_component
from servo_app.perception.planar import outline_corners_and_sides
from servo_app.perception.subpixel_edges import refine_sides

PINK = np.array([235.0, 110.0, 170.0])
GREY = np.array([90.0, 90.0, 95.0])
K_SUPER = 16


def _area_image(u0: float, v0: float, u1: float, v1: float, size: tuple[int, int] = (120, 160)) -> np.ndarray:
    """A pink axis-aligned rectangle [u0, u1] x [v0, v1] (pixel coordinates, centres at integers) on
    grey, each pixel the mean over its area (rendered 16x finer and averaged)."""
    h, w = size
    us = (np.arange(w * K_SUPER) + 0.5) / K_SUPER - 0.5
    vs = (np.arange(h * K_SUPER) + 0.5) / K_SUPER - 0.5
    inside = ((us >= u0) & (us < u1))[None, :] & ((vs >= v0) & (vs < v1))[:, None]
    fine = np.where(inside[..., None], PINK, GREY).astype(np.float32)
    return cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA).round().astype(np.uint8)


def _side_offsets(sides, u0: float, v0: float, u1: float, v1: float) -> list[float]:
    """Distance (px) of each side from the nearest true rectangle edge."""
    out = []
    for p, d in sides:
        if abs(d[0]) > abs(d[1]):  # horizontal side: v = const
            out.append(min(abs(p[1] - v0), abs(p[1] - v1)))
        else:
            out.append(min(abs(p[0] - u0), abs(p[0] - u1)))
    return out


def test_sides_move_onto_the_edges_between_pixel_centres() -> None:
    u0, v0, u1, v1 = 30.3, 40.8, 121.15, 86.55  # every edge at another sub-pixel phase
    img = _area_image(u0, v0, u1, v1)
    mask = largest_component(np.linalg.norm(img.astype(float) - PINK, axis=2) < 60.0, 50)
    corners, sides = outline_corners_and_sides(mask)
    assert len(corners) == 4
    before = _side_offsets(sides, u0, v0, u1, v1)
    refined = refine_sides(img, corners, sides)
    after = _side_offsets(refined, u0, v0, u1, v1)
    assert max(after) < 0.03, after
    assert max(before) > 0.1, before  # the mask alone cannot place them


def test_a_side_without_contrast_keeps_the_mask_line() -> None:
    img = _area_image(30.3, 40.8, 121.15, 86.55)
    flat = np.full_like(img, 120)
    mask = largest_component(np.linalg.norm(img.astype(float) - PINK, axis=2) < 60.0, 50)
    corners, sides = outline_corners_and_sides(mask)
    refined = refine_sides(flat, corners, sides)
    for (p, d), (q, e) in zip(sides, refined, strict=True):
        np.testing.assert_array_equal(p, q)
        np.testing.assert_array_equal(d, e)
