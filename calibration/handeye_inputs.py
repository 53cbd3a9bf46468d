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
    "NoiseModel",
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


#: Default robot pose noise of a Franka Panda (per axis, 1 sigma): the error of its forward
#: kinematics as a flange pose, about 0.5 mm and 0.1 deg (absolute accuracy, not repeatability).
PANDA_ROBOT_SIGMA_MM = 0.5
PANDA_ROBOT_SIGMA_DEG = 0.1
#: Default relative 1 sigma of the camera's focal lengths (fx, fy): how well factory or board
#: intrinsics know them, about 0.3 %. Its effect on X is added to the reported uncertainty.
FOCAL_SIGMA = 0.003


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise the joint estimate weights its residuals by (1 sigma, per axis).

    ``robot_translation_m`` / ``robot_rotation_rad``: error of each FK flange pose
    ``T_base_flange`` (m, rad; default: the Panda's, :data:`PANDA_ROBOT_SIGMA_MM` /
    :data:`PANDA_ROBOT_SIGMA_DEG`); ``pixel_sigma``: detected image points (px; None = from
    each image's own PnP fit); ``focal_sigma``: relative 1 sigma of the intrinsics' focal
    lengths (:data:`FOCAL_SIGMA`; 0 = exact). A focal error is a bias the leave-one-out
    spread cannot see, so its effect on ``X`` (a re-solve with fx, fy scaled by
    ``1 + focal_sigma``) is added to the reported 1 sigma.
    """

    robot_translation_m: float = PANDA_ROBOT_SIGMA_MM * 1e-3
    robot_rotation_rad: float = PANDA_ROBOT_SIGMA_DEG * 3.141592653589793 / 180.0
    pixel_sigma: float | None = None
    focal_sigma: float = FOCAL_SIGMA

    def __post_init__(self) -> None:
        if not (self.robot_translation_m > 0 and self.robot_rotation_rad > 0):
            raise ValueError(
                "the robot pose noise must be > 0 (use a small value, e.g. 0.01 mm / 0.002 deg, "
                "for an arm whose FK is nearly exact)"
            )
        if self.pixel_sigma is not None and not self.pixel_sigma > 0:
            raise ValueError(f"pixel_sigma must be > 0 px, got {self.pixel_sigma}")
        if not 0.0 <= self.focal_sigma < 0.1:
            raise ValueError(f"focal_sigma must be in [0, 0.1) (fraction of fx, fy), got {self.focal_sigma}")

    @classmethod
    def from_mm_deg(
        cls, mm: float, deg: float, pixel_sigma: float | None = None, focal_sigma: float = FOCAL_SIGMA
    ) -> NoiseModel:
        """The model from a robot sigma in mm and deg (and a relative focal-length sigma)."""
        return cls(mm * 1e-3, deg * 3.141592653589793 / 180.0, pixel_sigma, focal_sigma)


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
    #: RMS spread of G_i X C_i for a good result (mm, deg); None = from the noise model and the
    #: number of poses (:func:`calibration.handeye_uncertainty.consistency_limits`)
    max_consistency_mm: float | None = None
    max_consistency_deg: float | None = None
    consistency_slack: float = 2.0  # the noise-model limit is this times its 99.9 % chi-square bound
    max_robot_sigma_factor: float = 3.0  # robot sigma estimated from the data / configured: more is a problem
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
    outlier_chi: float = 6.0  # ... a pose whose robot correction is > this many sigma (6-D norm) too
    outlier_floor_deg: float = 1.0  # pre-solve: a pose's median AX = XB rotation mismatch above this ...
    outlier_floor_mm_screen: float = 5.0  # ... or its screw-pitch mismatch above this (and the factor^2)
    duplicate_mm: float = 1.0  # flange poses closer than this and ...
    duplicate_deg: float = 0.5  # ... this are the same pose (counted once)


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
