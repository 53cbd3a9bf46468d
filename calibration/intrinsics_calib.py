"""Camera intrinsics from views of a board (``rgbd-servo calibrate intrinsics``).

:func:`calibrate_intrinsics` runs ``cv2.calibrateCameraExtended`` (pinhole
plus OpenCV's plumb-bob distortion k1, k2, p1, p2[, k3]) on the detected board
points of every view and reports the RMS reprojection error (px), each
parameter's 1-sigma (``stdDeviationsIntrinsics``: fx, fy, cx, cy in px,
distortion unitless) and each view's RMS.

It refuses data that cannot pin the parameters down (:func:`coverage_problems`):

* **image area**: the image is cut into ``cells`` (default 4 x 3); every cell
  must hold detected points of some view -- distortion is largest in the
  corners and is extrapolated wildly where no point was seen;
* **tilt**: focal length and principal point are only separable with views
  of the board tilted against the optical axis: at least ``min_tilted_views``
  views tilted by ``min_tilt_deg`` or more, about two directions at least
  ``min_tilt_spread_deg`` apart (a board always tilted about the same axis
  leaves one focal length coupled to the distance);
* at least ``min_views`` views.

:func:`compare_intrinsics` holds other intrinsics (e.g. an SR300's factory
values) against the calibration: the difference of each of fx, fy, cx, cy in
px and in sigmas, and the reprojection RMS of the board views with them
(per-view PnP) against the calibration's.

Frames: ``T_camera_target`` of each view is the board pose in the camera
optical frame (4x4, m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.board_views import BoardView
from calibration.target import estimate_pose
from drivers.transforms import make_T
from drivers.types import Intrinsics

__all__ = [
    "PARAMETER_NAMES",
    "CoverageLimits",
    "IntrinsicsCalibration",
    "IntrinsicsComparison",
    "IntrinsicsError",
    "calibrate_intrinsics",
    "compare_intrinsics",
    "coverage_problems",
    "intrinsics_file_text",
    "view_tilts",
]

#: Order of ``stdDeviationsIntrinsics`` (OpenCV): fx, fy, cx, cy, then the distortion coefficients.
PARAMETER_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


class IntrinsicsError(ValueError):
    """The views cannot give trustworthy intrinsics; ``problems`` says what to capture."""

    def __init__(self, message: str, problems: Sequence[str] = ()) -> None:
        self.problems = tuple(problems)
        super().__init__(message + ("" if not problems else ": " + "; ".join(problems)))


@dataclass(frozen=True)
class CoverageLimits:
    """What a set of views must cover before it is calibrated (px grid cells, degrees)."""

    cells: tuple[int, int] = (4, 3)  # image cells along x and y that must all hold points
    min_views: int = 8
    min_tilt_deg: float = 15.0
    min_tilted_views: int = 3
    min_tilt_spread_deg: float = 45.0  # between the tilt directions of two tilted views
    max_rms_px: float = 1.0  # a calibration with a larger RMS reprojection error is not ok


@dataclass(frozen=True)
class IntrinsicsCalibration:
    """The calibrated intrinsics and how well they are known (px, unitless distortion)."""

    intrinsics: Intrinsics
    rms_px: float
    std: dict[str, float]  # 1-sigma of each calibrated parameter (PARAMETER_NAMES; fixed ones left out)
    per_view_rms_px: tuple[float, ...]
    labels: tuple[str, ...]
    T_camera_target: tuple[np.ndarray, ...]
    tilts_deg: tuple[float, ...]
    n_points: int
    problems: tuple[str, ...] = ()
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        k = self.intrinsics
        s = self.std
        lines = [
            f"intrinsics from {len(self.labels)} views, {self.n_points} points: RMS reprojection "
            f"{self.rms_px:.3f} px (worst view {max(self.per_view_rms_px):.3f} px)",
            f"  fx {k.fx:.2f} +- {s['fx']:.2f} px   fy {k.fy:.2f} +- {s['fy']:.2f} px",
            f"  cx {k.cx:.2f} +- {s['cx']:.2f} px   cy {k.cy:.2f} +- {s['cy']:.2f} px",
            "  distortion ("
            + k.model
            + "): "
            + ", ".join(
                f"{n} {v:+.5f}" + (f" +- {s[n]:.5f}" if n in s else " (fixed)")
                for n, v in zip(PARAMETER_NAMES[4:], k.coeffs, strict=False)
            ),
            f"  board tilt {min(self.tilts_deg):.0f}-{max(self.tilts_deg):.0f} deg",
        ]
        lines += [f"  warning: {w}" for w in self.warnings]
        lines += [f"  PROBLEM: {p}" for p in self.problems]
        return "\n".join(lines)


def _cell_grid(views: Sequence[BoardView], size: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """cells[1] x cells[0] boolean grid: which image cells hold a detected point."""
    w, h = size
    hit = np.zeros((cells[1], cells[0]), bool)
    for v in views:
        u = np.clip((v.image_points[:, 0] + 0.5) / w * cells[0], 0, cells[0] - 1e-9).astype(int)
        r = np.clip((v.image_points[:, 1] + 0.5) / h * cells[1], 0, cells[1] - 1e-9).astype(int)
        hit[r, u] = True
    return hit


def _cell_names(missing: np.ndarray, cells: tuple[int, int]) -> str:
    rows = ["top", "middle", "bottom"] if cells[1] == 3 else [f"row {i + 1}" for i in range(cells[1])]
    if cells[0] == 3:
        cols = ["left", "centre", "right"]
    elif cells[0] == 4:
        cols = ["left", "centre-left", "centre-right", "right"]
    else:
        cols = [f"column {j + 1}" for j in range(cells[0])]
    return ", ".join(f"{rows[r]} {cols[c]}" for r, c in zip(*np.nonzero(missing), strict=True))


def view_tilts(T_camera_target: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(tilt of each board against the optical axis (deg), direction of the tilt in the image (deg))."""
    n = np.array([T[:3, 2] for T in T_camera_target]).reshape(-1, 3)  # board normals in the camera frame
    tilt = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), 0.0, 1.0)))
    sign = np.where(n[:, 2] < 0, -1.0, 1.0)
    direction = np.degrees(np.arctan2(sign * n[:, 1], sign * n[:, 0]))
    return tilt, direction


def coverage_problems(
    views: Sequence[BoardView],
    size: tuple[int, int],
    T_camera_target: Sequence[np.ndarray] | None,
    limits: CoverageLimits,
) -> list[str]:
    """Why ``views`` cannot pin the intrinsics down (empty: they can); see the module doc."""
    out = []
    if len(views) < limits.min_views:
        out.append(f"only {len(views)} usable views; need at least {limits.min_views} (15-25 is better)")
    hit = _cell_grid(views, size, limits.cells)
    if not hit.all():
        out.append(
            f"the board never reached {int((~hit).sum())} of the {hit.size} image cells "
            f"({limits.cells[0]}x{limits.cells[1]} grid): {_cell_names(~hit, limits.cells)}; "
            "add views with the board in those parts of the image"
        )
    if T_camera_target is not None and len(T_camera_target):
        tilt, direction = view_tilts(T_camera_target)
        tilted = direction[tilt >= limits.min_tilt_deg]
        spread = 0.0
        for a in tilted:
            d = np.abs((tilted - a + 90.0) % 180.0 - 90.0)  # tilt directions are axes: mod 180 deg
            spread = max(spread, float(d.max()))
        if len(tilted) < limits.min_tilted_views or spread < limits.min_tilt_spread_deg:
            out.append(
                f"{len(tilted)} views tilted by {limits.min_tilt_deg:g} deg or more, about directions "
                f"{spread:.0f} deg apart; need {limits.min_tilted_views} such views about directions at "
                f"least {limits.min_tilt_spread_deg:g} deg apart (tilt the board left/right and up/down, "
                "20-45 deg)"
            )
    return out


def calibrate_intrinsics(
    views: Sequence[BoardView],
    *,
    limits: CoverageLimits | None = None,
    fix_k3: bool = True,
    zero_tangential: bool = False,
    guess: Intrinsics | None = None,
    check_coverage: bool = True,
) -> IntrinsicsCalibration:
    """Calibrate a camera from board views (all of one image size); see the module doc.

    ``guess``: starting intrinsics (e.g. the nominal lens); None lets OpenCV initialise.

    Raises:
        IntrinsicsError: too few views, or (``check_coverage``) views that miss image cells or tilt.
    """
    lim = limits or CoverageLimits()
    if not views:
        raise IntrinsicsError("no usable view of the board")
    size = views[0].size
    if any(v.size != size for v in views):
        raise IntrinsicsError("the views have different image sizes")
    if check_coverage:
        early = coverage_problems(views, size, None, lim)
        if early:
            raise IntrinsicsError("views rejected before calibrating", early)
    obj = [np.ascontiguousarray(v.object_points, np.float32).reshape(-1, 1, 3) for v in views]
    img = [np.ascontiguousarray(v.image_points, np.float32).reshape(-1, 1, 2) for v in views]
    flags = 0
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    if zero_tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    K0 = np.eye(3)
    d0 = np.zeros(5)
    if guess is not None:
        K0, flags = guess.K.copy(), flags | cv2.CALIB_USE_INTRINSIC_GUESS
    elif any(abs(float(np.ptp(v.object_points[:, 2]))) > 1e-9 for v in views):
        raise IntrinsicsError("non-planar board points need an initial guess of the intrinsics")
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        rms, K, dist, rvecs, tvecs, std_int, _, per_view = cv2.calibrateCameraExtended(
            obj, img, size, K0, d0, flags=flags, criteria=criteria
        )
    except cv2.error as exc:
        raise IntrinsicsError(
            f"cv2.calibrateCameraExtended failed: {str(exc).strip().splitlines()[-1]}"
        ) from None
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64).reshape(-1)[:5]
    std = np.asarray(std_int, np.float64).reshape(-1)
    fixed = {"k3"} if fix_k3 else set()
    if zero_tangential:
        fixed |= {"p1", "p2"}
    std_map = {n: float(std[i]) for i, n in enumerate(PARAMETER_NAMES) if n not in fixed}
    intr = Intrinsics(
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        size[0],
        size[1],
        model="plumb_bob",
        coeffs=tuple(float(c) for c in dist),
    )
    T_ct = tuple(
        make_T(cv2.Rodrigues(r)[0], np.asarray(t, np.float64).reshape(3))
        for r, t in zip(rvecs, tvecs, strict=True)
    )
    tilt, _ = view_tilts(T_ct)
    problems: list[str] = []
    if check_coverage:
        problems += coverage_problems(views, size, T_ct, lim)
        if problems:
            raise IntrinsicsError("views rejected", problems)
    if not math.isfinite(rms) or rms > lim.max_rms_px:
        problems.append(
            f"RMS reprojection error {rms:.3f} px exceeds {lim.max_rms_px:g} px (blurred images, a board "
            "that is not flat, or wrong board dimensions)"
        )
    warnings = []
    if not (0.25 * size[0] < intr.cx < 0.75 * size[0] and 0.25 * size[1] < intr.cy < 0.75 * size[1]):
        problems.append(f"principal point ({intr.cx:.1f}, {intr.cy:.1f}) px is far from the image centre")
    if abs(intr.fx / intr.fy - 1.0) > 0.05:
        warnings.append(f"fx/fy = {intr.fx / intr.fy:.3f}: non-square pixels are rare; check the board size")
    return IntrinsicsCalibration(
        intrinsics=intr,
        rms_px=float(rms),
        std=std_map,
        per_view_rms_px=tuple(float(e) for e in np.asarray(per_view).reshape(-1)),
        labels=tuple(v.label for v in views),
        T_camera_target=T_ct,
        tilts_deg=tuple(float(t) for t in tilt),
        n_points=int(sum(len(v.image_points) for v in views)),
        problems=tuple(problems),
        warnings=tuple(warnings),
    )


@dataclass(frozen=True)
class IntrinsicsComparison:
    """Other intrinsics (``reference``) against a calibration: differences (px and sigmas), RMS (px)."""

    reference: Intrinsics
    difference_px: dict[str, float]  # reference - calibrated, fx fy cx cy
    difference_sigma: dict[str, float]
    rms_reference_px: float  # board views reprojected with the reference (per-view PnP)
    rms_calibrated_px: float  # ... and with the calibration (same PnP)
    max_sigma: float = 3.0

    @property
    def agrees(self) -> bool:
        return all(abs(v) <= self.max_sigma for v in self.difference_sigma.values())

    def summary(self) -> str:
        lines = ["reference intrinsics against the board (reference - calibrated):"]
        for n in ("fx", "fy", "cx", "cy"):
            lines.append(
                f"  {n} {getattr(self.reference, n):.2f} px: {self.difference_px[n]:+.2f} px "
                f"({self.difference_sigma[n]:+.1f} sigma)"
            )
        lines.append(
            f"  board views reprojected with the reference: RMS {self.rms_reference_px:.3f} px "
            f"(calibrated: {self.rms_calibrated_px:.3f} px)"
        )
        verdict = "agree" if self.agrees else "DISAGREE"
        lines.append(f"  the reference intrinsics {verdict} with the board within {self.max_sigma:g} sigma")
        return "\n".join(lines)


def _pnp_rms(views: Sequence[BoardView], intr: Intrinsics) -> float:
    sq, n = 0.0, 0
    for v in views:
        T, _ = estimate_pose(v.object_points, v.image_points, intr)
        if T is None:
            continue
        r = cv2.Rodrigues(T[:3, :3])[0]
        proj = cv2.projectPoints(v.object_points, r, T[:3, 3], intr.K, intr.dist)[0].reshape(-1, 2)
        sq += float(np.sum((proj - v.image_points) ** 2))
        n += len(proj)
    return math.sqrt(sq / n) if n else float("nan")


def compare_intrinsics(
    reference: Intrinsics,
    calibration: IntrinsicsCalibration,
    views: Sequence[BoardView],
    max_sigma: float = 3.0,
) -> IntrinsicsComparison:
    """Hold ``reference`` (same resolution) against ``calibration`` and its ``views``; see the module doc."""
    cal = calibration.intrinsics
    if (reference.width, reference.height) != (cal.width, cal.height):
        raise IntrinsicsError(
            f"the reference intrinsics are for {reference.width}x{reference.height} but the images are "
            f"{cal.width}x{cal.height}"
        )
    diff = {n: float(getattr(reference, n) - getattr(cal, n)) for n in ("fx", "fy", "cx", "cy")}
    sig = {n: diff[n] / max(calibration.std[n], 1e-9) for n in diff}
    return IntrinsicsComparison(
        reference, diff, sig, _pnp_rms(views, reference), _pnp_rms(views, cal), max_sigma
    )


def intrinsics_file_text(cal: IntrinsicsCalibration, *, json_format: bool = False, source: str = "") -> str:
    """The intrinsics file of ``cal`` (the flat layout of :mod:`drivers.intrinsics_file`, which the
    ``basler`` backend reads), with the RMS and each parameter's sigma as YAML comments."""
    import datetime as dt
    import json

    import yaml

    from drivers.intrinsics_file import intrinsics_to_dict

    doc = intrinsics_to_dict(cal.intrinsics)
    if json_format:
        return json.dumps(doc, indent=2) + "\n"
    stamp = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    sig = ", ".join(f"{n} {v:.4g}" for n, v in cal.std.items())
    head = [
        "# camera intrinsics from 'rgbd-servo calibrate intrinsics' (px; distortion in OpenCV order)",
        f"# {stamp}, {len(cal.labels)} views, {cal.n_points} points{', ' + source if source else ''}",
        f"# RMS reprojection error {cal.rms_px:.4f} px; 1-sigma: {sig}",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False)
