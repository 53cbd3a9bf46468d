"""Pose of the block from one planar camera by MHD + simulated annealing (paper 000, sec. 3.3, eqs 9-11).

``estimate_planar_mhd`` -- the boundary point set T (mask outline + Canny
edges of the grey image inside the blob, so inner edges between differently lit
faces count) is matched to the *visible* projected wireframe
(``wireframe.visible_wireframe``: hidden lines removed with face normals) by the
modified Hausdorff distance (eq. 10, with eq. 11 point-to-segment distances; see
``hausdorff``), minimised over 6 DoF by simulated annealing
(``scipy.optimize.dual_annealing``, seeded) in a box around the initial guess
(``init_T``: the previous pose, else the PnP estimate of
:mod:`servo_app.perception.planar`), then polished by Nelder-Mead. The
model-to-image direction reads a distance transform of the boundary image, so
each evaluation costs ~0.1-0.3 ms. The optimiser minimises the mean of the two
directed distances by default (``combine``); ``quality.rmse`` is eq. 10's
H = max(h(T,M), h(M,T)) in pixels. "Not found" when the MHD with h(M,T) over
the outline edges only exceeds ``max_mhd_px`` (inner edges between equally lit
faces may have no image edge). Never raises on bad input.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.perception.components import outer_contour
from servo_app.perception.hausdorff import DistanceField, nearest_segment_distances
from servo_app.perception.hsv import HSClassifier
from servo_app.perception.planar import (
    DEFAULT_PLANAR_PARAMS,
    PlanarParams,
    accepted_pose,
    choose_symmetric,
    elapsed_ms,
    estimate_planar_pnp,
    not_found_on_error,
    target_blob,
    valid_T,
)
from servo_app.perception.types import ObjectPose, PoseQuality
from servo_app.perception.wireframe import (
    sample_segments,
    visible_wireframe,
)

__all__ = ["MHDObjective", "boundary_points", "estimate_planar_mhd"]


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
    seed: int = 0,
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
        seed: seed of the annealing (reproducible runs).

    ``quality``: ``rmse`` = final MHD (px); ``inliers`` = boundary points within
    2 px of the model; ``fitness`` = fraction of model samples within 2 px of the
    boundary; ``timings_ms`` with segment/boundary/init/anneal/polish/total.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    try:
        blob, reason = target_blob(frame, target, mask, params, classifier)
        timings["segment"] = elapsed_ms(t0)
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
        timings["boundary"] = elapsed_ms(t1)

        starts: list[tuple[str, np.ndarray]] = []
        init = valid_T(init_T) if init_T is not None else None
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
                timings["init_pnp"] = elapsed_ms(t1)
                if not pnp.found:
                    if result is not None:
                        break
                    return ObjectPose.not_found(
                        f"init_failed: {pnp.quality.reason}", frame.t_host, mask_area=area, timings_ms=timings
                    )
                starts = [("pnp", pnp.T_camera_object)]
            name, T0 = starts[-1]
            cand = _anneal(pts, field, T0, target.size, K_roi, params, timings, seed)
            if result is None or cand[1] < result[1]:
                result = (*cand, name)
            if result[2].outline_mhd(result[0]) <= params.max_mhd_px or name == "pnp":
                break
        assert result is not None
        T, mhd, obj, start_name = result
        T, sym = choose_symmetric(T, init, target.size)
        wf = visible_wireframe(T, target.size, K_roi)
        d = nearest_segment_distances(pts, wf.a, wf.b)
        samples = sample_segments(wf.a, wf.b, params.sample_step_px)
        fit = float(np.mean(field.lookup(samples) <= 2.0)) if len(samples) else 0.0
        timings["total"] = elapsed_ms(t0)
        quality = PoseQuality(
            found=True,
            inliers=int((d <= 2.0).sum()),
            fitness=fit,
            rmse=mhd,
            mask_area=area,
            symmetry=f"{sym}; started from {start_name}; {obj.n_eval} evaluations",
            timings_ms=timings,
        )
        outline = obj.outline_mhd(T)
        reason = "mhd_too_large: {error:.2f} px (outline) > {limit} px"
        pose = accepted_pose(frame, T, quality, outline, params.max_mhd_px, reason)
        if not pose.found:  # report the full MHD, as the found pose does
            pose = ObjectPose.not_found(
                pose.quality.reason, frame.t_host, mask_area=area, rmse=mhd, timings_ms=timings
            )
        return pose
    except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:
        return not_found_on_error(frame, exc, timings, t0)


def _anneal(
    pts: np.ndarray,
    field: DistanceField,
    T0: np.ndarray,
    size: tuple[float, float, float],
    K: np.ndarray,
    params: PlanarParams,
    timings: dict[str, float],
    seed: int = 0,
) -> tuple[np.ndarray, float, MHDObjective]:
    """Simulated annealing + Nelder-Mead polish of the MHD around ``T0``: (pose, eq.-10 MHD px, objective)."""
    from scipy.optimize import dual_annealing, minimize  # on first use: importing it costs ~0.1 s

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
        seed=seed,
        x0=np.zeros(6),
        no_local_search=not params.anneal_local_search,
    )
    z, val = res.x, float(res.fun)
    timings["anneal"] = timings.get("anneal", 0.0) + elapsed_ms(t1)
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
        timings["polish"] = timings.get("polish", 0.0) + elapsed_ms(t1)
    T = obj.pose(z * scale)
    return T, max(obj.terms(T)), obj  # eq. 10: H = max(h(T, M^), h(M^, T)) in px
