"""Typed run configuration loaded from YAML (``config/*.yaml``).

One YAML file describes a whole run: which device backends to use and their
parameters, the target block, the hand-eye transform, the perception and servo
tunables and the run settings. Validation happens in two phases, both before
any device is opened:

1. the schema (this module's pydantic models: types, ranges, unknown keys);
2. cross references: each device section's ``params`` against its backend's
   ``Params`` model (``drivers.registry``; backend *modules* are imported but
   never their vendor libraries), the ``sim`` section against
   ``drivers.mujoco.world.WorldParams``, the hand-eye file, and rules that
   span sections (e.g. a real Panda needs ``run.clock: realtime``).

Any problem raises one :class:`ConfigError` (a ``ValueError``) whose message
names the file, the dotted key path (``robot.params.ip``,
``servo.gain.lambda0``), the line, the bad value and what is expected.

Units are SI everywhere (m, rad, s, Hz); key names carry the unit where it is
not obvious (``rotation_tol_rad``, ``stale_frame_s``).

Usage::

    cfg = load_config("config/lab.yaml")
    camera = cfg.camera.create(context)        # SR300Camera(validated params, context)
    T_flange_camera = cfg.hand_eye.T           # 4x4 float64
    lam = cfg.servo.gain.value(err_norm)       # adaptive gain, 1/s
"""

from __future__ import annotations

import copy
import difflib
import importlib
import json
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    Strict,
    StrictBool,
    StrictStr,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo

from drivers import registry
from drivers.device import BackendContext, BackendParams, Device
from drivers.transforms import T_from_xyz_rpy
from drivers.types import DEFAULT_TARGET, PANDA_CARTESIAN_LIMITS, PANDA_LIMITS, BoxTarget, RobotLimits

__all__ = [
    "AGVSection",
    "AppConfig",
    "CameraSection",
    "ConfigError",
    "DeviceSection",
    "GainConfig",
    "HandEyeConfig",
    "HsvConfig",
    "PerceptionConfig",
    "PidConfig",
    "Problem",
    "RobotSection",
    "RunConfig",
    "ServoConfig",
    "TargetConfig",
    "apply_overrides",
    "default_config_path",
    "dump_config",
    "load_config",
    "load_yaml",
    "parse_config",
    "parse_override",
]

#: Robot backends that drive a real arm (stricter rules apply to them).
REAL_ROBOT_BACKENDS = frozenset({"panda", "fr3"})
#: Camera backends without a depth stream.
COLOUR_ONLY_CAMERAS = frozenset({"basler"})
#: Where the model of the ``sim`` section lives, tried in order ("module:Class").
#: ``drivers.mujoco.params`` holds it without importing MuJoCo; ``drivers.mujoco.world``
#: re-exports it.
SIM_PARAMS_TARGETS: tuple[str, ...] = (
    "drivers.mujoco.params:WorldParams",
    "drivers.mujoco.world:WorldParams",
)
#: Maximum plausible camera offset from the flange (m) for a hand-eye transform.
HAND_EYE_MAX_TRANSLATION_M = 0.5
#: Tolerance on max |R^T R - I| for a rotation part read from YAML.
ROTATION_TOL = 1e-4

# Strict scalars: no silent "1.0" -> 1.0 or 1 -> True conversions from YAML.
Float = Annotated[float, Strict()]
Int = Annotated[int, Strict()]


# =============================================================================
# Errors
# =============================================================================
@dataclass(frozen=True)
class Problem:
    """One thing wrong with a config.

    ``path`` is the dotted key path (``""`` for the whole document), ``line``
    the 1-based line in the file when known, ``message`` what was found and
    what is expected.
    """

    path: str
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = self.path or "<document>"
        if self.line is not None:
            where += f" (line {self.line})"
        return f"{where}: {self.message}"


class ConfigError(ValueError):
    """An invalid config file; the message lists every problem found."""

    def __init__(self, source: str, problems: Sequence[Problem]):
        self.source = source
        self.problems: tuple[Problem, ...] = tuple(problems)
        super().__init__(self._format())

    @property
    def paths(self) -> list[str]:
        """Dotted key paths of the problems (for tests and tooling)."""
        return [p.path for p in self.problems]

    def _format(self) -> str:
        if len(self.problems) == 1:
            return f"invalid config {self.source}: {self.problems[0]}"
        lines = [f"invalid config {self.source} ({len(self.problems)} problems):"]
        lines += [f"  - {p}" for p in self.problems]
        return "\n".join(lines)


# =============================================================================
# YAML loading: duplicate keys and line numbers
# =============================================================================
Loc = tuple[str | int, ...]


def _dotted(loc: Sequence[str | int]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


#: Most YAML nodes a config may expand to (guards against alias "bombs").
MAX_YAML_NODES = 100_000


class _NodeWalker:
    """Records the line of every key/item and reports duplicate keys and recursive aliases."""

    def __init__(self) -> None:
        self.lines: dict[Loc, int] = {}
        self.problems: list[Problem] = []
        self._active: set[int] = set()  # nodes on the current path (recursion check)
        self._count = 0

    def walk(self, node: yaml.Node, loc: Loc = ()) -> None:
        self._count += 1
        if self._count > MAX_YAML_NODES:
            raise _YamlTooBig(node.start_mark.line + 1)
        if id(node) in self._active:
            line = node.start_mark.line + 1
            self.problems.append(
                Problem(
                    _dotted(loc),
                    f"recursive alias (refers to itself, defined at line {line}); expected plain nested data",
                    line,
                )
            )
            return
        self._active.add(id(node))
        try:
            if isinstance(node, yaml.MappingNode):
                self._mapping(node, loc)
            elif isinstance(node, yaml.SequenceNode):
                for i, item in enumerate(node.value):
                    self.lines[(*loc, i)] = item.start_mark.line + 1
                    self.walk(item, (*loc, i))
        finally:
            self._active.discard(id(node))

    def _mapping(self, node: yaml.MappingNode, loc: Loc) -> None:
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                self.walk(value_node, loc)
                continue
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else id(key_node)
            line = key_node.start_mark.line + 1
            child = (*loc, key)
            if key in seen:
                self.problems.append(
                    Problem(
                        _dotted(child),
                        f"duplicate key {key!r} (first defined at line {seen[key]}); "
                        "expected each key once per mapping",
                        line,
                    )
                )
                continue
            seen[key] = line
            self.lines[child] = line
            self.walk(value_node, child)


class _YamlTooBig(Exception):
    def __init__(self, line: int) -> None:
        self.line = line


def _parse_yaml_text(text: str, source: str) -> tuple[Any, dict[Loc, int]]:
    """Parse YAML safely; return (data, line map). Raises ConfigError."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        walker = _NodeWalker()
        if node is not None:
            walker.walk(node)
        if walker.problems:
            raise ConfigError(source, walker.problems)
        lines = walker.lines
        data = loader.construct_document(node) if node is not None else None
    except _YamlTooBig as exc:
        raise ConfigError(
            source,
            [Problem("", f"document expands to more than {MAX_YAML_NODES} nodes (alias bomb?)", exc.line)],
        ) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        col = f", column {mark.column + 1}" if mark is not None else ""
        what = " ".join(str(s) for s in (exc.context, exc.problem) if s)
        raise ConfigError(
            source, [Problem("", f"not valid YAML at line {line}{col}: {what}", line)]
        ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, [Problem("", f"not valid YAML: {exc}")]) from None
    finally:
        loader.dispose()
    return data, lines


def _read_text(path: Path, source: str, key: str = "") -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, [Problem(key, f"file not found: {path}")]) from None
    except IsADirectoryError:
        raise ConfigError(source, [Problem(key, f"{path} is a directory; expected a YAML file")]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(source, [Problem(key, f"{path} is not UTF-8 text: {exc}")]) from None
    except OSError as exc:
        raise ConfigError(source, [Problem(key, f"cannot read {path}: {exc}")]) from None


def load_yaml(path: str | Path) -> tuple[Any, dict[Loc, int]]:
    """Read a YAML file with duplicate-key detection; return (data, line map).

    The line map takes a key path tuple (``("robot", "params", "ip")``) to its
    1-based line. Raises :class:`ConfigError` for a missing/unreadable file,
    a syntax error (with its line) or a duplicate key.
    """
    path = Path(path)
    return _parse_yaml_text(_read_text(path, str(path)), str(path))


# =============================================================================
# Value types
# =============================================================================
def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_matrix4(value: Any) -> tuple[tuple[float, ...], ...]:
    """Accept a 4x4 nested list/array of numbers, or ``{xyz: [m], rpy: [rad]}``.

    ``rpy`` (optional, default zeros) follows ``drivers.transforms.T_from_xyz_rpy``:
    R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    if isinstance(value, Mapping):
        extra = sorted(map(str, set(value) - {"xyz", "rpy"}))
        xyz, rpy = value.get("xyz"), value.get("rpy", (0.0, 0.0, 0.0))
        ok = not extra and all(
            isinstance(v, (list, tuple)) and len(v) == 3 and all(map(_is_number, v)) for v in (xyz, rpy)
        )
        if not ok:
            raise ValueError(
                f"got {_show(dict(value))}; expected a pose {{xyz: [x, y, z] (m), rpy: [roll, pitch, yaw] "
                "(rad, optional)}} or a 4x4 matrix"
            )
        value = T_from_xyz_rpy(np.asarray(xyz, dtype=float), np.asarray(rpy, dtype=float))
    rows = value.tolist() if isinstance(value, np.ndarray) else value
    ok = isinstance(rows, (list, tuple)) and len(rows) == 4
    ok = ok and all(isinstance(r, (list, tuple)) and len(r) == 4 for r in rows)
    ok = ok and all(_is_number(x) for r in rows for x in r)
    if not ok:
        shape = np.shape(rows) if isinstance(rows, (list, tuple)) else type(rows).__name__
        raise ValueError(
            f"got {_show(value)} (shape {shape}); expected a 4x4 homogeneous transform "
            "written as 4 rows of 4 numbers, or {xyz: [m], rpy: [rad]}"
        )
    T = np.asarray(rows, dtype=float)
    if not np.all(np.isfinite(T)):
        raise ValueError("got a matrix with NaN/inf entries; expected finite numbers")
    return tuple(tuple(float(x) for x in r) for r in T)


def rigid_transform_problem(T: np.ndarray, max_translation_m: float) -> str | None:
    """Why ``T`` is not a proper rigid transform (or None when it is one)."""
    T = np.asarray(T, dtype=float)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        return f"last row is {T[3].tolist()}; expected [0, 0, 0, 1]"
    R = T[:3, :3]
    dev = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if dev > ROTATION_TOL:
        return (
            f"rotation part is not orthonormal (max |R^T R - I| = {dev:.2g}, tolerance "
            f"{ROTATION_TOL:g}); expected a rotation matrix"
        )
    det = float(np.linalg.det(R))
    if det < 0:
        return f"rotation part has det(R) = {det:+.3f} (a reflection); expected a proper rotation, det +1"
    norm = float(np.linalg.norm(T[:3, 3]))
    if norm > max_translation_m:
        return (
            f"translation is {norm:.3f} m long; expected under {max_translation_m} m "
            "(translations are in metres, not millimetres)"
        )
    return None


def _rigid(max_translation_m: float):
    def check(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        why = rigid_transform_problem(np.asarray(value), max_translation_m)
        if why:
            raise ValueError(f"got a matrix that is not a rigid transform: {why}")
        return value

    return check


Matrix4 = Annotated[tuple[tuple[float, ...], ...], BeforeValidator(_as_matrix4)]
HandEyeMatrix = Annotated[Matrix4, AfterValidator(_rigid(HAND_EYE_MAX_TRANSLATION_M))]


def _in_front(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    z = value[2][3]
    if z <= 0.05:
        raise ValueError(
            f"got a desired pose with the block at z = {z} m; expected it in front of the camera "
            "(z > 0.05 m along the optical axis)"
        )
    return value


DesiredPoseMatrix = Annotated[Matrix4, AfterValidator(_rigid(2.0)), AfterValidator(_in_front)]


def _broadcast6(value: Any) -> Any:
    """A scalar gain means the same gain on all 6 twist components."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not value >= 0:  # also catches NaN
            raise ValueError(f"got {value}; expected a gain >= 0 (or a list of 6 gains >= 0)")
        return (value,) * 6
    return value


NonNeg = Annotated[float, Strict(), Field(ge=0)]
Gain6 = Annotated[tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg], BeforeValidator(_broadcast6)]


#: Desired pose default: block 0.3 m in front of the camera, its +z (top face)
#: facing the camera (object z = -camera z, object x = camera x): Rx(pi).
DEFAULT_T_CAMERADESIRED_OBJECT: tuple[tuple[float, ...], ...] = (
    (1.0, 0.0, 0.0, 0.0),
    (0.0, -1.0, 0.0, 0.0),
    (0.0, 0.0, -1.0, 0.3),
    (0.0, 0.0, 0.0, 1.0),
)


# =============================================================================
# Models
# =============================================================================
class _Model(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True, validate_default=True
    )


# -- devices ------------------------------------------------------------------
class DeviceSection(_Model):
    """A device: backend name from ``drivers.registry`` and its parameters.

    After :func:`parse_config`, ``params`` holds the backend's validated
    parameters with defaults filled in (as plain data) and :attr:`validated`
    the backend's ``Params`` object.
    """

    kind: ClassVar[registry.Kind]

    backend: StrictStr = Field(description="backend name in drivers.registry (e.g. mock, mujoco, sr300)")
    params: Annotated[dict[str, Any], BeforeValidator(lambda v: {} if v is None else v)] = Field(
        default_factory=dict, description="backend parameters, validated by the backend's Params model"
    )
    _validated: BackendParams | None = PrivateAttr(default=None)

    @field_validator("backend")
    @classmethod
    def _known_backend(cls, name: str) -> str:
        known = registry.names(cls.kind)
        if name not in known:
            hint = _suggest(name, known)
            raise ValueError(
                f"got {name!r}; expected one of the {cls.kind} backends: {', '.join(known)}{hint}"
            )
        return name

    @property
    def validated(self) -> BackendParams:
        """The backend's ``Params`` object (available after :func:`parse_config`)."""
        if self._validated is None:
            raise RuntimeError(f"{self.kind} section was not validated; build it with parse_config()")
        return self._validated

    def backend_class(self) -> type[Device]:
        """The backend class (imports its module, never its vendor library)."""
        return registry.resolve(self.kind, self.backend)

    def create(self, context: BackendContext | None = None) -> Device:
        """Construct (not open) the backend: ``cls(validated params, context)``."""
        return self.backend_class()(self.validated, context)


class CameraSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "camera"


class RobotSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "robot"


class AGVSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "agv"


# -- target -------------------------------------------------------------------
class TargetConfig(_Model):
    """The servo target: a rectangular block (see ``drivers.types.BoxTarget``)."""

    size_m: tuple[
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
    ] = Field(DEFAULT_TARGET.size, description="full edge lengths along object x, y, z, m")
    color_rgb: tuple[
        Annotated[int, Strict(), Field(ge=0, le=255)],
        Annotated[int, Strict(), Field(ge=0, le=255)],
        Annotated[int, Strict(), Field(ge=0, le=255)],
    ] = Field(DEFAULT_TARGET.color_rgb, description="sRGB colour of the faces, 0..255 each")
    symmetry: Literal["nearest_previous", "nearest_desired", "none"] = Field(
        "nearest_previous",
        description=(
            "which of the block's equivalent (symmetric) poses to report: the one nearest the previous "
            "estimate (falls back to the desired pose on the first frame), the one nearest the desired "
            "pose, or the raw registration result"
        ),
    )

    def box(self) -> BoxTarget:
        """The target as a ``drivers.types.BoxTarget``."""
        return BoxTarget(size=tuple(self.size_m), color_rgb=tuple(self.color_rgb))


# -- hand-eye -----------------------------------------------------------------
class HandEyeConfig(_Model):
    """Eye-in-hand transform ``T_flange_camera`` (camera optical frame in the flange frame, m).

    Give exactly one of ``file`` (a YAML file holding ``T_flange_camera`` plus
    any metadata; relative paths are resolved against the config file's
    directory) or an inline ``T_flange_camera``.
    """

    file: Path | None = Field(
        None,
        description="hand-eye YAML file with key T_flange_camera (4x4, m) and optional metadata; "
        "relative to the config file's directory",
    )
    T_flange_camera: HandEyeMatrix | None = Field(
        None, description="inline 4x4 pose of the camera optical frame in the flange frame, m"
    )
    _T: tuple[tuple[float, ...], ...] | None = PrivateAttr(default=None)
    _metadata: dict[str, Any] = PrivateAttr(default_factory=dict)

    @field_validator("file")
    @classmethod
    def _resolve_file(cls, value: Path | None, info: ValidationInfo) -> Path | None:
        return _resolve_config_relative(value, info)

    @model_validator(mode="after")
    def _exactly_one(self) -> HandEyeConfig:
        if (self.file is None) == (self.T_flange_camera is None):
            got = "neither" if self.file is None else "both"
            raise ValueError(f"got {got} of 'file' and 'T_flange_camera'; expected exactly one of them")
        if self.T_flange_camera is not None:
            self._T = self.T_flange_camera
        return self

    @property
    def T(self) -> np.ndarray:
        """``T_flange_camera`` as a 4x4 float64 array (a fresh copy)."""
        if self._T is None:
            raise RuntimeError("hand_eye file was not loaded; build the config with parse_config()")
        return np.array(self._T, dtype=np.float64)

    @property
    def metadata(self) -> dict[str, Any]:
        """Everything else in the hand-eye file (method, residuals, date...)."""
        return dict(self._metadata)


# -- perception ---------------------------------------------------------------
class SegmentationConfig(_Model):
    """Target segmentation (paper 1, eqs 1-5 and normalized cuts)."""

    method: Literal["ncut", "otsu"] = Field(
        "ncut", description="ncut = normalized cuts on the RGB-D feature; otsu = conventional binarization"
    )
    depth_weight: Float = Field(
        1.0, ge=0, le=100, description="λ of eq 5: weight of the depth feature vs colour (unitless)"
    )
    grid_px: Int = Field(
        8, ge=2, le=64, description="coarse grid cell / superpixel size for the cut graph, px"
    )
    feature_sigma: Float = Field(
        0.6, gt=0, le=100, description="affinity width on the eq-5 feature distance (feature units)"
    )
    spatial_radius_cells: Int = Field(
        3, ge=1, le=20, description="graph edges connect cells closer than this, grid cells"
    )
    max_ncut: Float = Field(
        0.25, gt=0, le=2, description="stop splitting a segment when its best Ncut value exceeds this"
    )
    min_mask_area_px: Int = Field(
        200, ge=1, description="smallest target mask accepted, px (smaller -> not found)"
    )


class IcpConfig(_Model):
    """Robust ICP against the block model (paper 1, eqs 12-13)."""

    huber_k_m: Float = Field(0.002, gt=0, le=0.05, description="Huber loss threshold k, m")
    max_iterations: Int = Field(30, ge=1, le=1000, description="maximum ICP iterations")
    max_correspondence_m: Float = Field(
        0.01, gt=0, le=0.2, description="maximum point-to-model correspondence distance, m"
    )
    voxel_m: Float = Field(
        0.002, ge=0, le=0.05, description="voxel size for cloud down-sampling, m (0 = none)"
    )
    ransac_fallback: StrictBool = Field(
        True, description="run global RANSAC registration when the model-aware initialisation fails"
    )


class TrackingConfig(_Model):
    """Tracking mode: reuse the previous pose and a region of interest."""

    enabled: StrictBool = Field(True, description="skip global work when the target was seen last frame")
    roi_margin_px: Int = Field(
        40, ge=0, le=2000, description="margin around the previous target's bounding box, px"
    )


class HsvConfig(_Model):
    """Hue-saturation colour classifier of ``perception.pipeline: hsv`` (paper 2).

    The target mask comes from an H-S classifier learned with ``rgbd-servo hsv-train``
    (``model_file``, class ``class_name``), or -- without a model file -- from a
    circle around ``target.color_rgb`` in the H-S plane. ``min_area_px`` is the
    smallest connected component kept (paper 2: th = 15 px). ``samples_per_class``
    and ``coverage`` are the training defaults of ``rgbd-servo hsv-train --config``.
    Relative ``model_file`` paths are resolved against the config file's directory;
    the file is read and checked when the config is loaded (before any device opens).
    """

    model_file: Path | None = Field(
        None,
        description="HS classifier JSON written by 'rgbd-servo hsv-train'; relative to the config file's "
        "directory; null = a circle around target.color_rgb",
    )
    class_name: StrictStr | None = Field(
        None, description="colour class of the model that is the target; null = the model's first class"
    )
    min_area_px: Int = Field(15, ge=1, description="smallest connected component kept as the target, px")
    samples_per_class: Int = Field(
        100, ge=1, le=100000, description="hsv-train default: random labelled samples drawn per colour class"
    )
    coverage: Float = Field(
        0.97,
        gt=0,
        le=1,
        description="hsv-train default: fraction of a class's training samples its H-S circle must cover",
    )
    _model: dict[str, Any] | None = PrivateAttr(default=None)

    @field_validator("model_file")
    @classmethod
    def _resolve_model_file(cls, value: Path | None, info: ValidationInfo) -> Path | None:
        return _resolve_config_relative(value, info)

    @field_validator("class_name")
    @classmethod
    def _class_needs_model(cls, value: str | None, info: ValidationInfo) -> str | None:
        if value is not None and info.data.get("model_file") is None:
            raise ValueError(
                f"got {value!r} without model_file; expected a model_file whose classes include it "
                "(or no class_name: the target-colour circle is used)"
            )
        return value

    def classifier_data(self) -> dict[str, Any] | None:
        """The checked ``HSClassifier.to_dict()`` data of ``model_file`` (None without one).

        Loaded by :func:`parse_config`; read now if this section was built otherwise.
        Raises :class:`ConfigError` naming the file for a missing or invalid model.
        """
        if self.model_file is None:
            return None
        if self._model is None:
            problems = _resolve_hsv_model(self, {})
            if problems:
                raise ConfigError(str(self.model_file), problems)
        return copy.deepcopy(self._model)


def _resolve_config_relative(value: Path | None, info: ValidationInfo) -> Path | None:
    """A file key's path: ``~`` expanded, relative ones joined to the config's ``base_dir``."""
    if value is None:
        return None
    base = (info.context or {}).get("base_dir")
    value = value.expanduser()
    if not value.is_absolute() and base is not None:
        value = Path(base) / value
    return value.resolve() if value.is_absolute() else value


class PlanarConfig(_Model):
    """Planar (colour-only) pose: MHD + simulated annealing, or PnP (paper 1, eqs 9-11)."""

    method: Literal["mhd_annealing", "pnp"] = Field("pnp", description="pose method for colour-only frames")
    anneal_maxiter: Int = Field(60, ge=1, le=100000, description="simulated-annealing global iterations")


class PerceptionConfig(_Model):
    """Which estimator runs and its tunables (issue 4)."""

    pipeline: Literal["rgbd", "planar", "traditional", "hsv"] = Field(
        "rgbd",
        description="rgbd = paper 1 RGB-D; planar = colour-only MHD/PnP; traditional = full-scene "
        "registration baseline; hsv = paper 2 HS classifier",
    )
    depth_min_m: Float = Field(0.1, ge=0, le=10, description="nearest valid depth, m")
    depth_max_m: Float = Field(1.5, gt=0, le=10, description="farthest valid depth, m")
    segmentation: SegmentationConfig = Field(default_factory=SegmentationConfig)
    icp: IcpConfig = Field(default_factory=IcpConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)
    hsv: HsvConfig = Field(default_factory=HsvConfig)
    planar: PlanarConfig = Field(default_factory=PlanarConfig)

    @field_validator("depth_max_m")
    @classmethod
    def _depth_range(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("depth_min_m")
        if low is not None and value <= low:
            raise ValueError(f"got {value}; expected a depth range with depth_max_m > depth_min_m ({low})")
        return value


# -- servo --------------------------------------------------------------------
class GainConfig(_Model):
    """PBVS gain λ: constant, or adaptive (ViSP-style).

    adaptive: λ(‖e‖) = (λ0 − λ∞)·exp(−λ'0‖e‖ / (λ0 − λ∞)) + λ∞.
    """

    mode: Literal["constant", "adaptive"] = Field("adaptive", description="constant or adaptive gain")
    lam: Float = Field(0.5, alias="lambda", gt=0, le=100, description="constant gain λ, 1/s")
    lambda0: Float = Field(4.0, gt=0, le=100, description="adaptive gain at zero error λ0, 1/s")
    lambda_inf: Float = Field(0.4, gt=0, le=100, description="adaptive gain at large error λ∞, 1/s")
    slope: Float = Field(30.0, gt=0, le=10000, description="adaptive λ'0: slope of λ(‖e‖) at ‖e‖=0")

    @field_validator("lambda_inf")
    @classmethod
    def _ordered(cls, value: float, info: ValidationInfo) -> float:
        lambda0 = info.data.get("lambda0")
        if info.data.get("mode") == "adaptive" and lambda0 is not None and not lambda0 > value:
            raise ValueError(f"got {value}; expected lambda_inf < lambda0 ({lambda0}) for an adaptive gain")
        return value

    def value(self, error_norm: float) -> float:
        """λ for an error of norm ``error_norm`` (units of the stacked (t, θu) error), 1/s."""
        if self.mode == "constant":
            return self.lam
        span = self.lambda0 - self.lambda_inf
        return span * math.exp(-self.slope * float(error_norm) / span) + self.lambda_inf


class PidConfig(_Model):
    """PID on the 6-D pose error (t [m], θu [rad]) -> camera twist (paper 2).

    v = kp·e + ki·∫e dt + kd·ė; a scalar applies to all six components.
    """

    kp: Gain6 = Field(0.5, description="proportional gains, 1/s (scalar or 6 values vx..wz)")
    ki: Gain6 = Field(0.0, description="integral gains, 1/s^2 (scalar or 6 values)")
    kd: Gain6 = Field(0.0, description="derivative gains, unitless (scalar or 6 values)")
    derivative_tau_s: Float = Field(0.05, ge=0, le=10, description="derivative low-pass time constant, s")
    integral_limit: Float = Field(
        0.05, ge=0, le=10, description="anti-windup: max |ki·∫e| per component, m/s (x, y, z) or rad/s (θu)"
    )


class ServoConfig(_Model):
    """Control law, convergence, Cartesian/joint limits and stop rules (issue 5)."""

    law: Literal["pbvs", "pid"] = Field("pbvs", description="pbvs = paper 1 eq 21; pid = paper 2")
    gain: GainConfig = Field(default_factory=GainConfig)
    pid: PidConfig = Field(default_factory=PidConfig)
    T_cameraDesired_object: DesiredPoseMatrix = Field(
        DEFAULT_T_CAMERADESIRED_OBJECT,
        description="desired pose of the block in the camera frame, 4x4, m (default: 0.3 m ahead, "
        "top face towards the camera)",
    )
    translation_tol_m: Float = Field(0.0005, gt=0, le=0.05, description="convergence: translation error, m")
    rotation_tol_rad: Float = Field(
        math.radians(0.5), gt=0, le=0.2, description="convergence: rotation error |θu|, rad"
    )
    v_max: Float = Field(
        0.25, gt=0, le=PANDA_CARTESIAN_LIMITS["v_max"], description="camera linear speed cap, m/s"
    )
    omega_max: Float = Field(
        0.5, gt=0, le=PANDA_CARTESIAN_LIMITS["omega_max"], description="camera angular speed cap, rad/s"
    )
    joint_margin_rad: Float = Field(
        0.05, ge=0, le=0.5, description="never command closer than this to a joint position limit, rad"
    )
    limit_horizon_s: Float = Field(
        0.1, gt=0, le=5, description="look-ahead: q + dq·horizon must stay inside the joint margin, s"
    )
    dls_damping: Float = Field(
        0.1,
        ge=0,
        le=1,
        description="maximum damped-least-squares damping μ (at a singularity): dq = J^T (J J^T + μ² I)^-1 v",
    )
    manipulability_threshold: Float = Field(
        0.03, gt=0, le=1, description="DLS damping starts below this manipulability sqrt(det J J^T)"
    )
    safety_factor: Float = Field(
        0.5, gt=0, le=1, description="fraction of the Panda's joint velocity/acceleration/jerk limits used"
    )
    stale_frame_s: Float = Field(0.1, gt=0, le=5, description="stop when the newest pose is older, s")
    pose_jump_m: Float = Field(
        0.05, gt=0, le=1, description="stop on a frame-to-frame position jump above, m"
    )
    pose_jump_rad: Float = Field(
        0.5, gt=0, le=math.pi, description="stop on a frame-to-frame rotation jump above, rad"
    )
    control_rate_hz: Float = Field(1000.0, ge=10, le=1000, description="smoother / command rate, Hz")
    feed_forward: StrictBool = Field(True, description="add the estimated target velocity (moving target)")
    smooth_start_s: Float = Field(
        0.1, ge=0, le=10, description="time constant τ of the start ramp 1-exp(-t/τ) on the twist, s; 0 = off"
    )

    @property
    def T_desired(self) -> np.ndarray:
        """``T_cameraDesired_object`` as a 4x4 float64 array."""
        return np.array(self.T_cameraDesired_object, dtype=np.float64)

    def joint_limits(self, base: RobotLimits = PANDA_LIMITS) -> RobotLimits:
        """``base`` with velocity/acceleration/jerk scaled by ``safety_factor``."""
        return base.scaled(self.safety_factor)


# -- run ----------------------------------------------------------------------
class RunConfig(_Model):
    """How a run is clocked and logged."""

    clock: Literal["lockstep", "realtime"] = Field(
        "lockstep", description="lockstep = step with the sim clock (deterministic); realtime = wall clock"
    )
    max_duration_s: Float = Field(30.0, gt=0, le=3600, description="stop the run after this time, s")
    log_dir: Path = Field(Path("runs"), description="where run logs go (relative to the working directory)")
    seed: Int = Field(0, ge=0, description="random seed (noise, initial offsets)")
    realtime_priority: Int | None = Field(
        None,
        ge=1,
        le=99,
        description="realtime clock: SCHED_FIFO priority (1..99) of the 1 kHz control thread; null = normal "
        "scheduling. Best effort: without root, CAP_SYS_NICE or an rtprio limit a warning is logged once "
        "and the run continues unprivileged",
    )
    control_spin_s: Float = Field(
        2.5e-4,
        ge=0,
        le=5e-4,
        description="realtime clock: sleep until this long before each control deadline, then busy-wait "
        "(a plain sleep wakes 50-100 us late, more under load), s; 0 = sleep only",
    )
    control_cpu: Int | None = Field(
        None,
        ge=0,
        description="realtime clock: pin the control thread to this CPU id and the perception process to "
        "the other CPUs; null = no pinning (best effort, like realtime_priority)",
    )
    freeze_gc: StrictBool = Field(
        True,
        description="realtime clock: exclude the objects alive at the start from the garbage collector's "
        "scans during the run (gc.freeze; a full collection of a loaded session holds the GIL ~30 ms)",
    )


# -- top level ----------------------------------------------------------------
_DEFAULTED_SECTIONS = frozenset({"target", "perception", "servo", "run"})


class AppConfig(_Model):
    """A whole run configuration; build it with :func:`load_config` / :func:`parse_config`."""

    description: StrictStr = Field("", description="free text shown by 'config check'")
    camera: CameraSection = Field(description="camera device")
    robot: RobotSection = Field(description="arm device")
    agv: AGVSection | None = Field(None, description="target carrier device (omit for a static target)")
    sim: dict[str, Any] | None = Field(
        None, description="MuJoCo world parameters (drivers.mujoco WorldParams)"
    )
    target: TargetConfig = Field(default_factory=TargetConfig)
    hand_eye: HandEyeConfig | None = Field(
        None, description="eye-in-hand calibration (required for a real robot)"
    )
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)
    servo: ServoConfig = Field(default_factory=ServoConfig)
    run: RunConfig = Field(default_factory=RunConfig)

    _source: str = PrivateAttr(default="<config>")

    @model_validator(mode="before")
    @classmethod
    def _empty_sections(cls, data: Any) -> Any:
        """An empty section (``perception:`` with nothing under it) means its defaults."""
        if isinstance(data, Mapping):
            data = {k: v for k, v in data.items() if not (v is None and k in _DEFAULTED_SECTIONS)}
        return data

    _sim_params: BaseModel | None = PrivateAttr(default=None)

    def __eq__(self, other: object) -> bool:
        """Configs are equal when they describe the same run (their source name does not matter)."""
        if not isinstance(other, AppConfig):
            return NotImplemented
        return dump_config(self) == dump_config(other)

    __hash__ = None  # type: ignore[assignment]  # holds dicts; not hashable

    @property
    def source(self) -> str:
        """Where this config came from (file path or a name)."""
        return self._source

    @property
    def sim_params(self) -> BaseModel | None:
        """The validated ``WorldParams`` when a ``sim`` section is present."""
        return self._sim_params

    def devices(self) -> dict[str, DeviceSection]:
        """The configured device sections by kind (``agv`` only when present)."""
        out: dict[str, DeviceSection] = {"camera": self.camera, "robot": self.robot}
        if self.agv is not None:
            out["agv"] = self.agv
        return out

    def hand_eye_T(self) -> np.ndarray | None:
        """``T_flange_camera`` to use: the configured one, else the simulator's mount, else None."""
        if self.hand_eye is not None:
            return self.hand_eye.T
        mount = getattr(self._sim_params, "T_flange_camera", None)
        return None if mount is None else np.array(mount, dtype=np.float64)

    @property
    def real_robot(self) -> bool:
        """True when the arm backend drives real hardware."""
        return self.robot.backend in REAL_ROBOT_BACKENDS


# =============================================================================
# Error translation
# =============================================================================
def _show(value: Any, limit: int = 70) -> str:
    text = repr(value)
    if isinstance(value, float) and not math.isfinite(value):
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _suggest(name: Any, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(name), list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _unwrap_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``X``, ``X | None`` or ``Annotated[X, ...]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap_model(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _unwrap_model(arg)
            if found is not None:
                return found
    return None


def _field_by_key(model: type[BaseModel], key: Any) -> FieldInfo | None:
    for name, info in model.model_fields.items():
        if key in (name, info.alias):
            return info
    return None


def _model_at(root: type[BaseModel], loc: Sequence[Any]) -> type[BaseModel] | None:
    """The model class reached by following ``loc`` from ``root`` (None if not a model)."""
    model: type[BaseModel] | None = root
    for key in loc:
        if model is None:
            return None
        info = _field_by_key(model, key)
        model = _unwrap_model(info.annotation) if info is not None else None
    return model


def _keys_of(model: type[BaseModel]) -> list[str]:
    return [info.alias or name for name, info in model.model_fields.items()]


def _lookup(data: Any, loc: Sequence[Any]) -> Any:
    """The raw value at ``loc`` in ``data`` (None when absent)."""
    for key in loc:
        if isinstance(data, Mapping):
            data = data.get(key)
        elif isinstance(data, (list, tuple)) and isinstance(key, int) and 0 <= key < len(data):
            data = data[key]
        else:
            return None
    return data


def _expectation(err: Mapping[str, Any]) -> str:
    """Pydantic's message rephrased as what is expected."""
    typ, ctx = err["type"], err.get("ctx") or {}
    if typ == "too_long":
        return f"at most {ctx.get('max_length')} items"
    if typ == "too_short":
        return f"at least {ctx.get('min_length')} items"
    if typ == "tuple_type":
        return "a list"
    return err["msg"].removeprefix("Input should be ").removeprefix("Input is not ").removeprefix("Input ")


def _problems_from_validation(
    exc: ValidationError,
    root: type[BaseModel],
    prefix: Loc,
    lines: Mapping[Loc, int],
    data: Any = None,
) -> list[Problem]:
    """Translate pydantic errors into precise problems (path, value, expectation, unit).

    ``data`` is the validated input (to show values pydantic does not report).
    """
    errors: list[dict[str, Any]] = []
    short: dict[Loc, int] = {}  # fixed-length list -> expected length (from "missing" items)
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            short[loc[:-1]] = max(short.get(loc[:-1], 0), loc[-1] + 1)
        else:
            errors.append(dict(err, loc=loc))
    for loc, n in short.items():
        errors.append({"type": "fixed_length", "loc": loc, "input": _lookup(data, loc), "n": n})

    out: list[Problem] = []
    for err in errors:
        loc = err["loc"]
        full = (*prefix, *loc)
        typ = err["type"]
        keys = loc
        while keys and isinstance(keys[-1], int):  # list items: describe the list's field
            keys = keys[:-1]
        parent = _model_at(root, loc[:-1]) if loc else root
        owner = _model_at(root, keys[:-1]) if keys else None
        leaf = _field_by_key(owner, keys[-1]) if (owner is not None and keys) else None
        unit = f" [{leaf.description}]" if leaf is not None and leaf.description else ""
        if typ == "extra_forbidden":
            keys = _keys_of(parent) if parent is not None else []
            allowed = f"; expected one of: {', '.join(keys)}" if keys else ""
            msg = f"unknown key {loc[-1]!r}{_suggest(loc[-1], keys)}{allowed}"
        elif typ == "missing":
            msg = f"required key is missing{unit}"
        elif typ == "fixed_length":
            msg = f"got {_show(err['input'])}; expected exactly {err['n']} items{unit}"
        elif typ in ("value_error", "assertion_error"):
            text = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
            msg = text if text.startswith("got ") or not loc else f"got {_show(err['input'])}: {text}"
            msg += unit
        else:
            msg = f"got {_show(err['input'])}; expected {_expectation(err)}{unit}"
        line = lines.get(full)
        probe = full
        while line is None and probe:
            probe = probe[:-1]
            line = lines.get(probe)
        out.append(Problem(_dotted(full), msg, line))
    return out


def _non_finite(data: Any, loc: Loc, lines: Mapping[Loc, int]) -> list[Problem]:
    """NaN/inf anywhere in the document (backend Params models may not reject them)."""
    if isinstance(data, float) and not math.isfinite(data):
        return [Problem(_dotted(loc), f"got {data}; expected a finite number", lines.get(loc))]
    if isinstance(data, Mapping):
        return [p for k, v in data.items() for p in _non_finite(v, (*loc, k), lines)]
    if isinstance(data, (list, tuple)):
        return [p for i, v in enumerate(data) for p in _non_finite(v, (*loc, i), lines)]
    return []


# =============================================================================
# Phase 2: backends, sim, hand-eye file, cross-section rules
# =============================================================================
def _import_target(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


#: Device-param keys with these suffixes hold paths; relative ones are resolved
#: against the config file's directory (like ``hand_eye.file``).
PATH_KEY_SUFFIXES = ("_file", "_dir")


def resolve_param_paths(params: Mapping[str, Any], base_dir: Path) -> dict[str, Any]:
    """Copy of ``params`` with relative ``*_file`` / ``*_dir`` strings made absolute under ``base_dir``."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            value = resolve_param_paths(value, base_dir)
        elif isinstance(key, str) and key.endswith(PATH_KEY_SUFFIXES) and isinstance(value, str) and value:
            path = Path(value).expanduser()
            value = str(path if path.is_absolute() else (base_dir / path).resolve())
        out[key] = value
    return out


def _validate_device(
    kind: registry.Kind, backend: str, params: Any, lines: Mapping[Loc, int]
) -> tuple[BackendParams | None, list[Problem]]:
    """Resolve the backend class and validate ``params`` with its ``Params`` model."""
    try:
        cls = registry.resolve(kind, backend)
    except registry.UnknownBackend:
        return None, []  # already reported by the schema
    except ImportError as exc:
        where = registry.BACKENDS[kind][backend]
        return None, [
            Problem(
                f"{kind}.backend",
                f"backend {backend!r} ({where}) is not available: its module failed to import ({exc}); "
                "its params cannot be validated",
                lines.get((kind, "backend")),
            )
        ]
    params_cls = getattr(cls, "Params", BackendParams)
    try:
        return params_cls.model_validate(params), []
    except ValidationError as exc:
        return None, _problems_from_validation(exc, params_cls, (kind, "params"), lines, params)
    except Exception as exc:  # a backend validator that raised something else: still one clear error
        return None, [_validator_crash(f"{kind}.params", params_cls, exc, lines.get((kind, "params")))]


def _validator_crash(path: str, params_cls: type, exc: Exception, line: int | None) -> Problem:
    return Problem(
        path,
        f"invalid parameters: {params_cls.__qualname__} rejected them with {type(exc).__name__}: {exc}",
        line,
    )


def _validate_sim(raw: Any, lines: Mapping[Loc, int]) -> tuple[BaseModel | None, list[Problem]]:
    params_cls, failures = None, []
    for target in SIM_PARAMS_TARGETS:
        try:
            params_cls = _import_target(target)
            break
        except (ImportError, AttributeError) as exc:
            failures.append(f"{target}: {exc}")
    if params_cls is None:
        return None, [
            Problem(
                "sim",
                f"the sim section needs the MuJoCo world parameters, which are not available "
                f"({'; '.join(failures)})",
                lines.get(("sim",)),
            )
        ]
    try:
        return params_cls.model_validate(raw), []
    except ValidationError as exc:
        return None, _problems_from_validation(exc, params_cls, ("sim",), lines, raw)
    except Exception as exc:  # see _validate_device
        return None, [_validator_crash("sim", params_cls, exc, lines.get(("sim",)))]


_HAND_EYE_MATRIX = TypeAdapter(HandEyeMatrix)


def load_hand_eye_file(path: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """Read a hand-eye YAML file: ``T_flange_camera`` (4x4, m) plus metadata.

    Returns (T_flange_camera, metadata). Raises :class:`ConfigError` naming the file.
    """
    source = str(path)
    data, lines = _parse_yaml_text(_read_text(path, source), source)
    if not isinstance(data, Mapping):
        raise ConfigError(
            source, [Problem("", f"got {type(data).__name__}; expected a mapping with key T_flange_camera")]
        )
    if "T_flange_camera" not in data:
        raise ConfigError(
            source,
            [
                Problem(
                    "T_flange_camera", f"required key is missing (keys present: {', '.join(map(str, data))})"
                )
            ],
        )
    try:
        T = _HAND_EYE_MATRIX.validate_python(data["T_flange_camera"])
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        text = err["msg"].removeprefix("Value error, ")
        raise ConfigError(
            source, [Problem("T_flange_camera", text, lines.get(("T_flange_camera",)))]
        ) from None
    meta = {k: v for k, v in data.items() if k != "T_flange_camera"}
    return np.array(T, dtype=np.float64), meta


def _resolve_hand_eye(he: HandEyeConfig, lines: Mapping[Loc, int]) -> list[Problem]:
    if he.file is None:
        return []
    line = lines.get(("hand_eye", "file"))
    if not he.file.is_file():
        return [
            Problem(
                "hand_eye.file",
                f"file not found: {he.file} (relative paths are resolved against the config file's "
                "directory); expected a YAML file with key T_flange_camera",
                line,
            )
        ]
    try:
        T, meta = load_hand_eye_file(he.file)
    except ConfigError as exc:
        return [Problem("hand_eye.file", f"{exc.source}: {p}", line) for p in exc.problems]
    he._T = tuple(tuple(float(x) for x in row) for row in T)
    he._metadata = meta
    return []


def load_hsv_model_file(path: Path) -> dict[str, Any]:
    """Read and check an HS classifier JSON (``HSClassifier.to_dict()``, as ``rgbd-servo hsv-train`` writes).

    Returns the classifier's normalised ``to_dict()`` data. Raises :class:`ConfigError`
    naming the file and the bad key: not JSON, no ``classes`` list, a circle without a
    name or with a non-finite centre or a radius <= 0, or data ``HSClassifier.from_dict``
    rejects.
    """
    source = str(path)
    try:
        data = json.loads(_read_text(path, source))
    except json.JSONDecodeError as exc:
        raise ConfigError(
            source,
            [Problem("", f"not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}")],
        ) from None
    if not isinstance(data, Mapping):
        raise ConfigError(
            source,
            [Problem("", f"got {type(data).__name__}; expected an HS classifier mapping with 'classes'")],
        )
    classes = data.get("classes")
    if not isinstance(classes, list) or not classes:
        raise ConfigError(
            source,
            [
                Problem(
                    "classes",
                    f"got {_show(classes)}; expected a non-empty list of {{name, h, s, radius}} circles",
                )
            ],
        )
    problems: list[Problem] = []
    for i, c in enumerate(classes):
        ok = isinstance(c, Mapping) and isinstance(c.get("name"), str) and c["name"] != ""
        ok = ok and all(_is_number(c.get(k)) and math.isfinite(c[k]) for k in ("h", "s", "radius"))
        if not ok or not (0 <= c["h"] <= 180 and 0 <= c["s"] <= 255 and c["radius"] > 0):
            problems.append(
                Problem(
                    f"classes[{i}]",
                    f"got {_show(c)}; expected {{name: str, h: [0, 180], s: [0, 255], radius: > 0}} "
                    "(OpenCV H-S units)",
                )
            )
    if problems:
        raise ConfigError(source, problems)
    from servo_app.perception.hsv import HSClassifier

    try:
        return HSClassifier.from_dict(data).to_dict()
    except Exception as exc:  # any rejection of the data is one clear error naming the file
        raise ConfigError(
            source, [Problem("", f"not a valid HS classifier ({type(exc).__name__}: {exc})")]
        ) from None


def _resolve_hsv_model(hsv: HsvConfig, lines: Mapping[Loc, int]) -> list[Problem]:
    """Load ``perception.hsv.model_file`` and check ``class_name`` against its classes."""
    if hsv.model_file is None:
        return []
    key = ("perception", "hsv", "model_file")
    line = lines.get(key)
    if not hsv.model_file.is_file():
        return [
            Problem(
                _dotted(key),
                f"file not found: {hsv.model_file} (relative paths are resolved against the config file's "
                "directory); expected an HS classifier JSON written by 'rgbd-servo hsv-train'",
                line,
            )
        ]
    try:
        data = load_hsv_model_file(hsv.model_file)
    except ConfigError as exc:  # one problem per key: the file's problems joined
        return [Problem(_dotted(key), f"{exc.source}: " + "; ".join(map(str, exc.problems)), line)]
    names = list(dict.fromkeys(c["name"] for c in data["classes"]))
    if hsv.class_name is not None and hsv.class_name not in names:
        ckey = ("perception", "hsv", "class_name")
        return [
            Problem(
                _dotted(ckey),
                f"got {hsv.class_name!r}; expected one of the classes of {hsv.model_file}: "
                f"{', '.join(names)}{_suggest(hsv.class_name, names)}",
                lines.get(ckey),
            )
        ]
    hsv._model = data
    return []


def _cross_rules(cfg: AppConfig, sim: BaseModel | None, lines: Mapping[Loc, int]) -> list[Problem]:
    """Rules that span sections (safety on real hardware, sensor/pipeline match)."""
    out: list[Problem] = []

    def add(loc: Loc, msg: str) -> None:
        out.append(Problem(_dotted(loc), msg, lines.get(loc) or lines.get(loc[:1])))

    if cfg.real_robot:
        rb = cfg.robot.backend
        if cfg.run.clock != "realtime":
            add(
                ("run", "clock"),
                f"got {cfg.run.clock!r}; expected 'realtime' with the real robot backend {rb!r}",
            )
        if cfg.servo.control_rate_hz != 1000.0:
            add(
                ("servo", "control_rate_hz"),
                f"got {cfg.servo.control_rate_hz}; expected 1000 Hz (libfranka's fixed rate) "
                f"with backend {rb!r}",
            )
        if cfg.hand_eye is None:
            add(
                ("hand_eye",),
                f"required with the real robot backend {rb!r}; give 'file' or 'T_flange_camera'",
            )
    sim_clock = getattr(sim, "clock", None)
    if sim_clock is not None and sim_clock != cfg.run.clock:
        add(("sim", "clock"), f"got {sim_clock!r}; expected the same clock as run.clock ({cfg.run.clock!r})")
    cam = cfg.camera.backend
    if cam in COLOUR_ONLY_CAMERAS and cfg.perception.pipeline in ("rgbd", "traditional"):
        add(
            ("perception", "pipeline"),
            f"got {cfg.perception.pipeline!r}, which needs depth, but camera backend {cam!r} is colour-only; "
            "expected 'planar' or 'hsv'",
        )
    return out


# =============================================================================
# Entry points
# =============================================================================
def parse_config(
    data: Any,
    source: str = "<config>",
    *,
    base_dir: str | Path | None = None,
    lines: Mapping[Loc, int] | None = None,
) -> AppConfig:
    """Validate a config mapping (as read from YAML) into an :class:`AppConfig`.

    Args:
        data: the document (a mapping).
        source: name used in error messages (the file path for files).
        base_dir: directory that relative file paths (``hand_eye.file``) are resolved against;
            the current directory when None.
        lines: optional key-path -> line map (from :func:`load_yaml`) for messages.

    Raises:
        ConfigError: listing every problem found (paths, values, expectations).
    """
    lines = lines or {}
    if not isinstance(data, Mapping):
        what = "an empty document" if data is None else f"a {type(data).__name__} ({_show(data)})"
        raise ConfigError(
            source, [Problem("", f"got {what}; expected a mapping of sections at the top level")]
        )
    problems = {p.path: p for p in _non_finite(data, (), lines)}

    def keep(new: Sequence[Problem]) -> None:
        for p in new:
            problems.setdefault(p.path, p)

    context = {"base_dir": Path(base_dir) if base_dir is not None else Path.cwd()}
    cfg: AppConfig | None = None
    try:
        cfg = AppConfig.model_validate(data, context=context)
    except ValidationError as exc:
        keep(_problems_from_validation(exc, AppConfig, (), lines, data))

    # Device params: validate even when other sections failed, to report everything at once.
    validated: dict[str, BackendParams] = {}
    for kind in ("camera", "robot", "agv"):
        raw = data.get(kind)
        if not isinstance(raw, Mapping):
            continue
        backend = raw.get("backend")
        params = {} if raw.get("params") is None else raw["params"]
        if not isinstance(backend, str) or backend not in registry.BACKENDS[kind]:
            continue
        if not isinstance(params, Mapping):
            continue  # reported by the schema
        params = resolve_param_paths(params, context["base_dir"])
        obj, errs = _validate_device(kind, backend, params, lines)
        keep(errs)
        if obj is not None:
            validated[kind] = obj

    sim_obj: BaseModel | None = None
    if isinstance(data.get("sim"), Mapping):
        sim_obj, errs = _validate_sim(data["sim"], lines)
        keep(errs)

    if cfg is not None and not problems:
        if cfg.hand_eye is not None:
            keep(_resolve_hand_eye(cfg.hand_eye, lines))
        keep(_resolve_hsv_model(cfg.perception.hsv, lines))
        keep(_cross_rules(cfg, sim_obj, lines))
    if problems:
        raise ConfigError(source, list(problems.values()))
    assert cfg is not None

    # Normalise: params hold the backend's full validated parameters (defaults filled in).
    updates: dict[str, Any] = {}
    for kind, obj in validated.items():
        section: DeviceSection = getattr(cfg, kind)
        new = section.model_copy(update={"params": _plain(obj, section.params)})
        new._validated = obj
        updates[kind] = new
    if sim_obj is not None:
        updates["sim"] = _plain(sim_obj, cfg.sim)
    cfg = cfg.model_copy(update=updates)  # shallow: hand_eye keeps its loaded matrix
    cfg._source = source
    cfg._sim_params = sim_obj
    return cfg


def _plain(obj: BaseModel, fallback: Any) -> Any:
    """``obj`` as JSON-like data, or ``fallback`` (the input) if it holds non-serialisable types."""
    try:
        return obj.model_dump(mode="json")
    except Exception:  # e.g. numpy arrays in a backend's Params (arbitrary types allowed)
        return fallback


def load_config(path: str | Path) -> AppConfig:
    """Read and validate a YAML config file. Raises :class:`ConfigError`."""
    path = Path(path)
    data, lines = load_yaml(path)
    return parse_config(data, str(path), base_dir=path.resolve().parent, lines=lines)


def dump_config(cfg: AppConfig) -> dict[str, Any]:
    """Plain-data form of ``cfg`` (YAML/JSON friendly) that :func:`parse_config` accepts.

    Device ``params`` and ``sim`` contain every parameter with defaults filled in; the
    hand-eye file path is absolute. Useful to record the exact configuration of a run.
    """
    data = cfg.model_dump(mode="json", by_alias=True)
    data = {k: v for k, v in data.items() if v is not None}  # absent optional sections
    if "hand_eye" in data:
        data["hand_eye"] = {k: v for k, v in data["hand_eye"].items() if v is not None}
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """``"servo.gain.lambda=0.8"`` -> ``("servo.gain.lambda", 0.8)`` (the value is parsed as YAML)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"override {text!r} must look like KEY=VALUE, e.g. servo.v_max=0.1")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ValueError(f"override {text!r}: value is not valid YAML ({exc})") from None


def apply_overrides(cfg: AppConfig, overrides: Mapping[str, Any]) -> AppConfig:
    """A new config with dotted keys replaced (``{"servo.v_max": 0.1, "run.seed": 3}``), re-validated.

    Used by command-line options (``--gain``, ``--seed``, ``--set KEY=VALUE``). Raises
    :class:`ConfigError` naming the overridden key when a value is invalid.
    """
    if not overrides:
        return cfg
    data = dump_config(cfg)
    for dotted, value in overrides.items():
        *parents, last = dotted.split(".")
        node = data
        for i, key in enumerate(parents):
            child = node.get(key)
            if child is None:
                child = node[key] = {}
            if not isinstance(child, dict):
                where = ".".join(parents[: i + 1])
                raise ConfigError(
                    cfg.source, [Problem(dotted, f"cannot set: {where} is {_show(child)}, not a mapping")]
                )
            node = child
        node[last] = value
    shown = ", ".join(f"{k}={_show(v, 30)}" for k, v in overrides.items())
    return parse_config(data, f"{cfg.source} (with overrides {shown})")


def config_dir() -> Path:
    """The repository's ``config/`` directory (next to the installed source tree)."""
    return Path(__file__).resolve().parent.parent / "config"


def default_config_path(name: str) -> Path:
    """Path of ``config/<name>.yaml`` shipped with the repository (e.g. ``"mock"``, ``"sim"``, ``"lab"``).

    Looks next to the source tree (works with ``pip install -e``), then in ``./config``.
    Raises ``FileNotFoundError`` listing the configs that exist.
    """
    candidates = [config_dir() / f"{name}.yaml", Path.cwd() / "config" / f"{name}.yaml"]
    for path in candidates:
        if path.is_file():
            return path
    known = sorted(
        {p.stem for d in (config_dir(), Path.cwd() / "config") if d.is_dir() for p in d.glob("*.yaml")}
    )
    raise FileNotFoundError(
        f"no config named {name!r} (looked in {', '.join(str(c.parent) for c in candidates)}); "
        f"known: {', '.join(known) or 'none'}"
    )


def config_path_or_name(arg: str | Path) -> Path:
    """A file path, or the name of a shipped config (``mock`` -> ``config/mock.yaml``).

    Unlike :func:`resolve_config_arg` it never raises: a missing file is returned
    as given, so ``load_config`` reports it with its own message.
    """
    path = Path(arg)
    if path.exists() or path.suffix or len(path.parts) > 1:
        return path
    try:
        return default_config_path(str(arg))
    except FileNotFoundError:
        return path


def resolve_config_arg(arg: str | Path) -> Path:
    """A CLI ``--config`` value: an existing file path, or a name in ``config/``.

    A value that looks like a path (has a suffix or a separator) is taken as a
    path and must exist; otherwise it is a name (``mock``, ``sim``, ``lab``).
    """
    p = Path(arg)
    if p.is_file():
        return p
    if p.suffix or len(p.parts) > 1:
        raise FileNotFoundError(f"config file {str(p)!r} does not exist")
    return default_config_path(str(arg))
