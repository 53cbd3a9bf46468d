"""Marker-free boards: plain chessboard and symmetric / asymmetric circle grids.

Geometry (target frame: origin at the board's top-left outer corner, x along
the rows to the right, y down, z into the board; metres). ``cols x rows``
points, pitch ``p``:

* ``chessboard``: ``squares_x x squares_y`` squares of edge ``p``, the top-left
  one black; the points are the ``(squares_x - 1) x (squares_y - 1)`` inner
  corners at ``((j + 1) p, (i + 1) p)``, row ``i``, column ``j``;
* ``circles`` (symmetric): ``squares_x x squares_y`` black circles of diameter
  ``d`` at ``((j + 1) p, (i + 1) p)``;
* ``acircles`` (asymmetric, OpenCV's layout): ``squares_x`` circles per row,
  ``squares_y`` rows, at ``((2 j + i % 2 + 1) p, (i + 1) p)``.

Detection is OpenCV's: ``findChessboardCornersSB`` (then ``cornerSubPix``; the
exhaustive search only when the quick one fails) and
``findCirclesGrid``. Their point order is the grid *as it appears in the
image*: it may be mirrored or turned by 180 deg against the board. The order
is fixed here (:func:`orient_grid`): of the orderings that map the board onto
itself, keep those that see the board from its printed side (positive
orientation of the board-to-image homography), then

* a chessboard with ``squares_x + squares_y`` odd: the one that puts a black
  square at the top-left corner (unique, whatever the view);
* otherwise (a symmetric pattern): the one whose x axis points most to the
  image's right -- consistent between views only while the camera's roll
  about the board stays within +-90 deg of upright, so prefer an
  asymmetric pattern (ChArUco, ArUco grid, odd-sum chessboard, ``acircles``
  with an odd number of rows) for hand-eye and stereo calibration.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

__all__ = ["detect_grid", "draw_grid", "grid_points", "grid_shape"]

GridKind = str  # "chessboard" | "circles" | "acircles"


def grid_shape(kind: GridKind, squares_x: int, squares_y: int) -> tuple[int, int]:
    """(cols, rows) of detected points: OpenCV's ``patternSize``."""
    if kind == "chessboard":
        return squares_x - 1, squares_y - 1
    return squares_x, squares_y


def grid_points(kind: GridKind, squares_x: int, squares_y: int, pitch_m: float) -> np.ndarray:
    """Nx3 points in the target frame (m), row-major (row ``i``, column ``j``)."""
    cols, rows = grid_shape(kind, squares_x, squares_y)
    i, j = np.mgrid[0:rows, 0:cols]
    x = (2 * j + i % 2 + 1) if kind == "acircles" else (j + 1)
    pts = np.column_stack([x.ravel() * pitch_m, (i.ravel() + 1) * pitch_m, np.zeros(rows * cols)])
    return pts.astype(np.float64)


def draw_grid(
    kind: GridKind,
    squares_x: int,
    squares_y: int,
    pitch_m: float,
    diameter_m: float,
    size_m: tuple[float, float],
    px_per_m: float,
) -> np.ndarray:
    """The printed pattern, uint8 (0 black, 255 white), pixel centres at ``x * s - 0.5``."""
    w_px, h_px = round(size_m[0] * px_per_m), round(size_m[1] * px_per_m)
    sx, sy = w_px / size_m[0], h_px / size_m[1]
    if kind == "chessboard":
        u = (np.arange(w_px) + 0.5) / sx  # pixel centre in m
        v = (np.arange(h_px) + 0.5) / sy
        col = np.floor(u / pitch_m).astype(int)
        row = np.floor(v / pitch_m).astype(int)
        black = (row[:, None] + col[None, :]) % 2 == 0
        return np.where(black, 0, 255).astype(np.uint8)
    img = np.full((h_px, w_px), 255, np.uint8)
    shift = 4
    r = round(diameter_m / 2 * sx * (1 << shift))
    for x, y, _ in grid_points(kind, squares_x, squares_y, pitch_m):
        c = (round((x * sx - 0.5) * (1 << shift)), round((y * sy - 0.5) * (1 << shift)))
        cv2.circle(img, c, r, 0, thickness=-1, lineType=cv2.LINE_AA, shift=shift)
    return img


def _blob_detector(gray: np.ndarray) -> cv2.SimpleBlobDetector:
    p = cv2.SimpleBlobDetector.Params()
    p.minArea = 8.0
    p.maxArea = float(gray.shape[0] * gray.shape[1]) / 8.0
    p.minThreshold, p.maxThreshold, p.thresholdStep = 20.0, 235.0, 10.0
    p.filterByConvexity = True
    p.minConvexity = 0.85
    p.filterByInertia = True
    p.minInertiaRatio = 0.05
    return cv2.SimpleBlobDetector.create(p)


def _find(kind: GridKind, gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """Raw OpenCV detection: (rows*cols)x2 points in OpenCV's order, None if not found."""
    if kind == "chessboard":
        found, pts = False, None
        for flags in (cv2.CALIB_CB_NORMALIZE_IMAGE, cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE):
            found, pts = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
            if found and pts is not None:
                break
        if not found or pts is None:
            return None
        pts = np.asarray(pts, np.float32).reshape(-1, 1, 2)
        grid = pts.reshape(rows, cols, 2).astype(np.float64)
        spacing = min(
            float(np.min(np.linalg.norm(np.diff(grid, axis=1), axis=2))) if cols > 1 else np.inf,
            float(np.min(np.linalg.norm(np.diff(grid, axis=0), axis=2))) if rows > 1 else np.inf,
        )
        win = int(np.clip(spacing * 0.3, 2, 10))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
        cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), criteria)
        return pts.reshape(-1, 2).astype(np.float64)
    base = cv2.CALIB_CB_SYMMETRIC_GRID if kind == "circles" else cv2.CALIB_CB_ASYMMETRIC_GRID
    detector = _blob_detector(gray)
    for flags in (base, base | cv2.CALIB_CB_CLUSTERING):
        found, pts = cv2.findCirclesGrid(gray, (cols, rows), None, flags, detector)
        if found and pts is not None:
            return np.asarray(pts, np.float64).reshape(-1, 2)
    return None


def _homography(obj_xy: np.ndarray, img: np.ndarray) -> tuple[np.ndarray | None, float]:
    H, _ = cv2.findHomography(obj_xy, img, 0)
    if H is None or not np.all(np.isfinite(H)):
        return None, float("inf")
    p = cv2.perspectiveTransform(obj_xy.reshape(-1, 1, 2), H).reshape(-1, 2)
    return H, float(np.sqrt(np.mean(np.sum((p - img) ** 2, axis=1))))


def _jacobian(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """2x2 derivative of the homography's image point w.r.t. the board point ``xy``."""
    x, y = xy
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    return np.array(
        [
            [(H[0, 0] - u * H[2, 0]) / w, (H[0, 1] - u * H[2, 1]) / w],
            [(H[1, 0] - v * H[2, 0]) / w, (H[1, 1] - v * H[2, 1]) / w],
        ]
    )


def _mean_grey(gray: np.ndarray, H: np.ndarray, xy: np.ndarray, half_m: float) -> float:
    """Mean grey level of a small board patch (centre ``xy``, half size ``half_m``) seen through H."""
    g = np.linspace(-half_m, half_m, 5)
    pts = np.array([[xy[0] + a, xy[1] + b] for a in g for b in g])
    uv = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H).reshape(-1, 2)
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, gray.shape[1] - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, gray.shape[0] - 1)
    return float(np.mean(gray[v, u]))


def orient_grid(
    kind: GridKind,
    points: np.ndarray,
    obj: np.ndarray,
    cols: int,
    rows: int,
    gray: np.ndarray,
    pitch_m: float,
    odd_chessboard: bool,
) -> np.ndarray | None:
    """``points`` (OpenCV's order) reordered to match ``obj`` row-major (see module doc); None if no
    ordering fits the board seen from its printed side."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    candidates = [idx, idx[::-1, ::-1], idx[:, ::-1], idx[::-1, :]]
    obj_xy = obj[:, :2]
    centre = obj_xy.mean(axis=0)
    fits: list[tuple[np.ndarray, np.ndarray]] = []
    tol = max(0.5, 0.05 * _spacing_px(points, cols, rows))
    for perm in candidates:
        pts = points[perm.ravel()]
        H, err = _homography(obj_xy, pts)
        if H is None or err > tol:
            continue
        if np.linalg.det(_jacobian(H, centre)) <= 0:  # board seen mirrored: its back side
            continue
        fits.append((pts, H))
    if not fits:
        return None
    score: Callable[[tuple[np.ndarray, np.ndarray]], float]
    if kind == "chessboard" and odd_chessboard:

        def score(fit: tuple[np.ndarray, np.ndarray]) -> float:  # top-left square black, its right one white
            _, H = fit
            half = 0.2 * pitch_m
            a = _mean_grey(gray, H, np.array([0.5, 0.5]) * pitch_m, half)
            b = _mean_grey(gray, H, np.array([1.5, 0.5]) * pitch_m, half)
            return b - a

    else:

        def score(fit: tuple[np.ndarray, np.ndarray]) -> float:  # board x axis toward the image's right
            J = _jacobian(fit[1], centre)
            return float(J[0, 0] / (np.linalg.norm(J[:, 0]) + 1e-12))

    return max(fits, key=score)[0]


def _spacing_px(points: np.ndarray, cols: int, rows: int) -> float:
    grid = points.reshape(rows, cols, 2)
    d = (
        np.linalg.norm(np.diff(grid, axis=1), axis=2)
        if cols > 1
        else np.linalg.norm(np.diff(grid, axis=0), axis=2)
    )
    return float(np.median(d))


def detect_grid(
    kind: GridKind, gray: np.ndarray, squares_x: int, squares_y: int, pitch_m: float
) -> tuple[np.ndarray | None, np.ndarray, str]:
    """(Nx2 image points matched to :func:`grid_points` or None, the Nx3 object points, why not found)."""
    cols, rows = grid_shape(kind, squares_x, squares_y)
    obj = grid_points(kind, squares_x, squares_y, pitch_m)
    what = {
        "chessboard": "chessboard (inner corners)",
        "circles": "circle grid",
        "acircles": "asymmetric circle grid",
    }[kind]
    raw = _find(kind, gray, cols, rows)
    if raw is None:
        return None, obj, f"no {cols}x{rows} {what} found (the whole board must be in view)"
    oriented = orient_grid(
        kind, raw, obj, cols, rows, gray, pitch_m, odd_chessboard=(squares_x + squares_y) % 2 == 1
    )
    if oriented is None:
        return None, obj, f"the {cols}x{rows} {what} is seen mirrored (from its back?)"
    return oriented, obj, ""
