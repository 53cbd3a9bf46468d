"""What the hand-eye solver takes: calibration samples, thresholds, and the errors it raises.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4 homogeneous, float64,
translations in metres). A sample pairs the flange pose ``T_base_flange`` (forward
kinematics, OpenCV's *gripper2base*) with the target pose ``T_camera_target``
(``solvePnP``, OpenCV's *target2cam*).

It also holds the small array helpers the hand-eye modules share. This module
imports numpy only, so the CLI can build its options (the :class:`Thresholds`
defaults) without loading OpenCV or SciPy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "HandEyeConsistencyError",
    "HandEyeError",
    "HandEyeInputError",
    "HandEyeSample",
    "Thresholds",
    "pose_labels",
    "rms",
    "stack_poses",
]


@dataclass(frozen=True)
class HandEyeSample:
    """One calibration pose.

    Attributes:
        T_base_flange: flange pose in the base frame from FK (4x4, m).
        T_camera_target: target pose in the camera frame from solvePnP (4x4, m).
        image_points: Nx2 detected target points (px, as seen) -- for the refinement.
        object_points: Nx3 the same points in the target frame (m).
        label: name used in reports (e.g. the sample's file stem).
    """

    T_base_flange: np.ndarray
    T_camera_target: np.ndarray
    image_points: np.ndarray | None = None
    object_points: np.ndarray | None = None
    label: str = ""

    @property
    def has_points(self) -> bool:
        return (
            self.image_points is not None
            and self.object_points is not None
            and len(self.image_points) == len(self.object_points) > 0
        )


@dataclass(frozen=True)
class Thresholds:
    """Limits of the pre-solve checks and of the quality verdict (SI plus mm/deg/px for residuals)."""

    min_poses: int = 8
    max_translation_m: float = 2.0  # any input translation longer than this: not metres
    min_target_distance_m: float = 0.05  # a nearer target: not metres either
    min_axis_spread_deg: float = 10.0  # spread of the relative flange rotation axes
    min_rotation_deg: float = 5.0  # largest relative flange rotation
    max_angle_mismatch_deg: float = 2.0  # median |angle(A) - angle(B)| over pose pairs
    max_pitch_mismatch_mm: float = 20.0  # median |pitch(A) - pitch(B)| over pose pairs
    max_self_reprojection_px: float = 20.0  # a T_camera_target must reproject its own image points
    max_consistency_mm: float = 5.0  # RMS spread of G_i X C_i (translation) for a good result
    max_consistency_deg: float = 1.0  # ... and its rotation spread (planar PnP rotation noise dominates)
    gross_consistency_mm: float = 50.0  # beyond: the inputs are wrong, not noisy (raise)
    gross_consistency_deg: float = 5.0
    max_hand_eye_translation_m: float = 0.5  # a camera further from the flange is implausible (raise)
    max_reprojection_px: float = 2.0  # final RMS reprojection error
    gross_reprojection_px: float = 20.0  # beyond (before or after refining): the poses do not fit the images
    max_std_mm: float = 2.0  # 1-sigma of X's translation from the refinement
    max_std_deg: float = 0.3  # ... and of its rotation
    outlier_factor: float = 3.0  # pose outlier: residual > factor * median ...
    outlier_floor_px: float = 1.0  # ... and > this (px)
    outlier_floor_mm: float = 2.0  # (consistency-based outliers when there are no image points)
    max_outlier_fraction: float = 0.2  # drop at most this fraction of the poses


class HandEyeError(ValueError):
    """The calibration cannot be trusted; ``problems`` lists why (one sentence each)."""

    def __init__(self, message: str, problems: Sequence[str] = ()) -> None:
        self.problems = tuple(problems)
        text = message if not self.problems else message + "\n" + "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(text)


class HandEyeInputError(HandEyeError):
    """The inputs fail a pre-solve check (count, units, degenerate motion, inverted poses)."""


class HandEyeConsistencyError(HandEyeError):
    """No method gives a consistent ``T_base_target``: the inputs are wrong (see ``problems``)."""


def stack_poses(Ts: Sequence[np.ndarray]) -> np.ndarray:
    """The poses ``Ts`` (each 4x4, any frames, m) as one float64 ``(n, 4, 4)`` array."""
    return np.asarray([np.asarray(T, dtype=np.float64) for T in Ts]).reshape(-1, 4, 4)


def pose_labels(samples: Sequence[HandEyeSample]) -> list[str]:
    """Report names of ``samples``: each sample's label, or its index when it has none."""
    return [s.label or str(k) for k, s in enumerate(samples)]


def rms(values: np.ndarray) -> float:
    """Root mean square of ``values`` (in the values' unit)."""
    return float(np.sqrt(np.mean(np.square(values))))
