"""The surface the block stands on: the dominant plane of a coarse depth grid (camera frame, metres).

The block rests on a table or an AGV deck, which fills much of the view. Cells of
that plane are background for certain, whatever their colour: a table whose
wood is nearly the block's pink must never become a candidate. The plane is fit
by RANSAC on back-projected cell centres (a few thousand points: ~1-2 ms),
refined by least squares on its inliers, and accepted only when it is large
compared with the block (a close-up whose largest plane is the block's own top
face must not erase the block).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.fast_arrays import rows_mean


@dataclass(frozen=True)
class Plane:
    """``n · p + d = 0`` in the camera frame (unit normal ``n`` pointing towards the camera, m)."""

    n: np.ndarray
    d: float
    inliers: int

    def height(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (m) of points (..., 3) from the plane, > 0 on the camera's side."""
        return p @ self.n + self.d

    def grid_height(
        self, z: np.ndarray, cell: int, K: Intrinsics, origin: tuple[int, int] = (0, 0)
    ) -> np.ndarray:
        """``height`` of the back-projected centres of ``cell``-px cells with depth ``z`` (gh, gw), m.

        The same as ``height(cell_points(z, cell, K, origin))`` without the (gh, gw, 3)
        points: n . (z ray) + d = z (a_u + b_v + n_z) + d, separable in u and v.
        """
        gh, gw = z.shape
        u = origin[0] + (np.arange(gw) + 0.5) * cell - 0.5
        v = origin[1] + (np.arange(gh) + 0.5) * cell - 0.5
        a = (self.n[0] * (u - K.cx) / K.fx).astype(np.float32)
        b = (self.n[1] * (v - K.cy) / K.fy + self.n[2]).astype(np.float32)
        return z * (a[None, :] + b[:, None]) + np.float32(self.d)


def refit_plane(points: np.ndarray, plane: Plane, tol: float = 0.006, min_points: int = 50) -> Plane:
    """``plane`` refit by least squares to the ``points`` (N, 3) within ``tol`` (m) of it.

    A plane fitted over the whole view can be tilted by a fraction of a degree, which
    moves it by a few tenths of a millimetre under an object 0.2 m from its centroid;
    refit on the surface right around the object, it is exact there. Returns ``plane``
    itself when fewer than ``min_points`` points are near it.
    """
    p = _finite_rows(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    q = p[np.abs(plane.height(p)) < tol] if len(p) else p
    if len(q) < min_points:
        return plane
    centre, normal = _least_squares_plane(q)
    normal = normal if normal @ plane.n > 0 else -normal
    return Plane(normal, -float(normal @ centre), len(q))


def reuse_plane(
    points: np.ndarray, prior: Plane, *, tol: float = 0.006, min_share: float = 0.5, min_inliers: int = 50
) -> Plane | None:
    """``prior`` (e.g. the previous frame's support) refit by least squares if it is still the main plane.

    ``points`` (N, 3) camera-frame metres, NaN rows ignored. The points within ``tol``
    (m) of ``prior`` are refit (as :func:`fit_support_plane` refits its best
    hypothesis) and the refit plane's inliers counted. It is returned when they are
    at least ``min_share`` of the points -- a plane holding most of them is the one
    RANSAC would find -- and at least ``min_inliers``; else None (the camera or the
    support moved: run :func:`fit_support_plane`). The normal points towards the camera.
    """
    p = _finite_rows(points.reshape(-1, 3))
    need = max(min_inliers, 3, min_share * len(p))
    inl = np.abs(p @ prior.n + prior.d) < tol
    if int(inl.sum()) < need:
        return None
    centre, normal = _least_squares_plane(p[inl])
    if normal @ centre > 0:  # towards the camera (the origin)
        normal = -normal
    d = -float(normal @ centre)
    n_inl = int(np.count_nonzero(np.abs(p @ normal + d) < tol))
    return Plane(normal, d, n_inl) if n_inl >= need else None


def _finite_rows(p: np.ndarray) -> np.ndarray:
    """The rows of ``p`` (N, 3) without NaN or inf (``p`` itself when all are finite)."""
    ok = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])  # (faster than all(axis=1))
    return p if ok.all() else p[ok]


def _least_squares_plane(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid, unit normal) of the total-least-squares plane of points ``q`` (N, 3), m.

    The normal is the eigenvector of the smallest eigenvalue of the 3x3 scatter
    matrix (the last right singular vector of the centred points, without their SVD);
    its sign is arbitrary.
    """
    centre = rows_mean(q)
    c = q - centre
    _, vecs = np.linalg.eigh(c.T @ c)
    return centre, vecs[:, 0]


def cell_points(z: np.ndarray, cell: int, K: Intrinsics, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(gh, gw, 3) back-projected centres (m) of ``cell``-px cells with mean depth ``z`` (NaN: none)."""
    gh, gw = z.shape
    u = origin[0] + (np.arange(gw) + 0.5) * cell - 0.5
    v = origin[1] + (np.arange(gh) + 0.5) * cell - 0.5
    out = np.empty((gh, gw, 3))
    out[..., 2] = z
    np.multiply(((u - K.cx) / K.fx)[None, :], out[..., 2], out=out[..., 0])
    np.multiply(((v - K.cy) / K.fy)[:, None], out[..., 2], out=out[..., 1])
    return out


def fit_support_plane(
    points: np.ndarray,
    *,
    tol: float = 0.006,
    min_inliers: int = 50,
    iterations: int = 64,
    score_points: int = 600,
    seed: int = 0,
) -> Plane | None:
    """The plane (camera frame) with the most points within ``tol`` (m) of it, or None.

    ``points`` (N, 3) may hold NaN rows (ignored). ``iterations`` random 3-point
    hypotheses are scored on ``score_points`` of the points; the best is refit by
    least squares on all its inliers. Deterministic for a given ``seed``.
    """
    p = _finite_rows(points.reshape(-1, 3))
    if len(p) < max(min_inliers, 3):
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(p), size=(iterations, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not np.any(ok):
        return None
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, a[ok])
    # score the hypotheses on a fixed-size sample: the cost does not grow with the view
    sample = p if len(p) <= score_points else p[rng.choice(len(p), score_points, replace=False)]
    counts = (np.abs(sample @ n.T + d) < tol).sum(axis=0)
    k = int(np.argmax(counts))
    inl = np.abs(p @ n[k] + d[k]) < tol
    if int(inl.sum()) < min_inliers:
        return None
    centre, normal = _least_squares_plane(p[inl])
    if normal @ centre > 0:  # point the normal towards the camera (the origin)
        normal = -normal
    dd = -float(normal @ centre)
    inl = np.abs(p @ normal + dd) < tol
    return Plane(normal, dd, int(inl.sum()))


def support_cells(
    z: np.ndarray,
    cell: int,
    K: Intrinsics,
    min_area_m2: float,
    *,
    tol: float = 0.006,
    seed: int = 0,
    origin: tuple[int, int] = (0, 0),
    prior: Plane | None = None,
) -> tuple[np.ndarray, Plane | None]:
    """(gh, gw) bool cells lying on the support plane, and the plane (None: no large plane).

    The plane is accepted when its inlier cells cover at least ``min_area_m2`` of
    surface (each cell's area at its depth), e.g. a few times the block's largest face.
    ``origin``: pixel (x, y) of the grid's first cell when it covers a window.
    ``prior``: a plane expected to be the support (the previous frame's, camera
    frame): refit by least squares when it still holds most cells (:func:`reuse_plane`),
    else the RANSAC of :func:`fit_support_plane` runs.
    """
    pts = cell_points(z, cell, K, origin)
    plane = None if prior is None else reuse_plane(pts, prior, tol=tol)
    if plane is None:
        plane = fit_support_plane(pts, tol=tol, seed=seed)
    if plane is None:
        return np.zeros(z.shape, dtype=bool), None
    with np.errstate(invalid="ignore"):
        on = np.abs(plane.height(pts)) < tol
    on &= np.isfinite(z)
    cell_area = (cell / K.fx) * (cell / K.fy) * np.where(on, z.astype(np.float64), 0.0) ** 2
    if float(cell_area.sum()) < min_area_m2:
        return np.zeros(z.shape, dtype=bool), None
    return on, plane
