"""Pose of the block from its segmented point cloud (paper 000, section 3.4).

Pipeline, all points in the camera optical frame (metres):

1. **Model-aware initialisation** (replaces the paper's RANSAC as the first
   choice): fit the dominant plane of the segment
   (open3d ``segment_plane``), take the minimum-area rectangle of its inliers in
   the plane (in metres), match the rectangle to the block's three face types,
   and place the block behind that face. Several hypotheses (face type,
   long-edge assignment) are returned, best match first.
2. **ICP with a Huber loss** (eqs. 12-13): point-to-plane ICP of the scene
   points (source) onto the visible faces of the block model (target, exact
   normals), with ``open3d.pipelines.registration.HuberLoss(k)``. Note eq. 12
   in the paper has a typo in the outer branch; the Huber loss used is
   ``n^2/2`` for ``|n| <= k`` and ``k (|n| - k/2)`` otherwise, k in metres.
3. **Global fallback**: FPFH features + RANSAC (open3d) when every
   model-aware hypothesis fails validation.
4. **Symmetry**: among the block's equivalent poses (its rotation symmetry
   group), choose the one nearest a reference pose (the previous estimate or
   the desired pose), else a canonical one; the choice is reported.

Validation uses the silhouette IoU of the fitted block against the mask
(ICP fitness alone does not flag wrong minima).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from drivers.transforms import invert
from drivers.types import Intrinsics
from servo_app.perception.block_model import BlockModel
from servo_app.perception.cloud import open3d, registration, to_o3d, voxel_down, with_normals
from servo_app.perception.fast_arrays import project, rows_mean
from servo_app.perception.rgbd_params import RegistrationParams

if TYPE_CHECKING:
    import open3d as o3d


#: A model face counts as visible when its normal's cosine to the viewing ray is below this.
VISIBLE_COS = -0.1


@dataclass(frozen=True)
class Fit:
    """One registration result: ``T_camera_object``, open3d fitness and inlier RMSE (m)."""

    T_camera_object: np.ndarray
    fitness: float
    rmse: float
    inliers: int
    source: str = ""


# ---------------------------------------------------------------------------
# plane + rectangle initialisation
def fit_plane(points: np.ndarray, dist: float = 0.002, iterations: int = 60, seed: int = 0):
    """Dominant plane of ``points`` by RANSAC: (unit normal toward the camera, offset d, inlier idx).

    The plane is ``n . p + d = 0`` with ``n`` pointing toward the camera origin.
    Returns None if there are too few points.
    """
    if len(points) < 10:
        return None
    open3d().utility.random.seed(seed)
    model, inl = to_o3d(points).segment_plane(dist, 3, iterations)
    n = np.asarray(model[:3], dtype=float)
    d = float(model[3])
    norm = np.linalg.norm(n)
    if not np.isfinite(norm) or norm < 1e-9:
        return None
    n, d = n / norm, d / norm
    if d < 0:  # origin side: n . 0 + d > 0 means n points toward the camera
        n, d = -n, -d
    return n, d, np.asarray(inl, dtype=np.int64)


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def face_hypotheses(points: np.ndarray, model: BlockModel, plane_dist: float = 0.002) -> list[np.ndarray]:
    """Initial ``T_camera_object`` guesses from the dominant face of a block segment.

    The inliers of the dominant plane are projected onto it; their minimum-area
    rectangle (cv2.minAreaRect, in metres) gives the face centre, its in-plane
    orientation and its edge lengths, which are matched to the block's three face
    types (ordered by dimension mismatch). For each face type the block's centre
    lies half an edge behind the face, along the plane normal (away from the camera).
    """
    fp = fit_plane(points, plane_dist)
    if fp is None or len(fp[2]) < 10:
        return []
    n, _, inl = fp
    P = points[inl]
    e1, e2 = _plane_basis(n)
    c0 = P.mean(axis=0)
    uv = np.stack([(P - c0) @ e1, (P - c0) @ e2], axis=1).astype(np.float32)
    (cu, cv_), (w, h), ang = cv2.minAreaRect(uv)
    a = np.deg2rad(ang)
    d1 = np.cos(a) * e1 + np.sin(a) * e2  # rectangle side of length w
    d2 = np.cross(n, d1)  # side of length h
    if w < h:
        w, h, d1, d2 = h, w, d2, -d1  # d1 = long side
    centre_face = c0 + cu * e1 + cv_ * e2
    size = np.asarray(model.target.size, dtype=float)
    out: list[tuple[float, np.ndarray]] = []
    for ax in range(3):  # object axis along the face normal (its + face is the visible one)
        a1, a2 = [k for k in range(3) if k != ax]
        for la, sa in ((a1, a2), (a2, a1)):  # object axes along the long / short rectangle side
            R = np.zeros((3, 3))
            R[:, ax] = n
            R[:, la] = d1
            R[:, sa] = d2
            if np.linalg.det(R) < 0:
                R[:, sa] = -d2
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = centre_face - n * size[ax] / 2
            out.append((abs(w - size[la]) + abs(h - size[sa]), T))
    out.sort(key=lambda x: x[0])
    return [T for _, T in out]


def recentre(T_camera_object: np.ndarray, points: np.ndarray, model: BlockModel) -> np.ndarray:
    """``T_camera_object`` translated so that its visible surface's centroid meets the scene cloud's.

    A cheap motion prediction for tracking: between frames the block moves by
    roughly a translation; the centroid of the voxel-sampled scene surface and of
    the model's visible face samples (both uniform per area) move with it.
    """
    c_model = T_camera_object[:3, :3] @ model.visible_centroid(T_camera_object) + T_camera_object[:3, 3]
    T = T_camera_object.copy()
    T[:3, 3] += rows_mean(points) - c_model
    return T


# ---------------------------------------------------------------------------
# ICP
def _model_cloud(model: BlockModel, T_camera_object: np.ndarray, cos_min: float) -> o3d.geometry.PointCloud:
    pts, nrm = model.visible_points(T_camera_object, cos_min)
    return to_o3d(pts, nrm)


def icp(
    scene: np.ndarray | o3d.geometry.PointCloud,
    model: BlockModel,
    T_init: np.ndarray,
    params: RegistrationParams,
    coarse: bool = True,
) -> Fit:
    """Point-to-plane Huber ICP (eqs 12-13): scene (camera frame) onto the block's visible faces.

    Runs a coarse stage (skipped when ``coarse`` is False, e.g. when tracking from
    the previous pose) then a fine stage, ``params.icp_iterations`` each, with the
    correspondence distances of ``params`` (m); the visible faces are re-selected
    between stages. Returns the fit of the fine stage (fitness = fraction of scene
    points within ``fine_max_correspondence_m``).
    """
    reg = registration()
    src = scene if isinstance(scene, open3d().geometry.PointCloud) else to_o3d(scene)
    est = reg.TransformationEstimationPointToPlane(reg.HuberLoss(k=params.huber_k_m))
    T_oc = invert(T_init)
    stages = [params.fine_max_correspondence_m]
    if coarse:
        stages.insert(0, params.coarse_max_correspondence_m)
    res = None
    iters = params.icp_iterations
    for max_corr in stages:
        target = _model_cloud(model, invert(T_oc), VISIBLE_COS)
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=iters)
        res = reg.registration_icp(src, target, max_corr, T_oc, est, crit)
        T_oc = np.asarray(res.transformation)
    assert res is not None
    return Fit(invert(T_oc), float(res.fitness), float(res.inlier_rmse), len(res.correspondence_set), "icp")


# ---------------------------------------------------------------------------
# global fallback: FPFH + RANSAC
def _fpfh(pc: o3d.geometry.PointCloud, voxel: float):
    search = open3d().geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    return registration().compute_fpfh_feature(pc, search)


def global_ransac(
    scene: np.ndarray,
    model: BlockModel,
    voxel: float = 0.004,
    iterations: int = 20000,
    seed: int = 0,
    mutual_filter: bool = False,
    confidence: float = 0.999,
) -> np.ndarray | None:
    """FPFH + RANSAC registration of the block's full surface to the scene: ``T_camera_object`` or None.

    Open3D's global registration: both clouds voxel down-sampled (``voxel``, m),
    normals within 2.5 and FPFH within 5 voxels, correspondences by feature
    matching (``mutual_filter``: mutual nearest neighbours only), 3-point RANSAC
    with the edge-length (0.9) and distance (1.5 voxels) checkers, at most
    ``iterations`` until ``confidence``.
    """
    src_pts = voxel_down(model.points, voxel)
    dst_pts = voxel_down(scene, voxel)
    if len(dst_pts) < 20:
        return None
    src = with_normals(src_pts, 2.5 * voxel)
    # model normals must point outward (orient away from the centre)
    n = np.asarray(src.normals)
    flip = np.sum(n * src_pts, axis=1) < 0
    n[flip] *= -1
    src.normals = open3d().utility.Vector3dVector(n)
    dst = with_normals(dst_pts, 2.5 * voxel)
    open3d().utility.random.seed(seed)
    reg = registration()
    res = reg.registration_ransac_based_on_feature_matching(
        src,
        dst,
        _fpfh(src, voxel),
        _fpfh(dst, voxel),
        mutual_filter,
        1.5 * voxel,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel),
        ],
        reg.RANSACConvergenceCriteria(iterations, confidence),
    )
    T = np.asarray(res.transformation)
    if res.fitness <= 0 or not np.all(np.isfinite(T)):
        return None
    return T.copy()


# ---------------------------------------------------------------------------
# validation
def silhouette_mask(
    model: BlockModel, T_camera_object: np.ndarray, K: Intrinsics, shape: tuple[int, int], offset=(0, 0)
) -> np.ndarray:
    """Bool mask of the block's projected silhouette: the pixels whose centre lies inside it.

    The silhouette is the convex hull of the projected corners; ``shape`` (h, w) and
    ``offset`` (x0, y0) describe an image window (ROI). Unbiased: a pixel is in when
    more than half of it would be (OpenCV's polygon fill also takes every pixel the
    outline touches, half a pixel more all round).
    """
    m = np.zeros(shape, dtype=bool)
    patch = _silhouette_patch(model, T_camera_object, K, shape, offset)
    if patch is not None:
        sub, x0, y0 = patch
        m[y0 : y0 + sub.shape[0], x0 : x0 + sub.shape[1]] = sub
    return m


def _silhouette_patch(
    model: BlockModel, T_camera_object: np.ndarray, K: Intrinsics, shape: tuple[int, int], offset=(0, 0)
) -> tuple[np.ndarray, int, int] | None:
    """``silhouette_mask`` on the silhouette's box only: (bool patch, its x0, y0 in the window), or None.

    None when the silhouette is empty in the window (or a corner is behind the camera).
    """
    c = model.silhouette_corners(T_camera_object)
    if np.any(c[:, 2] <= 1e-3):
        return None
    uv = project(K, c) - np.asarray(offset, dtype=float)
    poly = uv[_hull_order(uv)]
    x0, y0 = (max(0, int(np.floor(v)) - 1) for v in poly.min(axis=0))
    x1 = min(shape[1], int(np.ceil(poly[:, 0].max())) + 2)
    y1 = min(shape[0], int(np.ceil(poly[:, 1].max())) + 2)
    if x1 <= x0 or y1 <= y0:
        return None
    sub = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    local = np.round((poly - (x0, y0)) * 4).astype(np.int32)
    cv2.fillConvexPoly(sub, local, 1, lineType=cv2.LINE_8, shift=2)  # every pixel the outline touches
    edge = sub & ~cv2.erode(sub, np.ones((3, 3), np.uint8), borderValue=0)
    flat = np.flatnonzero(edge)
    if len(flat):  # keep the outline pixels whose centre is inside
        ys = flat // sub.shape[1]
        centres = np.stack([flat - ys * sub.shape[1] + x0, ys + y0], axis=1).astype(np.float64)
        sub.ravel()[flat] = polygon_signed_distance(poly, centres) < 0
    return sub.view(bool), x0, y0


def _overlap(
    a: tuple[int, int, int, int], b: tuple[int, int, int, int]
) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
    """Where boxes ``a``, ``b`` (x, y, w, h; one frame) overlap: (slices in a, slices in b), or None."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    if x1 <= x0 or y1 <= y0:
        return None
    return (
        (slice(y0 - a[1], y1 - a[1]), slice(x0 - a[0], x1 - a[0])),
        (slice(y0 - b[1], y1 - b[1]), slice(x0 - b[0], x1 - b[0])),
    )


def silhouette_iou(model: BlockModel, T_camera_object: np.ndarray, *args: Any, **kwargs: Any) -> float:
    """IoU of the block's silhouette with the mask; arguments as :func:`silhouette_scores`."""
    return silhouette_scores(model, T_camera_object, *args, **kwargs)[0]


def silhouette_scores(
    model: BlockModel,
    T_camera_object: np.ndarray,
    K: Intrinsics,
    mask: np.ndarray,
    offset=(0, 0),
    depth: np.ndarray | None = None,
    step: float = 0.01,
    depth_unit: float = 1.0,
) -> tuple[float, float]:
    """IoU of the block's silhouette at ``T_camera_object`` with ``mask`` (a window at ``offset``).

    The silhouette is rasterised over the union of its own bounding box and the
    mask window, so parts outside the window count against the fit. With the
    full-frame ``depth`` (m), silhouette pixels outside the mask whose measured
    depth is nearer than the block's nearest corner by ``step`` are occluded by
    something in front: they count neither for nor against. ``depth`` reads
    ``depth_unit`` times the true depth (the depth scale): it is divided where it is read.

    Returns (IoU, visible fraction = |silhouette & mask| / |silhouette|).
    """
    c = model.silhouette_corners(T_camera_object)
    if np.any(c[:, 2] <= 1e-3):
        return 0.0, 0.0
    uv = project(K, c)
    ox, oy = offset
    h, w = mask.shape
    lo = np.floor(np.minimum(uv.min(axis=0), [ox, oy])).astype(int)
    hi = np.ceil(np.maximum(uv.max(axis=0), [ox + w, oy + h])).astype(int)
    if np.any(hi - lo > 8 * max(K.width, K.height)):
        return 0.0, 0.0  # absurd silhouette (behind the camera / far off)
    # counted on the silhouette's own box, not rasterised over the whole union: |S & M|, |S|,
    # |M| and the occluded |S & ~M & nearer|, whence IoU = |S & M| / (|S| + |M| - |S & M| - occluded)
    patch = _silhouette_patch(model, T_camera_object, K, (hi[1] - lo[1], hi[0] - lo[0]), lo)
    mask = np.asarray(mask, dtype=bool)
    n_mask = np.count_nonzero(mask)
    if patch is None:
        return 0.0, 0.0
    sil, px, py = patch
    sil_box = (int(lo[0]) + px, int(lo[1]) + py, sil.shape[1], sil.shape[0])  # image pixels
    mask_box = (ox, oy, w, h)
    n_sil = np.count_nonzero(sil)
    inter = 0
    both = _overlap(sil_box, mask_box)
    if both is not None:
        inter = np.count_nonzero(sil[both[0]] & mask[both[1]])
    n_occ = 0
    if depth is not None:
        H, W = depth.shape
        x0, y0 = max(sil_box[0], 0), max(sil_box[1], 0)  # the silhouette's box inside the image
        x1, y1 = min(sil_box[0] + sil_box[2], W), min(sil_box[1] + sil_box[3], H)
        if x1 > x0 and y1 > y0:
            z = depth[y0:y1, x0:x1]
            if depth_unit != 1.0:
                z = z / np.float32(depth_unit)
            part = sil[y0 - sil_box[1] : y1 - sil_box[1], x0 - sil_box[0] : x1 - sil_box[0]]
            with np.errstate(invalid="ignore"):  # NaN: not nearer
                near = part & (z < c[:, 2].min() - step)
            n_occ = np.count_nonzero(near)
            own = _overlap((x0, y0, x1 - x0, y1 - y0), mask_box)
            if own is not None:  # nearer pixels inside the mask are not occluded
                n_occ -= np.count_nonzero(near[own[0]] & mask[own[1]])
    union = n_sil + n_mask - inter - n_occ
    return (float(inter / union) if union else 0.0), float(inter / max(n_sil, 1))


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (0 if both empty)."""
    u = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / u) if u else 0.0


# ---------------------------------------------------------------------------
# symmetry
def rotation_distance(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations."""
    c = (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0
    return math.acos(min(max(c, -1.0), 1.0))


def resolve_symmetry(
    T_camera_object: np.ndarray, model: BlockModel, T_ref: np.ndarray | None, ref_name: str = "reference"
) -> tuple[np.ndarray, str]:
    """Pick the symmetry-equivalent pose nearest ``T_ref`` (or a canonical one).

    Canonical (no reference): object +z as close as possible to pointing at the
    camera (-z_camera), then object +x as close as possible to +x_camera.
    Returns (pose, description), e.g. ``"2/4 nearest previous (12.3 deg)"``.
    """
    R = T_camera_object[:3, :3]
    cands = [R @ S for S in model.symmetries]
    if T_ref is not None:
        dists = [rotation_distance(Rc, T_ref[:3, :3]) for Rc in cands]
        k = int(np.argmin(dists))
        label = f"{k + 1}/{len(cands)} nearest {ref_name} ({np.rad2deg(dists[k]):.1f} deg)"
    else:
        score = [(-Rc[2, 2], Rc[0, 0]) for Rc in cands]
        k = max(range(len(cands)), key=lambda i: score[i])
        label = f"{k + 1}/{len(cands)} canonical (+z toward camera)"
    T = T_camera_object.copy()
    T[:3, :3] = cands[k]
    return T, label


# ---------------------------------------------------------------------------
# joint depth + silhouette refinement
#: A support plane ``n . p + d = 0`` in the camera frame: (unit normal towards the camera, d in m).
Support = tuple[np.ndarray, float]


@dataclass(frozen=True)
class RefineParams:
    """Gauss-Newton refinement on depth (box distance, Huber) and silhouette (eqs. 10-11 style) residuals."""

    iterations: int = 6
    huber_k: float = 0.002  # m, depth residuals (eq. 12)
    sigma_depth: float = 0.001  # m, depth residual scale
    sigma_px: float = 0.75  # px, silhouette residual scale
    huber_px: float = 2.0  # px, silhouette Huber threshold
    max_boundary: int = 240  # silhouette points used (subsampled)
    max_points: int = 600  # depth points used (subsampled)
    resting_sigma: float = 0.0  # m, bottom-corner heights above the support plane (0 = no prior)
    resting_max_tilt_deg: float = 10.0  # prior only if a block axis is this close to the plane normal
    resting_max_gap: float = 0.004  # m, ... and the bottom face this close to the plane


def box_sdf(p: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (m, > 0 outside) of object-frame points to the box surface, and its gradient."""
    q = np.abs(p) - half
    qp = np.maximum(q, 0.0)
    out = np.sqrt(np.einsum("ij,ij->i", qp, qp))
    sd = out + np.minimum(np.maximum(np.maximum(q[:, 0], q[:, 1]), q[:, 2]), 0.0)
    o = out > 1e-12
    g = qp / np.where(o, out, 1.0)[:, None]
    if not o.all():  # inside (or on) the box: the gradient of the nearest face, one-hot
        ins = ~o
        g[ins] = np.argmax(q[ins], axis=1)[:, None] == np.arange(3)
    return sd, np.where(p < 0, -g, g)


def _box_jacobian(p: np.ndarray, half: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """``box_sdf`` of object-frame points ``p`` (3, N) and its Jacobian (6 or 7, N) for ``_gauss_newton``.

    Rows of the Jacobian: -g (v), g x p (w) and, with ``with_scale``, -sum |g| half
    (log s), for the gradient g of ``box_sdf``; the points as rows of coordinates
    (3, N), so every operation runs on contiguous rows.
    """
    q = np.abs(p) - half[:, None]
    qp = np.maximum(q, 0.0)
    out = np.sqrt(qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2])
    sd = out + np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), 0.0)
    o = out > 1e-12
    # outside: qp / |qp|; inside (or on) the box: the gradient of the nearest face, one-hot
    g = np.where(o, qp / np.where(o, out, 1.0), np.argmax(q, axis=0) == _AXES)
    g = np.where(p < 0, -g, g)
    J = np.empty((7 if with_scale else 6, p.shape[1]))
    np.negative(g, out=J[:3])
    J[3:6] = g[_NEXT] * p[_PREV] - g[_PREV] * p[_NEXT]  # g x p
    if with_scale:  # d sd / d log s: the faces move out by s h along their normals
        J[6] = -(half @ np.abs(g))
    return sd, J


_AXES = np.arange(3)[:, None]
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[1, 0, 2] = _LEVI_CIVITA[2, 1, 0] = -1.0
_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def _hull_order(uv: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of ``uv`` (N, 2), counter-clockwise in (u, v)."""
    idx = cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()
    h = uv[idx].tolist()  # a handful of vertices: the shoelace sum in Python floats
    area = 0.0
    for (u0, v0), (u1, v1) in zip(h, h[1:] + h[:1], strict=True):
        area += u0 * v1 - u1 * v0
    return idx if area > 0 else idx[::-1]


def polygon_signed_distance(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Signed distance (px) of points to the boundary of convex CCW polygon(s), < 0 inside.

    ``poly`` is (H, 2) or (P, H, 2); the result is (M,) or (M, P). It is the max
    over the edge lines, exact inside and on the edges' outer side (corners excluded).
    """
    if poly.ndim == 2:  # one polygon: the same arithmetic without the polygon axis
        e = np.concatenate((poly[1:], poly[:1])) - poly
        n1 = np.empty_like(e)
        n1[:, 0], n1[:, 1] = e[:, 1], -e[:, 0]
        n1 /= np.maximum(np.sqrt(n1[:, 0] * n1[:, 0] + n1[:, 1] * n1[:, 1]), 1e-12)[:, None]
        c1 = n1[:, 0] * poly[:, 0] + n1[:, 1] * poly[:, 1]
        return (pts @ n1.T - c1).max(axis=1)
    polys = poly
    nxt = (np.arange(polys.shape[1]) + 1) % polys.shape[1]
    e = polys[:, nxt] - polys
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    c = np.sum(n * polys, axis=-1)  # (P, H)
    P, H = c.shape
    return (pts @ n.reshape(P * H, 2).T - c.reshape(-1)).reshape(len(pts), P, H).max(axis=2)


def _retract(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``T @ [R(w), v]`` for delta = (v, w): right update in the object frame.

    R(w) is Rodrigues' formula (the same rotation as ``R_from_thetau``, inlined:
    this runs several times per refinement).
    """
    return T @ _delta_matrix(delta)


def _delta_matrix(delta: np.ndarray) -> np.ndarray:
    """4x4 ``[R(w), v]`` of delta = (v, w) (Rodrigues), in Python floats (six numbers: no array overhead)."""
    vx, vy, vz, wx, wy, wz = (float(c) for c in delta[:6])
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-9:
        a, b = 1.0, 0.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th**2
    # R = I + a [w]x + b [w]x^2, with [w]x^2 = w w^T - |w|^2 I
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    return np.array(
        [
            [1.0 + b * (-yy - zz), -a * wz + b * xy, a * wy + b * xz, vx],
            [a * wz + b * xy, 1.0 + b * (-xx - zz), -a * wx + b * yz, vy],
            [-a * wy + b * xz, a * wx + b * yz, 1.0 + b * (-xx - yy), vz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def silhouette_residuals(
    T: np.ndarray, corners: np.ndarray, K: Intrinsics, contour_px: np.ndarray, with_scale: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (px, < 0 inside) of contour pixels to the projected box outline, and its Jacobian.

    ``corners`` (8, 3): the box corners in the object frame (m, at the current size);
    ``T``: ``T_camera_object``; ``contour_px`` (M, 2): image pixels (u, v). The
    outline is the convex hull of the projected corners and the distance the max
    over its edge lines (``polygon_signed_distance``). The Jacobian (M, 6 or 7) is
    analytic, for the right update ``T [R(w), v]`` with delta = (v, w) in the object
    frame (m, rad) and, with ``with_scale``, log s of the corners scaled about the
    object origin: each residual follows its active (maximising) edge, whose two
    hull vertices move with their corners' projections.
    """
    R, t = T[:3, :3], T[:3, 3]
    X = corners @ R.T + t  # (8, 3) camera frame
    iz = 1.0 / X[:, 2]
    xy = X[:, :2] * iz[:, None]  # normalised image coordinates
    focal = np.array([K.fx, K.fy])
    uv = xy * focal + (K.cx, K.cy)
    order = _hull_order(uv)
    nxt = np.concatenate((order[1:], order[:1]))
    poly = uv[order]
    e = uv[nxt] - poly  # edge i: hull vertex i -> i + 1
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-12)
    nrm = e[:, ::-1] / length[:, None]
    nrm[:, 1] *= -1.0  # outward normal (e_v, -e_u) / |e| of the CCW hull
    dist = contour_px @ nrm.T - (nrm * poly).sum(axis=1)  # (M, H)
    k = np.argmax(dist, axis=1)
    f = dist[np.arange(len(k)), k]  # the max
    # d (u, v) / d delta of every corner: (8, 2, 6 or 7)
    n = 7 if with_scale else 6
    Jc = np.empty((len(X), 2, n))
    A = Jc[:, :, :3]  # d (u, v) / d X_camera, times R (the v columns)
    np.multiply((iz[:, None] * focal)[:, :, None], R[:2] - xy[:, :, None] * R[2], out=A)
    # w columns: d (a . (w x c)) / d w = c x a, by the Levi-Civita symbol (each term +-c_j a_k, in order)
    Jc[:, :, 3:6] = np.einsum("mjk,ij,irk->irm", _LEVI_CIVITA, corners, A)
    if with_scale:  # log s: the corners scale about the object origin
        Jc[:, :, 6] = (A * corners[:, None, :]).sum(axis=2)
    # per hull edge: its first vertex, direction, normal, length and the (u, v) Jacobians of its
    # two vertices, gathered at once for the residuals' active edges
    H = len(order)
    edges = np.concatenate(
        (poly, e, nrm, length[:, None], Jc[order].reshape(H, 2 * n), Jc[nxt].reshape(H, 2 * n)), axis=1
    )[k]
    # d f / d (vertex k), d f / d (vertex k + 1) of f = cross(e, b - P_k) / |e|
    d = contour_px - edges[:, 0:2]
    e_k, lk = edges[:, 2:4], edges[:, 6:7]
    de = d[:, ::-1].copy()
    de[:, 0] *= -1.0  # d cross(e, d) / d e = (-d_v, d_u)
    coef = np.empty((len(f), 4))  # (d f / d P_k, d f / d P_k+1) per residual
    dfde = coef[:, 2:]
    np.divide(de - f[:, None] * e_k / lk, lk, out=dfde)
    np.subtract(-dfde, edges[:, 4:6], out=coef[:, :2])
    # the four terms of each residual's chain rule, summed in order
    J = np.einsum("mi,mij->mj", coef, edges[:, 7:].reshape(len(f), 4, n))
    return f, J


def refine_pose(
    points: np.ndarray,
    model: BlockModel,
    T_init: np.ndarray,
    K: Intrinsics,
    contour_px: np.ndarray,
    params: RefineParams = RefineParams(),
    support: Support | None = None,
) -> np.ndarray:
    """``T_camera_object`` minimising depth-to-box and contour-to-silhouette residuals (Gauss-Newton).

    * depth: signed distance of every scene point to the block surface (exact box
      distance, no correspondences), Huber loss with k = ``huber_k`` (eq. 12-13);
    * silhouette: signed distance of the mask's outer contour pixels to the block's
      projected silhouette (convex hull of the corners), + 0.5 px because contour
      pixel centres lie half a pixel inside the true edge; Huber ``huber_px``.

    The silhouette residuals fix the in-plane position and rotation that depth alone
    leaves weak when one or two faces are visible (their edges lose depth pixels).
    The pose is updated on the right, ``T <- T [R(w), v]`` with delta = (v, w) in the
    object frame (a first-order retraction of SE(3), exact enough for these small steps).
    """
    return _gauss_newton(points, model, T_init, K, contour_px, params, False, support)[0]


def refine_pose_and_scale(
    points: np.ndarray,
    model: BlockModel,
    T_init: np.ndarray,
    K: Intrinsics,
    contour_px: np.ndarray,
    params: RefineParams = RefineParams(),
    support: Support | None = None,
) -> tuple[np.ndarray, float, float]:
    """``refine_pose`` with one more unknown: the block's size factor ``s`` (model edges ``s`` x nominal).

    The same depth and silhouette residuals, the block's half-extents ``s`` times the
    nominal ones (the box scaled about its centre). With the camera calibrated, ``s``
    is 1 to within the noise; a depth scale ``k`` off scales the cloud and the
    silhouette-at-measured-depth alike (``s ~ k``), wrong focal lengths scale the
    silhouette and the cloud's lateral extent (``s ~ 1 / f``).

    Returns (T, s, sigma_s): ``sigma_s`` is the standard deviation of ``s`` from the
    Gauss-Newton normal equations (residuals at their ``sigma_depth``/``sigma_px``
    scales): about 0.002 for a block 150 px long, 0.02 at 15 px.
    """
    T, s, H = _gauss_newton(points, model, T_init, K, contour_px, params, True, support)
    try:
        var = float(np.linalg.inv(H)[6, 6]) * s * s
    except np.linalg.LinAlgError:
        var = math.inf
    return T, s, math.sqrt(max(var, 0.0))


def _gauss_newton(
    points: np.ndarray,
    model: BlockModel,
    T_init: np.ndarray,
    K: Intrinsics,
    contour_px: np.ndarray,
    params: RefineParams,
    with_scale: bool,
    support: Support | None = None,
) -> tuple[np.ndarray, float, np.ndarray]:
    """The iterations of ``refine_pose`` (6 unknowns) or ``refine_pose_and_scale`` (7: + log s).

    With ``support`` and ``params.resting_sigma`` > 0, a resting prior joins the
    residuals from the first iteration whose pose rests on the plane
    (``resting_face``): the heights of the four bottom corners above it, at scale
    ``resting_sigma``.

    Returns (T, s, H): H is the last normal matrix (unknowns: v, w and log s).
    """
    T = np.asarray(T_init, dtype=np.float64).copy()
    scale = 1.0
    half = model.half
    corners = model.corners
    b = np.asarray(contour_px, dtype=np.float64)
    if len(b) > params.max_boundary:
        b = b[:: int(np.ceil(len(b) / params.max_boundary))]
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > params.max_points:
        pts = pts[:: int(np.ceil(len(pts) / params.max_points))]
    pts_t = np.ascontiguousarray(pts.T)  # (3, N): see ``_box_jacobian``
    k_d = params.huber_k / params.sigma_depth
    k_s = params.huber_px / params.sigma_px
    n = 7 if with_scale else 6
    ridge = 1e-6 / n  # times the trace of H, on its diagonal
    H = np.eye(n)
    resting = False
    for _ in range(params.iterations):
        if not resting and support is not None and params.resting_sigma > 0:  # on once it holds
            resting = (
                resting_face(T, scale * half, support, params.resting_max_tilt_deg, params.resting_max_gap)
                is not None
            )
        Rt = T[:3, :3].T
        p = Rt @ pts_t  # object frame, (3, N)
        p -= (Rt @ T[:3, 3])[:, None]
        sd, Jd = _box_jacobian(p, scale * half, with_scale)
        Jd /= params.sigma_depth
        rd = sd / params.sigma_depth
        wd = np.minimum(1.0, k_d / np.maximum(np.abs(rd), 1e-12))
        JdW = Jd * wd
        H = JdW @ Jd.T
        grad = JdW @ rd
        if len(b) >= 6:
            rs, Js = silhouette_residuals(T, scale * corners, K, b, with_scale)
            rs = (rs + 0.5) / params.sigma_px
            Js /= params.sigma_px
            ws = np.minimum(1.0, k_s / np.maximum(np.abs(rs), 1e-12))
            JsW = Js * ws[:, None]
            H += JsW.T @ Js
            grad += JsW.T @ rs
        if resting and support is not None:
            Jc, rc = _resting_residuals(T, scale * half, support, params.resting_sigma, with_scale)
            H += Jc.T @ Jc
            grad += Jc.T @ rc
        H.flat[:: n + 1] += np.trace(H) * ridge
        try:
            delta = -np.linalg.solve(H, grad)
        except np.linalg.LinAlgError:
            break
        step = delta.tolist()
        if not all(math.isfinite(v) for v in step):
            break
        T = T @ _delta_matrix(delta)
        if with_scale:
            scale *= math.exp(min(max(step[6], -0.2), 0.2))
        if math.hypot(*step[:3]) < 1e-5 and math.hypot(*step[3:]) < 1e-5:  # (w and log s)
            break
    return T, scale, H


def resting_face(
    T_camera_object: np.ndarray,
    half: np.ndarray,
    support: Support,
    max_tilt_deg: float,
    max_gap: float,
) -> int | None:
    """The object axis normal to ``support`` if the box rests on it, else None.

    Resting: an axis within ``max_tilt_deg`` of the plane's normal, and the face on
    the far side from the camera within ``max_gap`` (m) of the plane (its centre's
    height above it is ``half[axis]``).
    """
    n, d = support
    m = T_camera_object[:3, :3].T @ n  # plane normal in the object frame
    axis = int(np.argmax(np.abs(m)))
    if abs(m[axis]) < math.cos(math.radians(max_tilt_deg)):
        return None
    height = float(n @ T_camera_object[:3, 3] + d)
    return axis if abs(height - half[axis]) <= max_gap else None


def _resting_residuals(
    T: np.ndarray, half: np.ndarray, support: Support, sigma: float, with_scale: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian (4, 6 or 7) and residuals (4,) of the bottom corners' heights above ``support``, / sigma.

    The bottom face is the one whose outward normal points away from the plane's
    normal. A corner ``c`` (object frame) is at height ``n . (R c + t) + d``; under the
    right update ``T [R(w), v]`` its derivative is ``m . v + (c x m) . w`` with
    ``m = R^T n``, and ``m . c`` in log s.
    """
    n, d = support
    m = T[:3, :3].T @ n
    axis = int(np.argmax(np.abs(m)))
    c = (-np.sign(m[axis]) * half[axis]) * _BOTTOM_AXIS[axis] + half * _BOTTOM_SIGNS[axis]
    r = (c @ T[:3, :3].T + T[:3, 3]) @ n + d
    J = np.empty((4, 7 if with_scale else 6))
    J[:, :3] = m
    J[:, 3:6] = c @ np.array([[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]])  # c x m
    if with_scale:
        J[:, 6] = c @ m
    return J / sigma, r / sigma


def _bottom_patterns() -> tuple[np.ndarray, np.ndarray]:
    """Per normal axis a: (4, 3) one-hot columns of a, and the (4, 3) sign patterns of the other two axes."""
    one = np.zeros((3, 4, 3))
    signs = np.zeros((3, 4, 3))
    for a in range(3):
        others = [b for b in range(3) if b != a]
        one[a, :, a] = 1.0
        signs[a, :, others[0]] = [1.0, 1.0, -1.0, -1.0]
        signs[a, :, others[1]] = [1.0, -1.0, 1.0, -1.0]
    return one, signs


_BOTTOM_AXIS, _BOTTOM_SIGNS = _bottom_patterns()


def surface_fit(points: np.ndarray, model: BlockModel, T_camera_object: np.ndarray, max_dist: float) -> Fit:
    """Fitness/RMSE of ``points`` against the block surface at a pose (exact box distance, m)."""
    Tinv = invert(T_camera_object)
    p = Tinv[:3, :3] @ np.asarray(points, dtype=np.float64).T  # (3, N): object frame, contiguous rows
    p += Tinv[:3, 3][:, None]
    q = np.abs(p) - model.half[:, None]  # the distance of box_sdf, on rows of coordinates
    qp = np.maximum(q, 0.0)
    sd = np.sqrt(qp[0] * qp[0] + qp[1] * qp[1] + qp[2] * qp[2]) + np.minimum(
        np.maximum(np.maximum(q[0], q[1]), q[2]), 0.0
    )
    inl = np.abs(sd) < max_dist
    n = int(np.count_nonzero(inl))
    rmse = float(np.sqrt(np.mean(sd[inl] ** 2))) if n else float("nan")
    return Fit(T_camera_object, n / max(p.shape[1], 1), rmse, n, "refine")


def outer_contour(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(N, 2) float64 (u, v) pixels of the external contour of the largest blob of ``mask`` (+ ``offset``)."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return np.zeros((0, 2))
    c = max(cs, key=len).reshape(-1, 2).astype(np.float64)
    return c + np.asarray(offset, dtype=np.float64)


#: The 5x5 pixel neighbourhood, (du, dv) per entry, centre at ``_NB_CENTRE``: a face sample is
#: confirmed by depth within 2 px of its pixel, the colour-to-depth misregistration of an SR300.
_NB_R = 2
_NB_DU = np.repeat(np.arange(-_NB_R, _NB_R + 1), 2 * _NB_R + 1)
_NB_DV = np.tile(np.arange(-_NB_R, _NB_R + 1), 2 * _NB_R + 1)
_NB_CENTRE = len(_NB_DU) // 2


def depth_support(
    model: BlockModel,
    T_camera_object: np.ndarray,
    K: Intrinsics,
    depth: np.ndarray,
    tol: float = 0.008,
    inset: float = 0.003,
    mask: np.ndarray | None = None,
    offset: tuple[int, int] = (0, 0),
    depth_unit: float = 1.0,
) -> tuple[float, int]:
    """Fraction of the block's visible surface that the measured depth confirms, and how many were checked.

    Every sample of the faces visible at ``T_camera_object`` is projected into
    ``depth`` (full frame, metres, NaN invalid); it is confirmed when the
    measured depth there is within ``tol`` of the model's, refuted when the
    measured surface is farther (free space where the model is solid) or, with
    the object's ``mask`` (a window at ``offset``), when the segmented object
    itself is nearer (the object hides faces the block would show). Samples
    outside the image, on invalid depth, or behind another, nearer surface
    (an occluder) are not counted. A fit of the block to a smaller or flatter
    object (a cube, a plate) leaves part of its faces over the table behind or
    behind the object's own surface: those are refuted. Samples closer than
    ``inset`` (m) to a face edge are skipped (they project onto mixed pixels).
    ``depth`` reads ``depth_unit`` times the true depth (the depth scale): it is
    divided where it is read.
    """
    p = model.visible_interior_points(T_camera_object, 0.05, inset) @ T_camera_object[:3, :3].T
    p += T_camera_object[:3, 3]
    p = p[p[:, 2] > 1e-3]
    if len(p) == 0:
        return 0.0, 0
    uv = np.round(project(K, p)).astype(np.int64)
    h, w = depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    uv, p = uv[inside], p[inside]
    # the 5x5 neighbourhood of each sample's pixel: a thin face seen at a grazing angle
    # projects within a pixel of the silhouette edge, and the depth image may sit 1-2 px
    # off the colour one (a 2 mm fit error on a 4 mm side face reads the table otherwise)
    # (25, N): neighbour by sample, so the per-sample reductions run across contiguous rows
    u0, v0 = uv[:, 0], uv[:, 1]
    if len(uv) and min(u0.min(), v0.min()) >= _NB_R and u0.max() < w - _NB_R and v0.max() < h - _NB_R:
        flat = (_NB_DV * w + _NB_DU)[:, None] + (v0 * w + u0)[None, :]  # no neighbour off the image
    else:
        flat = np.clip(v0[None, :] + _NB_DV[:, None], 0, h - 1) * w + np.clip(
            u0[None, :] + _NB_DU[:, None], 0, w - 1
        )
    zm = np.ravel(depth)[flat]
    if depth_unit != 1.0:
        zm = zm / np.float32(depth_unit)
    znb = zm - p[:, 2]  # (25, N) measured minus model depth
    valid = ~np.isnan(znb)
    ok = valid.any(axis=0)
    if not ok.all():
        znb, valid, uv = znb[:, ok], valid[:, ok], uv[ok]
    near_model = np.fmin.reduce(np.abs(znb), axis=0) < tol  # the nearest valid neighbour (NaN skipped)
    dz = znb[_NB_CENTRE].copy()  # the pixel itself, else the median of its valid neighbours
    centre_nan = ~valid[_NB_CENTRE]
    if np.any(centre_nan):
        srt = np.sort(znb[:, centre_nan].T, axis=1)  # NaNs last; the median of the valid ones (nanmedian)
        cnt = valid[:, centre_nan].sum(axis=0)
        r = np.arange(len(srt))
        dz[centre_nan] = 0.5 * (srt[r, (cnt - 1) // 2] + srt[r, cnt // 2])
    confirmed = np.count_nonzero(near_model)
    # free space where the model says "solid"
    refuted = ~near_model & (np.fmin.reduce(znb, axis=0) >= tol)
    if mask is not None:  # the segmented object itself in front of the model's faces: a bigger object
        u, v = uv[:, 0] - offset[0], uv[:, 1] - offset[1]
        inside = (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
        own = np.zeros(len(dz), dtype=bool)
        own[inside] = np.ravel(mask)[v[inside] * mask.shape[1] + u[inside]]
        refuted |= ~near_model & (dz <= -tol) & own
    n = int(confirmed + np.count_nonzero(refuted))  # other nearer surfaces (occluders) do not count
    if n == 0:
        return 0.0, 0
    return float(confirmed / n), n
