"""Hand-eye result files and calibration session folders (crash-safe).

Hand-eye file (YAML, read by ``servo_app.config`` through ``hand_eye.file``)::

    format: rgbd-servo/hand-eye
    version: 1
    T_flange_camera:            # camera optical frame in the flange frame (4x4, m)
    - [r11, r12, r13, tx]
    - ...
    calibrated: true            # false = a nominal (CAD) value
    method: PARK + reprojection refinement
    date: '2025-01-01T12:00:00+00:00'    # ISO 8601, UTC
    n_poses: 15                 # poses in the final solve
    n_excluded: 0               # outlier poses left out
    residuals: {consistency_rms_mm, consistency_max_mm, consistency_rms_deg, consistency_max_deg,
                reprojection_rms_px, reprojection_max_px, std_translation_mm, std_rotation_deg, ...}
    thresholds: {...}           # the quality limits the solve was judged with
    verdict: ok                 # or "not ok: <problems>"
    camera: {backend, model, serial, firmware}
    intrinsics: {fx, fy, cx, cy, width, height, model, coeffs}   # px, OpenCV distortion order
    robot: {backend, model, serial}
    target: {kind, squares_x, ...}  # calibration.target.TargetSpec
    T_base_target: [...]        # board pose in the base frame found with it (4x4, m)
    methods: {TSAI: {consistency_rms_mm, consistency_rms_deg} | {error}, PARK: ..., ...}
    per_pose: [{label, reprojection_px, translation_mm, rotation_deg, outlier, excluded}, ...]
    warnings: [...]
    session: /abs/path/of/the/session/folder
    software: {opencv, rgbd_servo}

:func:`check_hand_eye_file` validates one (used by the servo pre-flight).

Eye-to-hand file (a camera fixed in the world, the board on the flange; format
``rgbd-servo/eye-to-hand``): the same keys, but ``T_base_camera`` (the fixed camera's
optical frame in the robot base frame, 4x4, m; translation up to 3 m) instead of
``T_flange_camera``, ``T_flange_target`` (the board on the flange) instead of
``T_base_target``, and ``setup: eye-to-hand``; ``residuals.std_translation_mm`` /
``std_rotation_deg`` are the 1-sigma of ``T_base_camera``, ``consistency_*`` the spread
of ``T_flange_target`` over the poses. :func:`load_hand_eye` refuses one (the servo
needs ``T_flange_camera``); ``check_hand_eye_file(..., setup=None)`` checks either.

Session folder (written by the wizard, one file per event, each written
atomically -- temp file, fsync, rename, fsync of the folder -- so a crash or
power cut loses at most the sample being written)::

    DIR/session.yaml              setup (eye-in-hand | eye-to-hand), target, intrinsics, devices,
                                  initial guess, config
    DIR/samples/sample_000.png    the image as captured (RGB or mono, lossless)
    DIR/samples/sample_000.yaml   q (rad), T_base_flange (m), times, detection summary
    DIR/hand_eye.yaml             result of the last solve (previous ones kept as .bak-*);
                                  DIR/eye_to_hand.yaml for an eye-to-hand session
    DIR/report.txt                human summary of the last solve

A sample counts once its YAML exists (written after its image); an image
without YAML is reported as incomplete and ignored.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from pydantic import ValidationError

from calibration.eye_to_hand import MAX_CAMERA_DISTANCE_M, EyeToHandResult
from calibration.handeye import HandEyeResult
from calibration.handeye_inputs import Thresholds
from calibration.sample_file import SampleFileError, read_sample, read_yaml_mapping
from calibration.target import TargetSpec, validation_text
from drivers.intrinsics_file import intrinsics_from_dict, intrinsics_to_dict
from drivers.transforms import validate_T
from drivers.types import DeviceInfo, Intrinsics

__all__ = [
    "EYE_TO_HAND_FORMAT",
    "FILE_FORMAT",
    "SESSION_FORMAT",
    "CalibrationSession",
    "HandEyeCalibration",
    "HandEyeFileError",
    "SessionError",
    "SessionSample",
    "SessionScan",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_hand_eye_file",
    "eye_to_hand_document",
    "hand_eye_document",
    "intrinsics_from_dict",
    "intrinsics_to_dict",
    "load_hand_eye",
    "save_hand_eye",
]

FILE_FORMAT = "rgbd-servo/hand-eye"
EYE_TO_HAND_FORMAT = "rgbd-servo/eye-to-hand"
SESSION_FORMAT = "rgbd-servo/hand-eye-session"
VERSION = 1
#: Largest plausible camera offset from the flange (m); same rule as ``servo_app.config``.
MAX_TRANSLATION_M = 0.5
#: Tolerance on max |R^T R - I| of a rotation read from text.
ROTATION_TOL = 1e-4
#: Residual keys every calibrated file must carry, and the threshold each is held to.
REQUIRED_RESIDUALS: dict[str, str] = {
    "consistency_rms_mm": "max_consistency_mm",
    "consistency_rms_deg": "max_consistency_deg",
    "reprojection_rms_px": "max_reprojection_px",
}
#: Limits of a file that records none (older files): the spread a Panda's FK error allows.
FALLBACK_LIMITS: dict[str, float] = {"max_consistency_mm": 5.0, "max_consistency_deg": 1.0}
OPTIONAL_RESIDUALS: dict[str, str] = {
    "std_translation_mm": "max_std_mm",
    "std_rotation_deg": "max_std_deg",
}
#: The focal lengths' share of each 1-sigma (recorded beside it): more poses do not shrink it, so
#: the limit holds the rest, as the solver's verdict does.
FOCAL_SHARE: dict[str, str] = {
    "std_translation_mm": "focal_translation_mm",
    "std_rotation_deg": "focal_rotation_deg",
}


# =============================================================================
# Atomic files
# =============================================================================
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that it is either absent/old or complete (never partial)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _backup(path: Path) -> Path | None:
    """Rename an existing ``path`` to ``path.bak-<UTC time>`` (never overwrite a result)."""
    if not path.exists():
        return None
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    dest = path.with_name(f"{path.name}.bak-{stamp}")
    os.replace(path, dest)
    _fsync_dir(path.parent)
    return dest


# =============================================================================
# YAML helpers
# =============================================================================
class _Dumper(yaml.SafeDumper):
    """Block mappings; flat lists of scalars (matrix rows, q) inline."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flat = all(not isinstance(x, (list, dict, tuple)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(tuple, _represent_list)


def _to_yaml(data: Mapping[str, Any], header: str = "") -> str:
    body = yaml.dump(dict(data), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=120)
    return (header if header.endswith("\n") or not header else header + "\n") + body


def _plain(x: Any) -> Any:
    """numpy scalars/arrays -> Python floats/lists (finite floats stay exact; NaN -> None)."""
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.tolist()]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _matrix(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)]


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _device_dict(info: DeviceInfo | None) -> dict[str, str] | None:
    if info is None:
        return None
    return {"backend": info.backend, "model": info.model, "serial": info.serial, "firmware": info.firmware}


# =============================================================================
# Hand-eye file
# =============================================================================
class HandEyeFileError(ValueError):
    """A hand-eye file that cannot be used; ``problems`` lists every reason."""

    def __init__(self, path: str | Path, problems: Sequence[str]) -> None:
        self.path = str(path)
        self.problems = tuple(problems)
        super().__init__(f"hand-eye file {path}: " + "; ".join(self.problems))


@dataclass(frozen=True)
class HandEyeCalibration:
    """A loaded hand-eye file: ``T_flange_camera`` (4x4, m) plus everything else in it."""

    T_flange_camera: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def calibrated(self) -> bool:
        return self.metadata.get("calibrated") is True

    @property
    def residuals(self) -> dict[str, Any]:
        r = self.metadata.get("residuals")
        return dict(r) if isinstance(r, Mapping) else {}

    @property
    def intrinsics(self) -> Intrinsics | None:
        d = self.metadata.get("intrinsics")
        return intrinsics_from_dict(d) if isinstance(d, Mapping) else None

    @property
    def camera_serial(self) -> str | None:
        cam = self.metadata.get("camera")
        return str(cam["serial"]) if isinstance(cam, Mapping) and cam.get("serial") else None


def hand_eye_document(
    result: HandEyeResult,
    *,
    intrinsics: Intrinsics | None = None,
    camera: DeviceInfo | None = None,
    robot: DeviceInfo | None = None,
    target: TargetSpec | None = None,
    session: str | Path | None = None,
    date: str | None = None,
) -> dict[str, Any]:
    """The YAML document (plain data) of a calibration result; see the module doc for the keys."""
    from servo_app import __version__

    th = result.thresholds
    doc: dict[str, Any] = {
        "format": FILE_FORMAT,
        "version": VERSION,
        "T_flange_camera": _matrix(result.T_flange_camera),
        "calibrated": True,
        "method": result.method,
        "date": date or _now_iso(),
        "n_poses": int(result.n_poses),
        "n_excluded": len(result.excluded),
        "residuals": _plain(result.residuals()),
        "thresholds": {
            "max_consistency_mm": round(result.consistency_limit_mm, 4),
            "max_consistency_deg": round(result.consistency_limit_deg, 5),
            "max_reprojection_px": th.max_reprojection_px,
            "max_std_mm": th.max_std_mm,
            "max_std_deg": th.max_std_deg,
        },
        "verdict": "ok" if result.ok else "not ok: " + "; ".join(result.problems),
        "camera": _device_dict(camera),
        "intrinsics": intrinsics_to_dict(intrinsics) if intrinsics is not None else None,
        "robot": _device_dict(robot),
        "target": target.model_dump() if target is not None else None,
        "T_base_target": _matrix(result.T_base_target),
        "methods": {
            r.name: (
                {
                    "consistency_rms_mm": round(r.consistency.rms_mm, 4),
                    "consistency_rms_deg": round(r.consistency.rms_deg, 5),
                }
                if r.ok and r.consistency is not None
                else {"error": r.error}
            )
            for r in result.methods
        },
        "per_pose": [
            _plain(
                {
                    "label": p.label,
                    "reprojection_px": round(p.reprojection_rms_px, 4)
                    if math.isfinite(p.reprojection_rms_px)
                    else None,
                    "translation_mm": round(p.translation_mm, 4),
                    "rotation_deg": round(p.rotation_deg, 5),
                    "outlier": p.outlier,
                    "excluded": p.excluded,
                }
            )
            for p in result.per_pose
        ],
        "warnings": list(result.warnings),
        "session": str(Path(session).resolve()) if session is not None else None,
        "software": {"opencv": cv2.__version__, "rgbd_servo": __version__},
    }
    return {k: v for k, v in doc.items() if v is not None}


#: Keys of the swapped (eye-in-hand) solve renamed in an eye-to-hand document.
_EYE_TO_HAND_KEYS = {"T_flange_camera": "T_base_camera", "T_base_target": "T_flange_target"}


def eye_to_hand_document(result: EyeToHandResult, **kwargs: Any) -> dict[str, Any]:
    """The YAML document of an eye-to-hand result (keys of :func:`hand_eye_document`, renamed: see
    the module doc); ``kwargs`` as for :func:`hand_eye_document`."""
    doc = hand_eye_document(result.hand_eye, **kwargs)
    out: dict[str, Any] = {}
    for key, value in doc.items():
        if key == "format":
            out[key], out["setup"] = EYE_TO_HAND_FORMAT, "eye-to-hand"
            continue
        if key == "warnings":
            value = [_rename(w) for w in value]
        elif key == "verdict":
            value = _rename(value)
        out[_EYE_TO_HAND_KEYS.get(key, key)] = value
    return out


def _rename(text: str) -> str:
    for a, b in _EYE_TO_HAND_KEYS.items():
        text = text.replace(a, b)
    return text


_HEADER = (
    "# rgbd-servo hand-eye calibration (eye-in-hand): T_flange_camera is the pose of the camera\n"
    "# optical frame in the Panda flange frame (panda_link8), 4x4, metres. Written by\n"
    "# 'rgbd-servo calibrate'; check it with 'rgbd-servo calibrate check FILE'.\n"
)


_EYE_TO_HAND_HEADER = (
    "# rgbd-servo eye-to-hand calibration: T_base_camera is the pose of the FIXED camera's optical\n"
    "# frame in the robot base frame (panda_link0), 4x4, metres; T_flange_target is the board on the\n"
    "# flange (panda_link8). A point p_camera seen by that camera is T_base_camera @ p_camera in the\n"
    "# base frame. Written by 'rgbd-servo calibrate --eye-to-hand'; not a hand_eye.file (that needs\n"
    "# the T_flange_camera of a camera on the flange).\n"
)


def save_hand_eye(path: str | Path, document: Mapping[str, Any], *, backup: bool = True) -> Path:
    """Write a hand-eye document atomically; an existing file is kept as ``<name>.bak-<time>``.

    An eye-to-hand document (:func:`eye_to_hand_document`) is written with its own header; both
    are checked first (:class:`HandEyeFileError`)."""
    path = Path(path)
    problems = _document_problems(document, require_calibrated=False, thresholds=None)
    if problems:
        raise HandEyeFileError(path, problems)
    header = _EYE_TO_HAND_HEADER if document.get("format") == EYE_TO_HAND_FORMAT else _HEADER
    text = _to_yaml(_plain(document), header)
    if backup:
        _backup(path)
    return atomic_write_text(path, text)


def _read_document(path: Path) -> tuple[dict[str, Any] | None, list[str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, [f"file not found: {path} (run 'rgbd-servo calibrate' to create it)"]
    except IsADirectoryError:
        return None, [f"{path} is a directory; expected a YAML file"]
    except (OSError, UnicodeDecodeError) as exc:
        return None, [f"cannot read {path}: {exc}"]
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        return None, [f"not valid YAML{where}: {getattr(exc, 'problem', exc)}"]
    if not isinstance(data, dict):
        return None, [f"expected a mapping with key T_flange_camera, got {type(data).__name__}"]
    return data, []


def _matrix_problems(
    value: Any, key: str, max_translation_m: float | None
) -> tuple[np.ndarray | None, list[str]]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None, [f"{key}: expected a 4x4 matrix of numbers, got {value!r:.80}"]
    if arr.shape != (4, 4):
        return None, [f"{key}: expected a 4x4 matrix, got shape {arr.shape}"]
    try:
        validate_T(arr, key, tol=ROTATION_TOL)
    except ValueError as exc:
        return None, [str(exc)]
    if max_translation_m is not None:
        norm = float(np.linalg.norm(arr[:3, 3]))
        if norm > max_translation_m:
            return None, [
                f"{key}: translation is {norm:.3f} m long; expected under {max_translation_m} m "
                "(translations are in metres, not millimetres)"
            ]
    return arr, []


def _document_problems(
    doc: Mapping[str, Any], *, require_calibrated: bool, thresholds: Thresholds | None
) -> list[str]:
    problems: list[str] = []
    eye_to_hand = doc.get("format") == EYE_TO_HAND_FORMAT
    key, limit = (
        ("T_base_camera", MAX_CAMERA_DISTANCE_M) if eye_to_hand else ("T_flange_camera", MAX_TRANSLATION_M)
    )
    if key not in doc:
        return [f"required key {key} is missing (keys present: {', '.join(map(str, doc)) or 'none'})"]
    _, errs = _matrix_problems(doc[key], key, limit)
    problems += errs
    if "format" in doc and doc["format"] not in (FILE_FORMAT, EYE_TO_HAND_FORMAT):
        problems.append(f"format: got {doc['format']!r}; expected {FILE_FORMAT!r} or {EYE_TO_HAND_FORMAT!r}")
    if "version" in doc and doc["version"] != VERSION:
        problems.append(f"version: got {doc['version']!r}; this software reads version {VERSION}")
    if "intrinsics" in doc:
        if not isinstance(doc["intrinsics"], Mapping):
            problems.append("intrinsics: expected a mapping of fx, fy, cx, cy, width, height, model, coeffs")
        else:
            try:
                intrinsics_from_dict(doc["intrinsics"])
            except ValueError as exc:
                problems.append(str(exc))
    if not require_calibrated:
        return problems
    th = thresholds or Thresholds()
    if doc.get("calibrated") is not True:
        problems.append(
            f"calibrated: got {doc.get('calibrated')!r}; the file holds a nominal value "
            f"({doc.get('method', 'no method')}), not a calibration: run 'rgbd-servo calibrate'"
        )
        return problems
    if not isinstance(doc.get("method"), str) or not doc["method"]:
        problems.append("method: missing; expected the solver name")
    date = doc.get("date")
    if isinstance(date, _dt.datetime):  # YAML may parse an unquoted timestamp
        date = date.isoformat()
    try:
        _dt.datetime.fromisoformat(str(date))
    except ValueError:
        problems.append(f"date: got {date!r}; expected an ISO 8601 date-time")
    n = doc.get("n_poses")
    if not isinstance(n, int) or isinstance(n, bool):
        problems.append(f"n_poses: got {n!r}; expected an integer")
    elif n < th.min_poses:
        problems.append(f"n_poses: {n} poses is fewer than {th.min_poses}: recalibrate with more poses")
    res = doc.get("residuals")
    if not isinstance(res, Mapping):
        problems.append("residuals: missing; expected consistency (mm, deg) and reprojection (px) residuals")
        return problems
    for key, limit_name in (*REQUIRED_RESIDUALS.items(), *OPTIONAL_RESIDUALS.items()):
        value = res.get(key)
        limit = getattr(th, limit_name)
        if limit is None:  # the noise-model limit the solve recorded, else the fallback
            recorded = doc.get("thresholds")
            rec = recorded.get(limit_name) if isinstance(recorded, Mapping) else None
            ok_rec = isinstance(rec, (int, float)) and not isinstance(rec, bool) and math.isfinite(rec)
            limit = float(rec) if ok_rec else FALLBACK_LIMITS[limit_name]
        if value is None:
            if key in REQUIRED_RESIDUALS:
                problems.append(f"residuals.{key}: missing")
            continue
        if (
            not isinstance(value, (int, float))
            or isinstance(value, bool)
            or not math.isfinite(value)
            or value < 0
        ):
            problems.append(f"residuals.{key}: got {value!r}; expected a number >= 0")
        elif (part := _from_poses(value, res.get(FOCAL_SHARE.get(key, "")))) > limit:
            share = f" ({part:.4g} from the poses, the focal share left out)" if part != value else ""
            problems.append(
                f"residuals.{key}: {value:g}{share} exceeds {limit:g}: the calibration is not accurate enough"
            )
    return problems


def _from_poses(value: float, focal: Any) -> float:
    """A 1-sigma without its recorded focal-length share (in quadrature); ``value`` when none is."""
    ok = isinstance(focal, (int, float)) and not isinstance(focal, bool) and math.isfinite(focal)
    return math.sqrt(max(value**2 - float(focal) ** 2, 0.0)) if ok else value


def load_hand_eye(path: str | Path, *, require_calibrated: bool = False) -> HandEyeCalibration:
    """Read a hand-eye file. Raises :class:`HandEyeFileError` listing every problem."""
    path = Path(path)
    doc, problems = _read_document(path)
    if doc is not None:
        problems = _setup_problems(doc, "eye-in-hand") or _document_problems(
            doc, require_calibrated=require_calibrated, thresholds=None
        )
    if problems or doc is None:
        raise HandEyeFileError(path, problems)
    T = np.asarray(doc["T_flange_camera"], dtype=np.float64)
    meta = {k: v for k, v in doc.items() if k != "T_flange_camera"}
    return HandEyeCalibration(T, meta, path)


def _setup_problems(doc: Mapping[str, Any], setup: str | None) -> list[str]:
    """Why ``doc`` is not a calibration of ``setup`` (None = either kind; [] when it is)."""
    kind = "eye-to-hand" if doc.get("format") == EYE_TO_HAND_FORMAT else "eye-in-hand"
    if setup is None or setup == kind:
        return []
    if kind == "eye-to-hand":
        return [
            "holds an eye-to-hand calibration (T_base_camera of a fixed camera), not the eye-in-hand "
            "T_flange_camera of a camera on the flange"
        ]
    return ["holds an eye-in-hand calibration (T_flange_camera), not an eye-to-hand T_base_camera"]


def check_hand_eye_file(
    path: str | Path,
    *,
    setup: str | None = "eye-in-hand",
    require_calibrated: bool = True,
    thresholds: Thresholds | None = None,
    intrinsics: Intrinsics | None = None,
    camera_serial: str | None = None,
    intrinsics_tolerance: float = 0.01,
) -> list[str]:
    """Problems that make a hand-eye file unfit for servoing (empty list = usable).

    Checks: readable YAML mapping; a calibration of ``setup`` (``eye-in-hand``: what the servo
    needs; ``eye-to-hand``; None: either); ``T_flange_camera`` a rigid 4x4 with a
    translation under 0.5 m (eye-to-hand: ``T_base_camera``, under 3 m); and, with
    ``require_calibrated``, that it is a real calibration (``calibrated: true``, method,
    date, ``n_poses`` >= the minimum) whose residuals are within ``thresholds`` (the project defaults,
    not the file's own). With ``intrinsics``/``camera_serial`` of the camera
    about to be used, it must also match the camera the calibration was made
    with (same resolution, focal lengths and principal point within
    ``intrinsics_tolerance``, relative).
    """
    path = Path(path)
    doc, problems = _read_document(path)
    if doc is None:
        return problems
    problems = _setup_problems(doc, setup)
    if problems:
        return problems
    problems = _document_problems(doc, require_calibrated=require_calibrated, thresholds=thresholds)
    if intrinsics is not None:
        stored = doc.get("intrinsics")
        if not isinstance(stored, Mapping):
            problems.append(
                "intrinsics: missing; cannot tell which camera mode the calibration was made with"
            )
        else:
            with contextlib.suppress(ValueError):  # a malformed mapping is already reported
                problems += _intrinsics_mismatch(
                    intrinsics_from_dict(stored), intrinsics, intrinsics_tolerance
                )
    if camera_serial is not None:
        cam = doc.get("camera")
        serial = (
            str(cam.get("serial")) if isinstance(cam, Mapping) and cam.get("serial") is not None else None
        )
        if serial is None:
            problems.append(f"camera.serial: missing; expected {camera_serial!r} (the attached camera)")
        elif serial != str(camera_serial):
            problems.append(
                f"camera.serial: calibrated with camera {serial!r} "
                f"but the attached camera is {camera_serial!r}"
            )
    return problems


def _intrinsics_mismatch(stored: Intrinsics, now: Intrinsics, tol: float) -> list[str]:
    if (stored.width, stored.height) != (now.width, now.height):
        return [
            f"intrinsics: calibrated at {stored.width}x{stored.height} but the camera streams "
            f"{now.width}x{now.height}"
        ]
    out = []
    for name in ("fx", "fy", "cx", "cy"):
        a, b = getattr(stored, name), getattr(now, name)
        scale = max(abs(b), now.width if name.startswith("c") else 1.0)
        if abs(a - b) > tol * scale:
            out.append(f"intrinsics.{name}: calibrated with {a:.2f} px but the camera reports {b:.2f} px")
    return out


# =============================================================================
# Session folder
# =============================================================================
class SessionError(ValueError):
    """A session folder that cannot be opened (one line naming the file and the reason)."""


@dataclass(frozen=True)
class SessionSample:
    """One recorded pose: image file, joints (rad), flange pose (m) and extra metadata."""

    index: int
    label: str
    image_path: Path
    q: np.ndarray
    T_base_flange: np.ndarray
    meta: dict[str, Any]


@dataclass(frozen=True)
class SessionScan:
    """Result of checking a session's sample files: usable samples, skipped (label, why), warnings."""

    samples: list[SessionSample]
    skipped: list[tuple[str, str]]
    warnings: list[str]


def _encode_png(image: np.ndarray) -> bytes:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif img.ndim != 2:
        raise ValueError(f"expected an HxW or HxWx3 image, got shape {img.shape}")
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


class CalibrationSession:
    """A folder of recorded calibration samples (see the module doc).

    Create with :meth:`create` (new or resumed) or :meth:`open` (existing).
    """

    SAMPLES = "samples"
    META = "session.yaml"
    RESULT = "hand_eye.yaml"
    RESULT_EYE_TO_HAND = "eye_to_hand.yaml"
    REPORT = "report.txt"

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        self.meta = meta
        self.target = TargetSpec(**meta["target"])
        self.intrinsics = intrinsics_from_dict(meta["intrinsics"])

    # -- lifecycle -----------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | Path,
        *,
        target: TargetSpec,
        intrinsics: Intrinsics,
        camera: DeviceInfo | None = None,
        robot: DeviceInfo | None = None,
        extra: Mapping[str, Any] | None = None,
        resume: bool = False,
    ) -> CalibrationSession:
        """Start a session in ``path`` (created). With ``resume``, an existing session with the
        same target and intrinsics is continued; otherwise an existing one is an error."""
        path = Path(path)
        meta_path = path / cls.META
        if meta_path.exists():
            if not resume:
                raise FileExistsError(
                    f"{path} already holds a calibration session; use another folder or resume it"
                )
            session = cls.open(path)
            if session.target != target:
                raise ValueError(
                    f"cannot resume {path}: it was recorded with another target ({session.target.describe()})"
                )
            if _intrinsics_mismatch(session.intrinsics, intrinsics, 1e-6):
                raise ValueError(f"cannot resume {path}: it was recorded with other intrinsics")
            return session
        meta = {
            "format": SESSION_FORMAT,
            "version": VERSION,
            "created": _now_iso(),
            "target": target.model_dump(),
            "intrinsics": intrinsics_to_dict(intrinsics),
            "camera": _device_dict(camera),
            "robot": _device_dict(robot),
            **_plain(dict(extra or {})),
        }
        (path / cls.SAMPLES).mkdir(parents=True, exist_ok=True)
        atomic_write_text(meta_path, _to_yaml(meta, "# rgbd-servo hand-eye calibration session"))
        return cls(path, meta)

    @classmethod
    def open(
        cls,
        path: str | Path,
        *,
        target: TargetSpec | None = None,
        intrinsics: Intrinsics | None = None,
    ) -> CalibrationSession:
        """Open an existing session folder.

        ``target``/``intrinsics`` replace the recorded ones (a board recorded with the wrong
        spec, or a ``session.yaml`` that is damaged: with both given, a garbled one is
        skipped). Raises :class:`SessionError` (a ``ValueError``) or ``FileNotFoundError``
        with one line saying what is wrong.
        """
        path = Path(path)
        meta_path = path / cls.META
        if not path.is_dir():
            raise FileNotFoundError(f"{path}: no such session folder")
        if not meta_path.is_file():
            raise FileNotFoundError(f"{path} is not a calibration session (no {cls.META})")
        try:
            meta = read_yaml_mapping(meta_path, "the session's target and intrinsics")
            if meta.get("format") != SESSION_FORMAT:
                raise SampleFileError(
                    f"{cls.META}: format is {meta.get('format')!r}, expected {SESSION_FORMAT!r}"
                )
        except SampleFileError as exc:
            if target is None or intrinsics is None:
                raise SessionError(
                    f"{meta_path}: {str(exc).removeprefix(cls.META + ': ')} "
                    "(give --board FILE and --intrinsics FILE to solve without it)"
                ) from None
            meta = {"format": SESSION_FORMAT, "version": VERSION, "warning": f"{meta_path}: {exc}"}
        if target is not None:
            meta = {**meta, "target": target.model_dump()}
        if intrinsics is not None:
            meta = {**meta, "intrinsics": intrinsics_to_dict(intrinsics)}
        for key in ("target", "intrinsics"):
            if not isinstance(meta.get(key), Mapping):
                raise SessionError(f"{meta_path}: missing {key} (expected a mapping)")
        try:
            return cls(path, meta)
        except ValidationError as exc:
            raise SessionError(f"{meta_path}: target: {validation_text(exc)}") from None
        except (TypeError, ValueError) as exc:
            raise SessionError(f"{meta_path}: {exc}") from None

    # -- samples -------------------------------------------------------------
    @property
    def samples_dir(self) -> Path:
        return self.path / self.SAMPLES

    def _next_index(self) -> int:
        used = [
            int(p.stem.split("_")[-1])
            for p in self.samples_dir.glob("sample_*.*")
            if p.stem.split("_")[-1].isdigit()
        ]
        return max(used, default=-1) + 1

    def add_sample(
        self,
        image: np.ndarray,
        q: np.ndarray,
        T_base_flange: np.ndarray,
        extra: Mapping[str, Any] | None = None,
    ) -> SessionSample:
        """Record one sample now: the image, then its YAML (q rad, T_base_flange m, ``extra``)."""
        T = validate_T(T_base_flange, "T_base_flange")
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(q)):
            raise ValueError(f"q must be finite, got {q}")
        index = self._next_index()
        label = f"sample_{index:03d}"
        image_path = self.samples_dir / f"{label}.png"
        atomic_write_bytes(image_path, _encode_png(image))
        meta = {
            "index": index,
            "image": image_path.name,
            "captured": _now_iso(),
            "q": [float(v) for v in q],
            "T_base_flange": _matrix(T),
            **_plain(dict(extra or {})),
        }
        atomic_write_text(self.samples_dir / f"{label}.yaml", _to_yaml(meta))
        return SessionSample(index, label, image_path, q, T, meta)

    def annotate(self, sample: SessionSample, extra: Mapping[str, Any]) -> SessionSample:
        """Add keys (e.g. the detection summary) to a sample's YAML (atomic rewrite; q and pose kept)."""
        protected = {"index", "image", "q", "T_base_flange", "captured"} & set(extra)
        if protected:
            raise ValueError(f"cannot overwrite recorded sample data: {sorted(protected)}")
        meta = {**sample.meta, **_plain(dict(extra))}
        atomic_write_text(self.samples_dir / f"{sample.label}.yaml", _to_yaml(meta))
        return SessionSample(
            sample.index, sample.label, sample.image_path, sample.q, sample.T_base_flange, meta
        )

    def samples(self) -> list[SessionSample]:
        """The usable samples in index order (see :meth:`scan` for the files it skips and why)."""
        return self.scan().samples

    def scan(self) -> SessionScan:
        """Every sample file checked: the usable samples, and each skipped file with a one-line reason.

        A sample is skipped (never an exception) when its YAML is garbled, empty or lacks a key,
        its pose is not rigid, or its image is missing; an image without YAML is an interrupted
        capture. A pose whose rotation is a little off orthonormal is re-orthonormalised with a
        warning (:mod:`calibration.sample_file`).
        """
        out: list[SessionSample] = []
        skipped: list[tuple[str, str]] = []
        warnings: list[str] = []
        if not self.samples_dir.is_dir():
            return SessionScan([], [(self.SAMPLES, f"{self.samples_dir}: no samples folder")], [])
        for p in self.incomplete():
            skipped.append(
                (
                    p.stem,
                    f"{self.SAMPLES}/{p.with_suffix('.yaml').name} missing: image without pose data "
                    "(interrupted capture?)",
                )
            )
        for yml in sorted(self.samples_dir.glob("sample_*.yaml")):
            try:
                values = read_sample(yml)
            except SampleFileError as exc:
                skipped.append((yml.stem, f"{self.SAMPLES}/{exc}"))
                continue
            if not values.image.is_file():
                skipped.append(
                    (yml.stem, f"{self.SAMPLES}/{values.image.name} missing (named by {yml.name})")
                )
                continue
            warnings += [f"{self.SAMPLES}/{w}" for w in values.warnings]
            index = values.meta.get("index")
            if not isinstance(index, int) or isinstance(index, bool):
                digits = yml.stem.split("_")[-1]
                index = int(digits) if digits.isdigit() else len(out)
            out.append(
                SessionSample(index, yml.stem, values.image, values.q, values.T_base_flange, values.meta)
            )
        skipped.sort(key=lambda item: item[0])
        return SessionScan(out, skipped, warnings)

    def incomplete(self) -> list[Path]:
        """Images without a sample YAML (a capture interrupted between the two writes)."""
        return [
            p for p in sorted(self.samples_dir.glob("sample_*.png")) if not p.with_suffix(".yaml").exists()
        ]

    def load_image(self, sample: SessionSample) -> np.ndarray:
        """The sample's image as captured (RGB HxWx3 or mono HxW, uint8)."""
        try:
            img = cv2.imread(str(sample.image_path), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            img = None
        if img is None or img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise ValueError(f"{self.SAMPLES}/{sample.image_path.name}: cannot decode the image")
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img

    # -- results -------------------------------------------------------------
    def write_report(self, report: str) -> Path:
        """Save a solve report in the session (the previous one kept as .bak-*)."""
        _backup(self.path / self.REPORT)
        return atomic_write_text(self.path / self.REPORT, report if report.endswith("\n") else report + "\n")

    def write_result(self, document: Mapping[str, Any], report: str) -> Path:
        """Save the solve's calibration file (``hand_eye.yaml``, or ``eye_to_hand.yaml`` for an
        eye-to-hand document) and report in the session (older ones kept as .bak-*)."""
        self.write_report(report)
        name = self.RESULT_EYE_TO_HAND if document.get("format") == EYE_TO_HAND_FORMAT else self.RESULT
        return save_hand_eye(self.path / name, document)
