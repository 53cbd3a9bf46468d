"""``rgbd-servo perceive``: run one pose estimator of a run config on a saved frame and print JSON.

    rgbd-servo perceive --color frame.png [--depth depth.png|depth.npy] --intrinsics cam.yaml
                        [--config sim|mock|lab|FILE] [--estimator hsv|planar|rgbd|traditional]
                        [--set KEY=VALUE ...] [--target block.yaml] [--hsv-model classifier.json]
                        [--depth-scale 0.001] [--debug-dir DIR]

The estimator is the one ``rgbd-servo run`` would use with the same config:
``servo_app.loop.wiring.build_estimator(cfg, name)``, i.e. its ``perception.<name>``
section (``hsv`` also reads ``perception.rgbd`` and ``perception.planar`` for its
pose stage), the config's ``target``, ``servo.T_cdes_object`` (symmetry choice)
and ``run.seed``.

Config:

* ``--config``: a config file, or the name of a shipped one (``mock``, ``sim``,
  ``lab``); default ``sim``. ``--estimator`` picks the estimator (default the
  config's ``perception.estimator``; ``--pipeline`` is a deprecated alias).
* ``--set KEY=VALUE`` (repeatable) overrides a dotted config key, as for ``run``
  and ``config check``: ``--set perception.rgbd.depth_max_m=0.8``.
* ``--target``: YAML ``{size_m: [x, y, z], color_rgb: [r, g, b]}``: shorthand for
  ``--set target.size_m=... --set target.color_rgb=...``.
* ``--hsv-model``: shorthand for ``--set perception.hsv.model_file=FILE``.
  Overrides apply in that order (``--target``, ``--hsv-model``, then ``--set``).

Inputs:

* ``--color``: 8-bit RGB (or grey) image, any format OpenCV reads.
* ``--depth``: aligned depth. A 16-bit PNG holds counts; metres = counts x
  ``--depth-scale`` (default 0.001 m/count; the SR300 reports its own scale
  through librealsense, often 0.000125). A ``.npy`` array is metres when it is
  floating point, counts (x ``--depth-scale``) when it is integer. 0, negative
  and non-finite values are "no depth".
* ``--intrinsics``: YAML/JSON read by ``drivers.intrinsics_file.load_intrinsics``
  (fx fy cx cy width height [model coeffs], or a ROS camera_info file).

Output (stdout, JSON): ``estimator`` (the name that ran), ``config`` (the config
file) and ``overrides`` (every overridden key and value), then ``found``,
``reason``, ``T_camera_object`` (4x4, m), ``translation_m``, ``quaternion_xyzw``,
``euler_deg`` (paper 000 eqs. 14-17: R = Rz(gamma) Ry(beta) Rx(alpha),
alpha = atan2(r32, r33), beta = asin(-r31), gamma = atan2(r21, r11)),
``thetau_rad`` (axis-angle vector), ``quality`` and ``timings_ms``. For
``planar``, ``perception.planar.method`` decides PnP or MHD + annealing;
``alternatives.<other method>`` is the other method's estimate with the same
config except ``perception.planar.method`` (its ``overrides`` say so).

Exit status: 0 found, 1 not found (JSON still printed), 2 unusable input or
config (one ``bad_input`` line naming the file or key, in the JSON and on stderr).
``--debug-dir`` writes ``mask.png``, ``boundary.png``, ``overlay.png`` (mask
tint, boundary, projected block edges and axes) and, for rgbd, ``equalized.png``
(the target's histogram-equalised grey image, eqs. 6-8).

Importing this module (and ``rgbd-servo perceive --help``) stays light: the
config, the estimators, OpenCV and open3d are imported when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.types import BoxTarget, Frame, Intrinsics
from servo_app.perception.registry import ESTIMATORS
from servo_app.perception.types import ObjectPose

if TYPE_CHECKING:
    from servo_app.config import AppConfig
    from servo_app.perception.registry import PoseEstimator

#: The config ``--config`` defaults to (a name in ``config/`` or a path).
DEFAULT_CONFIG = "sim"
#: Keys a ``--target`` file may hold (each becomes ``target.<key>``).
TARGET_KEYS = ("size_m", "color_rgb")


class InputError(ValueError):
    """A file, option or config key given on the command line is missing or unusable."""


class _DeprecatedAlias(argparse.Action):
    """``--pipeline NAME``: sets ``--estimator`` and warns that the option is deprecated."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        print(f"warning: {option_string} is deprecated; use --estimator", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> ``(key, YAML value)`` for ``--set`` (an argparse error when malformed)."""
    from servo_app.config import parse_override

    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``perceive`` parser to ``sub``."""
    p = sub.add_parser(
        "perceive",
        help="estimate the block pose in a saved frame with a config's estimator (JSON)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    names = ESTIMATORS.names()
    p.add_argument("--color", required=True, help="colour image (PNG, ...)")
    p.add_argument("--depth", help="aligned depth: 16-bit PNG (counts) or .npy (metres if float)")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth count (default 0.001)")
    p.add_argument("--intrinsics", required=True, help="intrinsics YAML/JSON of the colour image")
    p.add_argument(
        "--config",
        default=DEFAULT_CONFIG,
        metavar="FILE|NAME",
        help=f"config file or name in config/ (mock, sim, lab; default: {DEFAULT_CONFIG}); the estimator "
        "gets its perception.<name> section, target, servo.T_cdes_object and run.seed",
    )
    p.add_argument(
        "--estimator",
        choices=names,
        default=None,
        metavar="NAME",
        help=f"estimator to run, one of {', '.join(names)}; default: the config's perception.estimator",
    )
    p.add_argument(
        "--pipeline", dest="estimator", choices=names, action=_DeprecatedAlias, help=argparse.SUPPRESS
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        type=_override,
        metavar="KEY=VALUE",
        help="override a config key (dotted path, YAML value), e.g. --set perception.rgbd.depth_max_m=0.8; "
        "repeatable, applied last",
    )
    p.add_argument(
        "--target",
        metavar="FILE",
        help="block YAML {size_m: [x, y, z], color_rgb: [r, g, b]}: overrides target.size_m / color_rgb",
    )
    p.add_argument(
        "--hsv-model",
        metavar="FILE",
        help="HS classifier JSON (rgbd-servo hsv-train): same as --set perception.hsv.model_file=FILE",
    )
    p.add_argument("--debug-dir", help="write mask / boundary / overlay PNGs here")
    p.set_defaults(func=run_perceive)


# -- config -------------------------------------------------------------------------
def target_overrides(path: str | None) -> dict[str, Any]:
    """``{"target.size_m": ..., "target.color_rgb": ...}`` from a ``--target`` YAML file (``{}`` without one).

    The values are validated with the config (``target`` section), not here.
    """
    if path is None:
        return {}
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read target file {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError(f"target file {path} must be a mapping with size_m and color_rgb")
    unknown = set(doc) - set(TARGET_KEYS)
    if unknown:
        keys = sorted(map(str, unknown))
        raise InputError(f"target file {path}: unknown keys {keys} (expected {', '.join(TARGET_KEYS)})")
    return {f"target.{key}": doc[key] for key in TARGET_KEYS if key in doc}


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Dotted-key overrides from ``--target``, ``--hsv-model`` and ``--set``, in that order."""
    out = target_overrides(args.target)
    if args.hsv_model:
        out["perception.hsv.model_file"] = str(Path(args.hsv_model).resolve())
    for key, value in args.overrides or ():
        out[key] = value
    return out


def _one_line(exc: Exception) -> str:
    """The message of ``exc`` on one line (a multi-problem ``ConfigError`` joined with ``;``)."""
    head, *rest = str(exc).splitlines() or [""]
    if not rest:
        return head
    return f"{head.rstrip(':')}: " + "; ".join(line.strip().removeprefix("- ") for line in rest)


def load_run_config(config: str, overrides: dict[str, Any]) -> tuple[AppConfig, Path]:
    """The validated config (``--config`` path or shipped name) with ``overrides`` applied, and its path.

    Raises:
        InputError: the file is missing or invalid, or an override is (names the file and the key).
    """
    from servo_app.config import (
        ConfigError,
        apply_overrides,
        config_path_or_name,
        load_config,
        resolve_config_arg,
    )

    path = config_path_or_name(config)
    if not path.exists():
        try:  # its message lists the shipped configs when ``config`` is a name
            resolve_config_arg(config)
        except FileNotFoundError as exc:
            raise InputError(f"--config {config}: {exc}") from exc
    try:
        cfg = load_config(path)
        if "target.size_m" in overrides:  # --target describes the saved frames' block: the scene follows it
            if cfg.sim is not None:
                overrides = {"sim.target.size": overrides["target.size_m"], **overrides}
            if "box_size" in cfg.camera.params:
                overrides = {"camera.params.box_size": overrides["target.size_m"], **overrides}
        return apply_overrides(cfg, overrides), path
    except (ConfigError, OSError) as exc:
        raise InputError(_one_line(exc)) from exc


# -- inputs -------------------------------------------------------------------------
def load_color(path: str) -> np.ndarray:
    """HxWx3 RGB uint8 (or HxW grey) from an image file."""
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"cannot read colour image {path}")
    if img.dtype != np.uint8:
        raise InputError(f"colour image {path} must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1])


def load_depth(path: str, scale: float) -> np.ndarray:
    """HxW float32 metres, NaN where there is no depth."""
    if not scale > 0:
        raise InputError(f"--depth-scale must be > 0 m/count, got {scale}")
    if path.endswith(".npy"):
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read depth array {path}: {exc}") from exc
        z = raw.astype(np.float64) * (1.0 if np.issubdtype(raw.dtype, np.floating) else scale)
    else:
        import cv2

        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"cannot read depth image {path}")
        if raw.ndim != 2 or raw.dtype not in (np.uint16, np.uint8):
            raise InputError(f"depth image {path} must be single-channel 16-bit, got {raw.dtype} {raw.shape}")
        z = raw.astype(np.float64) * scale
    if z.ndim != 2:
        raise InputError(f"depth {path} must be 2-D, got shape {z.shape}")
    z[~np.isfinite(z) | (z <= 0)] = np.nan
    return z.astype(np.float32)


def load_frame(color_path: str, depth_path: str | None, intrinsics_path: str, depth_scale: float) -> Frame:
    """The saved frame: colour, optional aligned depth (m) and the colour image's intrinsics."""
    from drivers.intrinsics_file import load_intrinsics

    try:
        K: Intrinsics = load_intrinsics(intrinsics_path)
    except (OSError, ValueError) as exc:
        raise InputError(str(exc)) from exc
    color = load_color(color_path)
    depth = load_depth(depth_path, depth_scale) if depth_path else None
    h, w = color.shape[:2]
    if (w, h) != (K.width, K.height):
        raise InputError(f"colour image is {w}x{h} but the intrinsics are {K.width}x{K.height}")
    if depth is not None and depth.shape != (h, w):
        raise InputError(f"depth is {depth.shape[1]}x{depth.shape[0]}, colour is {w}x{h}: align them first")
    return Frame(color=color, depth=depth, intrinsics=K, index=0, t_host=0.0)


# -- output -------------------------------------------------------------------------
def pose_report(pose: ObjectPose) -> dict[str, Any]:
    """JSON-ready description of an ``ObjectPose`` (see module docstring)."""
    from drivers.transforms import euler_paper_from_R, quat_xyzw_from_R, thetau_from_R

    q = pose.quality
    out: dict[str, Any] = {"found": q.found, "reason": q.reason}
    if pose.found:
        T = pose.T_camera_object
        R = T[:3, :3]
        a, b, g = euler_paper_from_R(R)
        tu = thetau_from_R(R)
        out |= {
            "T_camera_object": np.round(T, 6).tolist(),
            "translation_m": np.round(T[:3, 3], 6).tolist(),
            "quaternion_xyzw": np.round(quat_xyzw_from_R(R), 6).tolist(),
            "euler_deg": {
                "alpha": round(float(np.degrees(a)), 3),
                "beta": round(float(np.degrees(b)), 3),
                "gamma": round(float(np.degrees(g)), 3),
                "convention": "R = Rz(gamma) Ry(beta) Rx(alpha) (paper 000 eqs. 16-17)",
            },
            "thetau_rad": np.round(tu, 6).tolist(),
            "rotation_angle_deg": round(float(np.degrees(np.linalg.norm(tu))), 3),
        }
    out["quality"] = {
        "inliers": q.inliers,
        "fitness": round(float(q.fitness), 4),
        "rmse": None if not np.isfinite(q.rmse) else round(float(q.rmse), 6),
        "mask_area_px": q.mask_area,
        "symmetry": q.symmetry,
    }
    out["timings_ms"] = q.timings_ms
    return out


def _write_debug(
    out_dir: str,
    frame: Frame,
    pose: ObjectPose,
    target: BoxTarget,
    mask: np.ndarray | None,
    extra: dict[str, np.ndarray | None],
) -> list[str]:
    """Write the debug PNGs (see module docstring) into ``out_dir``; returns the file names."""
    import cv2

    from servo_app.perception.enhance import boundary_mask

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    h, w = frame.color.shape[:2]
    m = np.zeros((h, w), dtype=bool) if mask is None else mask.astype(bool)
    written = []
    cv2.imwrite(str(d / "mask.png"), m.astype(np.uint8) * 255)
    bnd = boundary_mask(m)
    cv2.imwrite(str(d / "boundary.png"), bnd.astype(np.uint8) * 255)
    written += ["mask.png", "boundary.png"]
    rgb = frame.color if frame.color.ndim == 3 else np.repeat(frame.color[:, :, None], 3, axis=2)
    over = rgb.astype(np.float32)
    over[m] = 0.6 * over[m] + 0.4 * np.array([255.0, 255.0, 0.0])
    over = over.astype(np.uint8)
    over[bnd] = (0, 255, 0)
    if pose.found:
        _draw_pose(over, pose.T_camera_object, frame.intrinsics, target)
    cv2.imwrite(str(d / "overlay.png"), np.ascontiguousarray(over[:, :, ::-1]))
    written.append("overlay.png")
    for name, img in extra.items():
        if img is not None:
            cv2.imwrite(str(d / f"{name}.png"), img)
            written.append(f"{name}.png")
    return written


def _draw_pose(img: np.ndarray, T: np.ndarray, K: Intrinsics, target: BoxTarget) -> None:
    """Projected block edges (red) and object axes (x red, y green, z blue) on an RGB image."""
    import cv2

    c = target.corners() @ T[:3, :3].T + T[:3, 3]
    if np.any(c[:, 2] <= 1e-3):
        return
    uv = np.round(K.project(c)).astype(int)
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:  # corners differing in one sign share an edge
                cv2.line(img, tuple(map(int, uv[i])), tuple(map(int, uv[j])), (255, 0, 0), 1, cv2.LINE_AA)
    L = 0.6 * min(target.size)
    axes = np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], dtype=float) @ T[:3, :3].T + T[:3, 3]
    a = np.round(K.project(axes)).astype(int)
    for k, col in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
        cv2.line(img, tuple(map(int, a[0])), tuple(map(int, a[k + 1])), col, 2, cv2.LINE_AA)


# -- run ----------------------------------------------------------------------------
@dataclass
class Estimate:
    """One estimator's result on a frame, with what ``--debug-dir`` draws.

    Attributes:
        pose: the estimate (camera optical frame, m).
        mask: the target mask the estimator segmented (full frame), when it exposes one.
        extra: further debug images by file stem (``equalized`` for rgbd).
        alternatives: other estimates on the same frame by label, each with its ``overrides``.
    """

    pose: ObjectPose
    mask: np.ndarray | None = None
    extra: dict[str, np.ndarray | None] = field(default_factory=dict)
    alternatives: dict[str, Any] = field(default_factory=dict)


def _debug_mask(estimator: PoseEstimator, frame: Frame) -> np.ndarray | None:
    """The target mask of ``estimator``'s segmentation step, re-run with its own settings."""
    from servo_app.perception.hsv_estimator import HsvEstimator
    from servo_app.perception.planar import target_blob
    from servo_app.perception.planar_estimator import PlanarEstimator

    if frame.color.ndim != 3:
        return None
    if isinstance(estimator, HsvEstimator):
        from servo_app.perception.hsv import segment_target_with_reason

        mask, _ = segment_target_with_reason(
            frame,
            estimator.target,
            method=estimator.method,
            classifier=estimator.classifier,
            class_name=estimator.class_name,
            min_area=estimator.min_area,
        )
        return mask
    if isinstance(estimator, PlanarEstimator):
        mask, _ = target_blob(frame, estimator.target, None, estimator.params, None)
        return mask
    return None


def estimate(frame: Frame, cfg: AppConfig, name: str | None = None, debug: bool = False) -> Estimate:
    """Run the estimator ``name`` (default ``perception.estimator``) of ``cfg`` on ``frame``.

    The estimator is :func:`servo_app.loop.wiring.build_estimator` ``(cfg, name)``: the one
    ``rgbd-servo run`` uses. With ``debug``, the rgbd estimator keeps its masks and the
    segmentation mask of hsv / planar is recomputed with the estimator's own settings.

    Raises:
        InputError: the estimator needs depth and ``frame`` has none.
    """
    from servo_app.loop.wiring import build_estimator

    name = name or cfg.perception.estimator
    if frame.depth is None and ESTIMATORS.resolve(name).needs_depth:
        raise InputError(f"estimator {name!r} needs --depth (it registers the depth image)")
    est = build_estimator(cfg, name)
    if debug and hasattr(est, "keep_debug"):
        setattr(est, "keep_debug", True)  # noqa: B010 - not part of the PoseEstimator protocol
    result = Estimate(est.estimate(frame))
    if debug:
        dbg = getattr(est, "debug", None)  # the rgbd estimator's record of its last frame
        if dbg is not None:
            result.mask = getattr(dbg, "mask", None)
            result.extra["equalized"] = getattr(dbg, "equalized", None)
        else:
            result.mask = _debug_mask(est, frame)
    if name == "planar":
        result.alternatives = _planar_alternative(frame, cfg)
    return result


def _planar_alternative(frame: Frame, cfg: AppConfig) -> dict[str, Any]:
    """The other ``perception.planar.method``'s estimate, same config otherwise (labelled by method)."""
    from servo_app.config import apply_overrides
    from servo_app.loop.wiring import build_estimator

    method = getattr(cfg.perception.params("planar"), "method", "pnp")
    other = "mhd_annealing" if method == "pnp" else "pnp"
    overrides = {"perception.planar.method": other}
    pose = build_estimator(apply_overrides(cfg, overrides), "planar").estimate(frame)
    return {other: {"overrides": overrides, **pose_report(pose)}}


def _bad_input(exc: Exception) -> int:
    """Print the one-line ``bad_input`` report (JSON on stdout, the line on stderr); exit status 2."""
    reason = f"bad_input: {_one_line(exc)}"
    print(json.dumps({"found": False, "reason": reason}, indent=2))
    print(f"error: {reason}", file=sys.stderr)
    return 2


def run_perceive(args: argparse.Namespace) -> int:
    """The ``perceive`` command: exit 0 found, 1 not found, 2 unusable input or config."""
    try:
        overrides = config_overrides(args)
        cfg, config_path = load_run_config(args.config, overrides)
        frame = load_frame(args.color, args.depth, args.intrinsics, args.depth_scale)
        name = args.estimator or cfg.perception.estimator
        result = estimate(frame, cfg, name, debug=bool(args.debug_dir))
    except InputError as exc:
        return _bad_input(exc)
    doc: dict[str, Any] = {
        "estimator": name,
        "config": str(config_path),
        "overrides": overrides,
        **pose_report(result.pose),
    }
    if result.alternatives:
        doc["alternatives"] = result.alternatives
    if args.debug_dir:
        doc["debug_files"] = _write_debug(
            args.debug_dir, frame, result.pose, cfg.target.box(), result.mask, result.extra
        )
    print(json.dumps(doc, indent=2, default=str))
    return 0 if result.pose.found else 1


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience entry point
    """``rgbd-servo perceive ARGS``."""
    ap = argparse.ArgumentParser(prog="rgbd-servo")
    register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *(argv if argv is not None else sys.argv[1:])])
    return int(args.func(args))
