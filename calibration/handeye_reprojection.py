"""Reprojection error of the detected target points, and the hand-eye refinement on it.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4, metres). With
``X = T_flange_camera`` and the fixed board pose ``T_base_target``, pose ``i`` sees
the target at ``T_camera_target_i = X^-1 T_base_flange_i^-1 T_base_target``; the
target points (target frame, m) are projected with the camera intrinsics (px).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.handeye_inputs import HandEyeSample, rms
from drivers.transforms import invert, make_T
from drivers.types import Intrinsics

__all__ = ["Refinement", "refine_reprojection", "reprojection_per_pose", "reprojection_rms"]


@dataclass(frozen=True)
class Refinement:
    """Result of the reprojection refinement.

    ``T_flange_camera`` (camera in the flange frame) and ``T_base_target`` (board in
    the base frame): 4x4, m; ``per_pose_rms_px`` / ``rms_px``: reprojection RMS per pose
    and over all points (px).
    """

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    per_pose_rms_px: np.ndarray
    rms_px: float
    std_translation_mm: float  # 1-sigma of X's translation (norm of the per-axis std)
    std_rotation_deg: float  # 1-sigma of X's rotation
    success: bool
    message: str
    n_evaluations: int


def reprojection_rms(s: HandEyeSample, T_camera_target: np.ndarray, intrinsics: Intrinsics) -> float:
    """RMS distance (px) between ``s``'s image points and its object points seen at ``T_camera_target``.

    ``T_camera_target``: target pose in the camera optical frame (4x4, m); infinite
    when a point lies behind the camera.
    """
    obj = np.asarray(s.object_points, dtype=np.float64).reshape(-1, 3)
    M = np.asarray(T_camera_target, dtype=np.float64)
    if np.any((obj @ M[:3, :3].T + M[:3, 3])[:, 2] <= 0):
        return float("inf")  # behind the camera
    rvec = cv2.Rodrigues(M[:3, :3].copy())[0]
    proj = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, M[:3, 3].copy(), intrinsics.K, intrinsics.dist)[0]
    d = proj.reshape(-1, 2) - np.asarray(s.image_points, dtype=np.float64).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def reprojection_per_pose(
    samples: Sequence[HandEyeSample], X: np.ndarray, T_bt: np.ndarray, intrinsics: Intrinsics
) -> np.ndarray:
    """Reprojection RMS (px) of every sample with ``X = T_flange_camera`` and ``T_bt = T_base_target``."""
    X_inv = invert(X)
    return np.array(
        [reprojection_rms(s, X_inv @ invert(s.T_base_flange) @ T_bt, intrinsics) for s in samples]
    )


def _perturb(T0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``T0 * [exp(d[:3]), d[3:]]`` (right perturbation: rotation vector rad, translation m)."""
    return T0 @ make_T(Rotation.from_rotvec(d[:3]).as_matrix(), d[3:])


def refine_reprojection(
    samples: Sequence[HandEyeSample],
    T_flange_camera: np.ndarray,
    T_base_target: np.ndarray,
    intrinsics: Intrinsics,
    *,
    huber_px: float = 1.0,
) -> Refinement:
    """Refine ``X`` and ``T_base_target`` on the reprojection error of all target points.

    The model of point ``P_j`` (target frame) seen at pose ``i`` is
    ``K * (X^-1 G_i^-1 T_base_target P_j)`` compared with the detected point
    undistorted with the intrinsics' distortion. FK is taken as exact.
    ``huber_px``: scale of the Huber loss (px).
    """
    if not all(s.has_points for s in samples):
        raise ValueError("every sample needs image_points and object_points for the refinement")
    K, dist = intrinsics.K, intrinsics.dist
    obs, obj, idx = [], [], []
    for k, s in enumerate(samples):
        uv = np.asarray(s.image_points, dtype=np.float64).reshape(-1, 1, 2)
        if np.any(dist != 0):
            uv = cv2.undistortPoints(uv, K, dist, P=K)
        obs.append(uv.reshape(-1, 2))
        obj.append(np.asarray(s.object_points, dtype=np.float64).reshape(-1, 3))
        idx.append(np.full(len(obs[-1]), k))
    uv_obs, P, pose_of = np.concatenate(obs), np.concatenate(obj), np.concatenate(idx)
    G_inv = np.array([invert(s.T_base_flange) for s in samples])
    X0 = np.asarray(T_flange_camera, dtype=np.float64)
    B0 = np.asarray(T_base_target, dtype=np.float64)
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy

    def project(d: np.ndarray) -> np.ndarray:
        X, B = _perturb(X0, d[:6]), _perturb(B0, d[6:])
        M = invert(X) @ G_inv @ B  # (n, 4, 4): T_camera_target per pose
        pc = np.einsum("nij,nj->ni", M[pose_of, :3, :3], P) + M[pose_of, :3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        return np.stack([fx * pc[:, 0] / z + cx, fy * pc[:, 1] / z + cy], axis=1)

    def residuals(d: np.ndarray) -> np.ndarray:
        return (project(d) - uv_obs).ravel()

    res = least_squares(residuals, np.zeros(12), method="trf", loss="huber", f_scale=huber_px, x_scale="jac")
    err = np.linalg.norm(project(res.x) - uv_obs, axis=1)
    per_pose = np.array([rms(err[pose_of == k]) for k in range(len(samples))])
    m, n = 2 * len(uv_obs), 12
    std_t, std_r = float("nan"), float("nan")
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac) * (float(np.sum(res.fun**2)) / max(m - n, 1))
        std_r = math.degrees(math.sqrt(max(np.trace(cov[:3, :3]), 0.0)))
        std_t = math.sqrt(max(np.trace(cov[3:6, 3:6]), 0.0)) * 1e3
    except np.linalg.LinAlgError:
        pass
    return Refinement(
        T_flange_camera=_perturb(X0, res.x[:6]),
        T_base_target=_perturb(B0, res.x[6:]),
        per_pose_rms_px=per_pose,
        rms_px=rms(err),
        std_translation_mm=std_t,
        std_rotation_deg=std_r,
        success=bool(res.success),
        message=str(res.message),
        n_evaluations=int(res.nfev),
    )
