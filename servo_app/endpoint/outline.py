"""Sub-pixel image position of a known convex solid from its binary blob: the outline fit.

A blob's area centroid is quantised by the pixel grid: the camera samples the scene at the
pixel centres without anti-aliasing, so a long straight edge (the side of an upright cylinder
seen face-on) moves the centroid by up to half a pixel times its share of the area, and that
error is the same in every frame of a static scene. The outline fit uses every boundary pixel
instead: it moves (and scales) the model's projected outline until it explains the pixels in a
band around the blob's boundary, each compared with a soft inside indicator of the outline::

    r_i = inside_i - clip(0.5 - d_i / w, 0, 1)       d_i: signed distance of pixel centre i
                                                     from the outline (px, < 0 inside)

minimised by Gauss-Newton over (shift u, shift v, scale) for ramp widths ``w`` from wide to
narrow. A narrow ramp (0.25 px) makes each boundary pixel an interval constraint on where the
outline may pass, so the curved parts of the outline -- whose pixel crossings fall at every
sub-pixel phase -- pin the position that a straight edge leaves open. Pixels farther than
``w / 2`` from the outline carry no gradient: an occluding contour (a finger across the marker)
that is not near the model outline does not pull it. The scale absorbs a model a little too
small or large (a tessellated render of a sphere), so only the outline's position is used.

Frames and units: pixel coordinates (u right, v down, px) of the full image, pixel centres at
integers; 3-D points in the frame of the 3x4 projection matrix ``P`` (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: Ramp widths (px) of the fit, wide to narrow.
RAMPS_PX = (1.0, 0.5, 0.25)
#: Gauss-Newton iterations per ramp width.
ITERATIONS = 5
#: Largest step per iteration: shift (px) and relative scale.
MAX_SHIFT_PX = 0.3
MAX_SCALE_STEP = 0.02
#: Fewer pixels on the ramp than this: the fit stops (nothing constrains it).
MIN_ACTIVE = 6
#: A ramp's iterations end when a step is smaller than this: shift (px) and relative scale.
STEP_TOL_PX = 1e-4
STEP_TOL_SCALE = 1e-5


@dataclass(frozen=True)
class OutlineFit:
    """The fitted outline: its reference point (the projected solid centre, moved with the outline,
    px), the scale relative to the model and the boundary pixels on the final ramp."""

    centre_uv: np.ndarray
    scale: float
    active: int


def project(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) pixels (u, v) of the (N, 3) ``points`` (frame of the 3x4 ``P``, m)."""
    h = points @ P[:, :3].T + P[:, 3]
    return h[:, :2] / h[:, 2:3]


def outline(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The convex outline (M, 2) px of the (N, 3) boundary ``points`` of a convex solid seen through ``P``:
    the convex hull of their projections, in the hull's order."""
    uv = project(P, points)
    idx = cv2.convexHull(uv.astype(np.float32), returnPoints=False).reshape(-1)
    return uv[idx]


def polygon_area_centroid(poly: np.ndarray) -> tuple[float, np.ndarray]:
    """Area (px²) and area centroid (px) of a simple polygon (M, 2), either orientation."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a2 = float(cross.sum())
    if abs(a2) < 1e-12:
        return 0.0, poly.mean(axis=0) if len(poly) else np.zeros(2)
    cx = float(((x + xn) * cross).sum()) / (3.0 * a2)
    cy = float(((y + yn) * cross).sum()) / (3.0 * a2)
    return abs(a2) / 2.0, np.array([cx, cy])


def boundary_band(
    mask: np.ndarray, x0: int, y0: int, foreign: np.ndarray | None = None, width: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """The pixels within ``width`` px (chessboard distance) of the boundary of ``mask`` (bool, a box
    whose top-left pixel is (``x0``, ``y0``) of the full image): centres (N, 2) (u, v) px of the full
    image and inside flags (N,) 0.0 / 1.0.

    Outside pixels marked in ``foreign`` (bool, the shape of ``mask``: another object there) are left
    out: where the blob borders something coloured, its boundary may be an occluding contour.
    """
    pad = width + 1
    h, w = mask.shape
    m = np.zeros((h + 2 * pad, w + 2 * pad), np.uint8)
    m[pad : pad + h, pad : pad + w] = mask
    k = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    band = cv2.dilate(m, k) != cv2.erode(m, k)
    if foreign is not None:
        band[pad : pad + h, pad : pad + w] &= ~np.asarray(foreign, dtype=bool)
    ys, xs = np.nonzero(band)
    uv = np.column_stack([xs + (x0 - pad), ys + (y0 - pad)]).astype(np.float64)
    return uv, m[ys, xs].astype(np.float64)


def _half_planes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per edge of the convex polygon: its start vertex (M, 2) and outward unit normal (M, 2)."""
    e = np.roll(poly, -1, axis=0) - poly
    length = np.hypot(e[:, 0], e[:, 1])
    keep = length > 1e-9
    a, e, length = poly[keep], e[keep], length[keep]
    n = np.column_stack([e[:, 1], -e[:, 0]]) / length[:, None]
    # outward: the polygon's centroid is on the inner side of every edge
    inner = ((poly.mean(axis=0) - a) * n).sum(axis=1)
    n[inner > 0] *= -1.0
    return a, n


def fit_outline(
    poly: np.ndarray,
    centre_uv: np.ndarray,
    uv: np.ndarray,
    inside: np.ndarray,
    ramps: tuple[float, ...] = RAMPS_PX,
    iterations: int = ITERATIONS,
) -> OutlineFit:
    """Shift and scale (about ``centre_uv``) of the convex model outline ``poly`` (M, 2) px that best
    explain the band pixels ``uv`` (N, 2) px with their ``inside`` flags (module doc).

    ``centre_uv`` is the projected solid centre (px) the outline belongs to; the fit returns it moved
    with the outline. With too few band pixels near the outline the fit stops where it is.
    """
    a0, n = _half_planes(np.asarray(poly, np.float64))
    c0 = np.asarray(centre_uv, np.float64)
    arm = ((a0 - c0) * n).sum(axis=1)  # d(edge offset)/d(scale), px
    # n_k . x_i - n_k . c0 (N, M): the signed distances are rel - s arm_k - n_k . t
    rel = uv @ n.T - (c0 * n).sum(axis=1)
    rows = np.arange(len(uv))
    t = np.zeros(2)
    s = 1.0
    active = 0
    for w in ramps:
        for _ in range(iterations):
            d_all = rel - (s * arm + n @ t)
            k = d_all.argmax(axis=1)
            val = 0.5 - d_all[rows, k] / w
            on = (val > 0.0) & (val < 1.0)
            active = int(np.count_nonzero(on))
            if active < MIN_ACTIVE:
                break
            kon = k[on]
            # r = inside - (0.5 - d / w), d = n_k.x - (n_k.c0 + s arm_k + n_k.t):
            # dr/dt = -n_k / w, dr/ds = -arm_k / w; Gauss-Newton on the normal equations
            J = np.empty((active, 3))
            J[:, :2] = n[kon]
            J[:, 2] = arm[kon]
            r = inside[on] - val[on]
            A = J.T @ J
            A[np.diag_indices(3)] += 1e-9
            # J_r = -J / w, so the step -(J_r^T J_r)^-1 J_r^T r = w (J^T J)^-1 J^T r
            step = w * np.linalg.solve(A, J.T @ r)
            step[:2] = np.clip(step[:2], -MAX_SHIFT_PX, MAX_SHIFT_PX)
            step[2] = min(MAX_SCALE_STEP, max(-MAX_SCALE_STEP, float(step[2])))
            t += step[:2]
            s += float(step[2])
            if max(abs(step[0]), abs(step[1])) < STEP_TOL_PX and abs(step[2]) < STEP_TOL_SCALE:
                break
    return OutlineFit(c0 + t, s, active)


def sphere_limb(centre: np.ndarray, radius: float, eye: np.ndarray, n: int = 64) -> np.ndarray:
    """(n, 3) points of a sphere's limb seen from ``eye``: the circle where the rays from ``eye`` touch
    the sphere (same frame as ``centre`` and ``eye``, m). Its projection is the sphere's outline."""
    v = np.asarray(centre, np.float64) - np.asarray(eye, np.float64)
    dist = math.sqrt(float(v @ v))
    a = v / dist
    c = centre - a * (radius * radius / dist)
    rr = radius * math.sqrt(max(0.0, 1.0 - radius * radius / (dist * dist)))
    # x, y: an orthonormal pair across the viewing direction a
    x = np.array([0.0, a[2], -a[1]]) if abs(a[0]) < 0.9 else np.array([-a[2], 0.0, a[0]])
    x /= math.sqrt(float(x @ x))
    y = np.array([a[1] * x[2] - a[2] * x[1], a[2] * x[0] - a[0] * x[2], a[0] * x[1] - a[1] * x[0]])
    cos, sin = _UNIT_CIRCLE.get(n) or _unit_circle(n)
    return c + rr * (np.outer(cos, x) + np.outer(sin, y))


_UNIT_CIRCLE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _unit_circle(n: int) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    _UNIT_CIRCLE[n] = (np.cos(th), np.sin(th))
    return _UNIT_CIRCLE[n]


def camera_centre(P: np.ndarray) -> np.ndarray:
    """The optical centre (3,) of the 3x4 ``P`` in its world frame (m)."""
    return -np.linalg.solve(P[:, :3], P[:, 3])
