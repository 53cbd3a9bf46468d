"""Point model of the target block and its symmetry group.

The object frame is the block's centre with axes along its edges (see
``drivers.types.BoxTarget``); all model points are in that frame, metres.
Faces are numbered by their outward normal: 0:+x 1:-x 2:+y 3:-y 4:+z 5:-z.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from drivers.types import BoxTarget

#: Outward unit normals of the six faces, in the order of the face ids.
FACE_NORMALS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)


def box_symmetries(size: tuple[float, float, float], rel_tol: float = 0.02) -> list[np.ndarray]:
    """All proper rotations (3x3) mapping the box onto itself.

    4 for three distinct edge lengths (identity and the three half-turns), 8 when
    two edges are equal, 24 for a cube. The identity comes first.
    """
    s = np.asarray(size, dtype=float)
    out: list[np.ndarray] = []
    for perm in itertools.permutations(range(3)):
        P = np.eye(3)[list(perm)]
        for signs in itertools.product((1.0, -1.0), repeat=3):
            R = np.diag(signs) @ P
            if np.linalg.det(R) < 0:
                continue
            if np.all(np.abs(np.abs(R) @ s - s) <= rel_tol * s.max()):
                out.append(R)
    out.sort(key=lambda R: -np.trace(R))  # identity (trace 3) first
    return out


@dataclass(frozen=True)
class BlockModel:
    """Surface samples of a ``BoxTarget`` with exact normals.

    Attributes:
        target: the block.
        spacing: sample spacing on the faces (m).
        points: (N, 3) surface points in the object frame (m).
        normals: (N, 3) outward unit normals.
        face: (N,) face id of every point (see module docstring).
        symmetries: list of 3x3 rotations of the block's symmetry group.
        corners: (8, 3) the block's corners (m, object frame, ordered as ``BoxTarget.corners``; read-only).
    """

    target: BoxTarget
    spacing: float = 0.003
    points: np.ndarray = field(init=False, repr=False)
    normals: np.ndarray = field(init=False, repr=False)
    face: np.ndarray = field(init=False, repr=False)
    symmetries: list[np.ndarray] = field(init=False, repr=False)
    face_centroids: np.ndarray = field(init=False, repr=False, compare=False)
    face_counts: np.ndarray = field(init=False, repr=False, compare=False)
    corners: np.ndarray = field(init=False, repr=False, compare=False)
    _interior: dict[float, np.ndarray] = field(init=False, repr=False, compare=False)
    _visible_interior: dict[tuple[bytes, float], np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.spacing > 0:
            raise ValueError(f"spacing must be > 0 m, got {self.spacing}")
        h = np.asarray(self.target.size, dtype=float) / 2
        pts, nrm, fid = [], [], []
        for k, n in enumerate(FACE_NORMALS):
            ax = int(np.argmax(np.abs(n)))
            u_ax, v_ax = [a for a in range(3) if a != ax]
            nu = max(2, round(2 * h[u_ax] / self.spacing) + 1)
            nv = max(2, round(2 * h[v_ax] / self.spacing) + 1)
            uu, vv = np.meshgrid(np.linspace(-h[u_ax], h[u_ax], nu), np.linspace(-h[v_ax], h[v_ax], nv))
            p = np.zeros((uu.size, 3))
            p[:, u_ax] = uu.ravel()
            p[:, v_ax] = vv.ravel()
            p[:, ax] = n[ax] * h[ax]
            pts.append(p)
            nrm.append(np.repeat(n[None], len(p), axis=0))
            fid.append(np.full(len(p), k))
        object.__setattr__(self, "points", np.concatenate(pts))
        object.__setattr__(self, "normals", np.concatenate(nrm))
        object.__setattr__(self, "face", np.concatenate(fid))
        object.__setattr__(self, "symmetries", box_symmetries(self.target.size))
        counts = np.bincount(self.face, minlength=6).astype(np.float64)
        sums = np.stack([np.bincount(self.face, self.points[:, k], minlength=6) for k in range(3)], axis=1)
        object.__setattr__(self, "face_counts", counts)
        object.__setattr__(self, "face_centroids", sums / np.maximum(counts, 1.0)[:, None])
        object.__setattr__(self, "_interior", {})
        object.__setattr__(self, "_visible_interior", {})
        corners = self.target.corners()
        corners.setflags(write=False)
        object.__setattr__(self, "corners", corners)

    def scaled(self, factor: float) -> BlockModel:
        """The same block ``factor`` times larger (same colour and sample spacing)."""
        size = tuple(float(v) * factor for v in self.target.size)
        return BlockModel(BoxTarget(size, self.target.color_rgb), self.spacing)  # type: ignore[arg-type]

    @property
    def half(self) -> np.ndarray:
        """Half edge lengths (m) along object x, y, z."""
        return np.asarray(self.target.size, dtype=float) / 2

    def face_dims(self, face_id: int) -> tuple[float, float]:
        """Edge lengths (m) of a face: (along the lower-index in-plane axis, the other)."""
        ax = int(np.argmax(np.abs(FACE_NORMALS[face_id])))
        u_ax, v_ax = [a for a in range(3) if a != ax]
        s = self.target.size
        return float(s[u_ax]), float(s[v_ax])

    def visible_faces(self, T_camera_object: np.ndarray, cos_min: float = 0.05) -> np.ndarray:
        """Bool (6,) of faces whose outward normal points toward the camera origin.

        A face is visible when the cosine between its normal and the direction to
        the camera exceeds ``cos_min`` (use a small negative value to keep grazing faces).
        """
        R, t = T_camera_object[:3, :3], T_camera_object[:3, 3]
        centres = FACE_NORMALS * self.half  # face centres in the object frame
        c_cam = centres @ R.T + t
        n_cam = FACE_NORMALS @ R.T
        view = -c_cam / np.linalg.norm(c_cam, axis=1, keepdims=True)
        return np.sum(n_cam * view, axis=1) > cos_min

    def visible_points(
        self, T_camera_object: np.ndarray, cos_min: float = 0.05
    ) -> tuple[np.ndarray, np.ndarray]:
        """(points, normals) of the faces visible from the camera (see ``visible_faces``), object frame."""
        keep = self.visible_mask(T_camera_object, cos_min)
        return self.points[keep], self.normals[keep]

    def visible_mask(self, T_camera_object: np.ndarray, cos_min: float = 0.05) -> np.ndarray:
        """Bool (N,) of the samples on visible faces (all faces if none is visible)."""
        vis = self.visible_faces(T_camera_object, cos_min)
        if not np.any(vis):
            vis = np.ones(6, dtype=bool)
        return vis[self.face]

    def visible_centroid(self, T_camera_object: np.ndarray, cos_min: float = 0.05) -> np.ndarray:
        """Mean of ``visible_points`` (object frame, m), from the cached per-face means."""
        vis = self.visible_faces(T_camera_object, cos_min)
        if not np.any(vis):
            vis = np.ones(6, dtype=bool)
        n = self.face_counts[vis]
        return (n @ self.face_centroids[vis]) / n.sum()

    def interior(self, inset: float) -> np.ndarray:
        """Bool (N,): samples at least ``inset`` (m) from every edge of their face (cached per inset)."""
        key = float(inset)
        m = self._interior.get(key)
        if m is None:
            in_face = np.abs(self.points) <= self.half - inset
            m = np.all(in_face | (np.abs(self.normals) > 0.5), axis=1)  # the normal axis is at the face
            self._interior[key] = m
        return m

    def visible_interior_points(
        self, T_camera_object: np.ndarray, cos_min: float, inset: float
    ) -> np.ndarray:
        """``points[visible_mask(T, cos_min) & interior(inset)]`` (object frame, m; cached, read-only)."""
        vis = self.visible_faces(T_camera_object, cos_min)
        if not np.any(vis):
            vis = np.ones(6, dtype=bool)
        key = (vis.tobytes(), float(inset))
        pts = self._visible_interior.get(key)
        if pts is None:
            pts = self.points[vis[self.face] & self.interior(inset)]
            pts.setflags(write=False)
            self._visible_interior[key] = pts
        return pts

    def silhouette_corners(self, T_camera_object: np.ndarray) -> np.ndarray:
        """8x3 block corners in the camera frame (m), for projecting the silhouette."""
        return self.corners @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]
