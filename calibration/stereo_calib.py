"""Stereo calibration of a fixed binocular head (``rgbd-servo calibrate stereo``).

Input: pairs of images of one board taken at the same moment by the left and
the right camera. Steps:

1. the board's points in both images of each pair, kept where both saw the
   same point (:func:`stereo_pairs`);
2. each camera's intrinsics from its own views (:func:`calibration.intrinsics_calib.calibrate_intrinsics`,
   with its coverage and tilt checks), unless given;
3. the extrinsics ``T_right_left`` -- the pose of the left camera optical frame
   in the right camera optical frame (4x4, m; ``x_right = R x_left + t``) --
   by ``cv2.stereoCalibrateExtended`` with the intrinsics fixed; its 1-sigma
   (baseline, m; rotation, deg) by a leave-one-pair-out jackknife;
4. the rectification (``cv2.stereoRectify``, zero disparity at infinity):
   rotations ``R_left_rect`` / ``R_right_rect`` (rectified from unrectified
   camera frame), rectified projections and the disparity-to-depth ``Q``;
5. the projection matrices the stereo triangulation uses
   (``servo_app.perception.stereo.projection_matrices``: ``P_left = K_l [I|0]``,
   ``P_right = K_r [R|t]``; the left camera is the world frame, pixels are
   undistorted pinhole pixels).

The result is written to one file (:mod:`calibration.stereo_file`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.board_views import BoardView, detect_view
from calibration.intrinsics_calib import CoverageLimits, IntrinsicsCalibration, calibrate_intrinsics
from calibration.target import CalibrationTarget
from drivers.transforms import make_T
from drivers.types import Intrinsics

__all__ = ["StereoCalibration", "StereoError", "StereoPair", "calibrate_stereo", "stereo_pairs"]


class StereoError(ValueError):
    """The pairs cannot give a stereo calibration (one line, or ``problems``)."""

    def __init__(self, message: str, problems: Sequence[str] = ()) -> None:
        self.problems = tuple(problems)
        super().__init__(message + ("" if not problems else ": " + "; ".join(problems)))


@dataclass(frozen=True)
class StereoPair:
    """The board in one left/right image pair: the points both cameras saw, in the same order."""

    label: str
    left: BoardView
    right: BoardView


def _common(a: BoardView, b: BoardView) -> tuple[BoardView, BoardView]:
    ids = np.intersect1d(a.ids, b.ids)
    ia = np.searchsorted(a.ids, ids, sorter=np.argsort(a.ids))
    ib = np.searchsorted(b.ids, ids, sorter=np.argsort(b.ids))
    ia, ib = np.argsort(a.ids)[ia], np.argsort(b.ids)[ib]

    def take(v: BoardView, k: np.ndarray) -> BoardView:
        return BoardView(v.label, v.image_points[k], v.object_points[k], v.ids[k], v.size)

    return take(a, ia), take(b, ib)


def stereo_pairs(
    target: CalibrationTarget,
    left: Sequence[Path],
    right: Sequence[Path],
    min_points: int,
    warn: Callable[[str], None],
) -> list[StereoPair]:
    """Pairs of the i-th left and i-th right image (name order) with the board's common points.

    A pair whose image is unreadable, of another size or without the board, or whose views share
    fewer than ``min_points`` points, is skipped with one ``warn`` line naming the file.
    """
    if len(left) != len(right):
        warn(
            f"warning: {len(left)} left but {len(right)} right images: "
            f"pairing the first {min(len(left), len(right))}"
        )
    pairs: list[StereoPair] = []
    size_l: tuple[int, int] | None = None
    size_r: tuple[int, int] | None = None
    for pl, pr in zip(left, right, strict=False):
        vl = detect_view(target, pl, size_l, min_points, warn)
        vr = detect_view(target, pr, size_r, min_points, warn) if vl is not None else None
        if vl is None or vr is None:  # one line said why (the right image is not read without a left)
            continue
        a, b = _common(vl, vr)
        if len(a.ids) < min_points:
            warn(f"skipped pair {pl.name} / {pr.name}: only {len(a.ids)} board points seen by both cameras")
            continue
        size_l, size_r = vl.size, vr.size
        pairs.append(StereoPair(f"{pl.name}|{pr.name}", a, b))
    return pairs


@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated binocular head (frames and units in the module doc)."""

    left: Intrinsics
    right: Intrinsics
    T_right_left: np.ndarray
    rms_px: float
    per_pair_rms_px: tuple[float, ...]
    labels: tuple[str, ...]
    E: np.ndarray
    F: np.ndarray
    R_left_rect: np.ndarray
    R_right_rect: np.ndarray
    P_left_rect: np.ndarray
    P_right_rect: np.ndarray
    Q: np.ndarray
    baseline_std_m: float = float("nan")
    rotation_std_deg: float = float("nan")
    left_std: dict[str, float] = field(default_factory=dict)
    right_std: dict[str, float] = field(default_factory=dict)
    problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres (m)."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """3x4 ``(P_left, P_right)`` of the stereo triangulation (left camera frame, undistorted px)."""
        from calibration.stereo_file import projection_matrices_of

        return projection_matrices_of(self.left, self.right, self.T_right_left)

    def summary(self) -> str:
        t = self.T_right_left[:3, 3]
        ang = math.degrees(float(np.linalg.norm(cv2.Rodrigues(self.T_right_left[:3, :3])[0])))
        lines = [
            f"stereo from {len(self.labels)} pairs: RMS reprojection {self.rms_px:.3f} px "
            f"(worst pair {max(self.per_pair_rms_px):.3f} px)",
            f"  baseline {self.baseline_m * 1e3:.2f} +- {self.baseline_std_m * 1e3:.2f} mm, "
            f"t_right_left ({t[0] * 1e3:+.2f}, {t[1] * 1e3:+.2f}, {t[2] * 1e3:+.2f}) mm, "
            f"rotation {ang:.3f} +- {self.rotation_std_deg:.3f} deg",
        ]
        for name, k, s in (("left", self.left, self.left_std), ("right", self.right, self.right_std)):
            sig = f" (+- {s['fx']:.2f}, {s['fy']:.2f}, {s['cx']:.2f}, {s['cy']:.2f})" if s else ""
            lines.append(f"  {name}: fx {k.fx:.2f} fy {k.fy:.2f} cx {k.cx:.2f} cy {k.cy:.2f} px{sig}")
        lines += [f"  PROBLEM: {p}" for p in self.problems]
        return "\n".join(lines)


def _views(pairs: Sequence[StereoPair], side: str) -> list[BoardView]:
    return [p.left if side == "left" else p.right for p in pairs]


def _extrinsics(
    pairs: Sequence[StereoPair], left: Intrinsics, right: Intrinsics
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    obj = [np.ascontiguousarray(p.left.object_points, np.float32).reshape(-1, 1, 3) for p in pairs]
    il = [np.ascontiguousarray(p.left.image_points, np.float32).reshape(-1, 1, 2) for p in pairs]
    ir = [np.ascontiguousarray(p.right.image_points, np.float32).reshape(-1, 1, 2) for p in pairs]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    out = cv2.stereoCalibrateExtended(
        obj,
        il,
        ir,
        left.K,
        left.dist,
        right.K,
        right.dist,
        (left.width, left.height),
        np.eye(3),
        np.zeros((3, 1)),
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=criteria,
    )
    rms, _, _, _, _, R, t, E, F = out[:9]
    per = np.asarray(out[-1], np.float64).reshape(len(pairs), -1).max(axis=1)
    return float(rms), np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3), E, F, per


def calibrate_stereo(
    pairs: Sequence[StereoPair],
    *,
    left: Intrinsics | None = None,
    right: Intrinsics | None = None,
    limits: CoverageLimits | None = None,
    fix_k3: bool = True,
    max_rms_px: float = 1.0,
) -> StereoCalibration:
    """Calibrate the head from board pairs (see the module doc); given intrinsics are kept as they are.

    Raises:
        StereoError: too few pairs, or a camera's views refused (coverage, tilt), or OpenCV failed.
        calibration.intrinsics_calib.IntrinsicsError: a camera's views were refused.
    """
    lim = limits or CoverageLimits()
    if len(pairs) < max(3, lim.min_views):
        raise StereoError(f"only {len(pairs)} usable image pairs; need at least {max(3, lim.min_views)}")
    cams: dict[str, IntrinsicsCalibration | None] = {"left": None, "right": None}
    intr = {"left": left, "right": right}
    for side in ("left", "right"):
        if intr[side] is None:
            own = calibrate_intrinsics(_views(pairs, side), limits=lim, fix_k3=fix_k3)
            cams[side], intr[side] = own, own.intrinsics
    kl, kr = intr["left"], intr["right"]
    assert kl is not None and kr is not None
    if (kl.width, kl.height) != (kr.width, kr.height):
        raise StereoError(f"the cameras differ in size ({kl.width}x{kl.height}, {kr.width}x{kr.height})")
    try:
        rms, R, t, E, F, per = _extrinsics(pairs, kl, kr)
    except cv2.error as exc:
        raise StereoError(f"cv2.stereoCalibrate failed: {str(exc).strip().splitlines()[-1]}") from None
    T = make_T(R, t)
    # Leave-one-pair-out jackknife of the baseline and the rotation.
    bl, rot = [], []
    for k in range(len(pairs)):
        sub = [p for i, p in enumerate(pairs) if i != k]
        _, Rk, tk, *_ = _extrinsics(sub, kl, kr)
        bl.append(float(np.linalg.norm(tk)))
        rot.append(cv2.Rodrigues(Rk @ R.T)[0].reshape(3))
    n = len(pairs)
    b = np.asarray(bl)
    std_b = math.sqrt((n - 1) / n * float(np.sum((b - b.mean()) ** 2)))
    r = np.asarray(rot)
    std_r = math.degrees(math.sqrt((n - 1) / n * float(np.sum((r - r.mean(axis=0)) ** 2))))
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        kl.K,
        kl.dist,
        kr.K,
        kr.dist,
        (kl.width, kl.height),
        R,
        t.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0,
    )
    problems = []
    if rms > max_rms_px:
        problems.append(f"stereo RMS reprojection error {rms:.3f} px exceeds {max_rms_px:g} px")
    for side, cam in cams.items():
        if cam is not None and not cam.ok:
            problems += [f"{side} camera: {p}" for p in cam.problems]
    lc, rc = cams["left"], cams["right"]
    return StereoCalibration(
        left=kl,
        right=kr,
        T_right_left=T,
        rms_px=rms,
        per_pair_rms_px=tuple(float(v) for v in per),
        labels=tuple(p.label for p in pairs),
        E=np.asarray(E, np.float64),
        F=np.asarray(F, np.float64),
        R_left_rect=np.asarray(R1, np.float64),
        R_right_rect=np.asarray(R2, np.float64),
        P_left_rect=np.asarray(P1, np.float64),
        P_right_rect=np.asarray(P2, np.float64),
        Q=np.asarray(Q, np.float64),
        baseline_std_m=std_b,
        rotation_std_deg=std_r,
        left_std=dict(lc.std) if lc is not None else {},
        right_std=dict(rc.std) if rc is not None else {},
        problems=tuple(problems),
    )
