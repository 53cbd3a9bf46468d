"""Checks of the hand-eye inputs and of a solution: motion excitation, AX = XB invariants, consistency.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4, metres).
``G_i = T_base_flange`` (FK), ``C_i = T_camera_target`` (solvePnP) and the unknown
``X = T_flange_camera``. The board is fixed, so ``T_base_target = G_i X C_i`` is the
same for every pose: its spread across poses (:func:`consistency`) scores a solution.
Before solving, :func:`check_inputs` rejects too few poses, non-rigid transforms,
translations that are not metres, degenerate motion (all relative rotations about one
axis) and inverted or mismatched poses (the rotation angle and screw pitch of the
relative motions ``A`` and ``B`` of every pose pair must agree, :func:`motion_stats`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.handeye_inputs import HandEyeSample, Thresholds, pose_labels, rms, stack_poses
from calibration.handeye_reprojection import reprojection_rms
from drivers.transforms import invert, make_T, validate_T
from drivers.types import Intrinsics

__all__ = [
    "MIN_PAIR_ROTATION_DEG",
    "SCORE_LEVER_M",
    "Consistency",
    "MotionStats",
    "check_inputs",
    "consistency",
    "deviation",
    "motion_stats",
]

#: Lever arm (m) that converts a rotation spread into millimetres when ranking methods.
SCORE_LEVER_M = 0.5
#: Relative motions smaller than this (deg) have no usable rotation axis.
MIN_PAIR_ROTATION_DEG = 3.0


@dataclass(frozen=True)
class Consistency:
    """Spread of ``T_base_target_i = G_i X C_i`` across poses about their mean.

    ``translation_mm`` / ``rotation_deg`` are per-pose deviations from the mean
    pose ``T_base_target``.
    """

    T_base_target: np.ndarray
    translation_mm: np.ndarray
    rotation_deg: np.ndarray

    @property
    def rms_mm(self) -> float:
        return rms(self.translation_mm)

    @property
    def max_mm(self) -> float:
        return float(np.max(self.translation_mm))

    @property
    def rms_deg(self) -> float:
        return rms(self.rotation_deg)

    @property
    def max_deg(self) -> float:
        return float(np.max(self.rotation_deg))

    @property
    def score_mm(self) -> float:
        """Ranking score: RMS translation spread plus the rotation spread at ``SCORE_LEVER_M``."""
        return self.rms_mm + math.radians(self.rms_deg) * SCORE_LEVER_M * 1e3


@dataclass(frozen=True)
class MotionStats:
    """Excitation and AX = XB invariants of the relative motions between all pose pairs."""

    n_pairs: int  # pairs whose flange rotation is large enough to have an axis
    axis_spread_deg: float  # 2 atan(sqrt(l2 / l1)) of the axes' scatter matrix; 0 = one axis
    max_rotation_deg: float  # largest relative flange rotation
    angle_mismatch_deg: float  # median |angle(A) - angle(B)|
    pitch_mismatch_mm: float  # median |u_A . t_A - u_B . t_B|
    per_pose_angle_mismatch_deg: np.ndarray  # median over the pairs containing each pose
    per_pose_pitch_mismatch_mm: np.ndarray


def _angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (deg) of a stack of rotation matrices."""
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(tr))


def consistency(
    T_base_flange: Sequence[np.ndarray], T_camera_target: Sequence[np.ndarray], T_flange_camera: np.ndarray
) -> Consistency:
    """Spread of ``G_i X C_i`` across poses (mean pose, per-pose deviations in mm and deg)."""
    G, C = stack_poses(T_base_flange), stack_poses(T_camera_target)
    P = G @ np.asarray(T_flange_camera, dtype=np.float64) @ C
    t = P[:, :3, 3]
    t_mean = t.mean(axis=0)
    R_mean = Rotation.from_matrix(P[:, :3, :3]).mean().as_matrix()
    dR = np.einsum("ji,njk->nik", R_mean, P[:, :3, :3])
    return Consistency(
        T_base_target=make_T(R_mean, t_mean),
        translation_mm=np.linalg.norm(t - t_mean, axis=1) * 1e3,
        rotation_deg=_angle_deg(dR),
    )


def deviation(G: np.ndarray, C: np.ndarray, X: np.ndarray, T_bt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose (mm, deg) deviation of ``G_i X C_i`` from ``T_bt``.

    ``G``: ``(n, 4, 4)`` ``T_base_flange``; ``C``: ``(n, 4, 4)`` ``T_camera_target``;
    ``X``: ``T_flange_camera``; ``T_bt``: ``T_base_target`` (all m).
    """
    P = G @ X @ C
    dt = np.linalg.norm(P[:, :3, 3] - T_bt[:3, 3], axis=1) * 1e3
    dR = np.einsum("ji,njk->nik", T_bt[:3, :3], P[:, :3, :3])
    return dt, _angle_deg(dR)


def _relative_motions(G: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose pairs (i, j), i < j, with A = G_i^-1 G_j and B = C_i C_j^-1 (A X = X B)."""
    n = len(G)
    i, j = np.triu_indices(n, k=1)
    Gi = np.array([invert(T) for T in G])
    Ci = np.array([invert(T) for T in C])
    A = Gi[i] @ G[j]
    B = C[i] @ Ci[j]
    return np.stack([i, j], axis=1), A, B


def _axes_and_pitch(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation angle (deg), unit axis and screw pitch (m, translation along the axis) of each ``T``."""
    rv = Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    axis = rv / np.maximum(ang, 1e-12)[:, None]
    pitch = np.einsum("ni,ni->n", axis, T[:, :3, 3])
    return np.degrees(ang), axis, pitch


def motion_stats(T_base_flange: Sequence[np.ndarray], T_camera_target: Sequence[np.ndarray]) -> MotionStats:
    """Rotation excitation and AX = XB invariants over all pose pairs.

    For every pair, the relative flange motion A and camera motion B are
    conjugate (A = X B X^-1), so their rotation angles and screw pitches
    (translation along the rotation axis) must be equal whatever X is. Inverted
    poses keep the angles but break the pitches; a mismatched image breaks both.
    """
    G, C = stack_poses(T_base_flange), stack_poses(T_camera_target)
    n = len(G)
    if n < 2:
        z = np.zeros(n)
        return MotionStats(0, 0.0, 0.0, 0.0, 0.0, z, z)
    pairs, A, B = _relative_motions(G, C)
    angA, axA, pA = _axes_and_pitch(A)
    angB, _, pB = _axes_and_pitch(B)
    use = angA >= MIN_PAIR_ROTATION_DEG
    d_ang = np.abs(angA - angB)
    d_pitch = np.abs(pA - pB) * 1e3
    if np.count_nonzero(use) >= 2:
        ax = axA[use]
        lam = np.sort(np.linalg.eigvalsh(ax.T @ ax / len(ax)))[::-1]
        spread = math.degrees(2.0 * math.atan(math.sqrt(max(lam[1], 0.0) / max(lam[0], 1e-12))))
    else:
        spread = 0.0
    per_ang, per_pitch = np.full(n, np.nan), np.full(n, np.nan)
    for k in range(n):
        sel = use & ((pairs[:, 0] == k) | (pairs[:, 1] == k))
        if np.any(sel):
            per_ang[k] = float(np.median(d_ang[sel]))
            per_pitch[k] = float(np.median(d_pitch[sel]))
    return MotionStats(
        n_pairs=int(np.count_nonzero(use)),
        axis_spread_deg=spread,
        max_rotation_deg=float(angA.max()),
        angle_mismatch_deg=float(np.median(d_ang[use])) if np.any(use) else float("nan"),
        pitch_mismatch_mm=float(np.median(d_pitch[use])) if np.any(use) else float("nan"),
        per_pose_angle_mismatch_deg=per_ang,
        per_pose_pitch_mismatch_mm=per_pitch,
    )


def check_inputs(
    samples: Sequence[HandEyeSample],
    thresholds: Thresholds | None = None,
    intrinsics: Intrinsics | None = None,
) -> tuple[list[str], MotionStats | None]:
    """Pre-solve checks; returns (problems, motion statistics or None when not computable).

    With ``intrinsics``, every sample with image points must also be reprojected
    by its own ``T_camera_target`` (catches a cam2target pose passed as target2cam).
    """
    th = thresholds or Thresholds()
    problems: list[str] = []
    labels = pose_labels(samples)
    if len(samples) < th.min_poses:
        problems.append(f"only {len(samples)} poses; need at least {th.min_poses} (15 or more is better)")
    for k, s in enumerate(samples):
        for name, T in (("T_base_flange", s.T_base_flange), ("T_camera_target", s.T_camera_target)):
            try:
                validate_T(T, f"pose {labels[k]}: {name}", tol=1e-4)
            except ValueError as exc:
                problems.append(str(exc))
    if problems:
        return problems, None
    G = stack_poses([s.T_base_flange for s in samples])
    C = stack_poses([s.T_camera_target for s in samples])
    for name, Ts in (("T_base_flange", G), ("T_camera_target", C)):
        dist = np.linalg.norm(Ts[:, :3, 3], axis=1)
        far = np.flatnonzero(dist > th.max_translation_m)
        if len(far):
            k = int(far[np.argmax(dist[far])])
            problems.append(
                f"{name} of pose {labels[k]} is {dist[k]:.4g} long ({len(far)} poses over "
                f"{th.max_translation_m:g} m): translations must be in metres, not millimetres"
            )
    dist_c = np.linalg.norm(C[:, :3, 3], axis=1)
    if np.median(dist_c) < th.min_target_distance_m:
        problems.append(
            f"the target is a median {np.median(dist_c):.4g} from the camera "
            f"(< {th.min_target_distance_m:g} m): "
            "T_camera_target translations must be in metres"
        )
    if intrinsics is not None:
        bad = []
        for k, s in enumerate(samples):
            if s.has_points:
                err = reprojection_rms(s, C[k], intrinsics)
                if not err <= th.max_self_reprojection_px:
                    bad.append(f"{labels[k]} ({err:.3g} px)")
        if bad:
            problems.append(
                f"T_camera_target does not reproject the detected points of pose(s) {', '.join(bad[:5])}"
                f"{' ...' if len(bad) > 5 else ''}: pass target2cam (the solvePnP pose), in metres, "
                "with the intrinsics the points were detected with"
            )
    if problems or len(samples) < 2:
        return problems, None
    m = motion_stats(G, C)
    if m.max_rotation_deg < th.min_rotation_deg:
        problems.append(
            f"the flange rotates at most {m.max_rotation_deg:.1f} deg between poses; need >= "
            f"{th.min_rotation_deg:g} deg (tilt the camera 10-35 deg about different axes)"
        )
    elif m.n_pairs < 2 or m.axis_spread_deg < th.min_axis_spread_deg:
        problems.append(
            f"degenerate motion: the relative rotations are all about nearly one axis "
            f"(axis spread {m.axis_spread_deg:.1f} deg < {th.min_axis_spread_deg:g} deg); every solver is "
            "then wrong without an error. Tilt the camera about at least two different axes"
        )
    if np.isfinite(m.angle_mismatch_deg) and m.angle_mismatch_deg > th.max_angle_mismatch_deg:
        problems.append(
            f"the rotation angles of the flange and camera motions disagree (median "
            f"{m.angle_mismatch_deg:.2f} deg > {th.max_angle_mismatch_deg:g} deg): "
            "images and robot poses do not "
            "belong together (wrong order, captured while moving, or a pose is not rigid)"
        )
    elif np.isfinite(m.pitch_mismatch_mm) and m.pitch_mismatch_mm > th.max_pitch_mismatch_mm:
        problems.append(
            f"the screw translations of the flange and camera motions disagree (median "
            f"{m.pitch_mismatch_mm:.1f} mm > {th.max_pitch_mismatch_mm:g} mm): "
            "mixed units (mm and m) or images "
            "that do not belong to the robot poses; pass T_base_flange (gripper2base, from FK) and "
            "T_camera_target (target2cam, from solvePnP), both in metres"
        )
    return problems, m
