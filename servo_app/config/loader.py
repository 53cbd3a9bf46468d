"""Loading a config: YAML -> validated :class:`AppConfig`, with every problem found at once.

Validation happens in two phases, both before any device is opened:

1. the schema: the app's sections and the stages' own models (types, ranges,
   unknown keys), after a check for keys that were renamed;
2. cross references: each device section's ``params`` against its backend's
   ``Params`` model (backend *modules* are imported but never their vendor
   libraries), the ``sim`` section against ``WorldParams``, the hand-eye file,
   and rules that span sections (a real robot needs ``run.clock: realtime``; an
   estimator that needs depth needs a camera that delivers it).

Any problem raises one :class:`ConfigError` (a ``ValueError``) whose message
names the file, the dotted key path (``robot.params.ip``, ``servo.pbvs.gain``),
the line, the bad value and what is expected.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ValidationError

from drivers import registry
from drivers.device import BackendParams
from servo_app.config.app import AppConfig
from servo_app.config.errors import ConfigError, Loc, Problem, dotted
from servo_app.config.problems import non_finite, problems_from_validation
from servo_app.config.sections import DeviceSection, HandEyeConfig
from servo_app.config.values import resolve_param_paths, show
from servo_app.config.yaml_source import load_yaml

#: Where the model of the ``sim`` section lives, tried in order ("module:Class").
#: ``drivers.mujoco.params`` holds it without importing MuJoCo.
SIM_PARAMS_TARGETS: tuple[str, ...] = (
    "drivers.mujoco.params:WorldParams",
    "drivers.mujoco.world:WorldParams",
)

_GAIN = "a number (constant λ, 1/s) or {lambda_0, lambda_inf, slope_0}"
#: Keys of earlier versions of the config -> what replaced them (checked before the schema).
RENAMED: dict[str, str] = {
    "perception.pipeline": "perception.estimator",
    "perception.depth_min_m": "perception.rgbd.depth_min_m (and perception.traditional.depth_min_m)",
    "perception.depth_max_m": "perception.rgbd.depth_max_m (and perception.traditional.depth_max_m)",
    "perception.segmentation": "perception.rgbd.segmentation (grid_px and method were removed: the "
    "cut is sized by max_nodes and min_cell_px)",
    "perception.icp": "perception.rgbd.registration (max_iterations -> icp_iterations, "
    "max_correspondence_m -> coarse_max_correspondence_m)",
    "perception.tracking": "perception.rgbd.tracking",
    "perception.rgbd.colour.tolerance": "perception.rgbd.colour.spread and max_distance (the target colour "
    "is a learned model, judged against the scene)",
    "perception.rgbd.colour.cell_px": "perception.rgbd.regions.cell_px",
    "perception.rgbd.colour.roi_margin": "perception.rgbd.regions.roi_margin",
    "perception.rgbd.colour.roi_margin_px": "perception.rgbd.regions.roi_margin_px",
    "perception.rgbd.colour.max_regions": "perception.rgbd.regions.max_regions",
    "perception.traditional.remove_plane": "perception.rgbd.regions.plane_tol_m (the baseline shares the "
    "RGB-D estimator's colour prior and support plane)",
    "perception.traditional.plane_dist_m": "perception.rgbd.regions.plane_tol_m",
    "perception.traditional.max_planes": "perception.rgbd.regions (one support plane, shared with rgbd)",
    "perception.traditional.min_fitness": "perception.rgbd.validation (the baseline shares the block check)",
    "servo.gain": f"servo.pbvs.gain: {_GAIN}",
    "servo.pbvs.gain.mode": f"servo.pbvs.gain: {_GAIN}",
    "servo.pbvs.gain.lambda": f"servo.pbvs.gain: {_GAIN}",
    "servo.pbvs.gain.lambda0": "servo.pbvs.gain.lambda_0",
    "servo.pbvs.gain.slope": "servo.pbvs.gain.slope_0",
    "servo.T_cameraDesired_object": "servo.T_cdes_object",
    "servo.smooth_start_s": "servo.pbvs.smooth_start_s (or servo.pid.smooth_start_s)",
    "servo.translation_tol_m": "servo.convergence.translation_tol_m",
    "servo.rotation_tol_rad": "servo.convergence.rotation_tol_rad",
    "servo.v_max": "servo.mapping.v_max",
    "servo.omega_max": "servo.mapping.omega_max",
    "servo.dls_damping": "servo.mapping.dls_damping",
    "servo.manipulability_threshold": "servo.mapping.manipulability_threshold",
    "servo.joint_margin_rad": "servo.mapping.joint_margin_rad",
    "servo.limit_horizon_s": "servo.mapping.limit_horizon_s",
    "servo.safety_factor": "servo.smoother.safety_factor",
    "servo.control_rate_hz": "servo.smoother.control_rate_hz",
    "servo.stale_frame_s": "servo.safety.stale_frame_s",
    "servo.pose_jump_m": "servo.safety.pose_jump_m",
    "servo.pose_jump_rad": "servo.safety.pose_jump_rad",
}


def _renamed(data: Mapping[str, Any], lines: Mapping[Loc, int]) -> list[Problem]:
    """One problem per key of an earlier config version, naming its replacement."""
    out = []
    for old, new in RENAMED.items():
        node: Any = data
        loc = tuple(old.split("."))
        for key in loc:
            node = node.get(key, _MISSING) if isinstance(node, Mapping) else _MISSING
        if node is not _MISSING:
            out.append(Problem(old, f"renamed: use {new}", lines.get(loc)))
    return out


_MISSING = object()


def _without(data: Mapping[str, Any], dotted_keys: Sequence[str]) -> dict[str, Any]:
    """A copy of ``data`` without the given keys (only the mappings on their paths are copied)."""
    out = dict(data)
    for key in dotted_keys:
        *parents, last = key.split(".")
        node = out
        for k in parents:
            child = node.get(k)
            if not isinstance(child, Mapping):
                break
            node[k] = node = dict(child)
        else:
            node.pop(last, None)
    return out


def _import_target(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def _validate_device(
    kind: registry.Kind, backend: str, params: Any, lines: Mapping[Loc, int]
) -> tuple[BackendParams | None, list[Problem]]:
    """Resolve the backend class and validate ``params`` with its ``Params`` model."""
    try:
        cls = registry.resolve(kind, backend)
    except registry.UnknownBackend:
        return None, []  # already reported by the schema
    except ImportError as exc:
        where = registry.describe(kind, backend)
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
        return None, problems_from_validation(exc, params_cls, (kind, "params"), lines, params)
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
        return None, problems_from_validation(exc, params_cls, ("sim",), lines, raw)
    except Exception as exc:  # see _validate_device
        return None, [_validator_crash("sim", params_cls, exc, lines.get(("sim",)))]


def _resolve_hand_eye(he: HandEyeConfig, lines: Mapping[Loc, int]) -> list[Problem]:
    """Read ``hand_eye.file`` with the calibration's reader (the one reader of hand-eye files)."""
    if he.file is None:
        return []
    from calibration.storage import HandEyeFileError, load_hand_eye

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
        cal = load_hand_eye(he.file)
    except HandEyeFileError as exc:
        return [Problem("hand_eye.file", f"{exc.path}: {'; '.join(exc.problems)}", line)]
    he._T = tuple(tuple(float(x) for x in row) for row in cal.T_flange_camera)
    he._metadata = dict(cal.metadata)
    return []


def _cross_rules(
    cfg: AppConfig, devices: Mapping[str, BackendParams], sim: BaseModel | None, lines: Mapping[Loc, int]
) -> list[Problem]:
    """Rules that span sections (safety on real hardware, camera/estimator capabilities)."""
    out: list[Problem] = []

    def add(loc: Loc, msg: str) -> None:
        out.append(Problem(dotted(loc), msg, lines.get(loc) or lines.get(loc[:1])))

    if cfg.real_robot:
        rb = cfg.robot.backend
        if cfg.run.clock != "realtime":
            add(
                ("run", "clock"),
                f"got {cfg.run.clock!r}; expected 'realtime' with the real robot backend {rb!r}",
            )
        rate = cfg.servo.smoother.control_rate_hz
        robot_cls = cfg.robot.backend_class()
        period = (
            robot_cls.control_period_of(devices.get("robot"))
            if hasattr(robot_cls, "control_period_of")
            else 1e-3
        )
        expected = 1.0 / period
        if abs(rate - expected) > 1e-6 * expected:
            why = (
                "libfranka's fixed rate"
                if abs(expected - 1000.0) < 1e-6
                else f"1 / the {rb!r} arm's control period"
            )
            add(
                ("servo", "smoother", "control_rate_hz"),
                f"got {rate}; expected {expected:g} Hz ({why}) with backend {rb!r}",
            )
        if cfg.hand_eye is None:
            add(
                ("hand_eye",),
                f"required with the real robot backend {rb!r}; give 'file' or 'T_flange_camera'",
            )
    sim_clock = getattr(sim, "clock", None)
    if sim_clock is not None and sim_clock != cfg.run.clock:
        add(("sim", "clock"), f"got {sim_clock!r}; expected the same clock as run.clock ({cfg.run.clock!r})")
    cam_cls: Any = cfg.camera.backend_class()
    name = cfg.perception.estimator
    has_depth = cam_cls.capabilities(devices.get("camera")).has_depth
    if not has_depth and cfg.perception.estimator_class().needs_depth:
        from servo_app.perception.registry import ESTIMATORS

        usable = [n for n, c in ESTIMATORS.classes().items() if not c.needs_depth]
        add(
            ("perception", "estimator"),
            f"got {name!r}, which needs depth, but camera backend {cfg.camera.backend!r} delivers colour "
            f"only with these params; expected one of: {', '.join(usable)}",
        )
    for loc, size in _rendered_boxes(devices, sim):
        if not np.allclose(size, cfg.target.size_m, rtol=0.0, atol=1e-9):
            add(
                loc,
                f"got {show(list(size))} m, but target.size_m is {show(list(cfg.target.size_m))} m; expected "
                "the rendered block to be the block perception looks for (the same size)",
            )
    return out


def _rendered_boxes(devices: Mapping[str, BackendParams], sim: BaseModel | None) -> list[tuple[Loc, Any]]:
    """(key, edge lengths in m) of every block a simulated scene renders as the target.

    The mock camera's ``box_size`` and the MuJoCo world's ``sim.target.size``.
    """
    out: list[tuple[Loc, Any]] = []
    box = getattr(devices.get("camera"), "box_size", None)
    if box is not None:
        out.append((("camera", "params", "box_size"), box))
    size = getattr(getattr(sim, "target", None), "size", None)
    if size is not None:
        out.append((("sim", "target", "size"), size))
    return out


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
        what = "an empty document" if data is None else f"a {type(data).__name__} ({show(data)})"
        raise ConfigError(
            source, [Problem("", f"got {what}; expected a mapping of sections at the top level")]
        )
    problems = {p.path: p for p in non_finite(data, (), lines)}

    def keep(new: Sequence[Problem]) -> None:
        for p in new:
            problems.setdefault(p.path, p)

    renamed = _renamed(data, lines)
    keep(renamed)
    context = {"base_dir": Path(base_dir) if base_dir is not None else Path.cwd()}
    staged = _without(data, [p.path for p in renamed])  # no "unknown key" on top of "renamed"
    if isinstance(staged.get("perception"), Mapping):  # *_file keys relative to the config file
        staged["perception"] = resolve_param_paths(staged["perception"], context["base_dir"])
    cfg: AppConfig | None = None
    try:
        cfg = AppConfig.model_validate(staged, context=context)
    except ValidationError as exc:
        keep(problems_from_validation(exc, AppConfig, (), lines, data))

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
        keep(_cross_rules(cfg, validated, sim_obj, lines))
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
    """A new config with dotted keys replaced (``{"servo.mapping.v_max": 0.1, "run.seed": 3}``), re-validated.

    Used by command-line options (``--gain``, ``--seed``, ``--set KEY=VALUE``). Raises
    :class:`ConfigError` naming the overridden key when a value is invalid.
    """
    if not overrides:
        return cfg
    data = dump_config(cfg)
    for key_path, value in overrides.items():
        *parents, last = key_path.split(".")
        node = data
        for i, key in enumerate(parents):
            child = node.get(key)
            if child is None:
                child = node[key] = {}
            if not isinstance(child, dict):
                where = ".".join(parents[: i + 1])
                raise ConfigError(
                    cfg.source, [Problem(key_path, f"cannot set: {where} is {show(child)}, not a mapping")]
                )
            node = child
        node[last] = value
    shown = ", ".join(f"{k}={show(v, 30)}" for k, v in overrides.items())
    return parse_config(data, f"{cfg.source} (with overrides {shown})")


def config_dir() -> Path:
    """The repository's ``config/`` directory (next to the installed source tree)."""
    return Path(__file__).resolve().parent.parent.parent / "config"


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
