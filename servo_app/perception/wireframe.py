"""Geometry of the projected block: corners, faces, visible wireframe, symmetries, ray casting.

The block (``drivers.types.BoxTarget``) has its object frame at the centre with
axes along the edges; ``size`` is the full edge length (m). Corners are
numbered like ``BoxTarget.corners()``: index ``4*ix + 2*iy + iz`` where
``ix`` is 1 for the +x half (same for y, z).

Hidden-line handling (paper 000, sec. 3.3 "avoid looking for visible points"):
a face is visible when its outward normal points towards the camera,
``n_c . c_c < 0`` with ``c_c`` the face centre in the camera optical frame
(the camera centre is the origin). A box is convex, so an edge is visible
exactly when at least one of its two faces is visible; it is a *silhouette*
edge when exactly one is. All image coordinates are pixels (u right, v down),
no lens distortion (undistort first when ``Intrinsics.model != "none"``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.block_model import box_symmetries as _box_symmetries_3x3

#: minimum camera-frame depth (m) of a corner for the projection to be valid
Z_MIN = 1e-3


def _corner_index(signs: tuple[int, int, int]) -> int:
    return 4 * (signs[0] > 0) + 2 * (signs[1] > 0) + (signs[2] > 0)


def _signs(index: int) -> tuple[int, int, int]:
    return (1 if index & 4 else -1, 1 if index & 2 else -1, 1 if index & 1 else -1)


def _build_faces() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces as (axis, sign) with their 4 corners in boundary order, and outward normals."""
    axes, cycles, normals = [], [], []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        for sign in (1, -1):  # face ids 0:+x 1:-x 2:+y 3:-y 4:+z 5:-z (as block_model)
            cyc = []
            for sb, sc in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                s = [0, 0, 0]
                s[axis], s[b], s[c] = sign, sb, sc
                cyc.append(_corner_index(tuple(s)))  # type: ignore[arg-type]
            if sign < 0:
                cyc = cyc[::-1]
            n = np.zeros(3)
            n[axis] = sign
            axes.append((axis, sign))
            cycles.append(cyc)
            normals.append(n)
    return np.array(axes), np.array(cycles), np.array(normals)


#: FACE_AXES[f] = (axis, sign), ids as in ``block_model`` (0:+x 1:-x 2:+y 3:-y 4:+z 5:-z);
#: FACE_CORNERS[f] = 4 corner indices in boundary order;
#: FACE_NORMALS[f] = outward unit normal in the object frame.
FACE_AXES, FACE_CORNERS, FACE_NORMALS = _build_faces()


def _build_edges() -> tuple[np.ndarray, np.ndarray]:
    edges, faces = [], []
    for i, j in itertools.combinations(range(8), 2):
        si, sj = _signs(i), _signs(j)
        diff = [k for k in range(3) if si[k] != sj[k]]
        if len(diff) != 1:
            continue
        adj = []
        for f, (axis, sign) in enumerate(FACE_AXES):
            if axis != diff[0] and si[axis] == sign:
                adj.append(f)
        edges.append((i, j))
        faces.append(adj)
    return np.array(edges), np.array(faces)


#: EDGES[e] = (corner i, corner j); EDGE_FACES[e] = the two faces sharing edge e.
EDGES, EDGE_FACES = _build_edges()


def box_corners(size: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """8x3 corners (m, object frame), same order as ``BoxTarget.corners()``."""
    h = np.asarray(size, dtype=np.float64) / 2.0
    return np.array([_signs(i) for i in range(8)], dtype=np.float64) * h


def transform_points(T_camera_object: np.ndarray, p_object: np.ndarray) -> np.ndarray:
    """Nx3 object-frame points (m) to the camera optical frame (m)."""
    return p_object @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]


def project(K: np.ndarray, p_camera: np.ndarray) -> np.ndarray:
    """Pinhole projection of Nx3 camera-frame points (m) to Nx2 pixels."""
    z = p_camera[:, 2]
    return np.stack([K[0, 0] * p_camera[:, 0] / z + K[0, 2], K[1, 1] * p_camera[:, 1] / z + K[1, 2]], axis=1)


def visible_faces(T_camera_object: np.ndarray, size: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Boolean[6]: which faces (``FACE_AXES`` order) face the camera."""
    R, t = T_camera_object[:3, :3], T_camera_object[:3, 3]
    h = np.asarray(size, dtype=np.float64) / 2.0
    n_c = FACE_NORMALS @ R.T  # 6x3 outward normals in camera frame
    centres_c = (FACE_NORMALS * h) @ R.T + t
    return np.einsum("ij,ij->i", n_c, centres_c) < 0.0


@dataclass(frozen=True)
class Wireframe:
    """Visible edges of the block projected into the image.

    Attributes:
        a, b: Lx2 segment end points (px).
        edge_ids: L indices into ``EDGES``.
        silhouette: L booleans, True for outline edges (one adjacent face visible).
        corners_px: 8x2 projection of all corners (px).
        faces: boolean[6] visible faces.
        valid: False when a corner is behind (or within ``Z_MIN`` of) the camera.
    """

    a: np.ndarray
    b: np.ndarray
    edge_ids: np.ndarray
    silhouette: np.ndarray
    corners_px: np.ndarray
    faces: np.ndarray
    valid: bool


def visible_wireframe(
    T_camera_object: np.ndarray, size: tuple[float, float, float] | np.ndarray, K: np.ndarray
) -> Wireframe:
    """Project the block with hidden-line removal (see module docstring)."""
    corners_c = transform_points(T_camera_object, box_corners(size))
    faces = visible_faces(T_camera_object, size)
    if np.any(corners_c[:, 2] < Z_MIN):
        empty = np.zeros((0, 2))
        return Wireframe(empty, empty, np.zeros(0, int), np.zeros(0, bool), np.zeros((8, 2)), faces, False)
    px = project(K, corners_c)
    vis = faces[EDGE_FACES]  # 12x2
    keep = vis.any(axis=1)
    ids = np.flatnonzero(keep)
    return Wireframe(
        a=px[EDGES[ids, 0]],
        b=px[EDGES[ids, 1]],
        edge_ids=ids,
        silhouette=vis[ids].sum(axis=1) == 1,
        corners_px=px,
        faces=faces,
        valid=True,
    )


def sample_segments(a: np.ndarray, b: np.ndarray, step_px: float = 1.5) -> np.ndarray:
    """Points every ~``step_px`` along each segment a[i]->b[i], end points included (Nx2 px)."""
    if len(a) == 0:
        return np.zeros((0, 2))
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(np.ceil(length / step_px).astype(int), 1) + 1
    seg = np.repeat(np.arange(len(a)), n)
    start = np.cumsum(n) - n
    s = (np.arange(n.sum()) - np.repeat(start, n)) / np.repeat(n - 1, n)
    return a[seg] + (b[seg] - a[seg]) * s[:, None]


def box_symmetries(size: tuple[float, float, float] | np.ndarray) -> list[np.ndarray]:
    """Proper rotations ``T_object_object'`` (4x4) mapping the block onto itself, identity first.

    4 for three distinct edge lengths (identity and 180 deg about x, y, z), 8 when
    two are equal, 24 for a cube (``block_model.box_symmetries`` as 4x4).
    """
    out = []
    for R in _box_symmetries_3x3(tuple(float(x) for x in size)):
        T = np.eye(4)
        T[:3, :3] = R
        out.append(T)
    return out


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def nearest_symmetric(
    T_camera_object: np.ndarray, T_reference: np.ndarray, size: tuple[float, float, float] | np.ndarray
) -> tuple[np.ndarray, int, float]:
    """Equivalent pose of the symmetric block closest in rotation to ``T_reference``.

    Returns (pose, index into ``box_symmetries(size)``, angle to the reference in rad).
    """
    best = (T_camera_object, 0, np.inf)
    for k, S in enumerate(box_symmetries(size)):
        T = T_camera_object @ S
        ang = rotation_angle(T[:3, :3], T_reference[:3, :3])
        if ang < best[2] - 1e-12:
            best = (T, k, ang)
    return best


def symmetric_pose_error(
    T_estimate: np.ndarray, T_truth: np.ndarray, size: tuple[float, float, float] | np.ndarray
) -> tuple[float, float]:
    """(translation m, rotation rad) error, minimised over the block's symmetries."""
    T, _, ang = nearest_symmetric(T_estimate, T_truth, size)
    return float(np.linalg.norm(T[:3, 3] - T_truth[:3, 3])), ang


def raycast_box(
    T_camera_object: np.ndarray,
    size: tuple[float, float, float] | np.ndarray,
    intrinsics: Intrinsics,
    supersample: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth and face id of the block per pixel (pinhole, no distortion).

    Rays go through pixel centres (sub-pixel centres when ``supersample`` > 1,
    which returns arrays ``supersample`` times larger in each dimension).

    Returns:
        depth: ``H x W`` float32 z-depth in metres, NaN off the block.
        face: ``H x W`` int8 face index (``FACE_AXES`` order), -1 off the block.
    """
    ss = int(supersample)
    W, H = intrinsics.width * ss, intrinsics.height * ss
    depth = np.full((H, W), np.nan, dtype=np.float32)
    face = np.full((H, W), -1, dtype=np.int8)
    corners_c = transform_points(T_camera_object, box_corners(size))
    if np.any(corners_c[:, 2] < Z_MIN):
        return depth, face
    px = project(intrinsics.K, corners_c)
    u0 = int(np.clip(np.floor(px[:, 0].min() * ss) - 1, 0, W))
    u1 = int(np.clip(np.ceil((px[:, 0].max() + 1) * ss) + 1, 0, W))
    v0 = int(np.clip(np.floor(px[:, 1].min() * ss) - 1, 0, H))
    v1 = int(np.clip(np.ceil((px[:, 1].max() + 1) * ss) + 1, 0, H))
    if u1 <= u0 or v1 <= v0:
        return depth, face
    uu, vv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
    u = (uu + 0.5) / ss - 0.5
    v = (vv + 0.5) / ss - 0.5
    d_c = np.stack(
        [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], axis=-1
    )
    R, t = T_camera_object[:3, :3], T_camera_object[:3, 3]
    o = -R.T @ t  # camera centre in the object frame
    d = d_c @ R  # ray directions in the object frame (z-depth parametrisation)
    h = np.asarray(size, dtype=np.float64) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - o) / d
        t2 = (h - o) / d
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    t_near = np.where(np.isnan(t_near), -np.inf, t_near)
    t_far = np.where(np.isnan(t_far), np.inf, t_far)
    enter = t_near.max(axis=-1)
    leave = t_far.min(axis=-1)
    hit = (enter <= leave) & (enter > 0)
    axis = t_near.argmax(axis=-1)
    sign_neg = np.take_along_axis(d, axis[..., None], -1)[..., 0] > 0  # entering through the -axis face
    fid = (2 * axis + np.where(sign_neg, 1, 0)).astype(np.int8)
    depth[v0:v1, u0:u1] = np.where(hit, enter, np.nan).astype(np.float32)
    face[v0:v1, u0:u1] = np.where(hit, fid, -1)
    return depth, face
