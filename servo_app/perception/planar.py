"""Pose of the block from one planar (Basler-like) camera: PnP on the outline's corners.

``estimate_planar_pnp`` returns an ``ObjectPose`` (``T_camera_object``: block
frame of ``BoxTarget`` in the camera optical frame, metres). The block's image
outline (mask -> largest blob -> convex hull -> Douglas-Peucker polygon, sides
refined by line fits) gives 4-6 corners. Which box corners they are is unknown,
so every *silhouette cycle* a box can show (3 faces visible: 8 hexagons; 2
faces: 12 hexagons; 1 face: 6 quads, plus those with near-collinear corners
dropped) is tried in every rotation and direction with ``cv2.solvePnP``
(SQPnP); with ``prev_T`` the corners are first matched to its projected outline
(one solve). The known block size gives absolute scale. The lowest corner
reprojection error wins among hypotheses whose projected box covers the outline
(IoU >= ``min_outline_iou``); ties (the block's 180-degree symmetries, or planar
flips) are broken by the rotation nearest ``prev_T`` -- or, without one, nearest
the reference orientation "top (+z) towards the camera, +x along image +u"
(``quality.symmetry`` says which). The winner is refined on point-to-side
distances (a corner's position *along* a nearly straight side is ill-defined);
``quality.rmse`` is that RMS in pixels.

The paper's MHD + simulated-annealing estimator is in
:mod:`servo_app.perception.planar_mhd`; the estimator ``planar`` that runs
either in the servo loop is :mod:`servo_app.perception.planar_estimator`. The
parameters of both are :class:`PlanarParams` (``perception.planar``).

Never raises on bad input: an empty mask, a frame of zeros, a mono frame
without a mask, a target touching the image border ("leaving the image") or a
bad ``prev_T`` give ``ObjectPose.not_found(reason)``.
"""

from __future__ import annotations

import itertools
import time
from functools import cache
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.params import Bool, Float, Int, StageParams
from servo_app.perception.components import largest_component, outer_contour, touches_border
from servo_app.perception.hsv import HSClassifier, segment_target, segment_target_with_reason
from servo_app.perception.subpixel_edges import Line, fit_line, intersect_sides, refine_sides
from servo_app.perception.types import ObjectPose, PoseQuality
from servo_app.perception.wireframe import (
    FACE_CORNERS,
    Z_MIN,
    box_corners,
    box_symmetries,
    nearest_symmetric,
    project,
    transform_points,
)

__all__ = [
    "PlanarParams",
    "estimate_planar_pnp",
    "outline_corners",
    "segment_target",
]

#: Reference orientation used to pick among symmetric poses when there is no previous pose:
#: object +z towards the camera (-z optical), object +x along image +u.
R_REFERENCE = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


class PlanarParams(StageParams):
    """``perception.planar``: the planar estimators (pixels, metres, degrees as named)."""

    method: Literal["pnp", "mhd_annealing"] = Field(
        "pnp",
        description="pose method of the planar estimator: PnP on corners, or the paper's MHD + annealing",
    )

    segmentation: Literal["auto", "hsv", "threshold"] = Field(
        "auto", description="mask source when none is given: HS classifier ('hsv') or target-colour circle"
    )
    threshold_radius: Float = Field(28.0, gt=0, description="H-S radius of the target-colour threshold")
    min_area_px: Int = Field(150, ge=15, description="smallest blob (px) accepted as the target")
    border_margin_px: Int = Field(
        2, ge=0, description="a blob this close to the border is 'leaving the image'"
    )
    poly_epsilon_fracs: tuple[float, ...] = Field(
        (0.003, 0.005, 0.008, 0.012, 0.018, 0.025, 0.035, 0.05),
        description="Douglas-Peucker tolerances (fraction of perimeter) tried until <= 6 vertices",
    )
    collinear_deg: Float = Field(
        6.0, ge=0, description="drop outline vertices whose turning angle is below this"
    )
    edge_offset_px: Float = Field(
        0.5, description="shift fitted sides outwards: mask pixel centres lie ~0.5 px inside the true edge"
    )
    subpixel_edges: Bool = Field(
        True,
        description="move each fitted side onto the colour image's sub-pixel edge (the area under the "
        "target share across it; servo_app.perception.subpixel_edges)",
    )
    subpixel_half_width_px: Float = Field(
        3.0, gt=0.5, le=10, description="half length of the profiles across each side, px"
    )
    max_reproj_px: Float = Field(3.0, gt=0, description="PnP is 'not found' above this corner RMS error")
    tie_px: Float = Field(0.35, ge=0, description="hypotheses within this RMS of the best count as ties")
    min_outline_iou: Float = Field(
        0.93,
        ge=0,
        le=1,
        description="a PnP hypothesis's projected box must overlap the outline this much (IoU)",
    )
    # --- MHD + annealing -----------------------------------------------------------------------
    search_translation_m: tuple[float, float, float] = Field(
        (0.008, 0.008, 0.02), description="annealing half-range of the translation (camera x, y, z), m"
    )
    search_rotation_deg: Float = Field(
        6.0, gt=0, description="annealing half-range of each rotation-vector component"
    )
    anneal_maxiter: Int = Field(20, ge=1, description="dual_annealing global iterations")
    anneal_local_search: Bool = Field(False, description="dual_annealing's own L-BFGS-B local search")
    polish: Bool = Field(True, description="Nelder-Mead polish of the annealing optimum")
    polish_maxfev: Int = Field(400, ge=0, description="evaluations per Nelder-Mead polish run")
    polish_restarts: Int = Field(2, ge=0, description="Nelder-Mead restarts while they still improve")
    combine: Literal["max", "mean"] = Field(
        "mean",
        description="objective: max(h(T,M), h(M,T)) as eq. 10, or their mean (no ridge where the two "
        "cross: far fewer stalls; the reported MHD is always eq. 10's max)",
    )
    max_boundary_points: Int = Field(300, ge=20, description="boundary points kept (evenly subsampled)")
    sample_step_px: Float = Field(2.0, gt=0, description="spacing of model samples along visible edges")
    truncate_px: Float = Field(20.0, gt=0, description="cap on each point distance (robustness to outliers)")
    canny_low: Float = Field(20.0, ge=0, description="Canny low threshold on the blurred grey image")
    canny_high: Float = Field(50.0, ge=0, description="Canny high threshold")
    use_inner_edges: Bool = Field(True, description="add Canny edges inside the blob (inner box edges)")
    max_mhd_px: Float = Field(
        2.0,
        gt=0,
        description="'not found' when the MHD, with h(M,T) over the outline edges only, exceeds this",
    )


DEFAULT_PLANAR_PARAMS = PlanarParams()


# ---------------------------------------------------------------------------------------------
# helpers shared by both estimators
# ---------------------------------------------------------------------------------------------
def elapsed_ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def accepted_pose(
    frame: Frame, T: np.ndarray, quality: PoseQuality, error_px: float, limit_px: float, reason: str
) -> ObjectPose:
    """The pose with ``quality`` if its image error is within ``limit_px``, else "not found".

    ``reason`` is formatted with ``error`` and ``limit`` (px); the not-found result keeps
    the quality's mask area, ``rmse`` and timings.
    """
    if error_px > limit_px:
        return ObjectPose.not_found(
            reason.format(error=error_px, limit=limit_px),
            frame.t_host,
            mask_area=quality.mask_area,
            rmse=quality.rmse,
            timings_ms=quality.timings_ms,
        )
    return ObjectPose(T, quality, frame.t_host)


def not_found_on_error(frame: Frame, exc: Exception, timings: dict[str, float], t0: float) -> ObjectPose:
    """The "not found" result for an exception inside an estimator (never into the control loop)."""
    timings["total"] = elapsed_ms(t0)
    return ObjectPose.not_found(
        f"internal_error: {type(exc).__name__}: {exc}", frame.t_host, timings_ms=timings
    )


def target_blob(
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
        fit = fit_line(contour[sel].astype(np.float64))
        if fit is None:
            lines.append(None)
            continue
        p, d = fit
        normal = np.array([-d[1], d[0]])
        if normal @ (p - centre) < 0:
            normal = -normal
        lines.append((p + params.edge_offset_px * normal, d))
    corners = intersect_sides(lines, raw)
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


def choose_symmetric(T: np.ndarray, prev_T: np.ndarray | None, size) -> tuple[np.ndarray, str]:
    ref = (
        prev_T if prev_T is not None else np.block([[R_REFERENCE, np.zeros((3, 1))], [np.zeros((1, 3)), 1.0]])
    )
    T_best, k, ang = nearest_symmetric(T, ref, size)
    n = len(box_symmetries(size))
    what = "previous pose" if prev_T is not None else "reference (top towards camera, x along +u)"
    return T_best, f"equivalent {k} of {n}, nearest the {what} ({np.degrees(ang):.1f} deg)"


def valid_T(T: object) -> np.ndarray | None:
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
        prev = valid_T(prev_T) if prev_T is not None else None
        blob, reason = target_blob(frame, target, mask, params, classifier)
        timings["segment"] = elapsed_ms(t0)
        area = int(blob.sum())
        if reason:
            return ObjectPose.not_found(reason, frame.t_host, mask_area=area, timings_ms=timings)
        t1 = time.perf_counter()
        corners, sides = outline_corners_and_sides(blob, params)
        if params.subpixel_edges and len(corners) >= 4:
            sides = refine_sides(frame.color, corners, sides, half_width_px=params.subpixel_half_width_px)
            corners = intersect_sides(sides, corners)
        timings["outline"] = elapsed_ms(t1)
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
        timings["pnp"] = elapsed_ms(t1)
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
        timings["refine"] = elapsed_ms(t1)
        iou = _outline_consistent(T, und, target.size, K_ideal)
        T, sym = choose_symmetric(T, prev, target.size)
        timings["total"] = elapsed_ms(t0)
        symmetry = (
            sym
            + ("; corners matched to the previous pose" if tracked else f"; {len(results)} hypotheses")
            + (f", {len(ties)} near-tied" if len(ties) > 1 else "")
        )
        return accepted_pose(
            frame,
            T,
            PoseQuality(True, "", len(corners), iou, rms, area, symmetry, timings),
            rms,
            params.max_reproj_px,
            "pnp_residual: {error:.2f} px > {limit} px",
        )
    except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:  # never into the control loop
        return not_found_on_error(frame, exc, timings, t0)
