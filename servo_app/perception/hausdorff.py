"""Modified Hausdorff distance between image boundary points and projected model segments.

Paper 000, sec. 3.3, eqs. 9-11. ``T = {t_j}`` are boundary points (px) of the
target, ``M^ = {m^_i}`` the projected wireframe segments (px).

* eq. 11, point-to-segment distance: the perpendicular distance when the foot
  of the perpendicular falls inside the segment, else the distance to the
  nearer end point (``point_segment_distances``).
* eq. 10, directed distances: weighted means of nearest distances,
  ``h(T, M^) = sum_j W_j min_i d(t_j, m^_i) / sum_j W_j`` and the reverse, and
  ``H = max(h(T, M^), h(M^, T))`` (Dubuisson & Jain's "MHD": the *mean* of the
  nearest distances instead of the classical maximum, which makes it robust to
  outlier boundary points).

For the reverse direction the paper writes the mean over segments of
``min_j d(t_j, m^_i)``, which is near zero as soon as *one* boundary point
touches each segment. We use the Dubuisson-Jain reading: sample each segment
at ~1 px (weights proportional to length, eq. 10's ``W_m``) and average each
sample's distance to the nearest boundary point, read from a distance
transform of the boundary image (``DistanceField``) so an evaluation is a
table look-up rather than an N x M search.
"""

from __future__ import annotations

import cv2
import numpy as np


def point_segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. 11: N x L distances (px) from N points to L segments ``a[i] -> b[i]`` (all Nx2/Lx2 px)."""
    return np.sqrt(_point_segment_d2(points, a, b))


def nearest_segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per point, the eq. 11 distance (px) to the nearest of the L segments (N,)."""
    return np.sqrt(_point_segment_d2(points, a, b).min(axis=1))


def _point_segment_d2(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    px, py = p[:, :1], p[:, 1:2]  # N x 1
    ax, ay = a[:, 0], a[:, 1]  # L
    abx, aby = b[:, 0] - ax, b[:, 1] - ay
    len2 = abx * abx + aby * aby
    inv = np.where(len2 > 0, 1.0 / np.where(len2 > 0, len2, 1.0), 0.0)
    dx = px - ax  # N x L
    dy = py - ay
    s = np.clip((dx * abx + dy * aby) * inv, 0.0, 1.0)  # foot outside the segment -> nearer end point
    dx -= s * abx
    dy -= s * aby
    return dx * dx + dy * dy


def directed_point_to_segments(
    points: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    weights: np.ndarray | None = None,
    truncate: float | None = None,
) -> float:
    """``h(T, M^)`` of eq. 10: weighted mean over points of the distance to the nearest segment (px).

    ``truncate`` caps each distance (a robust variant; None = paper).
    Returns ``inf`` when there are no points or no segments.
    """
    if len(points) == 0 or len(a) == 0:
        return float("inf")
    d = nearest_segment_distances(points, a, b)
    if truncate is not None:
        d = np.minimum(d, truncate)
    if weights is None:
        return float(d.mean())
    w = np.asarray(weights, dtype=np.float64)
    return float((w * d).sum() / w.sum())


def directed_points(a_pts: np.ndarray, b_pts: np.ndarray) -> float:
    """Mean over ``a_pts`` of the distance to the nearest of ``b_pts`` (Dubuisson-Jain d(A, B))."""
    if len(a_pts) == 0 or len(b_pts) == 0:
        return float("inf")
    diff = np.asarray(a_pts, np.float64)[:, None, :] - np.asarray(b_pts, np.float64)[None, :, :]
    return float(np.sqrt((diff**2).sum(-1)).min(axis=1).mean())


def modified_hausdorff_points(a_pts: np.ndarray, b_pts: np.ndarray) -> float:
    """Dubuisson-Jain MHD between two point sets: ``max(d(A, B), d(B, A))`` (px)."""
    return max(directed_points(a_pts, b_pts), directed_points(b_pts, a_pts))


def modified_hausdorff(
    points: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    step_px: float = 1.0,
) -> float:
    """Eq. 10 by brute force (reference implementation, O(N*L + N*S)).

    ``H = max(h(T, M^), h(M^, T))`` with ``h(M^, T)`` averaged over points sampled
    every ``step_px`` along the segments (length weighting).
    """
    from servo_app.perception.wireframe import sample_segments

    h_tm = directed_point_to_segments(points, a, b)
    h_mt = directed_points(sample_segments(a, b, step_px), points)
    return max(h_tm, h_mt)


class DistanceField:
    """Distance (px) from every pixel to the nearest boundary pixel, with bilinear look-up.

    Built once per frame from a boolean boundary image with
    ``cv2.distanceTransform`` (exact Euclidean, ``DIST_MASK_PRECISE``).
    Look-ups outside the image return ``outside`` px.

    Optionally ``silhouette`` (a filled boolean mask) adds its outline at
    *sub-pixel* accuracy: a signed distance (outside > 0) whose zero crossing
    lies half-way between the last pixel centre inside and the first outside,
    interpolated bilinearly before taking the absolute value. The field is then
    ``min(|signed distance to the outline|, distance to the boundary pixels)``.
    """

    def __init__(
        self, boundary: np.ndarray, outside: float = 50.0, silhouette: np.ndarray | None = None
    ) -> None:
        boundary = np.asarray(boundary, dtype=bool)
        self.outside = float(outside)
        self.height, self.width = boundary.shape
        if boundary.any():
            src = np.where(boundary, 0, 255).astype(np.uint8)
            self.dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)
        else:
            self.dist = np.full(boundary.shape, self.outside, dtype=np.float32)
        self.signed: np.ndarray | None = None
        if silhouette is not None:
            sil = np.asarray(silhouette, dtype=bool)
            if sil.shape != boundary.shape:
                raise ValueError(f"silhouette shape {sil.shape} != boundary shape {boundary.shape}")
            if sil.any() and not sil.all():
                d_out = cv2.distanceTransform(
                    np.where(sil, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
                )
                d_in = cv2.distanceTransform(sil.astype(np.uint8) * 255, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                self.signed = np.where(sil, 0.5 - d_in, d_out - 0.5).astype(np.float32)
        layers = [self.dist] if self.signed is None else [self.dist, self.signed]
        self._fields = np.stack(layers, axis=-1)  # H x W x (1|2) for one gather per look-up

    def lookup(self, pts: np.ndarray) -> np.ndarray:
        """Bilinear distance (px) at Nx2 (u, v) pixel positions."""
        u = pts[:, 0]
        v = pts[:, 1]
        inside = (u >= 0) & (v >= 0) & (u <= self.width - 1) & (v <= self.height - 1)
        uc = np.clip(u, 0, self.width - 1.001)
        vc = np.clip(v, 0, self.height - 1.001)
        u0 = uc.astype(np.intp)
        v0 = vc.astype(np.intp)
        fu = (uc - u0)[:, None]
        fv = (vc - v0)[:, None]
        f = self._fields
        val = (f[v0, u0] * (1 - fu) + f[v0, u0 + 1] * fu) * (1 - fv) + (
            f[v0 + 1, u0] * (1 - fu) + f[v0 + 1, u0 + 1] * fu
        ) * fv
        d = val[:, 0] if val.shape[1] == 1 else np.minimum(val[:, 0], np.abs(val[:, 1]))
        return np.where(inside, d, self.outside)

    def directed_from(
        self, pts: np.ndarray, weights: np.ndarray | None = None, truncate: float | None = None
    ) -> float:
        """``h(P, T)``: (weighted) mean distance of the points to the boundary (px)."""
        if len(pts) == 0:
            return float("inf")
        d = self.lookup(pts)
        if truncate is not None:
            d = np.minimum(d, truncate)
        if weights is None:
            return float(d.mean())
        return float((weights * d).sum() / weights.sum())
