"""Paper 001's stereo localisation: colour blob centroids in both images, triangulated.

Pipeline per stereo pair (``StereoCentroidLocator.locate``): HS classifier ->
largest connected component (>= ``min_area`` px, paper: 15) -> area centroid
(image moments) in the left and the right image -> epipolar consistency check
-> linear triangulation (``cv2.triangulatePoints``) with the two calibrated
3x4 projection matrices.

Frames: ``P_left = K_left [I | 0]`` puts the result in the *left camera optical
frame* (metres); ``P_right = K_right [R | t]`` with ``(R, t)`` from
``T_right_left`` (pose of the left camera in the right camera). Pixels are
ideal pinhole pixels: centroids are undistorted first when a ``Frame``
carries distortion.

What the 3D point is (``mode="centroid"``, the paper's): the triangulation of
the two *image-area centroids*. That is neither the block centre nor the
centroid of the visible surface: each camera sees its own silhouette, and a
silhouette's area centroid is view dependent (under an affine camera a box's
outline is centrally symmetric about the projected *centre*; perspective
enlarges the nearer faces). Measured on rendered pairs at 0.4 m it lies 1-14 mm
from the block centre and 3-18 mm from the visible-surface centroid; the benchmark
therefore scores it against the same construction applied to the exact
(truth) silhouettes, and reports both offsets.

``mode="vertices"`` (paper 001's contour vertices, used for a physical point):
the outline corners of both blobs (``planar.outline_corners``) are matched
along epipolar lines and triangulated -- a box's outline corners are real
corners -- and the box model is fitted to them (Kabsch over the outline
correspondence hypotheses of ``planar``), giving the block *centre* and
``T_left_object``. When fewer than ``min_fit_corners`` match or the fit RMS exceeds
``max_fit_rms``, ``p_left`` falls back to the centroid point and there is no pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.perception.components import centroid, largest_component
from servo_app.perception.hsv import HSClassifier, MonoImageError
from servo_app.perception.wireframe import box_corners


def projection_matrices(
    K_left: np.ndarray, K_right: np.ndarray, T_right_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """3x4 ``P_left = K_l [I|0]`` and ``P_right = K_r [R|t]`` (left camera = world frame)."""
    P1 = np.asarray(K_left, np.float64) @ np.hstack([np.eye(3), np.zeros((3, 1))])
    T = np.asarray(T_right_left, np.float64)
    P2 = np.asarray(K_right, np.float64) @ T[:3, :]
    return P1, P2


def triangulate_points(P1: np.ndarray, P2: np.ndarray, uv1: np.ndarray, uv2: np.ndarray) -> np.ndarray:
    """Nx3 points (world frame of the P's, metres) from matched Nx2 pixels (DLT, ``cv2.triangulatePoints``).

    Raises ``ValueError`` for mismatched shapes or points at infinity.
    """
    a = np.asarray(uv1, np.float64).reshape(-1, 2)
    b = np.asarray(uv2, np.float64).reshape(-1, 2)
    if a.shape != b.shape or len(a) == 0:
        raise ValueError(f"need equally many (>0) matches, got {a.shape} and {b.shape}")
    X = cv2.triangulatePoints(np.asarray(P1, np.float64), np.asarray(P2, np.float64), a.T, b.T)
    w = X[3]
    if np.any(np.abs(w) < 1e-12):
        raise ValueError("a triangulated point is at infinity (parallel rays)")
    return (X[:3] / w).T


def fundamental_from_projections(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """Fundamental matrix F with ``x2^T F x1 = 0`` from two projection matrices."""
    C1 = np.linalg.svd(P1)[2][-1]  # camera 1 centre (homogeneous null vector)
    e2 = P2 @ C1
    ex = np.array([[0, -e2[2], e2[1]], [e2[2], 0, -e2[0]], [-e2[1], e2[0], 0]])
    return ex @ P2 @ np.linalg.pinv(P1)


def epipolar_distance(F: np.ndarray, uv1: np.ndarray, uv2: np.ndarray) -> np.ndarray:
    """Distance (px) of each ``uv2`` from the epipolar line of its ``uv1`` (N,)."""
    a = np.hstack([np.asarray(uv1, np.float64).reshape(-1, 2), np.ones((len(np.atleast_2d(uv1)), 1))])
    b = np.hstack([np.asarray(uv2, np.float64).reshape(-1, 2), np.ones((len(a), 1))])
    lines = a @ F.T
    return np.abs((lines * b).sum(1)) / np.hypot(lines[:, 0], lines[:, 1])


@dataclass(frozen=True)
class StereoObservation:
    """One triangulated blob centroid.

    Attributes:
        found: False when the blob was missing in either image (see ``reason``).
        reason: why not found ("mono_frame", "empty_mask_left", "epipolar_mismatch", ...).
        p_left: 3D point in the left camera optical frame (m), None when not found.
        uv_left, uv_right: image centroids (px, undistorted).
        area_left, area_right: blob areas (px).
        epipolar_px: distance of the right centroid from the left's epipolar line.
        timings_ms: segment / triangulate / vertices / total.
        vertices_left: ``mode="vertices"``: triangulated outline corners (Kx3, m).
        T_left_object: ``mode="vertices"``: fitted block pose, None if the fit failed.
        fit_rms: RMS (m) of the box fit to the triangulated corners.
    """

    found: bool
    reason: str = ""
    p_left: np.ndarray | None = None
    uv_left: tuple[float, float] | None = None
    uv_right: tuple[float, float] | None = None
    area_left: int = 0
    area_right: int = 0
    epipolar_px: float = float("nan")
    timings_ms: dict[str, float] = field(default_factory=dict)
    vertices_left: np.ndarray | None = None
    T_left_object: np.ndarray | None = None
    fit_rms: float = float("nan")


def _pixels(img: Frame | np.ndarray) -> np.ndarray:
    return img.color if isinstance(img, Frame) else np.asarray(img)


def _undistort(img: Frame | np.ndarray, uv: tuple[float, float]) -> tuple[float, float]:
    if not isinstance(img, Frame):
        return uv
    intr = img.intrinsics
    if intr.model == "none" or not np.any(intr.dist):
        return uv
    p = cv2.undistortPoints(np.array([[uv]], np.float64), intr.K, intr.dist, P=intr.K).reshape(2)
    return float(p[0]), float(p[1])


def match_outline_corners(
    F: np.ndarray, corners_l: np.ndarray, corners_r: np.ndarray, shift: np.ndarray, max_epipolar_px: float
) -> np.ndarray:
    """(M, 2) index pairs (left, right) of outline corners, M >= 4, or an empty array.

    Cost of a pair: distance from the left corner moved by ``shift`` (the blob
    centroid displacement) plus twice its epipolar distance; optimal one-to-one
    assignment, pairs farther than ``max_epipolar_px`` from the epipolar line dropped.
    """
    from scipy.optimize import linear_sum_assignment

    if len(corners_l) < 4 or len(corners_r) < 4:
        return np.zeros((0, 2), dtype=int)
    n_l, n_r = len(corners_l), len(corners_r)
    ii, jj = np.meshgrid(np.arange(n_l), np.arange(n_r), indexing="ij")
    epi = epipolar_distance(F, corners_l[ii.ravel()], corners_r[jj.ravel()]).reshape(n_l, n_r)
    pred = np.linalg.norm(corners_l[:, None, :] + shift - corners_r[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(pred + 2.0 * epi)
    keep = epi[rows, cols] <= max_epipolar_px
    pairs = np.stack([rows[keep], cols[keep]], axis=1)
    return pairs if len(pairs) >= 4 else np.zeros((0, 2), dtype=int)


def fit_box_to_corners(points: np.ndarray, size: tuple[float, float, float]) -> tuple[np.ndarray, float]:
    """Rigid fit of the box model to K outline corners given in outline order (Kx3, m): (T, RMS m).

    Tries every outline correspondence hypothesis of ``planar`` with a batched
    Kabsch solve and keeps the lowest RMS. Returns (identity, inf) unless 4 <= K <= 6.
    """
    from servo_app.perception.planar import _hypotheses

    k = len(points)
    if k < 4 or k > 6:
        return np.eye(4), float("inf")
    hyp = _hypotheses(k, tuple(size))
    model = box_corners(size)[hyp]  # n x k x 3
    mc = model.mean(axis=1)
    pc = points.mean(axis=0)
    H = np.einsum("nki,kj->nij", model - mc[:, None, :], points - pc)  # cross-covariance model -> data
    U, _, Vt = np.linalg.svd(H)
    V = Vt.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(V @ U.transpose(0, 2, 1)))
    D = np.tile(np.eye(3), (len(hyp), 1, 1))
    D[:, 2, 2] = d
    R = V @ D @ U.transpose(0, 2, 1)
    t = pc - np.einsum("nij,nj->ni", R, mc)
    fitted = np.einsum("nij,nkj->nki", R, model) + t[:, None, :]
    rms = np.sqrt(((fitted - points[None]) ** 2).sum(-1).mean(-1))
    best = int(np.argmin(rms))
    T = np.eye(4)
    T[:3, :3] = R[best]
    T[:3, 3] = t[best]
    return T, float(rms[best])


class StereoCentroidLocator:
    """Classifier -> largest component -> centroid in both images -> triangulation.

    Args:
        classifier: fitted ``HSClassifier``.
        P_left, P_right: 3x4 projection matrices (see ``projection_matrices``).
        class_name: colour class to locate (default: the classifier's first class).
        min_area: smallest blob (px) accepted (paper 001: 15).
        max_epipolar_px: reject the match when the right centroid is farther than
            this from the left centroid's epipolar line (two different blobs).
        mode: ``"centroid"`` (paper 001) or ``"vertices"`` (block centre from
            triangulated outline corners; see module docstring).
        target: block model for ``mode="vertices"``.
        max_fit_rms: box fits worse than this (m) give no pose; the point is then the
            centroid point.
        min_fit_corners: fewer matched corners give no pose (4 corners fit several
            box placements).
    """

    def __init__(
        self,
        classifier: HSClassifier,
        P_left: np.ndarray,
        P_right: np.ndarray,
        class_name: str | None = None,
        min_area: int = 15,
        max_epipolar_px: float = 4.0,
        mode: Literal["centroid", "vertices"] = "centroid",
        target: BoxTarget = DEFAULT_TARGET,
        max_fit_rms: float = 0.0015,
        min_fit_corners: int = 5,
    ) -> None:
        self.classifier = classifier
        self.P_left = np.asarray(P_left, np.float64)
        self.P_right = np.asarray(P_right, np.float64)
        if self.P_left.shape != (3, 4) or self.P_right.shape != (3, 4):
            raise ValueError("projection matrices must be 3x4")
        self.class_name = class_name or classifier.names[0]
        self.min_area = int(min_area)
        self.max_epipolar_px = float(max_epipolar_px)
        self.F = fundamental_from_projections(self.P_left, self.P_right)
        if mode not in ("centroid", "vertices"):
            raise ValueError(f"mode must be 'centroid' or 'vertices', got {mode!r}")
        self.mode = mode
        self.target = target
        self.max_fit_rms = float(max_fit_rms)
        self.min_fit_corners = int(min_fit_corners)

    def _blob(self, img: Frame | np.ndarray) -> tuple[np.ndarray | None, str]:
        px = _pixels(img)
        if px.ndim != 3:
            return None, "mono_frame: the HS classifier needs RGB images"
        try:
            raw = self.classifier.predict_mask(px, self.class_name)
        except (MonoImageError, ValueError) as exc:
            return None, f"bad_frame: {exc}"
        return largest_component(raw, self.min_area), ""

    def locate(self, left: Frame | np.ndarray, right: Frame | np.ndarray) -> StereoObservation:
        """Triangulated centroid of the class's largest blob; never raises on bad images."""
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        blobs = []
        for side, img in (("left", left), ("right", right)):
            blob, reason = self._blob(img)
            if blob is None:
                timings["total"] = (time.perf_counter() - t0) * 1e3
                return StereoObservation(False, f"{reason} ({side})", timings_ms=timings)
            if not blob.any():
                timings["total"] = (time.perf_counter() - t0) * 1e3
                return StereoObservation(
                    False,
                    f"empty_mask_{side}: no '{self.class_name}' blob of >= {self.min_area} px",
                    timings_ms=timings,
                )
            blobs.append(blob)
        timings["segment"] = (time.perf_counter() - t0) * 1e3
        t1 = time.perf_counter()
        c_l, c_r = centroid(blobs[0]), centroid(blobs[1])
        assert c_l is not None and c_r is not None
        uv_l, uv_r = _undistort(left, c_l), _undistort(right, c_r)
        area_l, area_r = int(blobs[0].sum()), int(blobs[1].sum())
        epi = float(epipolar_distance(self.F, np.array([uv_l]), np.array([uv_r]))[0])
        seen = (uv_l, uv_r, area_l, area_r, epi)

        def failed(reason: str) -> StereoObservation:
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return StereoObservation(False, reason, None, *seen, timings)

        if epi > self.max_epipolar_px:
            return failed(f"epipolar_mismatch: {epi:.1f} px > {self.max_epipolar_px} px")
        try:
            p = triangulate_points(self.P_left, self.P_right, np.array([uv_l]), np.array([uv_r]))[0]
        except ValueError as exc:
            return failed(f"triangulation_failed: {exc}")
        timings["triangulate"] = (time.perf_counter() - t1) * 1e3
        if not np.all(np.isfinite(p)) or p[2] <= 0:
            return failed("triangulation_failed: point behind the cameras")
        if self.mode == "centroid":
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return StereoObservation(True, "", p, *seen, timings)
        return self._vertices(left, right, blobs, (p, uv_l, uv_r, area_l, area_r, epi), timings, t0)

    def _vertices(self, left, right, blobs, base, timings, t0) -> StereoObservation:
        """Outline corners of both blobs -> matched -> triangulated -> box fit."""
        from servo_app.perception.planar import outline_corners

        p_centroid, uv_l, uv_r, area_l, area_r, epi = base
        t1 = time.perf_counter()
        c_l = self._undistort_many(left, outline_corners(blobs[0]))
        c_r = self._undistort_many(right, outline_corners(blobs[1]))
        pairs = match_outline_corners(self.F, c_l, c_r, np.subtract(uv_r, uv_l), self.max_epipolar_px)
        if len(pairs) == 0:  # fall back to the centroid point, no pose
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return StereoObservation(True, "", p_centroid, uv_l, uv_r, area_l, area_r, epi, timings)
        pairs = pairs[np.argsort(pairs[:, 0])]  # keep the left outline order
        if len(pairs) < self.min_fit_corners:  # 4 corners fit several box placements
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return StereoObservation(True, "", p_centroid, uv_l, uv_r, area_l, area_r, epi, timings)
        X = triangulate_points(self.P_left, self.P_right, c_l[pairs[:, 0]], c_r[pairs[:, 1]])
        T, rms = fit_box_to_corners(X, self.target.size)
        timings["vertices"] = (time.perf_counter() - t1) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        if rms <= self.max_fit_rms:
            return StereoObservation(
                True, "", T[:3, 3].copy(), uv_l, uv_r, area_l, area_r, epi, timings, X, T, rms
            )
        return StereoObservation(True, "", p_centroid, uv_l, uv_r, area_l, area_r, epi, timings, X, None, rms)

    @staticmethod
    def _undistort_many(img: Frame | np.ndarray, pts: np.ndarray) -> np.ndarray:
        if len(pts) == 0:
            return pts
        return np.array([_undistort(img, (float(u), float(v))) for u, v in pts])
