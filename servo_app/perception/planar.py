"""Pose of the block from one planar (Basler-like) camera: PnP on outline corners, and MHD + annealing.

Two estimators, both returning ``ObjectPose`` (``T_camera_object``: block
frame of ``BoxTarget`` in the camera optical frame, metres):

* ``estimate_planar_pnp`` -- the block's image outline (mask -> largest blob ->
  convex hull -> Douglas-Peucker polygon, sides refined by line fits) gives 4-6
  corners. Which box corners they are is unknown, so every *silhouette cycle*
  a box can show (3 faces visible: 8 hexagons; 2 faces: 12 hexagons; 1 face: 6
  quads, plus those with near-collinear corners dropped) is tried in every
  rotation and direction with ``cv2.solvePnP`` (SQPnP); with ``prev_T`` the
  corners are first matched to its projected outline (one solve). The known
  block size gives absolute scale. The lowest corner reprojection error wins
  among hypotheses whose projected box covers the outline (IoU >=
  ``min_outline_iou``); ties (the block's 180-degree symmetries, or planar
  flips) are broken by the rotation nearest ``prev_T`` -- or, without one,
  nearest the reference orientation "top (+z) towards the camera, +x along
  image +u" (``quality.symmetry`` says which). The winner is refined on
  point-to-side distances (a corner's position *along* a nearly straight side
  is ill-defined); ``quality.rmse`` is that RMS in pixels.
* ``estimate_planar_mhd`` -- paper 000, sec. 3.3: the boundary point set T
  (mask outline + Canny edges of the grey image inside the blob, so inner
  edges between differently lit faces count) is matched to the *visible*
  projected wireframe (``wireframe.visible_wireframe``: hidden lines removed
  with face normals) by the modified Hausdorff distance (eq. 10, with eq. 11
  point-to-segment distances; see ``hausdorff``), minimised over 6 DoF by
  simulated annealing (``scipy.optimize.dual_annealing``) in a box around the
  initial guess (``init_T``: the previous pose, else the PnP estimate),
  then polished by Nelder-Mead. The model-to-image direction reads a distance
  transform of the boundary image, so each evaluation costs ~0.1-0.3 ms. The
  optimiser minimises the mean of the two directed distances by default
  (``combine``); ``quality.rmse`` is eq. 10's H = max(h(T,M), h(M,T)) in pixels.
  "Not found" when the MHD with h(M,T) over the outline edges only exceeds
  ``max_mhd_px`` (inner edges between equally lit faces may have no image edge).

Both never raise on bad input: an empty mask, a frame of zeros, a mono
frame without a mask, a target touching the image border ("leaving the
image") or a bad ``init_T`` give ``ObjectPose.not_found(reason)``.
"""

from __future__ import annotations

import itertools
import time
from functools import cache
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import dual_annealing, minimize

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.perception.components import largest_component, outer_contour, touches_border
from servo_app.perception.hausdorff import DistanceField, nearest_segment_distances
from servo_app.perception.hsv import HSClassifier, segment_target, segment_target_with_reason
from servo_app.perception.types import ObjectPose, PoseQuality
from servo_app.perception.wireframe import (
    FACE_CORNERS,
    Z_MIN,
    box_corners,
    box_symmetries,
    nearest_symmetric,
    project,
    sample_segments,
    transform_points,
    visible_wireframe,
)

__all__ = [
    "PlanarParams",
    "estimate_planar_mhd",
    "estimate_planar_pnp",
    "outline_corners",
    "segment_target",
]

#: Reference orientation used to pick among symmetric poses when there is no previous pose:
#: object +z towards the camera (-z optical), object +x along image +u.
R_REFERENCE = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


class PlanarParams(BaseModel):
    """Tuning of the planar estimators (pixels, metres, degrees as named)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    segmentation: Literal["auto", "hsv", "threshold"] = Field(
        "auto", description="mask source when none is given: HS classifier ('hsv') or target-colour circle"
    )
    threshold_radius: float = Field(28.0, gt=0, description="H-S radius of the target-colour threshold")
    min_area_px: int = Field(150, ge=15, description="smallest blob (px) accepted as the target")
    border_margin_px: int = Field(
        2, ge=0, description="a blob this close to the border is 'leaving the image'"
    )
    poly_epsilon_fracs: tuple[float, ...] = Field(
        (0.003, 0.005, 0.008, 0.012, 0.018, 0.025, 0.035, 0.05),
        description="Douglas-Peucker tolerances (fraction of perimeter) tried until <= 6 vertices",
    )
    collinear_deg: float = Field(
        6.0, ge=0, description="drop outline vertices whose turning angle is below this"
    )
    edge_offset_px: float = Field(
        0.5, description="shift fitted sides outwards: mask pixel centres lie ~0.5 px inside the true edge"
    )
    max_reproj_px: float = Field(3.0, gt=0, description="PnP is 'not found' above this corner RMS error")
    tie_px: float = Field(0.35, ge=0, description="hypotheses within this RMS of the best count as ties")
    min_outline_iou: float = Field(
        0.93,
        ge=0,
        le=1,
        description="a PnP hypothesis's projected box must overlap the outline this much (IoU)",
    )
    # --- MHD + annealing -----------------------------------------------------------------------
    search_translation_m: tuple[float, float, float] = Field(
        (0.008, 0.008, 0.02), description="annealing half-range of the translation (camera x, y, z), m"
    )
    search_rotation_deg: float = Field(
        6.0, gt=0, description="annealing half-range of each rotation-vector component"
    )
    anneal_maxiter: int = Field(20, ge=1, description="dual_annealing global iterations")
    anneal_local_search: bool = Field(False, description="dual_annealing's own L-BFGS-B local search")
    polish: bool = Field(True, description="Nelder-Mead polish of the annealing optimum")
    polish_maxfev: int = Field(400, ge=0, description="evaluations per Nelder-Mead polish run")
    polish_restarts: int = Field(2, ge=0, description="Nelder-Mead restarts while they still improve")
    combine: Literal["max", "mean"] = Field(
        "mean",
        description="objective: max(h(T,M), h(M,T)) as eq. 10, or their mean (no ridge where the two "
        "cross: far fewer stalls; the reported MHD is always eq. 10's max)",
    )
    max_boundary_points: int = Field(300, ge=20, description="boundary points kept (evenly subsampled)")
    sample_step_px: float = Field(2.0, gt=0, description="spacing of model samples along visible edges")
    truncate_px: float = Field(20.0, gt=0, description="cap on each point distance (robustness to outliers)")
    canny_low: float = Field(20.0, ge=0, description="Canny low threshold on the blurred grey image")
    canny_high: float = Field(50.0, ge=0, description="Canny high threshold")
    use_inner_edges: bool = Field(True, description="add Canny edges inside the blob (inner box edges)")
    max_mhd_px: float = Field(
        2.0,
        gt=0,
        description="'not found' when the MHD, with h(M,T) over the outline edges only, exceeds this",
    )
    seed: int = Field(0, description="random seed of the annealing")


DEFAULT_PLANAR_PARAMS = PlanarParams()


# ---------------------------------------------------------------------------------------------
# helpers shared by both estimators
# ---------------------------------------------------------------------------------------------
def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _target_mask(
    frame: Frame,
    target: BoxTarget,
    mask: np.ndarray | None,
    params: PlanarParams,
    classifier: HSClassifier | None,
) -> tuple[np.ndarray, str]:
    """Largest target blob (given or segmented) and "" or a not-found reason."""
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != frame.color.shape[:2]:
            return np.zeros(frame.color.shape[:2], bool), f"bad_mask: shape {m.shape} != image"
        blob = largest_component(m, params.min_area_px)
        if not blob.any():
            return blob, f"empty_mask: no blob of >= {params.min_area_px} px in the given mask"
    else:
        blob, reason = segment_target_with_reason(
            frame,
            target,
            method=params.segmentation,
            classifier=classifier,
            min_area=params.min_area_px,
            threshold_radius=params.threshold_radius,
        )
        if reason:
            return blob, reason
    if touches_border(blob, params.border_margin_px):
        return blob, "target_leaving_image: the blob touches the image border"
    return blob, ""


def _undistort_points(frame: Frame, pts: np.ndarray) -> np.ndarray:
    """Pixels of the distorted image -> ideal pinhole pixels (identity without distortion)."""
    intr = frame.intrinsics
    if intr.model == "none" or not np.any(intr.dist):
        return pts
    K = intr.K
    return cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), K, intr.dist, P=K).reshape(-1, 2)


def _angles_deg(poly: np.ndarray) -> np.ndarray:
    """Turning angle (deg) at each vertex of a closed polygon."""
    d_in = poly - np.roll(poly, 1, axis=0)
    d_out = np.roll(poly, -1, axis=0) - poly
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    dot = (d_in * d_out).sum(1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def _fit_side(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Total-least-squares line (point, unit direction) through Nx2 points."""
    if len(pts) < 3:
        return None
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[0]


Line = tuple[np.ndarray, np.ndarray]  # (point, unit direction), pixels


def outline_corners(blob: np.ndarray, params: PlanarParams = DEFAULT_PLANAR_PARAMS) -> np.ndarray:
    """Sub-pixel corners (Kx2 px, contour order, K in 4..6) of the blob's convex outline, or 0x2.

    Douglas-Peucker on the convex hull (tolerance raised until <= 6 vertices),
    near-collinear vertices dropped, then each side re-fitted to the contour
    pixels between its corners (ends trimmed), shifted ``edge_offset_px``
    outwards, and neighbouring sides intersected.
    """
    return outline_corners_and_sides(blob, params)[0]


def outline_corners_and_sides(
    blob: np.ndarray, params: PlanarParams = DEFAULT_PLANAR_PARAMS
) -> tuple[np.ndarray, list[Line | None]]:
    """``outline_corners`` plus the fitted side lines: side i joins corner i and corner i+1."""
    contour = outer_contour(blob)
    if len(contour) < 12:
        return np.zeros((0, 2)), []
    hull_idx = cv2.convexHull(contour.reshape(-1, 1, 2), returnPoints=False).reshape(-1)
    hull_idx = np.sort(hull_idx)
    hull = contour[hull_idx].reshape(-1, 1, 2)
    perim = cv2.arcLength(hull, True)
    approx_idx = None
    for frac in params.poly_epsilon_fracs:
        approx = cv2.approxPolyDP(hull, frac * perim, True).reshape(-1, 2)
        if len(approx) <= 6:
            approx_idx = approx
            break
    if approx_idx is None or len(approx_idx) < 3:
        return np.zeros((0, 2)), []
    # contour indices of the polygon vertices (approxPolyDP returns input points), in contour order
    lookup = {(int(u), int(v)): int(i) for i, (u, v) in zip(hull_idx, contour[hull_idx], strict=True)}
    idx = np.sort([lookup[(int(u), int(v))] for u, v in approx_idx])
    while len(idx) > 4:
        ang = _angles_deg(contour[idx].astype(np.float64))
        k = int(np.argmin(ang))
        if ang[k] >= params.collinear_deg:
            break
        idx = np.delete(idx, k)
    if len(idx) < 4:
        return np.zeros((0, 2)), []
    raw = contour[idx].astype(np.float64)
    centre = raw.mean(0)
    n_c = len(contour)
    lines: list[Line | None] = []
    for i in range(len(idx)):
        i0, i1 = idx[i], idx[(i + 1) % len(idx)]
        span = (i1 - i0) % n_c
        trim = max(2, int(0.12 * span))
        sel = (i0 + np.arange(trim, span - trim + 1)) % n_c
        fit = _fit_side(contour[sel].astype(np.float64))
        if fit is None:
            lines.append(None)
            continue
        p, d = fit
        normal = np.array([-d[1], d[0]])
        if normal @ (p - centre) < 0:
            normal = -normal
        lines.append((p + params.edge_offset_px * normal, d))
    corners = raw.copy()
    for i in range(len(idx)):  # corner i joins side i-1 and side i
        a, b = lines[i - 1], lines[i]
        if a is None or b is None:
            continue
        (p1, d1), (p2, d2) = a, b
        cross = d1[0] * d2[1] - d1[1] * d2[0]
        if abs(cross) < np.sin(np.radians(5.0)):
            continue
        s = ((p2 - p1)[0] * d2[1] - (p2 - p1)[1] * d2[0]) / cross
        x = p1 + s * d1
        if np.linalg.norm(x - raw[i]) < 4.0:
            corners[i] = x
    return corners, lines


def _refine_on_sides(
    T: np.ndarray, X: np.ndarray, sides: list[Line | None], K: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, float]:
    """Pose minimising the distances of the projected corners to their two outline sides.

    Corner j lies on side j-1 and side j. Unlike corner-to-corner residuals this
    gives no weight to where a corner sits *along* a side, which is ill-defined
    at near-collinear corners. Returns (T, RMS px); (T, inf) with too few sides.
    """
    from scipy.optimize import least_squares

    k = len(X)
    rows = []
    for j in range(k):
        for side in (sides[j - 1], sides[j]):
            if side is not None:
                p, d = side
                n = np.array([-d[1], d[0]])
                rows.append((j, n, float(n @ p)))
    if len(rows) < 6:
        return T, float("inf")
    idx = np.array([r[0] for r in rows])
    normals = np.array([r[1] for r in rows])
    offsets = np.array([r[2] for r in rows])
    obj = X.reshape(-1, 1, 3)

    def residuals(x: np.ndarray) -> np.ndarray:
        proj = cv2.projectPoints(obj, x[:3], x[3:], K, dist)[0].reshape(-1, 2)
        return (proj[idx] * normals).sum(1) - offsets

    x0 = np.concatenate([cv2.Rodrigues(T[:3, :3])[0].ravel(), T[:3, 3]])
    sol = least_squares(residuals, x0, method="lm", x_scale="jac", max_nfev=60)
    if not sol.success or not np.all(np.isfinite(sol.x)):
        return T, float("inf")
    T_out = _pose_from_rvec(sol.x[:3], sol.x[3:])
    return T_out, float(np.sqrt(np.mean(sol.fun**2)))


# ---------------------------------------------------------------------------------------------
# PnP
# ---------------------------------------------------------------------------------------------
def _silhouette_cycles() -> list[list[int]]:
    """All corner cycles that can form a box's outline (in boundary order)."""
    cycles: list[list[int]] = []
    # three faces visible: hexagon around the nearest corner v (v and its opposite hidden)
    for v in range(8):
        flips = [(4,), (4, 2), (2,), (2, 1), (1,), (1, 4)]
        cyc = []
        for f in flips:
            c = v
            for bit in f:
                c ^= bit
            cyc.append(c)
        cycles.append(cyc)
    # two faces visible: hexagon of the two faces sharing an edge (p, q)
    for axis_bit in (4, 2, 1):
        others = [b for b in (4, 2, 1) if b != axis_bit]
        for base in range(8):
            if base & axis_bit:
                continue
            p, q = base, base | axis_bit
            b1, b2 = others
            cycles.append([p, p ^ b2, q ^ b2, q, q ^ b1, p ^ b1])
    # one face visible: its quad
    cycles.extend([list(f) for f in FACE_CORNERS])
    return cycles


@cache
def _hypotheses(k: int, size: tuple[float, float, float]) -> np.ndarray:
    """(n, k) corner-index correspondences for a k-vertex outline, modulo the box symmetries."""
    perms = []
    corners = box_corners(size)
    for S in box_symmetries(size):
        moved = corners @ S[:3, :3].T
        perms.append(np.array([int(np.argmin(np.linalg.norm(corners - m, axis=1))) for m in moved]))
    seen: set[tuple[int, ...]] = set()
    out = []
    for cyc in _silhouette_cycles():
        m = len(cyc)
        if m < k:
            continue
        for drop in itertools.combinations(range(m), m - k):
            if m == 6 and k == 4 and not _is_two_face_shared_drop(cyc, drop):
                continue
            kept = [c for j, c in enumerate(cyc) if j not in drop]
            for direction in (kept, kept[::-1]):
                for shift in range(k):
                    h = tuple(direction[shift:] + direction[:shift])
                    canon = min(tuple(int(p[c]) for c in h) for p in perms)
                    if canon in seen:
                        continue
                    seen.add(canon)
                    out.append(h)
    return np.array(out, dtype=np.int64)


def _is_two_face_shared_drop(cyc: list[int], drop: tuple[int, ...]) -> bool:
    """For 4-vertex outlines of 6-cycles: only drop the two ends of a two-face view's shared edge."""
    p, q = cyc[0], cyc[3]
    shared_edge = bin(p ^ q).count("1") == 1
    return shared_edge and drop == (0, 3)


def _pose_from_rvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.reshape(3)
    return T


def _solve_hypotheses(
    corners_px: np.ndarray, size: tuple[float, float, float], K: np.ndarray, dist: np.ndarray
) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(RMS px, T, correspondence) per hypothesis whose pose puts all corners in front."""
    k = len(corners_px)
    X = box_corners(size)
    img = corners_px.reshape(-1, 1, 2).astype(np.float64)
    results = []
    for h in _hypotheses(k, tuple(size)):
        obj = X[h].reshape(-1, 1, 3)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error:
            continue
        if not ok:
            continue
        T = _pose_from_rvec(rvec, tvec)
        pc = transform_points(T, X)
        if np.any(pc[:, 2] < Z_MIN):
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        rms = float(np.sqrt(((proj.reshape(-1, 2) - corners_px) ** 2).sum(1).mean()))
        results.append((rms, T, h))
    return results


def _solve_from_previous(
    corners_px: np.ndarray,
    prev_T: np.ndarray,
    size: tuple[float, float, float],
    K: np.ndarray,
    dist: np.ndarray,
    params: PlanarParams,
) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """One PnP with corners matched to the previous pose's projected outline; [] if that fails."""
    from scipy.optimize import linear_sum_assignment

    X = box_corners(size)
    pc = transform_points(prev_T, X)
    if np.any(pc[:, 2] < Z_MIN):
        return []
    px = project(K, pc)
    hull = cv2.convexHull(px.astype(np.float32).reshape(-1, 1, 2), returnPoints=False).reshape(-1)
    if len(hull) < len(corners_px):
        return []
    cost = np.linalg.norm(corners_px[:, None, :] - px[hull][None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    extent = np.ptp(corners_px, axis=0).max()
    if cost[rows, cols].max() > 0.25 * extent:
        return []
    h = hull[cols[np.argsort(rows)]]
    obj = X[h].reshape(-1, 1, 3)
    img = corners_px.reshape(-1, 1, 2).astype(np.float64)
    rvec0 = cv2.Rodrigues(prev_T[:3, :3])[0]
    ok, rvec, tvec = cv2.solvePnP(
        obj,
        img,
        K,
        dist,
        rvec=rvec0.copy(),
        tvec=prev_T[:3, 3].reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        return []
    T = _pose_from_rvec(rvec, tvec)
    if np.any(transform_points(T, X)[:, 2] < Z_MIN):
        return []
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(((proj.reshape(-1, 2) - corners_px) ** 2).sum(1).mean()))
    if rms > min(params.max_reproj_px, 1.5):
        return []
    return [(rms, T, h)]


def _outline_consistent(T: np.ndarray, corners_px: np.ndarray, size, K: np.ndarray) -> float:
    """IoU of the detected outline polygon with the projected box outline at pose T."""
    px = project(K, transform_points(T, box_corners(size))).astype(np.float32)
    hull = cv2.convexHull(px.reshape(-1, 1, 2))
    det = cv2.convexHull(corners_px.astype(np.float32).reshape(-1, 1, 2))
    inter, _ = cv2.intersectConvexConvex(hull, det)
    union = cv2.contourArea(hull) + cv2.contourArea(det) - inter
    return float(inter / union) if union > 0 else 0.0


def _choose_symmetric(T: np.ndarray, prev_T: np.ndarray | None, size) -> tuple[np.ndarray, str]:
    ref = (
        prev_T if prev_T is not None else np.block([[R_REFERENCE, np.zeros((3, 1))], [np.zeros((1, 3)), 1.0]])
    )
    T_best, k, ang = nearest_symmetric(T, ref, size)
    n = len(box_symmetries(size))
    what = "previous pose" if prev_T is not None else "reference (top towards camera, x along +u)"
    return T_best, f"equivalent {k} of {n}, nearest the {what} ({np.degrees(ang):.1f} deg)"


def _valid_T(T: object) -> np.ndarray | None:
    try:
        a = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        return None
    R = a[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0 or a[2, 3] <= Z_MIN:
        return None
    return a


def estimate_planar_pnp(
    frame: Frame,
    target: BoxTarget = DEFAULT_TARGET,
    mask: np.ndarray | None = None,
    prev_T: np.ndarray | None = None,
    params: PlanarParams = DEFAULT_PLANAR_PARAMS,
    *,
    classifier: HSClassifier | None = None,
) -> ObjectPose:
    """``T_camera_object`` from the outline corners of the block by PnP (see module docstring).

    Args:
        frame: colour (or mono, then ``mask`` is required) frame with intrinsics.
        target: block size (absolute scale) and colour (for segmentation).
        mask: target mask (H x W bool); segmented by colour when None.
        prev_T: previous ``T_camera_object`` to break symmetry/ambiguity ties.
        params: ``PlanarParams``.
        classifier: optional fitted ``HSClassifier`` for ``params.segmentation``.

    ``quality``: ``rmse`` RMS distance (px) of the projected corners to the fitted
    outline sides, ``inliers`` corners used,
    ``fitness`` outline IoU, ``mask_area``, ``symmetry``, ``timings_ms``.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    try:
        prev = _valid_T(prev_T) if prev_T is not None else None
        blob, reason = _target_mask(frame, target, mask, params, classifier)
        timings["segment"] = _ms(t0)
        area = int(blob.sum())
        if reason:
            return ObjectPose.not_found(reason, frame.t_host, mask_area=area, timings_ms=timings)
        t1 = time.perf_counter()
        corners, sides = outline_corners_and_sides(blob, params)
        timings["outline"] = _ms(t1)
        if len(corners) < 4:
            return ObjectPose.not_found(
                "no_outline: could not approximate the blob by a 4-6 vertex polygon",
                frame.t_host,
                mask_area=area,
                timings_ms=timings,
            )
        t1 = time.perf_counter()
        intr = frame.intrinsics
        results = []
        if prev is not None:  # tracking: correspondences from the previous pose's projected outline
            results = _solve_from_previous(corners, prev, target.size, intr.K, intr.dist, params)
        tracked = bool(results)
        if not results:
            results = _solve_hypotheses(corners, target.size, intr.K, intr.dist)
        timings["pnp"] = _ms(t1)
        if not results:
            return ObjectPose.not_found(
                "pnp_failed: no hypothesis solved", frame.t_host, mask_area=area, timings_ms=timings
            )
        # a hypothesis must also explain the whole outline: the projected box (all its
        # corners) must cover the detected polygon (rejects e.g. a two-face reading of a
        # face-on quad at another distance); IoU is checked on the best few only
        K_ideal = intr.K
        und = _undistort_points(frame, corners)
        results.sort(key=lambda r: r[0])
        consistent = [
            r
            for r in results[:16]
            if _outline_consistent(r[1], und, target.size, K_ideal) >= params.min_outline_iou
        ]
        results = consistent or results
        best_rms = results[0][0]
        ties = [r for r in results if r[0] <= best_rms + params.tie_px]
        if prev is not None:

            def score(r):
                return nearest_symmetric(r[1], prev, target.size)[2]
        else:

            def score(r):
                return r[0]

        rms, T, h = min(ties, key=score)
        t1 = time.perf_counter()
        T_ref, rms_sides = _refine_on_sides(T, box_corners(target.size)[h], sides, intr.K, intr.dist)
        if np.isfinite(rms_sides) and transform_points(T_ref, box_corners(target.size))[:, 2].min() > Z_MIN:
            T, rms = T_ref, rms_sides
        timings["refine"] = _ms(t1)
        iou = _outline_consistent(T, und, target.size, K_ideal)
        T, sym = _choose_symmetric(T, prev, target.size)
        timings["total"] = _ms(t0)
        if rms > params.max_reproj_px:
            return ObjectPose.not_found(
                f"pnp_residual: {rms:.2f} px > {params.max_reproj_px} px",
                frame.t_host,
                mask_area=area,
                rmse=rms,
                timings_ms=timings,
            )
        q = PoseQuality(
            found=True,
            inliers=len(corners),
            fitness=iou,
            rmse=rms,
            mask_area=area,
            symmetry=sym
            + ("; corners matched to the previous pose" if tracked else f"; {len(results)} hypotheses")
            + (f", {len(ties)} near-tied" if len(ties) > 1 else ""),
            timings_ms=timings,
        )
        return ObjectPose(T, q, frame.t_host)
    except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:  # never into the control loop
        timings["total"] = _ms(t0)
        return ObjectPose.not_found(
            f"internal_error: {type(exc).__name__}: {exc}", frame.t_host, timings_ms=timings
        )


# ---------------------------------------------------------------------------------------------
# MHD + simulated annealing
# ---------------------------------------------------------------------------------------------
def boundary_points(
    frame: Frame, blob: np.ndarray, params: PlanarParams = DEFAULT_PLANAR_PARAMS
) -> tuple[np.ndarray, np.ndarray]:
    """Inner-edge image (H x W bool, for the distance transform) and all boundary points (Nx2 px).

    The points are the blob's outline (pixel centres shifted ``edge_offset_px``
    outwards, i.e. on the sub-pixel edge) plus Canny edges of the grey image
    strictly inside the blob (inner box edges between differently lit faces).
    """
    H, W = blob.shape
    edges = np.zeros((H, W), dtype=bool)
    c = outer_contour(blob)
    outline = _offset_outline(c, blob, params.edge_offset_px)
    if params.use_inner_edges:
        ys, xs = np.nonzero(blob)
        y0, y1 = max(ys.min() - 4, 0), min(ys.max() + 5, H)
        x0, x1 = max(xs.min() - 4, 0), min(xs.max() + 5, W)
        roi = frame.color[y0:y1, x0:x1]
        grey = roi if roi.ndim == 2 else cv2.cvtColor(roi, cv2.COLOR_RGB2GRAY)
        grey = cv2.GaussianBlur(grey, (5, 5), 1.0)
        canny = cv2.Canny(grey, params.canny_low, params.canny_high, L2gradient=True) > 0
        inner = cv2.erode(blob[y0:y1, x0:x1].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        inner_edges = canny & inner
        edges[y0:y1, x0:x1] = inner_edges
        v, u = np.nonzero(inner_edges)
        outline = np.concatenate([outline, np.stack([u + x0, v + y0], axis=1).astype(np.float64)])
    return edges, outline


def _offset_outline(contour: np.ndarray, blob: np.ndarray, offset: float) -> np.ndarray:
    """Contour pixel centres moved ``offset`` px outwards along the local normal (sub-pixel edge)."""
    c = contour.astype(np.float64)
    if len(c) < 8 or offset == 0:
        return c
    tangent = np.roll(c, -3, axis=0) - np.roll(c, 3, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1) / np.where(norm > 0, norm, 1.0)
    probe = np.rint(c + 2.0 * normal).astype(int)
    H, W = blob.shape
    ok = (probe[:, 0] >= 0) & (probe[:, 0] < W) & (probe[:, 1] >= 0) & (probe[:, 1] < H)
    inside = np.zeros(len(c), bool)
    inside[ok] = blob[probe[ok, 1], probe[ok, 0]]
    if inside.mean() > 0.5:  # the normal points into the blob: flip the orientation
        normal = -normal
    return c + offset * normal


class MHDObjective:
    """MHD (px) of the visible projected wireframe at a pose vs fixed boundary points.

    ``__call__(x)`` takes x = [dt (3, m, camera frame), dr (3, rotation vector rad,
    camera frame, about the block centre)] relative to ``T0``.
    """

    def __init__(
        self,
        points: np.ndarray,
        field: DistanceField,
        T0: np.ndarray,
        size: tuple[float, float, float],
        K: np.ndarray,
        params: PlanarParams,
    ) -> None:
        self.points = points
        self.field = field
        self.T0 = T0
        self.size = size
        self.K = K
        self.step = params.sample_step_px
        self.trunc = params.truncate_px
        self.combine = params.combine
        self.n_eval = 0

    def pose(self, x: np.ndarray) -> np.ndarray:
        T = self.T0.copy()
        T[:3, :3] = cv2.Rodrigues(np.asarray(x[3:6], dtype=np.float64))[0] @ self.T0[:3, :3]
        T[:3, 3] = self.T0[:3, 3] + x[:3]
        return T

    def terms(self, T: np.ndarray, silhouette_only: bool = False) -> tuple[float, float]:
        """(h(T, M^), h(M^, T)) in px, each distance truncated at ``truncate_px``.

        ``silhouette_only``: h(M^, T) over the outline edges only (inner edges
        between equally lit faces may have no image edge at all).
        """
        wf = visible_wireframe(T, self.size, self.K)
        if not wf.valid or len(wf.a) == 0:
            return self.trunc, self.trunc
        d = nearest_segment_distances(self.points, wf.a, wf.b)
        h_tm = float(np.minimum(d, self.trunc).mean())
        a, b = (wf.a[wf.silhouette], wf.b[wf.silhouette]) if silhouette_only else (wf.a, wf.b)
        samples = sample_segments(a, b, self.step)
        h_mt = float(np.minimum(self.field.lookup(samples), self.trunc).mean())
        return h_tm, h_mt

    def outline_mhd(self, T: np.ndarray) -> float:
        """Acceptance test: eq.-10 MHD with h(M^, T) over the outline edges only (px)."""
        return max(self.terms(T, silhouette_only=True))

    def __call__(self, x: np.ndarray) -> float:
        self.n_eval += 1
        h_tm, h_mt = self.terms(self.pose(x))
        return max(h_tm, h_mt) if self.combine == "max" else 0.5 * (h_tm + h_mt)


def estimate_planar_mhd(
    frame: Frame,
    target: BoxTarget = DEFAULT_TARGET,
    init_T: np.ndarray | None = None,
    params: PlanarParams = DEFAULT_PLANAR_PARAMS,
    *,
    mask: np.ndarray | None = None,
    classifier: HSClassifier | None = None,
) -> ObjectPose:
    """``T_camera_object`` by minimising the MHD of boundary vs visible wireframe (see module docstring).

    Args:
        frame: colour frame (mono works when ``mask`` is given) with intrinsics.
        target: block size and colour.
        init_T: initial guess (previous pose); None -> ``estimate_planar_pnp``.
            If the search from ``init_T`` ends above ``max_mhd_px``, it is retried from PnP.
        params: ``PlanarParams``.
        mask: target mask; segmented by colour when None.
        classifier: optional fitted ``HSClassifier``.

    ``quality``: ``rmse`` = final MHD (px); ``inliers`` = boundary points within
    2 px of the model; ``fitness`` = fraction of model samples within 2 px of the
    boundary; ``timings_ms`` with segment/boundary/init/anneal/polish/total.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    try:
        blob, reason = _target_mask(frame, target, mask, params, classifier)
        timings["segment"] = _ms(t0)
        area = int(blob.sum())
        if reason:
            return ObjectPose.not_found(reason, frame.t_host, mask_area=area, timings_ms=timings)
        work = frame
        intr = frame.intrinsics
        if intr.model != "none" and np.any(intr.dist):  # match an ideal pinhole model
            color = cv2.undistort(frame.color, intr.K, intr.dist)
            blob = cv2.undistort(blob.astype(np.uint8), intr.K, intr.dist) > 0
            work = Frame(color, None, intr, frame.index, frame.t_host, frame.t_device)
        t1 = time.perf_counter()
        edges, pts = boundary_points(work, blob, params)
        if len(pts) > params.max_boundary_points:
            pts = pts[np.linspace(0, len(pts) - 1, params.max_boundary_points).astype(int)]
        # distance transform of a region of interest only: blob box + the search range
        ys, xs = np.nonzero(blob)
        m = int(params.truncate_px) + 30
        x0, y0 = max(int(xs.min()) - m, 0), max(int(ys.min()) - m, 0)
        x1, y1 = min(int(xs.max()) + m + 1, blob.shape[1]), min(int(ys.max()) + m + 1, blob.shape[0])
        field = DistanceField(edges[y0:y1, x0:x1], outside=params.truncate_px, silhouette=blob[y0:y1, x0:x1])
        pts = pts - np.array([x0, y0], dtype=np.float64)
        K_roi = intr.K.copy()
        K_roi[0, 2] -= x0
        K_roi[1, 2] -= y0
        timings["boundary"] = _ms(t1)

        starts: list[tuple[str, np.ndarray]] = []
        init = _valid_T(init_T) if init_T is not None else None
        if init_T is not None and init is None:
            return ObjectPose.not_found(
                "bad_init: init_T is not a finite rigid 4x4 in front of the camera",
                frame.t_host,
                mask_area=area,
                timings_ms=timings,
            )
        if init is not None:
            starts.append(("init_T", init))
        result = None
        for attempt in range(2):
            if attempt == 1 or not starts:
                t1 = time.perf_counter()
                pnp = estimate_planar_pnp(
                    frame,
                    target,
                    mask=blob if mask is None else mask,
                    prev_T=init,
                    params=params,
                    classifier=classifier,
                )
                timings["init_pnp"] = _ms(t1)
                if not pnp.found:
                    if result is not None:
                        break
                    return ObjectPose.not_found(
                        f"init_failed: {pnp.quality.reason}", frame.t_host, mask_area=area, timings_ms=timings
                    )
                starts = [("pnp", pnp.T_camera_object)]
            name, T0 = starts[-1]
            cand = _anneal(pts, field, T0, target.size, K_roi, params, timings)
            if result is None or cand[1] < result[1]:
                result = (*cand, name)
            if result[2].outline_mhd(result[0]) <= params.max_mhd_px or name == "pnp":
                break
        assert result is not None
        T, mhd, obj, start_name = result
        T, sym = _choose_symmetric(T, init, target.size)
        wf = visible_wireframe(T, target.size, K_roi)
        d = nearest_segment_distances(pts, wf.a, wf.b)
        samples = sample_segments(wf.a, wf.b, params.sample_step_px)
        fit = float(np.mean(field.lookup(samples) <= 2.0)) if len(samples) else 0.0
        timings["total"] = _ms(t0)
        outline = obj.outline_mhd(T)
        if outline > params.max_mhd_px:
            return ObjectPose.not_found(
                f"mhd_too_large: {outline:.2f} px (outline) > {params.max_mhd_px} px",
                frame.t_host,
                mask_area=area,
                rmse=mhd,
                timings_ms=timings,
            )
        q = PoseQuality(
            found=True,
            inliers=int((d <= 2.0).sum()),
            fitness=fit,
            rmse=mhd,
            mask_area=area,
            symmetry=f"{sym}; started from {start_name}; {obj.n_eval} evaluations",
            timings_ms=timings,
        )
        return ObjectPose(T, q, frame.t_host)
    except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:
        timings["total"] = _ms(t0)
        return ObjectPose.not_found(
            f"internal_error: {type(exc).__name__}: {exc}", frame.t_host, timings_ms=timings
        )


def _anneal(
    pts: np.ndarray,
    field: DistanceField,
    T0: np.ndarray,
    size: tuple[float, float, float],
    K: np.ndarray,
    params: PlanarParams,
    timings: dict[str, float],
) -> tuple[np.ndarray, float, MHDObjective]:
    """Simulated annealing + Nelder-Mead polish of the MHD around ``T0``: (pose, eq.-10 MHD px, objective)."""
    obj = MHDObjective(pts, field, T0, size, K, params)
    r = np.radians(params.search_rotation_deg)
    half = np.array([*params.search_translation_m, r, r, r])
    scale = half  # optimise in the unit box so every axis gets comparable steps

    def f(z: np.ndarray) -> float:
        return obj(z * scale)

    t1 = time.perf_counter()
    res = dual_annealing(
        f,
        bounds=[(-1.0, 1.0)] * 6,
        maxiter=params.anneal_maxiter,
        seed=params.seed,
        x0=np.zeros(6),
        no_local_search=not params.anneal_local_search,
    )
    z, val = res.x, float(res.fun)
    timings["anneal"] = timings.get("anneal", 0.0) + _ms(t1)
    if params.polish and params.polish_maxfev > 0:
        t1 = time.perf_counter()
        step = 0.05
        for _ in range(params.polish_restarts + 1):  # Nelder-Mead restarts from the best point
            simplex = z + step * np.vstack([np.zeros(6), np.eye(6)])
            pol = minimize(
                f,
                z,
                method="Nelder-Mead",
                options={
                    "maxfev": params.polish_maxfev,
                    "xatol": 1e-3,
                    "fatol": 1e-4,
                    "initial_simplex": simplex,
                },
            )
            improved = pol.fun < val - 1e-4
            if pol.fun < val:
                z, val = pol.x, float(pol.fun)
            if not improved:
                break
            step *= 0.5
        timings["polish"] = timings.get("polish", 0.0) + _ms(t1)
    T = obj.pose(z * scale)
    return T, max(obj.terms(T)), obj  # eq. 10: H = max(h(T, M^), h(M^, T)) in px
