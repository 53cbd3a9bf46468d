"""Mask outline pixels that are not the block's silhouette because the outside is raised off the table.

The silhouette refinement pulls the block's projected outline onto the mask's
outer contour. That is right where the block's edge meets the table, but the
colour mask can stop short of the silhouette: a side face in deep shadow (dark,
no longer the target's colour) is part of the block's outline in the image
but not of the mask, and pulling the model onto the top face's edge there moves
the pose sideways by the side face's width (2-4 mm). A touching object beside the
block is the same case: the contour there separates two raised surfaces.

So a contour pixel is *raised* when, in the band ``ring_px`` px outside the mask
(beyond the misregistration and the flying pixels of the depth edge), most of
the pixels within ``radius`` px of it stand more than ``min_height_m`` above the
surface the block rests on (the support plane, or a deck above it: ``floor_m``).
Those pixels are left out of the silhouette residuals, as the outline behind a
nearer occluder is (``segment.occluded_contour``); the pose is then fixed there
by the block's depth (the top face's cloud ends where the face does) and by the
rest of the outline.

Frames: pixels of the crop (``origin`` its top-left corner in the frame), depth
and the plane in the camera optical frame (m).
"""

from __future__ import annotations

import cv2
import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.support_plane import Plane


def raised_contour(
    contour: np.ndarray,
    mask: np.ndarray,
    depth: np.ndarray,
    K: Intrinsics,
    plane: Plane,
    origin: tuple[int, int] = (0, 0),
    *,
    min_height_m: float = 0.006,
    floor_m: float = 0.0,
    ring_px: tuple[int, int] = (3, 7),
    radius: int = 6,
    min_fraction: float = 0.5,
) -> np.ndarray:
    """Bool per contour pixel (u, v in crop coordinates): the outside next to it is raised (module doc).

    Args:
        contour: (N, 2) outline pixels (u, v) of ``mask``, crop coordinates.
        mask: (H, W) bool, the block's mask in the crop.
        depth: (H, W) depth of the crop (m, NaN or <= 0 invalid).
        K: the frame's intrinsics; ``origin``: the crop's top-left pixel in the frame.
        plane: the support plane near the block (camera frame).
        min_height_m: an outside pixel higher than this above the block's floor is raised (m).
        floor_m: the height of the block's bottom above ``plane`` (m): 0 on the table, the
            deck's height when the block stands on an AGV deck or another raised surface
            that the plane is not (the surface the block rests on is never "raised").
        ring_px: (inner, outer) distance of the outside band from the mask (px).
        radius: half-size of the square around a contour pixel whose band pixels vote (px).
        min_fraction: raised share of the voting band pixels (with depth) that marks the pixel.
    """
    n = len(contour)
    if n == 0:
        return np.zeros(0, dtype=bool)
    m8 = mask.view(np.uint8) if mask.dtype == np.bool_ else (mask > 0).astype(np.uint8)
    inner, outer = ring_px
    # only the band within ``radius`` of the outline is read: work on the mask's box grown by that
    bx, by, bw, bh = cv2.boundingRect(m8)
    g = outer + radius + 1
    x0, y0 = max(0, bx - g), max(0, by - g)
    x1, y1 = min(mask.shape[1], bx + bw + g), min(mask.shape[0], by + bh + g)
    m8 = m8[y0:y1, x0:x1]
    depth = depth[y0:y1, x0:x1]
    origin = (origin[0] + x0, origin[1] + y0)
    contour = np.asarray(contour) - (x0, y0)
    z = np.asarray(depth, dtype=np.float32)
    h, w = z.shape
    u = (np.arange(w, dtype=np.float32) + np.float32(origin[0]) - np.float32(K.cx)) / np.float32(K.fx)
    v = (np.arange(h, dtype=np.float32) + np.float32(origin[1]) - np.float32(K.cy)) / np.float32(K.fy)
    nx, ny, nz = (np.float32(c) for c in plane.n)
    with np.errstate(invalid="ignore"):
        height = z * (nx * u[None, :] + ny * v[:, None] + nz) + np.float32(plane.d)
        has_depth = np.isfinite(z) & (z > 0)
        high = has_depth & (height > np.float32(floor_m + min_height_m))
    if not np.any(high & (m8 == 0)):  # nothing raised outside the mask at all (the band is outside it)
        return np.zeros(n, dtype=bool)
    near = cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inner + 1, 2 * inner + 1)))
    far = cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * outer + 1, 2 * outer + 1)))
    band = (far > 0) & (near == 0)
    valid = band & has_depth
    raised = band & high
    if not raised.any():
        return np.zeros(n, dtype=bool)
    k = (2 * radius + 1, 2 * radius + 1)
    votes = cv2.boxFilter(valid.view(np.uint8), cv2.CV_32F, k, normalize=False)
    up = cv2.boxFilter(raised.view(np.uint8), cv2.CV_32F, k, normalize=False)
    cu = np.minimum(np.maximum(np.round(contour[:, 0]).astype(int), 0), w - 1)  # (np.clip is slower)
    cv = np.minimum(np.maximum(np.round(contour[:, 1]).astype(int), 0), h - 1)
    at = cv * w + cu
    nv, nu = votes.ravel()[at], up.ravel()[at]
    return (nv > 0) & (nu > min_fraction * np.maximum(nv, 1.0))
