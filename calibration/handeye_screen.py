"""Screening of hand-eye poses before the solve: duplicates count once, gross outliers are named.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4, metres).
``G_i = T_base_flange`` (FK), ``C_i = T_camera_target`` (solvePnP).

* :func:`merge_duplicates`: poses whose flange poses ``G_i`` are within ``duplicate_mm``
  and ``duplicate_deg`` of an earlier pose are the same pose taken again: only the first
  is kept, so five captures of one pose count as one.
* :func:`gross_outliers`: a pose whose flange and camera motions disagree with every
  other pose (the AX = XB invariants: rotation angle and screw pitch of each pair,
  :func:`calibration.handeye_checks.motion_stats`) -- a swapped image, a pose recorded
  while moving, a wrong FK -- is singled out by its median mismatch against the other
  poses' median, and named with the reason ("pose 7: 39.0 deg rotation mismatch").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from calibration.handeye_checks import MotionStats, _angle_deg
from calibration.handeye_inputs import HandEyeSample, NoiseModel, Thresholds, pose_labels, stack_poses

__all__ = ["Dropped", "gross_outliers", "merge_duplicates"]


@dataclass(frozen=True)
class Dropped:
    """A pose left out of the solve: its index in the samples given, its label and why."""

    index: int
    label: str
    reason: str

    def __str__(self) -> str:
        return f"pose {self.label}: {self.reason}"


def merge_duplicates(
    samples: Sequence[HandEyeSample], thresholds: Thresholds
) -> tuple[list[int], list[Dropped]]:
    """Indices of the distinct poses (first of each group), and the repeats with what they repeat."""
    G = stack_poses([s.T_base_flange for s in samples])
    labels = pose_labels(samples)
    keep: list[int] = []
    repeats: list[Dropped] = []
    for k in range(len(G)):
        if keep:
            K = np.array(keep)
            dt = np.linalg.norm(G[K, :3, 3] - G[k, :3, 3], axis=1) * 1e3
            dr = _angle_deg(np.einsum("nji,jk->nik", G[K, :3, :3], G[k, :3, :3]))
            same = np.flatnonzero((dt < thresholds.duplicate_mm) & (dr < thresholds.duplicate_deg))
            if len(same):
                j = int(K[same[0]])
                repeats.append(
                    Dropped(
                        k,
                        labels[k],
                        f"repeats pose {labels[j]} ({dt[same[0]]:.2f} mm / {dr[same[0]]:.2f} deg apart): "
                        "counted once",
                    )
                )
                continue
        keep.append(k)
    return keep, repeats


def gross_outliers(
    samples: Sequence[HandEyeSample], motion: MotionStats, thresholds: Thresholds, noise: NoiseModel
) -> list[Dropped]:
    """Poses whose median AX = XB mismatch stands out (see module doc); empty when none does.

    A pose is an outlier when its median rotation-angle mismatch exceeds
    ``outlier_factor``^2 x the median over the poses and ``outlier_floor_deg`` (at least 10
    robot rotation sigmas), or its median screw-pitch mismatch does the same against
    ``outlier_floor_mm`` (at least 10 robot translation sigmas).
    """
    labels = pose_labels(samples)
    th = thresholds
    k_fac = th.outlier_factor**2
    out: list[Dropped] = []
    ang, pitch = motion.per_pose_angle_mismatch_deg, motion.per_pose_pitch_mismatch_mm
    floor_deg = max(th.outlier_floor_deg, 10.0 * math.degrees(noise.robot_rotation_rad))
    floor_mm = max(th.outlier_floor_mm_screen, 10.0 * noise.robot_translation_m * 1e3)
    if not (np.any(np.isfinite(ang)) and np.any(np.isfinite(pitch))):
        return out
    med_a, med_p = float(np.nanmedian(ang)), float(np.nanmedian(pitch))
    for k in range(len(samples)):
        a, p = ang[k], pitch[k]
        if np.isfinite(a) and a > max(floor_deg, k_fac * med_a):
            out.append(
                Dropped(k, labels[k], f"{a:.1f} deg rotation mismatch (median {med_a:.2f} deg for the poses)")
            )
        elif np.isfinite(p) and p > max(floor_mm, k_fac * med_p):
            out.append(
                Dropped(
                    k,
                    labels[k],
                    f"{p:.1f} mm screw-translation mismatch (median {med_p:.2f} mm for the poses)",
                )
            )
    return out
