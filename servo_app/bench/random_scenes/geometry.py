"""Geometry helpers of the scene generator: rotations, look-at poses, the block's projection and rests.

Poses are 4x4 float64 ``T_a_b`` (pose of frame b in frame a, metres), rotations 3x3;
world = table frame (z up), camera = OpenCV optical frame (x right, y down, z forward),
object = the block's centre with axes along its edges; pixels as ``Intrinsics.project``.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.transforms import R_from_thetau
from drivers.types import BoxTarget, Intrinsics


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_onto_z(r: np.ndarray) -> np.ndarray:
    """The smallest rotation Q with Q r = e_z (r a unit vector)."""
    r = r / np.linalg.norm(r)
    axis = np.cross(r, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3)
    return R_from_thetau(axis / s * math.atan2(s, float(r[2])))


def block_corners_px(T_camera_object: np.ndarray, size: tuple[float, ...], K: Intrinsics) -> np.ndarray:
    """(8, 2) pixels of the block's corners (``BoxTarget.corners`` order); needs all z > 0."""
    c = BoxTarget((float(size[0]), float(size[1]), float(size[2]))).corners()
    p = c @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]
    return K.project(p)


def _inside(
    T_co: np.ndarray,
    size: np.ndarray | tuple[float, ...],
    K: Intrinsics,
    border: float,
    dist: tuple[float, float],
) -> bool:
    """Whether the block at ``T_co`` (camera frame, m) is ``border`` px inside the image, at ~``dist`` m."""
    c = BoxTarget((float(size[0]), float(size[1]), float(size[2]))).corners() @ T_co[:3, :3].T + T_co[:3, 3]
    if np.any(c[:, 2] <= 0.05) or not dist[0] - 0.03 <= T_co[2, 3] <= dist[1] + 0.05:
        return False
    uv = K.project(c)
    return bool(
        np.all(uv[:, 0] >= border)
        and np.all(uv[:, 0] <= K.width - 1 - border)
        and np.all(uv[:, 1] >= border)
        and np.all(uv[:, 1] <= K.height - 1 - border)
    )


#: rest orientations of the block (R_world_object before the yaw, index of its vertical edge, probability)
_RESTS = (
    (np.eye(3), 2, 0.7),
    (np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), 1, 0.15),
    (np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), 0, 0.15),
)


def _resting_box(rng: np.random.Generator, dims: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
    """(R_world_box, height of its centre) for a box of full edges ``dims`` lying on a random face."""
    perm = rng.permutation(3)
    R_rest = np.eye(3)[:, perm]
    if np.linalg.det(R_rest) < 0:
        R_rest[:, 0] *= -1
    R = _rot_z(yaw) @ R_rest
    height = float(np.abs(R[2]) @ dims)
    return R, height / 2
