"""The stereo calibration file of a fixed binocular head, and its loader for the stereo pipeline.

Written by ``rgbd-servo calibrate stereo`` (:func:`save_stereo`)::

    format: rgbd-servo/stereo
    version: 1
    left:  {fx, fy, cx, cy, width, height, model, coeffs}    # px, OpenCV distortion order
    right: {...}
    T_right_left: [[...], ...]   # pose of the left camera optical frame in the right one (4x4, m)
    baseline_m: 0.0635
    rms_px: 0.08                 # stereo RMS reprojection error
    std: {baseline_mm, rotation_deg, left: {fx, ...}, right: {fx, ...}}   # 1-sigma
    rectification: {R_left, R_right, P_left, P_right, Q}   # cv2.stereoRectify (rectified <- camera)
    projection: {P_left, P_right}   # 3x4, what the triangulation uses (left camera frame, px)

:func:`load_projection_matrices` gives ``(P_left, P_right)`` exactly as
``servo_app.perception.stereo.projection_matrices(K_left, K_right,
T_right_left)`` builds them (pixels: undistorted pinhole pixels; the
intrinsics' distortion is for undistorting the measured centroids);
:func:`load_stereo` the whole head (:class:`StereoHead`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from calibration.sample_file import SampleFileError, read_yaml_mapping, rigid_from_text
from drivers.intrinsics_file import intrinsics_from_dict, intrinsics_to_dict
from drivers.types import Intrinsics

if TYPE_CHECKING:
    from calibration.stereo_calib import StereoCalibration

__all__ = [
    "STEREO_FORMAT",
    "StereoFileError",
    "StereoHead",
    "load_projection_matrices",
    "load_stereo",
    "projection_matrices_of",
    "save_stereo",
    "stereo_document",
]

STEREO_FORMAT = "rgbd-servo/stereo"
VERSION = 1


class StereoFileError(ValueError):
    """A stereo file that cannot be used (one line naming the file and the problem)."""


def projection_matrices_of(
    left: Intrinsics, right: Intrinsics, T_right_left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """3x4 ``P_left = K_l [I|0]``, ``P_right = K_r [R|t]`` (the stereo pipeline's own construction)."""
    from servo_app.perception.stereo import projection_matrices

    return projection_matrices(left.K, right.K, T_right_left)


@dataclass(frozen=True)
class StereoHead:
    """A loaded stereo file: both cameras' intrinsics (px) and ``T_right_left`` (4x4, m)."""

    left: Intrinsics
    right: Intrinsics
    T_right_left: np.ndarray
    metadata: dict[str, Any]

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(P_left, P_right)`` for ``servo_app.perception.stereo`` (left camera frame, px)."""
        return projection_matrices_of(self.left, self.right, self.T_right_left)


def _m(a: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(a, np.float64)]


def stereo_document(cal: StereoCalibration) -> dict[str, Any]:
    """``cal`` as the plain data of a stereo file (see the module doc)."""
    import datetime as dt

    P1, P2 = cal.projection_matrices()
    return {
        "format": STEREO_FORMAT,
        "version": VERSION,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "left": intrinsics_to_dict(cal.left),
        "right": intrinsics_to_dict(cal.right),
        "T_right_left": _m(cal.T_right_left),
        "baseline_m": cal.baseline_m,
        "rms_px": float(cal.rms_px),
        "n_pairs": len(cal.labels),
        "std": {
            "baseline_mm": float(cal.baseline_std_m * 1e3),
            "rotation_deg": float(cal.rotation_std_deg),
            "left": {k: float(v) for k, v in cal.left_std.items()},
            "right": {k: float(v) for k, v in cal.right_std.items()},
        },
        "rectification": {
            "R_left": _m(cal.R_left_rect),
            "R_right": _m(cal.R_right_rect),
            "P_left": _m(cal.P_left_rect),
            "P_right": _m(cal.P_right_rect),
            "Q": _m(cal.Q),
        },
        "projection": {"P_left": _m(P1), "P_right": _m(P2)},
        "verdict": "ok" if cal.ok else "not ok: " + "; ".join(cal.problems),
    }


class _Dumper(yaml.SafeDumper):
    pass


def _flat_lists(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flat = all(not isinstance(x, (list, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _flat_lists)


def save_stereo(path: str | Path, cal: StereoCalibration) -> Path:
    """Write the stereo file of ``cal`` atomically (see the module doc)."""
    from calibration.storage import atomic_write_text

    head = (
        "# rgbd-servo stereo head calibration ('rgbd-servo calibrate stereo'): px and metres;\n"
        "# T_right_left = pose of the left camera optical frame in the right camera optical frame.\n"
    )
    body = yaml.dump(stereo_document(cal), Dumper=_Dumper, sort_keys=False, width=140)
    return atomic_write_text(path, head + body)


def load_stereo(path: str | Path) -> StereoHead:
    """Read a stereo file; raises :class:`StereoFileError` (one line) naming the bad key."""
    p = Path(path)
    try:
        doc = read_yaml_mapping(p, "a stereo calibration mapping")
    except SampleFileError as exc:
        raise StereoFileError(f"stereo file {p.parent / str(exc)}") from None
    if doc.get("format") != STEREO_FORMAT:
        raise StereoFileError(f"stereo file {p}: format is {doc.get('format')!r}, expected {STEREO_FORMAT!r}")
    try:
        left = intrinsics_from_dict(doc.get("left") or {})
        right = intrinsics_from_dict(doc.get("right") or {})
    except ValueError as exc:
        raise StereoFileError(f"stereo file {p}: {exc}") from None
    try:
        T, _ = rigid_from_text(doc.get("T_right_left"), "T_right_left")
    except ValueError as exc:
        raise StereoFileError(f"stereo file {p}: {exc}") from None
    b = float(np.linalg.norm(T[:3, 3]))
    if not (1e-3 < b < 2.0) or not math.isfinite(b):
        raise StereoFileError(
            f"stereo file {p}: T_right_left: baseline {b:.4f} m; expected metres (1 mm - 2 m)"
        )
    return StereoHead(
        left, right, T, {k: v for k, v in doc.items() if k not in ("left", "right", "T_right_left")}
    )


def load_projection_matrices(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(P_left, P_right)`` (3x4) of a stereo file, for ``StereoCentroidLocator``/``triangulate_points``."""
    return load_stereo(path).projection_matrices()
