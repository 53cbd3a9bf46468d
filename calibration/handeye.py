"""Eye-in-hand AX = XB calibration: the solve (OpenCV methods, choice, refinement, verdict) and its result.

Frames and conventions (verified on OpenCV 5.1); ``T_a_b`` is the pose of frame ``b``
in frame ``a``, 4x4, metres:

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

1. checks the inputs (:mod:`calibration.handeye_checks`): enough poses, rigid
   transforms, translations in metres, rotation-axis spread of the relative flange
   motions, and the two invariants of AX = XB (rotation angle and screw pitch of A
   and B must agree) per pose pair, which flags inverted inputs and bad samples
   before solving;
2. solves with TSAI, PARK, HORAUD and DANIILIDIS (ANDREFF is skipped: it is
   unreliable), rejecting NaN and det = -1 results;
3. scores each solution with the consistency metric -- the spread of
   ``G_i X C_i`` across poses (~0.3 mm when right, 125-670 mm when not) --
   and keeps the best; a gross spread raises :class:`HandEyeConsistencyError`
   with a diagnosis (which inversion/unit change would make the data consistent);
4. refines ``X`` and the fixed ``T_base_target`` by minimising the reprojection
   error of all detected target points over all poses
   (:mod:`calibration.handeye_reprojection`: ``scipy.optimize.least_squares``, Huber
   loss), reports per-pose residuals, flags outlier poses and re-solves once without them.

The samples, thresholds and errors live in :mod:`calibration.handeye_inputs`; every
name in ``__all__`` can be imported from here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from calibration.handeye_checks import (
    Consistency,
    MotionStats,
    check_inputs,
    consistency,
    deviation,
    motion_stats,
)
from calibration.handeye_inputs import (
    HandEyeConsistencyError,
    HandEyeError,
    HandEyeInputError,
    HandEyeSample,
    NoiseModel,
    Thresholds,
    pose_labels,
    rms,
    stack_poses,
)
from calibration.handeye_joint import (
    JointEstimate,
    JointProblem,
    fit_joint,
    jackknife_joint,
    loo_poses,
    solve_joint,
)
from calibration.handeye_reprojection import Refinement, refine_reprojection, reprojection_per_pose
from calibration.handeye_screen import Dropped, gross_outliers, merge_duplicates
from calibration.handeye_uncertainty import (
    consistency_limits,
    jackknife,
    linear_loo,
    prediction_error,
    tangent,
)
from drivers.transforms import invert, make_T, orthonormalize, pose_error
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
    "NoiseModel",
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

#: OpenCV hand-eye methods by name. ANDREFF is left out on purpose (it raises errors and returns NaN).
METHODS: dict[str, int] = {
    "TSAI": cv2.CALIB_HAND_EYE_TSAI,
    "PARK": cv2.CALIB_HAND_EYE_PARK,
    "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
    "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
DEFAULT_METHODS: tuple[str, ...] = tuple(METHODS)
#: Half the spread (mm) a corrected input mistake must reach for :func:`diagnose` to suggest it.
DIAGNOSE_CONSISTENCY_MM = 5.0


# =============================================================================
# Result types
# =============================================================================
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
class PoseResidual:
    """Residuals of one pose under the final calibration.

    ``translation_mm``/``rotation_deg``: deviation of ``G_i X C_i`` from the
    final ``T_base_target``; ``reprojection_rms_px``: NaN without image points.
    ``excluded``: left out of the final solve (an outlier, or a repeat of another pose);
    ``note``: why.
    """

    index: int
    label: str
    reprojection_rms_px: float
    translation_mm: float
    rotation_deg: float
    outlier: bool
    excluded: bool
    note: str = ""


@dataclass(frozen=True)
class HandEyeResult:
    """The calibration and everything needed to judge it.

    ``T_flange_camera``: camera optical frame in the flange frame; ``T_base_target``:
    the fixed board in the robot base frame (both 4x4, m).
    ``problems`` lists quality thresholds the result misses (empty = good);
    ``warnings`` are notes that do not fail it. ``std_*``: 1 sigma of X, the larger of the
    leave-one-out jackknife and the noise model's covariance. ``noise``: the robot noise
    the joint estimate ended with (estimated from the data), ``noise_configured``: the one
    it started from. ``loo_error_mm`` / ``loo_linear_mm``: leave-one-out prediction score of
    the returned solution and of the best linear method (mm). ``dropped``: why each
    left-out pose was left out.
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
    focal_translation_mm: float = 0.0  # the part of the 1 sigma from the focal lengths' sigma
    focal_rotation_deg: float = 0.0
    warnings: tuple[str, ...] = ()
    problems: tuple[str, ...] = ()
    thresholds: Thresholds = field(default_factory=Thresholds)
    noise: NoiseModel = field(default_factory=NoiseModel)
    noise_configured: NoiseModel = field(default_factory=NoiseModel)
    consistency_limit_mm: float = float("inf")
    consistency_limit_deg: float = float("inf")
    loo_error_mm: float = float("nan")
    loo_linear_mm: float = float("nan")
    dropped: tuple[str, ...] = ()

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
            "focal_translation_mm": round(self.focal_translation_mm, 4),
            "focal_rotation_deg": round(self.focal_rotation_deg, 5),
            "focal_sigma": self.noise_configured.focal_sigma,
            "consistency_limit_mm": round(self.consistency_limit_mm, 4),
            "consistency_limit_deg": round(self.consistency_limit_deg, 5),
            "robot_sigma_mm": round(self.noise.robot_translation_m * 1e3, 4),
            "robot_sigma_deg": round(math.degrees(self.noise.robot_rotation_rad), 5),
            "loo_error_mm": round(self.loo_error_mm, 4),
            "loo_linear_mm": round(self.loo_linear_mm, 4),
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
            f"(limit {self.consistency_limit_mm:.2f} mm / {self.consistency_limit_deg:.3f} deg "
            f"from the noise model and {self.n_poses} poses)",
            f"1-sigma of X (leave-one-out jackknife, with {self.focal_translation_mm:.2f} mm / "
            f"{self.focal_rotation_deg:.3f} deg from a {100 * self.noise_configured.focal_sigma:g} % focal "
            f"length sigma): {self.std_translation_mm:.3f} mm / "
            f"{self.std_rotation_deg:.4f} deg; leave-one-out prediction {self.loo_error_mm:.2f} mm "
            f"({self.linear_method} alone {self.loo_linear_mm:.2f} mm)",
        ]
        if self.refined:
            nz = self.noise
            lines.append(
                f"reprojection: RMS {self.reprojection_rms_px:.3f} px, "
                f"worst pose {self.reprojection_max_px:.3f} px "
                f"(limit {th.max_reprojection_px:g} px); robot pose noise from the data: "
                f"{nz.robot_translation_m * 1e3:.2f} mm / {math.degrees(nz.robot_rotation_rad):.3f} deg"
            )
        m = self.motion
        lines.append(
            f"motion: rotation axis spread {m.axis_spread_deg:.1f} deg, "
            f"largest rotation {m.max_rotation_deg:.1f} deg"
        )
        lines.append("methods: " + ", ".join(_method_line(r) for r in self.methods))
        lines += [f"warning: {w}" for w in self.warnings if w not in self.dropped]
        lines += [f"dropped: {d}" for d in self.dropped]
        lines += [f"PROBLEM: {p}" for p in self.problems]
        lines.append("verdict: OK" if self.ok else "verdict: NOT OK")
        return "\n".join(lines)


def _method_line(r: MethodResult) -> str:
    if not r.ok:
        return f"{r.name} failed ({r.error})"
    assert r.consistency is not None
    return f"{r.name} {r.consistency.rms_mm:.3f} mm/{r.consistency.rms_deg:.3f} deg"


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
    G, C = stack_poses(T_base_flange), stack_poses(T_camera_target)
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
        if plausible and best.consistency.rms_mm <= 2 * DIAGNOSE_CONSISTENCY_MM:  # type: ignore[union-attr]
            hints.append(
                f"the data become consistent ({best.consistency.rms_mm:.2f} mm) if {text}"  # type: ignore[union-attr]
            )
    return hints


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
    noise: NoiseModel | None = None,
    adapt_noise: bool = True,
) -> HandEyeResult:
    """Screen, check, solve (OpenCV methods, then the joint estimate), choose, judge (see module doc).

    ``noise``: the robot pose noise (default: the Panda's, :class:`NoiseModel`);
    ``adapt_noise``: re-estimate its sigma from the data (variance components). The joint
    estimate runs when ``refine`` is true, ``intrinsics`` are given and every sample has
    image points. Repeated poses count once; poses whose AX = XB invariants or robot
    corrections stand out are dropped and named (``drop_outliers``; at most
    ``max_outlier_fraction`` of them), otherwise reported.

    Raises:
        HandEyeInputError: a pre-solve check failed (too few distinct poses, not metres,
            degenerate rotations, inverted inputs).
        HandEyeConsistencyError: no method gives a consistent target pose
            (``problems`` holds a diagnosis when one is found).
        HandEyeError: every method failed.
    """
    th = thresholds or Thresholds()
    nm = noise or NoiseModel()
    samples = list(samples)
    labels = pose_labels(samples)
    samples = [replace(s, label=lab) for s, lab in zip(samples, labels, strict=True)]
    distinct, repeats = merge_duplicates(samples, th) if len(samples) > 1 else (list(range(len(samples))), [])
    work = [samples[k] for k in distinct]
    problems, motion = check_inputs(work, replace(th, min_poses=0), intrinsics)
    if problems:
        raise HandEyeInputError("hand-eye inputs rejected before solving:", problems)
    dropped: list[Dropped] = []
    warnings: list[str] = [str(r) for r in repeats]
    if motion is not None and len(work) > 2:
        gross = gross_outliers(work, motion, th, nm)
        gross = [replace(d, index=distinct[d.index]) for d in gross]
        if gross and drop_outliers and len(gross) <= math.floor(th.max_outlier_fraction * len(work)):
            dropped += [replace(d, reason=d.reason + ", dropped") for d in gross]
        elif gross:
            why = "more than allowed to drop" if drop_outliers else "dropping disabled"
            warnings += [f"{d} (kept: {why})" for d in gross]
    gone = {d.index for d in dropped}
    use = [k for k in distinct if k not in gone]
    _require_poses(len(use), th, repeats, dropped)
    args = (intrinsics, methods, th, nm, refine, drop_outliers, adapt_noise)
    return _solve(samples, use, repeats, dropped, warnings, *args)


def _require_poses(n: int, th: Thresholds, repeats: Sequence[Dropped], dropped: Sequence[Dropped]) -> None:
    if n >= th.min_poses:
        return
    notes = [str(d) for d in dropped]
    if repeats:
        notes.append(f"{len(repeats)} repeated pose(s) counted once: " + ", ".join(d.label for d in repeats))
    extra = " distinct" if repeats else ""
    raise HandEyeInputError(
        "hand-eye inputs rejected before solving:",
        [f"only {n}{extra} poses; need at least {th.min_poses} (15 or more is better)", *notes],
    )


def _solve(
    samples: list[HandEyeSample],
    use: list[int],
    repeats: list[Dropped],
    dropped: list[Dropped],
    warnings: list[str],
    intrinsics: Intrinsics | None,
    methods: Sequence[str],
    th: Thresholds,
    nm: NoiseModel,
    refine: bool,
    drop_outliers: bool,
    adapt_noise: bool,
) -> HandEyeResult:
    """The solve on ``samples[use]`` (the others are ``dropped`` or repeats); residuals of all."""
    work = [samples[k] for k in use]
    G = stack_poses([s.T_base_flange for s in work])
    C = stack_poses([s.T_camera_target for s in work])
    motion = motion_stats(G, C)
    problems, _ = check_inputs(work, replace(th, min_poses=0), intrinsics)
    if problems:
        raise HandEyeInputError(
            "hand-eye inputs rejected before solving:", [*problems, *(str(d) for d in dropped)]
        )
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
            [*hints, *(str(d) for d in dropped)],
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
    warnings = list(warnings)
    X_lin, B_lin = best.T_flange_camera, bc.T_base_target
    # Leave-one-out of the best linear method: its prediction error and its jackknife covariance.
    Xs_lin, Bs_lin = linear_loo(G, C, lambda g, c: _calibrate(g, c, best.name))
    loo_lin = prediction_error(G, C, Xs_lin, Bs_lin)
    _, std_t, std_r = jackknife(np.array([tangent(X_lin, Xk) for Xk in Xs_lin]))
    X, T_bt, method, loo = X_lin, B_lin, best.name, loo_lin
    do_joint = refine and intrinsics is not None and all(s.has_points for s in work)
    if refine and not do_joint:
        warnings.append(
            "not refined by the joint estimate (no intrinsics or no image points): "
            "the linear solution is used"
        )
    est: JointEstimate | None = None
    focal_t = focal_r = 0.0  # the focal lengths' share of the 1 sigma (mm, deg)
    flagged: set[int] = set()
    if do_joint:
        assert intrinsics is not None
        start = rms(reprojection_per_pose(work, X_lin, B_lin, intrinsics))
        if not start <= th.gross_reprojection_px:
            raise HandEyeConsistencyError(
                f"the {best.name} solution does not reproject the detected points (RMS {start:.3g} px "
                f"> {th.gross_reprojection_px:g} px) although the poses look consistent",
                [
                    "T_base_flange and T_camera_target may both be inverted (the solver then returns "
                    "T_base_target): pass gripper2base (FK) and target2cam (solvePnP)",
                    *(str(d) for d in dropped),
                ],
            )
        est = fit_joint(JointProblem(work, intrinsics), X_lin, B_lin, nm, adapt=adapt_noise)
        if not est.success:
            warnings.append(f"joint estimate did not converge ({est.message}); kept its last iterate")
        # Outliers among the poses: a robot correction of many sigma, or images that do not fit.
        chi, px = est.robot_chi, est.per_pose_rms_px
        bad = (chi > max(th.outlier_chi, th.outlier_factor * float(np.median(chi)))) | (
            px > max(th.outlier_factor * float(np.median(px)), th.outlier_floor_px)
        )
        n_bad = int(np.count_nonzero(bad))
        max_drop = math.floor(th.max_outlier_fraction * (len(use) + len(dropped))) - len(dropped)
        if n_bad and drop_outliers and n_bad <= max_drop and len(use) - n_bad >= th.min_poses:
            more = [
                Dropped(
                    use[k],
                    work[k].label,
                    f"robot pose off by {est.correction_mm[k]:.1f} mm / {est.correction_deg[k]:.2f} deg "
                    f"({chi[k]:.1f} sigma), images {px[k]:.2f} px, dropped",
                )
                for k in np.flatnonzero(bad)
            ]
            keep = [u for u, b in zip(use, bad, strict=True) if not b]
            return _solve(
                samples,
                keep,
                repeats,
                [*dropped, *more],
                warnings,
                intrinsics,
                methods,
                th,
                nm,
                refine,
                False,
                adapt_noise,
            )
        if n_bad:
            flagged = {use[k] for k in np.flatnonzero(bad)}
            why = "more than allowed to drop" if drop_outliers else "dropping disabled"
            warnings.append(
                f"{n_bad} outlier pose(s) kept ({why}): "
                + ", ".join(work[k].label for k in np.flatnonzero(bad))
            )
        offsets, cov_model = jackknife_joint(est)
        Xs_j, Bs_j = loo_poses(est, offsets)
        loo_joint = prediction_error(G, C, Xs_j, Bs_j)
        if loo_joint <= loo_lin:
            X, T_bt, loo = est.T_flange_camera, est.T_base_target, loo_joint
            method = f"{best.name} + joint estimate"
            _, jk_t, jk_r = jackknife(offsets[:, :6])
            # Honest 1 sigma: the larger of the jackknife and the noise model's.
            std_t = max(jk_t, _trace_std(cov_model[3:, 3:]) * 1e3)
            std_r = max(jk_r, math.degrees(_trace_std(cov_model[:3, :3])))
        else:
            warnings.append(
                f"the joint estimate predicts left-out poses worse ({loo_joint:.2f} mm) than {best.name} "
                f"({loo_lin:.2f} mm): {best.name} is used"
            )
        # ... plus the effect of the focal lengths' own uncertainty (a bias no leave-one-out shows)
        focal_t, focal_r = focal_effect(work, intrinsics, est, nm.focal_sigma)
        std_t, std_r = math.hypot(std_t, focal_t), math.hypot(std_r, focal_r)
        moved_m, moved_rad = pose_error(X_lin, est.T_flange_camera)
        if moved_m > 0.02 or moved_rad > math.radians(2.0):
            warnings.append(
                f"the joint estimate moved X by {moved_m * 1e3:.1f} mm / {math.degrees(moved_rad):.2f} deg "
                f"from {best.name}"
            )

    # Per-pose residuals of every sample under the final solution.
    G_all = stack_poses([s.T_base_flange for s in samples])
    C_all = stack_poses([s.T_camera_target for s in samples])
    dev_t, dev_r = deviation(G_all, C_all, X, T_bt)
    if est is not None and intrinsics is not None:
        reproj = reprojection_per_pose(samples, X, T_bt, intrinsics)
    else:
        reproj = np.full(len(samples), np.nan)
    notes = {d.index: d.reason for d in dropped}
    repeat_notes = {d.index: d.reason for d in repeats}
    used = set(use)
    per_pose = tuple(
        PoseResidual(
            k,
            samples[k].label,
            float(reproj[k]),
            float(dev_t[k]),
            float(dev_r[k]),
            k in notes or k in flagged,
            k not in used,
            notes.get(k, repeat_notes.get(k, "")),
        )
        for k in range(len(samples))
    )
    warnings += [str(d) for d in dropped]
    final_c = consistency(G, C, X)
    noise_used = est.noise if est is not None else nm
    # The spread limit never falls below the configured noise model's (estimates can be tiny).
    noise_lim = NoiseModel(
        max(noise_used.robot_translation_m, nm.robot_translation_m),
        max(noise_used.robot_rotation_rad, nm.robot_rotation_rad),
        noise_used.pixel_sigma,
    )
    lim_mm, lim_deg = consistency_limits(work, X, noise_lim, th, intrinsics)
    result = HandEyeResult(
        T_flange_camera=X,
        T_base_target=T_bt,
        method=method,
        linear_method=best.name,
        methods=tuple(linear),
        consistency=final_c,
        motion=motion,
        per_pose=per_pose,
        n_poses=len(work),
        reprojection_rms_px=est.rms_px if est is not None else float("nan"),
        refined=est is not None,
        std_translation_mm=std_t,
        std_rotation_deg=std_r,
        focal_translation_mm=focal_t,
        focal_rotation_deg=focal_r,
        warnings=tuple(warnings),
        thresholds=th,
        noise=noise_used,
        noise_configured=nm,
        consistency_limit_mm=lim_mm,
        consistency_limit_deg=lim_deg,
        loo_error_mm=loo,
        loo_linear_mm=loo_lin,
        dropped=tuple(str(d) for d in dropped),
    )
    return replace(result, problems=tuple(_quality_problems(result)))


def focal_effect(
    samples: Sequence[HandEyeSample], intrinsics: Intrinsics, est: JointEstimate, focal_sigma: float
) -> tuple[float, float]:
    """How far ``X`` moves when fx and fy are ``1 + focal_sigma`` times larger: (mm, deg).

    One joint solve from ``est`` with the scaled intrinsics and ``est``'s noise model (no
    re-weighting); (0, 0) when ``focal_sigma`` is 0 or the solve fails.
    """
    if focal_sigma <= 0.0:
        return 0.0, 0.0
    k = 1.0 + focal_sigma
    scaled = replace(intrinsics, fx=intrinsics.fx * k, fy=intrinsics.fy * k)
    moved = solve_joint(JointProblem(samples, scaled), est.T_flange_camera, est.T_base_target, est.noise)
    if not moved.success:
        return 0.0, 0.0
    d = tangent(est.T_flange_camera, moved.T_flange_camera)
    return float(np.linalg.norm(d[3:]) * 1e3), float(np.degrees(np.linalg.norm(d[:3])))


def _trace_std(cov: np.ndarray) -> float:
    return math.sqrt(max(float(np.trace(cov)), 0.0))


def _quality_problems(r: HandEyeResult) -> list[str]:
    th, c = r.thresholds, r.consistency
    out = []
    if c.rms_mm > r.consistency_limit_mm:
        out.append(
            f"T_base_target spreads by {c.rms_mm:.2f} mm RMS across poses "
            f"(> {r.consistency_limit_mm:.2f} mm, the noise model's bound for these poses)"
        )
    if c.rms_deg > r.consistency_limit_deg:
        out.append(
            f"T_base_target rotation spreads by {c.rms_deg:.3f} deg RMS across poses "
            f"(> {r.consistency_limit_deg:.3f} deg, the noise model's bound for these poses)"
        )
    if r.refined and not r.reprojection_rms_px <= th.max_reprojection_px:
        out.append(f"reprojection RMS {r.reprojection_rms_px:.2f} px (> {th.max_reprojection_px:g} px)")
    f = th.max_robot_sigma_factor
    nz, cfg = r.noise, r.noise_configured
    if r.refined and (
        r.noise.robot_translation_m > f * r.noise_configured.robot_translation_m * 1.0001
        or r.noise.robot_rotation_rad > f * r.noise_configured.robot_rotation_rad * 1.0001
    ):
        out.append(
            f"the robot poses disagree with the images by {nz.robot_translation_m * 1e3:.2f} mm / "
            f"{math.degrees(nz.robot_rotation_rad):.3f} deg per pose (1 sigma), more than {f:g}x the "
            f"noise model's {cfg.robot_translation_m * 1e3:.2f} mm / "
            f"{math.degrees(cfg.robot_rotation_rad):.3f} deg: check the robot's kinematics and that it "
            "stood still, or set --robot-sigma-mm/--robot-sigma-deg"
        )
    # more poses shrink the statistical part of the 1 sigma only, not the focal lengths' share
    std_mm = math.sqrt(max(r.std_translation_mm**2 - r.focal_translation_mm**2, 0.0))
    std_deg = math.sqrt(max(r.std_rotation_deg**2 - r.focal_rotation_deg**2, 0.0))
    if not std_mm <= th.max_std_mm:
        out.append(
            f"X is uncertain by {std_mm:.2f} mm (1 sigma from the poses, > {th.max_std_mm:g} mm): add poses"
        )
    if not std_deg <= th.max_std_deg:
        out.append(
            f"X is uncertain by {std_deg:.3f} deg (1 sigma from the poses, > {th.max_std_deg:g} deg): "
            "add poses"
        )
    if r.n_poses < th.min_poses:
        out.append(f"only {r.n_poses} poses after excluding outliers (< {th.min_poses})")
    return out
