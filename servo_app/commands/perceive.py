"""``rgbd-servo perceive``: run one pose estimator on a saved frame and print JSON.

    rgbd-servo perceive --color frame.png [--depth depth.png|depth.npy] --intrinsics cam.yaml
                        [--pipeline rgbd|planar|traditional|hsv] [--target block.yaml]
                        [--depth-scale 0.001] [--hsv-model classifier.json] [--debug-dir DIR]

Inputs:

* ``--color``: 8-bit RGB (or grey) image, any format OpenCV reads.
* ``--depth``: aligned depth. A 16-bit PNG holds counts; metres = counts x
  ``--depth-scale`` (default 0.001 m/count; the SR300 reports its own scale
  through librealsense, often 0.000125). A ``.npy`` array is metres when it is
  floating point, counts (x ``--depth-scale``) when it is integer. 0, negative
  and non-finite values are "no depth".
* ``--intrinsics``: YAML/JSON read by ``drivers.intrinsics_file.load_intrinsics``
  (fx fy cx cy width height [model coeffs], or a ROS camera_info file).
* ``--target``: YAML ``{size_m: [x, y, z], color_rgb: [r, g, b]}``; default the
  80 x 50 x 40 mm pink block.

Output (stdout, JSON): ``found``, ``reason``, ``T_camera_object`` (4x4, m),
``translation_m``, ``quaternion_xyzw``, ``euler_deg`` (paper 000 eqs. 14-17:
R = Rz(gamma) Ry(beta) Rx(alpha), alpha = atan2(r32, r33), beta = asin(-r31),
gamma = atan2(r21, r11)), ``thetau_rad`` (axis-angle vector), ``quality`` and
``timings_ms``. ``--pipeline planar`` reports the MHD + annealing estimate and
the PnP one under ``alternatives.pnp``; ``hsv`` segments with the HS classifier
(``--hsv-model``, else a circle around the target's hue/saturation) and then
registers the depth (RGB-D) or runs PnP (no depth).

Exit status: 0 found, 1 not found (JSON still printed), 2 unreadable input.
``--debug-dir`` writes ``mask.png``, ``boundary.png``, ``overlay.png`` (mask
tint, boundary, projected block edges and axes) and, for rgbd, ``equalized.png``
(the target's histogram-equalised grey image, eqs. 6-8).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame, Intrinsics
from servo_app.perception.types import ObjectPose

PIPELINES = ("rgbd", "planar", "traditional", "hsv")


class InputError(ValueError):
    """A file given on the command line is missing or unusable."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "perceive",
        help="estimate the block pose in a saved frame (JSON)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--color", required=True, help="colour image (PNG, ...)")
    p.add_argument("--depth", help="aligned depth: 16-bit PNG (counts) or .npy (metres if float)")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth count (default 0.001)")
    p.add_argument("--intrinsics", required=True, help="intrinsics YAML/JSON of the colour image")
    p.add_argument("--pipeline", choices=PIPELINES, default="rgbd", help="estimator (default rgbd)")
    p.add_argument("--target", help="block YAML: {size_m: [x, y, z], color_rgb: [r, g, b]}")
    p.add_argument("--hsv-model", help="HS classifier JSON (HSClassifier.to_dict) for --pipeline hsv")
    p.add_argument("--debug-dir", help="write mask / boundary / overlay PNGs here")
    p.set_defaults(func=run_perceive)


# -- inputs -------------------------------------------------------------------------
def load_target(path: str | None) -> BoxTarget:
    """``BoxTarget`` from a YAML file (``size_m``, ``color_rgb``), or the default block."""
    if path is None:
        return DEFAULT_TARGET
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read target file {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError(f"target file {path} must be a mapping with size_m and color_rgb")
    unknown = set(doc) - {"size_m", "color_rgb"}
    if unknown:
        raise InputError(f"target file {path}: unknown keys {sorted(unknown)} (expected size_m, color_rgb)")
    try:
        size = tuple(float(v) for v in doc.get("size_m", DEFAULT_TARGET.size))
        rgb = tuple(int(v) for v in doc.get("color_rgb", DEFAULT_TARGET.color_rgb))
        if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
            raise ValueError(f"color_rgb must be three values 0..255, got {list(rgb)}")
        return BoxTarget(size=size, color_rgb=rgb)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InputError(f"target file {path}: {exc}") from exc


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
    out_dir: str, frame: Frame, pose: ObjectPose, target: BoxTarget, mask: np.ndarray | None, extra: dict
) -> list[str]:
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
def estimate(frame: Frame, pipeline: str, target: BoxTarget, hsv_model: str | None = None):
    """(ObjectPose, mask or None, extra debug images, alternatives dict) for one frame."""
    extra: dict[str, np.ndarray | None] = {}
    alternatives: dict[str, Any] = {}
    mask = None
    if pipeline == "rgbd":
        from servo_app.perception.rgbd_pipeline import RGBDPipeline

        pipe = RGBDPipeline(target, keep_debug=True)
        pose = pipe.estimate(frame)
        mask, extra["equalized"] = pipe.debug.mask, pipe.debug.equalized
    elif pipeline == "traditional":
        from servo_app.perception.traditional import TraditionalPipeline

        pose = TraditionalPipeline(target).estimate(frame)
    elif pipeline == "planar":
        from servo_app.perception.hsv import segment_target_with_reason
        from servo_app.perception.planar import estimate_planar_pnp
        from servo_app.perception.planar_mhd import estimate_planar_mhd

        planar = Frame(frame.color, None, frame.intrinsics, frame.index, frame.t_host)
        pose = estimate_planar_mhd(planar, target)
        alternatives["pnp"] = pose_report(estimate_planar_pnp(planar, target))
        if not planar.is_mono:
            mask, _ = segment_target_with_reason(planar, target)
    elif pipeline == "hsv":
        from servo_app.perception.hsv import HSClassifier, segment_target_with_reason

        clf = None
        if hsv_model:
            try:
                clf = HSClassifier.from_dict(json.loads(Path(hsv_model).read_text()))
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise InputError(f"cannot load HS classifier {hsv_model}: {exc}") from exc
        mask, why = segment_target_with_reason(
            frame, target, method="hsv" if clf is not None else "threshold", classifier=clf
        )
        if why:
            pose = ObjectPose.not_found(why)
        elif frame.depth is not None:
            from servo_app.perception.rgbd_pipeline import RGBDPipeline

            pose = RGBDPipeline(target).estimate_with_mask(frame, mask)
        else:
            from servo_app.perception.planar import estimate_planar_pnp

            pose = estimate_planar_pnp(frame, target, mask=mask)
    else:
        raise InputError(f"unknown pipeline {pipeline!r}; choose from {', '.join(PIPELINES)}")
    return pose, mask, extra, alternatives


def run_perceive(args: argparse.Namespace) -> int:
    try:
        target = load_target(args.target)
        frame = load_frame(args.color, args.depth, args.intrinsics, args.depth_scale)
        if args.pipeline in ("rgbd", "traditional") and frame.depth is None:
            raise InputError(f"--pipeline {args.pipeline} needs --depth")
        pose, mask, extra, alternatives = estimate(frame, args.pipeline, target, args.hsv_model)
    except InputError as exc:
        print(json.dumps({"found": False, "reason": f"bad_input: {exc}"}, indent=2))
        return 2
    doc = {"pipeline": args.pipeline, **pose_report(pose)}
    if alternatives:
        doc["alternatives"] = alternatives
    if args.debug_dir:
        doc["debug_files"] = _write_debug(args.debug_dir, frame, pose, target, mask, extra)
    print(json.dumps(doc, indent=2))
    return 0 if pose.found else 1


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience entry point
    ap = argparse.ArgumentParser(prog="rgbd-servo")
    register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *(argv if argv is not None else sys.argv[1:])])
    return int(args.func(args))
