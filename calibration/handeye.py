"""Eye-in-hand AX = XB calibration: checks, OpenCV solvers, consistency metric, refinement.

Frames and conventions (see ``/work/shared/FACTS.md``, verified on OpenCV 5.1):

* ``T_base_flange`` (``G_i``): flange pose in the robot base frame from forward
  kinematics -- OpenCV's *gripper2base*;
* ``T_camera_target`` (``C_i``): target pose in the camera optical frame, straight
  from ``solvePnP`` -- OpenCV's *target2cam*;
* both float64, metres. The unknown ``X = T_flange_camera`` is OpenCV's
  *cam2gripper* result. The board is fixed, so ``T_base_target = G_i X C_i``
  is the same for every pose.

Wrong inputs (inverted poses, millimetres, mismatched images) and degenerate
motion (all rotations about one axis) make every OpenCV method return a wrong
answer **without an error**. So :func:`solve_hand_eye`

1. checks the inputs: enough poses, rigid transforms, translations in metres,
   rotation-axis spread of the relative flange motions, and the two invariants
   of AX = XB (rotation angle and screw pitch of A and B must agree) per pose
   pair, which flags inverted inputs and bad samples before solving;
2. solves with TSAI, PARK, HORAUD and DANIILIDIS (ANDREFF is skipped: it is
   unreliable, FACTS), rejecting NaN and det = -1 results;
3. scores each solution with the consistency metric -- the spread of
   ``G_i X C_i`` across poses (~0.3 mm when right, 125-670 mm when not) --
   and keeps the best; a gross spread raises :class:`HandEyeConsistencyError`
   with a diagnosis (which inversion/unit change would make the data consistent);
4. refines ``X`` and the fixed ``T_base_target`` by minimising the reprojection
   error of all detected target points over all poses
   (``scipy.optimize.least_squares``, Huber loss), reports per-pose residuals,
   flags outlier poses and re-solves once without them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from drivers.transforms import invert, make_T, orthonormalize, pose_error, validate_T
from drivers.types import Intrinsics

__all__ = [
    "DEFAULT_METHODS",
    "METHODS",
    "Consistency",
    "HandEyeConsistencyError",
    "HandEyeError",
    "HandEyeInputError",
    "HandEyeResult",
    "HandEyeSample",
    "MethodResult",
    "MotionStats",
    "PoseResidual",
    "Refinement",
    "Thresholds",
    "check_inputs",
    "consistency",
    "motion_stats",
    "refine_reprojection",
    "solve_hand_eye",
    "solve_linear",
]

#: OpenCV hand-eye methods by name. ANDREFF is left out on purpose (FACTS: errors, NaN bugs).
METHODS: dict[str, int] = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
DEFAULT_METHODS: tuple[str, ...] = tuple(METHODS)
#: Lever arm (m) that converts a rotation spread into millimetres when ranking methods.
SCORE_LEVER_M = 0.5
#: Relative motions smaller than this (deg) have no usable rotation axis.
MIN_PAIR_ROTATION_DEG = 3.0


# =============================================================================
# Data types
# =============================================================================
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
        return float(np.sqrt(np.mean(self.translation_mm**2)))

    @property
    def max_mm(self) -> float:
        return float(np.max(self.translation_mm))

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.rotation_deg**2)))

    @property
    def max_deg(self) -> float:
        return float(np.max(self.rotation_deg))

    @property
    def score_mm(self) -> float:
        """Ranking score: RMS translation spread plus the rotation spread at ``SCORE_LEVER_M``."""
        return self.rms_mm + math.radians(self.rms_deg) * SCORE_LEVER_M * 1e3


@dataclass(frozen=True)
class MethodResult:
    """One OpenCV method's answer (``T_flange_camera`` None when it failed; ``error`` says why)."""

    name: str
    T_flange_camera: np.ndarray | None
    consistency: Consistency | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.T_flange_camera is not None and self.consistency is not None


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


@dataclass(frozen=True)
class Refinement:
    """Result of the reprojection refinement."""

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    per_pose_rms_px: np.ndarray
    rms_px: float
    std_translation_mm: float  # 1-sigma of X's translation (norm of the per-axis std)
    std_rotation_deg: float  # 1-sigma of X's rotation
    success: bool
    message: str
    n_evaluations: int


@dataclass(frozen=True)
class PoseResidual:
    """Residuals of one pose under the final calibration.

    ``translation_mm``/``rotation_deg``: deviation of ``G_i X C_i`` from the
    final ``T_base_target``; ``reprojection_rms_px``: NaN without image points.
    ``excluded``: left out of the final solve as an outlier.
    """

    index: int
    label: str
    reprojection_rms_px: float
    translation_mm: float
    rotation_deg: float
    outlier: bool
    excluded: bool


@dataclass(frozen=True)
class HandEyeResult:
    """The calibration and everything needed to judge it.

    ``problems`` lists quality thresholds the result misses (empty = good);
    ``warnings`` are notes that do not fail it.
    """

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    method: str
    linear_method: str
    methods: tuple[MethodResult, ...]
    consistency: Consistency
    motion: MotionStats
    per_pose: tuple[PoseResidual, ...]
    n_poses: int  # poses used in the final solve
    reprojection_rms_px: float  # NaN when not refined
    refined: bool
    std_translation_mm: float = float("nan")
    std_rotation_deg: float = float("nan")
    warnings: tuple[str, ...] = ()
    problems: tuple[str, ...] = ()
    thresholds: Thresholds = field(default_factory=Thresholds)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def excluded(self) -> tuple[str, ...]:
        return tuple(p.label for p in self.per_pose if p.excluded)

    @property
    def reprojection_max_px(self) -> float:
        vals = [p.reprojection_rms_px for p in self.per_pose if not p.excluded]
        vals = [v for v in vals if np.isfinite(v)]
        return float(max(vals)) if vals else float("nan")

    def residuals(self) -> dict[str, float]:
        """Summary residuals (mm, deg, px) as plain floats (for the YAML file)."""
        return {
            "consistency_rms_mm": round(self.consistency.rms_mm, 4),
            "consistency_max_mm": round(self.consistency.max_mm, 4),
            "consistency_rms_deg": round(self.consistency.rms_deg, 5),
            "consistency_max_deg": round(self.consistency.max_deg, 5),
            "reprojection_rms_px": round(self.reprojection_rms_px, 4),
            "reprojection_max_px": round(self.reprojection_max_px, 4),
            "std_translation_mm": round(self.std_translation_mm, 4),
            "std_rotation_deg": round(self.std_rotation_deg, 5),
            "axis_spread_deg": round(self.motion.axis_spread_deg, 2),
            "max_rotation_deg": round(self.motion.max_rotation_deg, 2),
        }

    def summary(self) -> str:
        """Multi-line human report."""
        c, th = self.consistency, self.thresholds
        t = self.T_flange_camera[:3, 3] * 1e3
        rv = np.degrees(Rotation.from_matrix(self.T_flange_camera[:3, :3]).as_rotvec())
        lines = [
            f"T_flange_camera: t = [{t[0]:+.2f}, {t[1]:+.2f}, {t[2]:+.2f}] mm, "
            f"theta*u = [{rv[0]:+.3f}, {rv[1]:+.3f}, {rv[2]:+.3f}] deg",
            f"method: {self.method} ({self.n_poses} poses"
            + (f", excluded {', '.join(self.excluded)}" if self.excluded else "")
            + ")",
            f"consistency (spread of T_base_target): RMS {c.rms_mm:.3f} mm / {c.rms_deg:.4f} deg, "
            f"max {c.max_mm:.3f} mm / {c.max_deg:.4f} deg "
            f"(limit {th.max_consistency_mm:g} mm / {th.max_consistency_deg:g} deg)",
        ]
        if self.refined:
            lines.append(
                f"reprojection: RMS {self.reprojection_rms_px:.3f} px, "
                f"worst pose {self.reprojection_max_px:.3f} px "
                f"(limit {self.thresholds.max_reprojection_px:g} px); 1-sigma of X: "
                f"{self.std_translation_mm:.3f} mm / {self.std_rotation_deg:.4f} deg"
            )
        m = self.motion
        lines.append(
            f"motion: rotation axis spread {m.axis_spread_deg:.1f} deg, "
            f"largest rotation {m.max_rotation_deg:.1f} deg"
        )
        lines.append("methods: " + ", ".join(_method_line(r) for r in self.methods))
        lines += [f"warning: {w}" for w in self.warnings]
        lines += [f"PROBLEM: {p}" for p in self.problems]
        lines.append("verdict: OK" if self.ok else "verdict: NOT OK")
        return "\n".join(lines)


def _method_line(r: MethodResult) -> str:
    if not r.ok:
        return f"{r.name} failed ({r.error})"
    assert r.consistency is not None
    return f"{r.name} {r.consistency.rms_mm:.3f} mm/{r.consistency.rms_deg:.3f} deg"


# =============================================================================
# Helpers
# =============================================================================
def _stack(Ts: Sequence[np.ndarray]) -> np.ndarray:
    return np.asarray([np.asarray(T, dtype=np.float64) for T in Ts]).reshape(-1, 4, 4)


def _angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (deg) of a stack of rotation matrices."""
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(tr))


def consistency(
    T_base_flange: Sequence[np.ndarray], T_camera_target: Sequence[np.ndarray], T_flange_camera: np.ndarray
) -> Consistency:
    """Spread of ``G_i X C_i`` across poses (mean pose, per-pose deviations in mm and deg)."""
    G, C = _stack(T_base_flange), _stack(T_camera_target)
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
    G, C = _stack(T_base_flange), _stack(T_camera_target)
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


def _labels(samples: Sequence[HandEyeSample]) -> list[str]:
    return [s.label or str(k) for k, s in enumerate(samples)]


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
    labels = _labels(samples)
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
    G = _stack([s.T_base_flange for s in samples])
    C = _stack([s.T_camera_target for s in samples])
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
                err = _reprojection_rms(s, C[k], intrinsics)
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


# =============================================================================
# Linear solvers (OpenCV)
# =============================================================================
def _calibrate(G: np.ndarray, C: np.ndarray, method: str) -> np.ndarray:
    """One OpenCV solve; raises ValueError on failure (exception, NaN, det -1)."""
    try:
        R, t = cv2.calibrateHandEye(
            [T[:3, :3].copy() for T in G],
            [T[:3, 3].reshape(3, 1).copy() for T in G],
            [T[:3, :3].copy() for T in C],
            [T[:3, 3].reshape(3, 1).copy() for T in C],
            method=METHODS[method],
        )
    except cv2.error as exc:
        raise ValueError(f"OpenCV error: {str(exc).strip().splitlines()[-1]}") from None
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError("returned NaN")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > 1e-3:
        raise ValueError(f"returned a rotation with det {det:+.3f}")
    dev = float(np.abs(R.T @ R - np.eye(3)).max())
    if dev > 1e-3:
        raise ValueError(f"returned a non-orthonormal rotation (max |R^T R - I| = {dev:.1e})")
    return make_T(orthonormalize(R), t)


def solve_linear(
    T_base_flange: Sequence[np.ndarray],
    T_camera_target: Sequence[np.ndarray],
    methods: Sequence[str] = DEFAULT_METHODS,
) -> list[MethodResult]:
    """Every method's ``T_flange_camera`` and its consistency; no input checks (see :func:`check_inputs`)."""
    G, C = _stack(T_base_flange), _stack(T_camera_target)
    out: list[MethodResult] = []
    for name in methods:
        if name not in METHODS:
            raise ValueError(f"unknown hand-eye method {name!r}; expected one of {', '.join(METHODS)}")
        try:
            X = _calibrate(G, C, name)
        except ValueError as exc:
            out.append(MethodResult(name, None, None, str(exc)))
            continue
        out.append(MethodResult(name, X, consistency(G, C, X)))
    return out


def _best(results: Sequence[MethodResult]) -> MethodResult | None:
    ok = [r for r in results if r.ok]
    return min(ok, key=lambda r: r.consistency.score_mm) if ok else None  # type: ignore[union-attr]


#: Input mistakes tried by the diagnosis: (description, transform of (G, C)).
def _variants(G: np.ndarray, C: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    Gi = np.array([invert(T) for T in G])
    Ci = np.array([invert(T) for T in C])

    def scaled(Ts: np.ndarray, s: float) -> np.ndarray:
        out = Ts.copy()
        out[:, :3, 3] *= s
        return out

    return [
        ("T_camera_target is inverted (pass the solvePnP pose target2cam, not cam2target)", G, Ci),
        (
            "T_base_flange is inverted (pass the FK pose gripper2base, not base2gripper; or the camera is "
            "not on the flange: eye-to-hand)",
            Gi,
            C,
        ),
        ("both T_base_flange and T_camera_target are inverted", Gi, Ci),
        ("T_camera_target translations are in millimetres", G, scaled(C, 1e-3)),
        ("T_base_flange translations are in millimetres", scaled(G, 1e-3), C),
        ("T_camera_target translations are 1000x too small (metres divided by 1000?)", G, scaled(C, 1e3)),
    ]


def diagnose(G: np.ndarray, C: np.ndarray, thresholds: Thresholds | None = None) -> list[str]:
    """Which common input mistake would make the data consistent (empty when none does)."""
    th = thresholds or Thresholds()
    hints = []
    for text, Gv, Cv in _variants(G, C):
        best = _best(solve_linear(Gv, Cv, ("TSAI", "PARK")))
        if best is None or best.T_flange_camera is None:
            continue
        plausible = float(np.linalg.norm(best.T_flange_camera[:3, 3])) <= th.max_hand_eye_translation_m
        if plausible and best.consistency.rms_mm <= 2 * th.max_consistency_mm:  # type: ignore[union-attr]
            hints.append(
                f"the data become consistent ({best.consistency.rms_mm:.2f} mm) if {text}"  # type: ignore[union-attr]
            )
    return hints


# =============================================================================
# Reprojection refinement
# =============================================================================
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
    per_pose = np.array([np.sqrt(np.mean(err[pose_of == k] ** 2)) for k in range(len(samples))])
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
        rms_px=float(np.sqrt(np.mean(err**2))),
        std_translation_mm=std_t,
        std_rotation_deg=std_r,
        success=bool(res.success),
        message=str(res.message),
        n_evaluations=int(res.nfev),
    )


# =============================================================================
# The full solve
# =============================================================================
def solve_hand_eye(
    samples: Sequence[HandEyeSample],
    *,
    intrinsics: Intrinsics | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    thresholds: Thresholds | None = None,
    refine: bool = True,
    drop_outliers: bool = True,
) -> HandEyeResult:
    """Check, solve (several methods), pick by consistency, refine, judge (see module doc).

    The refinement runs when ``refine`` is true, ``intrinsics`` are given and
    every sample has image points. Outlier poses (residual above
    ``outlier_factor`` x median and the floor) are reported; with
    ``drop_outliers`` up to ``max_outlier_fraction`` of them are left out and
    the solve is repeated once.

    Raises:
        HandEyeInputError: a pre-solve check failed (too few poses, not metres,
            degenerate rotations, inverted inputs).
        HandEyeConsistencyError: no method gives a consistent target pose
            (``problems`` holds a diagnosis when one is found).
        HandEyeError: every method failed.
    """
    th = thresholds or Thresholds()
    samples = list(samples)
    labels = _labels(samples)
    samples = [replace(s, label=lab) for s, lab in zip(samples, labels, strict=True)]
    problems, motion = check_inputs(samples, th, intrinsics)
    if problems:
        raise HandEyeInputError("hand-eye inputs rejected before solving:", problems)
    assert motion is not None
    G = _stack([s.T_base_flange for s in samples])
    C = _stack([s.T_camera_target for s in samples])
    linear = solve_linear(G, C, methods)
    best = _best(linear)
    if best is None:
        raise HandEyeError("every hand-eye method failed:", [f"{r.name}: {r.error}" for r in linear])
    bc = best.consistency
    assert bc is not None and best.T_flange_camera is not None
    if bc.rms_mm > th.gross_consistency_mm or bc.rms_deg > th.gross_consistency_deg:
        hints = diagnose(G, C, th) or ["no simple inversion or unit change explains it; check the data"]
        raise HandEyeConsistencyError(
            f"inconsistent inputs: the best method ({best.name}) leaves T_base_target spread by "
            f"{bc.rms_mm:.1f} mm / {bc.rms_deg:.2f} deg RMS across poses (a right calibration gives ~1 mm); "
            "the result would be wrong",
            hints,
        )
    reach = float(np.linalg.norm(best.T_flange_camera[:3, 3]))
    if reach > th.max_hand_eye_translation_m:
        raise HandEyeConsistencyError(
            f"implausible result: {best.name} puts the camera {reach:.3f} m from the flange "
            f"(> {th.max_hand_eye_translation_m:g} m)",
            [
                "if both T_base_flange and T_camera_target are inverted the data stay consistent but "
                "the solver returns T_base_target instead of T_flange_camera: pass gripper2base (FK) "
                "and target2cam (solvePnP)"
            ],
        )

    warnings: list[str] = []
    X, T_bt = best.T_flange_camera, bc.T_base_target
    do_refine = refine and intrinsics is not None and all(s.has_points for s in samples)
    if refine and not do_refine:
        warnings.append("not refined on reprojection error (no intrinsics or no image points)")
    ref: Refinement | None = None
    if do_refine:
        assert intrinsics is not None
        start = float(np.sqrt(np.mean(_reprojection_per_pose(samples, X, T_bt, intrinsics) ** 2)))
        if not start <= th.gross_reprojection_px:
            raise HandEyeConsistencyError(
                f"the {best.name} solution does not reproject the detected points (RMS {start:.3g} px "
                f"> {th.gross_reprojection_px:g} px) although the poses look consistent",
                [
                    "T_base_flange and T_camera_target may both be inverted (the solver then returns "
                    "T_base_target): pass gripper2base (FK) and target2cam (solvePnP)",
                    "or the intrinsics are not the ones the points were detected with",
                ],
            )
        ref = refine_reprojection(samples, X, T_bt, intrinsics)
        moved_m, moved_rad = pose_error(X, ref.T_flange_camera)
        if not ref.success:
            warnings.append(f"refinement did not converge ({ref.message}); kept its last iterate")
        if moved_m > 0.02 or moved_rad > math.radians(2.0):
            warnings.append(
                f"refinement moved X by {moved_m * 1e3:.1f} mm / {math.degrees(moved_rad):.2f} deg "
                f"from {best.name}: check the intrinsics"
            )
        X, T_bt = ref.T_flange_camera, ref.T_base_target

    # Per-pose residuals under the current solution, and outliers.
    dev_t, dev_r = _deviation(G, C, X, T_bt)
    reproj = ref.per_pose_rms_px if ref is not None else np.full(len(samples), np.nan)
    if ref is not None:
        thr = max(th.outlier_factor * float(np.median(reproj)), th.outlier_floor_px)
        outlier = reproj > thr
    else:
        thr = max(th.outlier_factor * float(np.median(dev_t)), th.outlier_floor_mm)
        outlier = dev_t > thr
    n_out = int(np.count_nonzero(outlier))
    max_drop = math.floor(th.max_outlier_fraction * len(samples))
    if drop_outliers and 0 < n_out <= max_drop and len(samples) - n_out >= th.min_poses:
        inliers = [s for s, o in zip(samples, outlier, strict=True) if not o]
        sub = solve_hand_eye(
            inliers, intrinsics=intrinsics, methods=methods, thresholds=th, refine=refine, drop_outliers=False
        )
        return _with_all_poses(sub, samples, outlier, intrinsics, G, C)
    if n_out:
        why = "more than allowed to drop" if drop_outliers else "dropping disabled"
        warnings.append(
            f"{n_out} outlier pose(s) kept ({why}): " + ", ".join(labels[k] for k in np.flatnonzero(outlier))
        )

    per_pose = tuple(
        PoseResidual(
            k, labels[k], float(reproj[k]), float(dev_t[k]), float(dev_r[k]), bool(outlier[k]), False
        )
        for k in range(len(samples))
    )
    final_c = consistency(G, C, X)
    result = HandEyeResult(
        T_flange_camera=X,
        T_base_target=T_bt,
        method=f"{best.name} + reprojection refinement" if ref is not None else best.name,
        linear_method=best.name,
        methods=tuple(linear),
        consistency=final_c,
        motion=motion,
        per_pose=per_pose,
        n_poses=len(samples),
        reprojection_rms_px=ref.rms_px if ref is not None else float("nan"),
        refined=ref is not None,
        std_translation_mm=ref.std_translation_mm if ref is not None else float("nan"),
        std_rotation_deg=ref.std_rotation_deg if ref is not None else float("nan"),
        warnings=tuple(warnings),
        thresholds=th,
    )
    return replace(result, problems=tuple(_quality_problems(result)))


def _deviation(
    G: np.ndarray, C: np.ndarray, X: np.ndarray, T_bt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose (mm, deg) deviation of ``G_i X C_i`` from ``T_bt``."""
    P = G @ X @ C
    dt = np.linalg.norm(P[:, :3, 3] - T_bt[:3, 3], axis=1) * 1e3
    dR = np.einsum("ji,njk->nik", T_bt[:3, :3], P[:, :3, :3])
    return dt, _angle_deg(dR)


def _reprojection_rms(s: HandEyeSample, T_camera_target: np.ndarray, intrinsics: Intrinsics) -> float:
    """RMS distance (px) between ``s``'s image points and its object points seen at ``T_camera_target``."""
    obj = np.asarray(s.object_points, dtype=np.float64).reshape(-1, 3)
    M = np.asarray(T_camera_target, dtype=np.float64)
    if np.any((obj @ M[:3, :3].T + M[:3, 3])[:, 2] <= 0):
        return float("inf")  # behind the camera
    rvec = cv2.Rodrigues(M[:3, :3].copy())[0]
    proj = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, M[:3, 3].copy(), intrinsics.K, intrinsics.dist)[0]
    d = proj.reshape(-1, 2) - np.asarray(s.image_points, dtype=np.float64).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def _reprojection_per_pose(
    samples: Sequence[HandEyeSample], X: np.ndarray, T_bt: np.ndarray, intrinsics: Intrinsics
) -> np.ndarray:
    X_inv = invert(X)
    return np.array(
        [_reprojection_rms(s, X_inv @ invert(s.T_base_flange) @ T_bt, intrinsics) for s in samples]
    )


def _with_all_poses(
    sub: HandEyeResult,
    samples: Sequence[HandEyeSample],
    outlier: np.ndarray,
    intrinsics: Intrinsics | None,
    G: np.ndarray,
    C: np.ndarray,
) -> HandEyeResult:
    """``sub`` (solved on the inliers) with residuals of every pose, the outliers marked excluded."""
    X, T_bt = sub.T_flange_camera, sub.T_base_target
    dev_t, dev_r = _deviation(G, C, X, T_bt)
    if sub.refined and intrinsics is not None:
        reproj = _reprojection_per_pose(samples, X, T_bt, intrinsics)
    else:
        reproj = np.full(len(samples), np.nan)
    per_pose = tuple(
        PoseResidual(
            k,
            samples[k].label,
            float(reproj[k]),
            float(dev_t[k]),
            float(dev_r[k]),
            bool(outlier[k]),
            bool(outlier[k]),
        )
        for k in range(len(samples))
    )
    dropped = [samples[k].label for k in np.flatnonzero(outlier)]
    warnings = (*sub.warnings, f"excluded {len(dropped)} outlier pose(s): {', '.join(dropped)}")
    return replace(sub, per_pose=per_pose, warnings=warnings)


def _quality_problems(r: HandEyeResult) -> list[str]:
    th, c = r.thresholds, r.consistency
    out = []
    if c.rms_mm > th.max_consistency_mm:
        out.append(
            f"T_base_target spreads by {c.rms_mm:.2f} mm RMS across poses (> {th.max_consistency_mm:g} mm)"
        )
    if c.rms_deg > th.max_consistency_deg:
        out.append(
            f"T_base_target rotation spreads by {c.rms_deg:.3f} deg RMS across poses "
            f"(> {th.max_consistency_deg:g} deg)"
        )
    if r.refined and not r.reprojection_rms_px <= th.max_reprojection_px:
        out.append(f"reprojection RMS {r.reprojection_rms_px:.2f} px (> {th.max_reprojection_px:g} px)")
    if r.refined and not r.std_translation_mm <= th.max_std_mm:
        out.append(
            f"X is uncertain by {r.std_translation_mm:.2f} mm (1 sigma, > {th.max_std_mm:g} mm): add poses"
        )
    if r.refined and not r.std_rotation_deg <= th.max_std_deg:
        out.append(
            f"X is uncertain by {r.std_rotation_deg:.3f} deg (1 sigma, > {th.max_std_deg:g} deg): add poses"
        )
    if r.n_poses < th.min_poses:
        out.append(f"only {r.n_poses} poses after excluding outliers (< {th.min_poses})")
    return out
