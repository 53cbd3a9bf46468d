"""Split a mask that holds the block and a touching same-coloured object, by the block's footprint.

Two objects of the block's colour that touch in the image, at the same depth on the
table, form one mask that no depth step separates. But the block rests on its
support plane, so its top face is a patch of the mask at one of the block's three
edge lengths above the plane, and every pixel of the block (top and side faces)
lies above that face's footprint on the plane. A touching cylinder, sphere or box of
another height has its own top elsewhere, outside the footprint.

``footprint_pieces`` finds those top-face patches (camera frame, metres): the mask's
pixels at height ``H`` +- ``tol`` above the plane, for each edge length ``H`` of the
block, opened by ``open_px`` (the side of a touching taller object crosses height ``H``
in a strip a few pixels wide, which would join the patch), in connected components;
it keeps a patch whose minimum-area rectangle on the plane is the block's face of the
other two edges (within ``dims_tol``); the piece is then every mask pixel above that
rectangle grown by ``grow`` and no higher than ``H + tol``. The registration and the
model check decide which piece, if any, is the block.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.fast_arrays import nonzero_yx
from servo_app.perception.support_plane import Plane


@dataclass(frozen=True)
class FootprintParams:
    """Tolerances of ``footprint_pieces`` (m, and a relative size tolerance)."""

    tol: float = 0.004  # m, a top face's pixels are this close to their height
    dims_tol: float = 0.2  # the patch's rectangle: within 20 % of the face's edges
    grow: float = 0.003  # m, the footprint grows by this to take the side faces' edge pixels
    min_fraction: float = 0.3  # a patch covers at least this share of the face (at its depth)
    open_px: int = 2  # px, the patches are opened by this radius: strips thinner than 2 r + 1 px go


def _plane_axes(n: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes of a plane with unit normal ``n``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


def footprint_pieces(
    mask: np.ndarray,
    depth: np.ndarray,
    K: Intrinsics,
    origin: tuple[int, int],
    plane: Plane,
    size: tuple[float, float, float],
    params: FootprintParams = FootprintParams(),
) -> list[np.ndarray]:
    """Pieces of ``mask`` (HxW bool window at ``origin`` (x, y)) standing on one block face, best first.

    ``depth``: the window's depth (HxW float32 m, NaN invalid); ``plane``: the support
    plane in the camera frame; ``size``: the block's edges (m). Pieces are ordered by
    how closely their top patch's rectangle matches the face (relative edge error).
    """
    ys, xs = nonzero_yx(mask & np.isfinite(depth))
    if len(ys) == 0:
        return []
    z = depth[ys, xs].astype(np.float64)
    pts = np.stack([(xs + origin[0] - K.cx) / K.fx * z, (ys + origin[1] - K.cy) / K.fy * z, z], axis=1)
    h = plane.height(pts)
    uv = pts @ _plane_axes(plane.n).T  # in-plane coordinates, m
    scored: list[tuple[float, np.ndarray]] = []
    edges = [float(s) for s in size]
    for axis in range(3):
        H = edges[axis]
        face = sorted(e for i, e in enumerate(edges) if i != axis)
        top: np.ndarray = np.zeros(mask.shape, np.uint8)
        sel = np.abs(h - H) < params.tol
        if not np.any(sel):
            continue
        top[ys[sel], xs[sel]] = 1
        if params.open_px > 0:  # a touching object's side crosses height H in a thin strip
            k = 2 * params.open_px + 1
            top = cv2.morphologyEx(top, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
            sel &= top[ys, xs] > 0
        n, labels = cv2.connectedComponents(top, connectivity=8)
        lab = labels[ys, xs]
        for c in range(1, n):
            idx = np.nonzero(sel & (lab == c))[0]
            z_med = float(np.median(z[idx]))
            expected_px = face[0] * face[1] * K.fx * K.fy / z_med**2 * abs(float(plane.n[2]))
            if len(idx) < params.min_fraction * expected_px or len(idx) < 20:
                continue
            (cx, cy), (w, ln), ang = cv2.minAreaRect(uv[idx].astype(np.float32))
            dims = sorted((float(w), float(ln)))
            err = max(abs(dims[0] / face[0] - 1.0), abs(dims[1] / face[1] - 1.0))
            if err > params.dims_tol:
                continue
            box = cv2.boxPoints(((cx, cy), (w + 2 * params.grow, ln + 2 * params.grow), ang))
            inside = _inside_convex(box.astype(np.float64), uv) & (h < H + params.tol)
            piece = np.zeros(mask.shape, bool)
            piece[ys[inside], xs[inside]] = True
            near = cv2.dilate(piece.view(np.uint8), np.ones((3, 3), np.uint8)) > 0
            piece |= near & mask & ~np.isfinite(depth)  # the depth holes at its edges
            scored.append((err, piece))
    scored.sort(key=lambda s: s[0])
    return [p for _, p in scored]


def _inside_convex(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 2) inside the convex polygon ``poly`` (M, 2), either orientation."""
    nxt = np.roll(poly, -1, axis=0)
    cross = (nxt[:, 0] - poly[:, 0])[None] * (pts[:, 1:2] - poly[:, 1][None]) - (nxt[:, 1] - poly[:, 1])[
        None
    ] * (pts[:, 0:1] - poly[:, 0][None])
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
