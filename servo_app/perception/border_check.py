"""Does an object run off the image? The target's colour between a mask and the image border.

A mask that touches the image border is leaving the view. But a cold-start mask is
built from cells and its outline is re-decided pixel by pixel, so an object that
runs off the image can leave a mask that stops a few pixels short of the border --
and its visible part may then pass for the whole block. ``runs_off_image`` looks at
the pixels between the mask and each image edge it comes within ``near_px`` of,
along the rows (columns) the mask reaches it on: when most of them have the
target's colour, the object continues past the border.
"""

from __future__ import annotations

import cv2
import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.colour_model import chromaticity
from servo_app.perception.fast_arrays import nonzero_yx
from servo_app.perception.support_plane import Plane


def runs_off_image(
    mask: np.ndarray,
    origin: tuple[int, int],
    color: np.ndarray,
    depth: np.ndarray,
    K: Intrinsics,
    plane: Plane | None,
    target_rg: np.ndarray,
    near_px: int,
    max_distance: float,
    plane_tol: float,
    min_fraction: float = 0.5,
) -> bool:
    """True if the target's colour fills the gap between ``mask`` and an image edge it is near.

    ``mask``: HxW bool window at ``origin`` (x, y) of the full image ``color``
    (H0xW0x3 RGB) and ``depth`` (H0xW0 float32 m, NaN invalid); ``target_rg``: the
    target's rg-chromaticity. A gap pixel is the object's when it is within
    ``max_distance`` of it (rg units) and, with a support ``plane`` and valid depth,
    more than ``plane_tol`` (m) above the plane: a table of nearly the block's colour
    is not an object running off the image.
    """
    H, W = color.shape[:2]
    bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask, dtype=np.uint8))
    if bw == 0:
        return False
    x0, y0 = bx + origin[0], by + origin[1]
    x1, y1 = x0 + bw - 1, y0 + bh - 1
    if all(not 0 < dist <= near_px for dist in (x0, W - 1 - x1, y0, H - 1 - y1)):
        return False  # no image edge near: nothing to look at
    ys, xs = nonzero_yx(mask)
    u, v = xs + origin[0], ys + origin[1]
    gaps: list[tuple[np.ndarray, np.ndarray]] = []
    for far, coord, along, size in ((False, u, v, W), (True, u, v, W), (False, v, u, H), (True, v, u, H)):
        edge = coord.max() if far else coord.min()
        dist = (size - 1 - edge) if far else edge
        if dist <= 0 or dist > near_px:
            continue
        near = coord >= edge - 2 if far else coord <= edge + 2
        lines = np.unique(along[near])  # the rows (columns) on which the mask reaches its extreme
        span = np.arange(edge + 1, size) if far else np.arange(0, edge)
        if coord is u:
            rows, cols = np.broadcast_arrays(lines[:, None], span[None, :])
        else:
            rows, cols = np.broadcast_arrays(span[:, None], lines[None, :])
        gaps.append((rows.ravel(), cols.ravel()))
    for rows, cols in gaps:
        r, g, _ = chromaticity(color[rows, cols].reshape(-1, 1, 3))
        hit = np.hypot(r.ravel() - target_rg[0], g.ravel() - target_rg[1]) <= max_distance
        if plane is not None:
            z = depth[rows, cols].astype(np.float64)
            ok = np.isfinite(z)
            pts = np.stack([(cols - K.cx) / K.fx * z, (rows - K.cy) / K.fy * z, z], axis=1)
            with np.errstate(invalid="ignore"):
                hit &= ~ok | (plane.height(pts) > plane_tol)
        if np.mean(hit) >= min_fraction:
            return True
    return False
