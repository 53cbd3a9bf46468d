"""Benchmarks of the planar-camera estimators and of the HS classifier + stereo centroid.

Called by the ``rgbd-servo bench perception`` harness (``servo_app.bench.perception``)
and runnable alone: ``python -m servo_app.bench.perception_planar [--n N]`` prints JSON.

* ``bench_planar(frames)``: ``frames`` is a list of ``(Frame, T_camera_object_truth)``.
  Each frame is estimated four ways -- PnP and MHD+annealing, each *cold* (no
  prior) and *tracking* (prior = truth perturbed by ``track_perturb`` = 3 mm /
  2 deg, as the previous frame's pose would be). Errors are minimised over the
  block's symmetries (the estimators return one of the equivalent poses).
* ``bench_hsv_stereo(samples)``: ``samples`` is a list of ``StereoSample``.
  HSV: per-pixel precision/recall of the target mask (largest component of the
  classifier's target class) against the truth mask, per lighting condition.
  Stereo: the triangulated centroid versus the **visible-surface centroid**:
  the mean of the 3D points (left camera frame) of the block surface seen
  through the left camera's truth-mask pixels. Also reported: the offset of
  that truth from the block centre (why the block centre is *not* the truth),
  and the error against the triangulation of the truth masks' centroids
  (the error due to segmentation alone).

Without data the functions render synthetic frames (``servo_app.perception.synthetic``)
with textured background, similar-colour distractors, lighting changes and noise.
Latencies: wall clock (``latency_ms``) and process CPU time (``latency_cpu_ms``,
what the estimator costs regardless of other load on a shared machine), same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import dataclass, field

import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame, Intrinsics
from servo_app.perception.components import centroid, largest_component
from servo_app.perception.hsv import HSClassifier, draw_samples
from servo_app.perception.planar import PlanarParams, estimate_planar_pnp
from servo_app.perception.planar_mhd import estimate_planar_mhd
from servo_app.perception.stereo import StereoCentroidLocator, projection_matrices, triangulate_points
from servo_app.perception.synthetic import Lighting, SceneBox, look_at_box_pose, render_scene
from servo_app.perception.wireframe import raycast_box, symmetric_pose_error

#: Basler acA640-90gc with a 6 mm lens, as in the MuJoCo world (drivers/mujoco/cameras.py).
BASLER_INTRINSICS = Intrinsics(810.81, 810.81, 329.0, 246.5, 659, 494)
#: One camera of the stereo head (640x480, f = 700 px), 6.35 cm baseline.
STEREO_INTRINSICS = Intrinsics(700.0, 700.0, 319.5, 239.5, 640, 480)
STEREO_BASELINE = 0.0635

#: Distractor colours: two of similar hue to the pink target (red, violet) and two others.
DISTRACTOR_COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (200, 45, 50),
    "violet": (150, 80, 205),
    "orange": (235, 140, 40),
    "green": (60, 160, 80),
}

#: Lighting conditions of the HSV test (the classifier is trained under "nominal").
LIGHTING_CONDITIONS: dict[str, Lighting] = {
    "nominal": Lighting(),
    "dim": Lighting(gain=0.55),
    "bright": Lighting(gain=1.2),
    "warm": Lighting(tint=(1.06, 1.0, 0.9)),
    "cool": Lighting(tint=(0.92, 1.0, 1.06)),
    "side_light": Lighting(direction=(-0.9, 0.2, 0.4), ambient=0.3, diffuse=0.75),
}


class _Clock:
    """Wall and CPU (process) time of a block in ms: the CPU time is what the
    estimator itself costs, robust to other jobs on a shared machine."""

    def __enter__(self) -> _Clock:
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = (time.perf_counter() - self.w0) * 1e3
        self.cpu = (time.process_time() - self.c0) * 1e3


def _stats(values: list[float], scale: float = 1.0) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64) * scale
    if len(a) == 0:
        return {"n": 0}
    return {
        "n": len(a),
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
    }


def _perturb(T: np.ndarray, rng: np.random.Generator, dt: float, dr_deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(dr_deg) * axis).as_matrix() @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + dt * d
    return out


# ---------------------------------------------------------------------------------------------
# synthetic data
# ---------------------------------------------------------------------------------------------
def _distractors(rng: np.random.Generator, T_target: np.ndarray, k: int = 3) -> list[SceneBox]:
    """Blocks of other colours beside the target (not overlapping it in the image, mostly)."""
    names = list(DISTRACTOR_COLOURS)
    out = []
    for j in range(k):
        T = look_at_box_pose(T_target[2, 3] + rng.uniform(-0.05, 0.1), rng, max_offset=0.0)
        ang = 2 * np.pi * (j / k) + rng.uniform(-0.3, 0.3)
        T[:2, 3] = T_target[:2, 3] + 0.11 * T_target[2, 3] / 0.4 * np.array([np.cos(ang), np.sin(ang)])
        size = tuple(float(x) for x in rng.uniform(0.025, 0.045, size=3))
        out.append(SceneBox(T, size, DISTRACTOR_COLOURS[names[(j + int(rng.integers(4))) % 4]]))
    return out


def synthetic_planar_frames(
    n: int = 30,
    seed: int = 0,
    intrinsics: Intrinsics = BASLER_INTRINSICS,
    distance: tuple[float, float] = (0.36, 0.44),
    target: BoxTarget = DEFAULT_TARGET,
) -> list[tuple[Frame, np.ndarray]]:
    """``n`` (Frame, T_camera_object) pairs at ~0.4 m with distractors and varied lighting."""
    rng = np.random.default_rng(seed)
    out = []
    lights = list(LIGHTING_CONDITIONS.values())
    for i in range(n):
        T = look_at_box_pose(rng.uniform(*distance), rng, max_offset=0.03)
        boxes = [SceneBox(T, target.size, target.color_rgb), *_distractors(rng, T)]
        scene = render_scene(intrinsics, boxes, lighting=lights[i % len(lights)], rng=rng, index=i)
        out.append((scene.frame, T))
    return out


@dataclass
class StereoSample:
    """One stereo pair with truth.

    Attributes:
        left, right: frames (RGB) of the left and right camera.
        T_left_object: block pose in the left camera optical frame.
        T_right_left: left camera in the right camera frame (extrinsics).
        condition: lighting label.
        masks_left: truth visible masks of the left image, per colour class
            ("target" and distractor classes), for training and P/R.
        depth_left: truth z-depth of the left image (m, NaN off objects), for the
            visible-surface centroid; when None it is ray-cast from the pose.
        masks_right: truth masks of the right image (only "target" is used).
        ignore_left: pixels of objects with the *same* colour as the target (left
            image), which no colour classifier can tell apart; None if there are none.
    """

    left: Frame
    right: Frame
    T_left_object: np.ndarray
    T_right_left: np.ndarray
    condition: str = "nominal"
    masks_left: dict[str, np.ndarray] = field(default_factory=dict)
    depth_left: np.ndarray | None = None
    masks_right: dict[str, np.ndarray] = field(default_factory=dict)
    ignore_left: np.ndarray | None = None

    @property
    def touches_same_colour(self) -> bool:
        """True when a same-colour object touches the target in the left image (within 3 px)."""
        import cv2

        t = self.masks_left.get("target")
        if self.ignore_left is None or t is None or not self.ignore_left.any():
            return False
        grown = cv2.dilate(t.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        return bool((grown & self.ignore_left).any())


def synthetic_stereo_samples(
    n: int = 30,
    seed: int = 1,
    intrinsics: Intrinsics = STEREO_INTRINSICS,
    baseline: float = STEREO_BASELINE,
    distance: tuple[float, float] = (0.36, 0.44),
    target: BoxTarget = DEFAULT_TARGET,
) -> list[StereoSample]:
    """Rectified stereo pairs (right camera at +baseline along left x) under all lighting conditions."""
    rng = np.random.default_rng(seed)
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -baseline  # X_right = X_left - b (right camera centre at x = +b)
    names = list(LIGHTING_CONDITIONS)
    out = []
    for i in range(n):
        cond = names[i % len(names)]
        T = look_at_box_pose(rng.uniform(*distance), rng, max_offset=0.03)
        colours = list(DISTRACTOR_COLOURS.items())
        boxes = [SceneBox(T, target.size, target.color_rgb)]
        labels = ["target"]
        for j, d in enumerate(_distractors(rng, T, k=4)):
            name, rgb = colours[j]
            boxes.append(SceneBox(d.T_camera_object, d.size, rgb))
            labels.append(name)
        bg_seed = int(rng.integers(1 << 31))
        views = []
        for T_cam_left in (np.eye(4), T_right_left):
            moved = [SceneBox(T_cam_left @ b.T_camera_object, b.size, b.color_rgb) for b in boxes]
            views.append(
                render_scene(
                    intrinsics,
                    moved,
                    lighting=LIGHTING_CONDITIONS[cond],
                    rng=np.random.default_rng(bg_seed),
                    index=i,
                )
            )
        left, right = views
        out.append(
            StereoSample(
                left=left.frame,
                right=right.frame,
                T_left_object=T,
                T_right_left=T_right_left,
                condition=cond,
                masks_left=dict(zip(labels, left.masks, strict=True)),
                depth_left=left.depth_boxes,
                masks_right=dict(zip(labels, right.masks, strict=True)),
            )
        )
    return out


# ---------------------------------------------------------------------------------------------
# MuJoCo data
# ---------------------------------------------------------------------------------------------
def _mujoco_world(seed: int):
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from drivers.mujoco.world import SimWorld, WorldParams

    return SimWorld(WorldParams(seed=seed))


#: MuJoCo geoms with (nearly) the target's colour (drivers/mujoco/scene.py): not separable by colour.
SAME_COLOUR_GEOMS = ("pink_cube", "stand_plate")


def _render_block(
    world, camera: str, T_camera_object: np.ndarray, rng: np.random.Generator, noise: bool = True
):
    """Teleport the block to ``T_camera_object`` of ``camera``.

    Returns (RGB, truth mask, truth T_camera_object, mask of same-colour objects).
    """
    from drivers.mujoco.depth_noise import apply_color_noise

    world.set_target_pose(world.truth.T_base_camera(camera) @ T_camera_object)
    rgb, _ = world.render_now(camera)
    seg = world.render_segmentation(camera)
    mask = seg == world.ids.target_geom
    ids = [world.mj.mj_name2id(world.model, world.mj.mjtObj.mjOBJ_GEOM, n) for n in SAME_COLOUR_GEOMS]
    same = np.isin(seg, [i for i in ids if i >= 0])
    model = world.params.stereo if camera.startswith("stereo") else world.params.basler
    color = apply_color_noise(np.ascontiguousarray(rgb), model.color_noise, rng) if noise else rgb
    return np.ascontiguousarray(color), mask, world.truth.T_camera_object(camera), same


def _unoccluded(mask: np.ndarray, T: np.ndarray, size, intr: Intrinsics, border: int = 3) -> bool:
    """The whole block is in view and not hidden behind scene objects (> 97 % of its ray-cast area)."""
    depth, _ = raycast_box(T, size, intr)
    full = np.isfinite(depth)
    if full.sum() < 200 or mask.sum() < 0.97 * full.sum():
        return False
    return not (
        full[:border].any() or full[-border:].any() or full[:, :border].any() or full[:, -border:].any()
    )


def mujoco_planar_frames(
    n: int = 30,
    seed: int = 0,
    distance: tuple[float, float] = (0.36, 0.44),
    target: BoxTarget = DEFAULT_TARGET,
) -> list[tuple[Frame, np.ndarray]]:
    """``n`` Basler frames rendered by the MuJoCo world with truth ``T_camera_object``.

    The arm stays at its ready pose; the block is teleported to random poses
    ~0.4 m in front of the hand-mounted Basler (top tilted 10-50 deg towards the
    camera, random spin), in front of the table/AGV scene; light level varies
    0.6-1.3 x nominal; the world's colour noise is applied. Occluded or
    cut-off blocks are re-drawn.
    """
    rng = np.random.default_rng(seed)
    world = _mujoco_world(seed)
    try:
        intr = world.truth.intrinsics("basler")
        out: list[tuple[Frame, np.ndarray]] = []
        tries = 0
        while len(out) < n and tries < 20 * n:
            tries += 1
            world.set_light_level(float(rng.uniform(0.6, 1.3)))
            T = look_at_box_pose(rng.uniform(*distance), rng, max_offset=0.03)
            color, mask, T_true, _ = _render_block(world, "basler", T, rng)
            if not _unoccluded(mask, T_true, target.size, intr):
                continue
            out.append((Frame(color, None, intr, len(out), float(len(out))), T_true))
        return out
    finally:
        world.close()


def mujoco_stereo_samples(
    n: int = 30,
    seed: int = 1,
    distance: tuple[float, float] = (0.36, 0.44),
    target: BoxTarget = DEFAULT_TARGET,
    light_levels: dict[str, float] | None = None,
) -> list[StereoSample]:
    """Stereo pairs from the MuJoCo binocular head (6.35 cm baseline) with truth.

    The block is teleported ~0.4 m in front of the left camera (random tilt/spin);
    lighting cycles through ``light_levels`` (name -> level x nominal; default
    nominal 1.0, dim 0.6, bright 1.3). Truth masks come from segmentation renders.
    """
    levels = light_levels or {"nominal": 1.0, "dim": 0.6, "bright": 1.3}
    rng = np.random.default_rng(seed)
    world = _mujoco_world(seed)
    try:
        intr_l = world.truth.intrinsics("stereo_left")
        intr_r = world.truth.intrinsics("stereo_right")
        from drivers.transforms import invert

        T_right_left = invert(world.truth.T_base_camera("stereo_right")) @ world.truth.T_base_camera(
            "stereo_left"
        )
        names = list(levels)
        out: list[StereoSample] = []
        tries = 0
        while len(out) < n and tries < 20 * n:
            tries += 1
            cond = names[len(out) % len(names)]
            world.set_light_level(levels[cond])
            T = look_at_box_pose(rng.uniform(*distance), rng, max_offset=0.06)
            col_l, mask_l, T_l, same_l = _render_block(world, "stereo_left", T, rng)
            col_r, mask_r, T_r, _ = _render_block(world, "stereo_right", T_right_left @ T, rng)
            if not (
                _unoccluded(mask_l, T_l, target.size, intr_l)
                and _unoccluded(mask_r, T_r, target.size, intr_r)
            ):
                continue
            i = len(out)
            out.append(
                StereoSample(
                    left=Frame(col_l, None, intr_l, i, float(i)),
                    right=Frame(col_r, None, intr_r, i, float(i)),
                    T_left_object=T_l,
                    T_right_left=T_right_left,
                    condition=cond,
                    masks_left={"target": mask_l},
                    masks_right={"target": mask_r},
                    ignore_left=same_l,
                )
            )
        return out
    finally:
        world.close()


# ---------------------------------------------------------------------------------------------
# planar benchmark
# ---------------------------------------------------------------------------------------------
def bench_planar(
    frames: list[tuple[Frame, np.ndarray]] | None = None,
    target: BoxTarget = DEFAULT_TARGET,
    params: PlanarParams | None = None,
    track_perturb: tuple[float, float] = (0.003, 2.0),
    seed: int = 0,
) -> dict:
    """Accuracy / latency of ``estimate_planar_pnp`` and ``estimate_planar_mhd`` (see module doc).

    Returns a JSON-ready dict: per method and mode, success rate, translation error
    (mm) and rotation error (deg) stats, latency (ms) stats and per-stage medians.
    """
    if frames is None:
        frames = synthetic_planar_frames(30, seed)
    params = params or PlanarParams()
    rng = np.random.default_rng(seed + 7)
    runs = {
        "pnp_cold": lambda f, prior: estimate_planar_pnp(f, target, params=params),
        "pnp_tracking": lambda f, prior: estimate_planar_pnp(f, target, prev_T=prior, params=params),
        "mhd_cold": lambda f, prior: estimate_planar_mhd(f, target, params=params),
        "mhd_tracking": lambda f, prior: estimate_planar_mhd(f, target, init_T=prior, params=params),
    }
    acc: dict[str, dict[str, list]] = {
        k: {"t": [], "r": [], "ms": [], "cpu": [], "stages": [], "fail": []} for k in runs
    }
    for frame, T_true in frames:
        prior = _perturb(T_true, rng, *track_perturb)
        for name, fn in runs.items():
            with _Clock() as clk:
                pose = fn(frame, prior)
            a = acc[name]
            a["ms"].append(clk.wall)
            a["cpu"].append(clk.cpu)
            if not pose.found:
                a["fail"].append(pose.quality.reason)
                continue
            et, er = symmetric_pose_error(pose.T_camera_object, T_true, target.size)
            a["t"].append(et)
            a["r"].append(er)
            a["stages"].append(pose.quality.timings_ms)
    out: dict = {
        "frames": len(frames),
        "image": f"{frames[0][0].intrinsics.width}x{frames[0][0].intrinsics.height}" if frames else "",
        "distance_m": _stats([T[2, 3] for _, T in frames]),
        "tracking_prior_error": {"translation_mm": track_perturb[0] * 1e3, "rotation_deg": track_perturb[1]},
        "targets": {"median_translation_mm": 5.0, "median_rotation_deg": 2.0},
    }
    for name, a in acc.items():
        stages = sorted({k for s in a["stages"] for k in s})
        res = {
            "success_rate": 1.0 - len(a["fail"]) / max(len(frames), 1),
            "translation_mm": _stats(a["t"], 1e3),
            "rotation_deg": _stats(a["r"], 180 / np.pi),
            "latency_ms": _stats(a["ms"]),
            "latency_cpu_ms": _stats(a["cpu"]),
            "stage_median_ms": {k: float(np.median([s[k] for s in a["stages"] if k in s])) for k in stages},
            "failures": sorted(set(a["fail"]))[:5],
        }
        if a["t"]:
            res["meets_target"] = bool(
                np.median(a["t"]) * 1e3 <= 5.0 and np.degrees(np.median(a["r"])) <= 2.0
            )
        out[name] = res
    return out


# ---------------------------------------------------------------------------------------------
# HSV + stereo benchmark
# ---------------------------------------------------------------------------------------------
def _visible_surface_centroid(sample: StereoSample, target: BoxTarget = DEFAULT_TARGET) -> np.ndarray | None:
    """Mean 3D point (left camera frame, m) of the target surface seen by the left truth mask."""
    intr = sample.left.intrinsics
    mask = sample.masks_left.get("target")
    depth = sample.depth_left
    if depth is None or mask is None:
        depth_r, _ = raycast_box(sample.T_left_object, target.size, intr)
        depth = depth_r
        mask = np.isfinite(depth_r) if mask is None else mask
    sel = mask & np.isfinite(depth)
    if not sel.any():
        return None
    v, u = np.nonzero(sel)
    z = depth[v, u].astype(np.float64)
    x = (u - intr.cx) / intr.fx * z
    y = (v - intr.cy) / intr.fy * z
    return np.array([x.mean(), y.mean(), z.mean()])


def train_classifier(
    samples: list[StereoSample],
    n: int = 100,
    seed: int = 0,
    conditions: tuple[str, ...] | None = None,
    n_frames: int = 6,
    value_bins: int = 0,
    **classifier_kw: float,
) -> tuple[HSClassifier, list[int]]:
    """Fit the HS classifier on ``n`` random pixels per class (paper 001: n = 100).

    The pixels are drawn from the left truth masks (eroded by 1 px: no mixed edge
    pixels) of the first ``n_frames`` samples lit by one of ``conditions`` (None:
    any) -- "representative samples" spanning the working illumination. The draw
    is uniform over the pooled pixels, or with ``value_bins`` > 0 stratified over
    brightness bands (``hsv.draw_samples``; wider circles, see
    ``servo_app.perception.hsv``). ``classifier_kw`` go to ``HSClassifier``.
    Returns the classifier and the indices of the training samples (exclude them
    from tests).
    """
    import cv2

    n_frames = max(1, min(n_frames, len(samples) // 2))  # keep at least half of the samples for testing
    picked = [i for i, s in enumerate(samples) if conditions is None or s.condition in conditions][:n_frames]
    picked = picked or [0]
    pools: dict[str, list[np.ndarray]] = {}
    for i in picked:
        s = samples[i]
        for name, m in s.masks_left.items():
            core = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            if core.any():
                pools.setdefault(name, []).append(s.left.color[core])
    clf = HSClassifier(**classifier_kw)
    by_class = {}
    for k, (name, parts) in enumerate(pools.items()):
        pix = draw_samples(np.concatenate(parts), n, seed + k, value_bins, clf.min_value)
        if len(pix) >= 10:
            by_class[name] = pix
    return clf.fit(by_class), picked


def _roi_crop(
    frame: Frame, centre: tuple[float, float], size: tuple[int, int]
) -> tuple[Frame, tuple[int, int]]:
    """A ``size`` (w, h) crop around ``centre`` (paper 001: 320x240 ROI) and its (x0, y0) offset."""
    w, h = size
    W, H = frame.intrinsics.width, frame.intrinsics.height
    x0 = int(np.clip(round(centre[0] - w / 2), 0, max(W - w, 0)))
    y0 = int(np.clip(round(centre[1] - h / 2), 0, max(H - h, 0)))
    i = frame.intrinsics
    crop = Intrinsics(i.fx, i.fy, i.cx - x0, i.cy - y0, min(w, W), min(h, H), i.model, i.coeffs)
    img = frame.color[y0 : y0 + crop.height, x0 : x0 + crop.width]
    return Frame(np.ascontiguousarray(img), None, crop, frame.index, frame.t_host), (x0, y0)


def _precision_recall(
    clf: HSClassifier, samples: list[StereoSample], class_name: str, skip: list[int]
) -> dict:
    """Per condition: precision/recall of the largest-component class mask vs the truth mask.

    Only samples not in ``skip`` (the training frames) are scored. Also: the same
    precision not counting pixels of same-colour objects (``StereoSample.ignore_left``,
    which no colour classifier can tell apart; equal to the precision when the
    sample has none marked), and the per-pixel precision of the classifier mask
    over all pixels except same-colour objects.
    """
    per: dict[str, dict[str, list[float]]] = {}
    for k, s in enumerate(samples):
        truth = s.masks_left.get(class_name)
        if truth is None or k in skip:
            continue
        raw = clf.predict_mask(s.left.color, class_name)
        pred = largest_component(raw, 15)
        keep = ~s.ignore_left if s.ignore_left is not None else np.ones_like(raw)
        tp = float((pred & truth).sum())
        c = per.setdefault(s.condition, {"precision": [], "recall": [], "sep": [], "excl": []})
        c["precision"].append(tp / max(float(pred.sum()), 1.0))
        c["excl"].append(tp / max(float((pred & keep).sum()), 1.0))
        c["recall"].append(tp / max(float(truth.sum()), 1.0))
        c["sep"].append(float((raw & truth).sum()) / max(float((raw & keep).sum()), 1.0))
    return {
        cond: {
            "precision_mean": float(np.mean(v["precision"])),
            "precision_min": float(np.min(v["precision"])),
            "precision_excl_same_colour_min": float(np.min(v["excl"])),
            "recall_mean": float(np.mean(v["recall"])),
            "recall_min": float(np.min(v["recall"])),
            "pixel_precision_excl_same_colour_min": float(np.min(v["sep"])),
            "n": len(v["precision"]),
        }
        for cond, v in per.items()
    }


def bench_hsv_stereo(
    samples: list[StereoSample] | None = None,
    classifier: HSClassifier | None = None,
    class_name: str = "target",
    roi: tuple[int, int] | None = (320, 240),
    seed: int = 1,
    target: BoxTarget = DEFAULT_TARGET,
    train_conditions: tuple[str, ...] | None = ("nominal", "dim"),
    compare_all_conditions: bool = True,
) -> dict:
    """HS-classifier precision/recall per lighting condition and stereo centroid accuracy/latency.

    The classifier (unless given) is trained on 100 px per class drawn from the
    first frames lit by ``train_conditions`` (None: any; see ``train_classifier``;
    its class masks are closed with a 3x3 disc before the largest component, see
    ``servo_app.perception.hsv``) and scored on all other frames, so the remaining
    conditions are *unseen* illumination. The stereo sections use every pair
    (``stereo_centroid.error_non_training_pairs_mm``: without the classifier's
    training pairs). With ``compare_all_conditions`` a second classifier
    is scored too (``hsv_trained_on_all_conditions``): trained on frames of every
    condition, up to two H-S circles per class (k-means mixture) and *no*
    over-exposure metric (``clip_value=256``), i.e. V only as the dark-pixel
    validity gate -- the paper's model with the clipped colour learned as a
    second circle instead of handled by a V-dependent metric.

    ``roi``: crop both images to this (w, h) around the target's truth projection
    before locating (paper 001 processes a 320x240 region of interest); None = full frames.
    """
    if samples is None:
        samples = synthetic_stereo_samples(30, seed)
    train_idx: list[int] = []
    if classifier is None:
        classifier, train_idx = train_classifier(samples, conditions=train_conditions)
    clf = classifier
    unseen = None
    if compare_all_conditions and train_conditions is not None:
        clf_h, idx_h = train_classifier(samples, conditions=None, max_circles=2, clip_value=256)
        unseen = {
            "trained_on": "frames of all conditions; <= 2 circles per class, no over-exposure metric",
            "classifier": clf_h.to_dict(),
            "per_condition": _precision_recall(clf_h, samples, class_name, idx_h),
        }
    err, err_visible, err_centre, lat, lat_classify = [], [], [], [], []
    truth_vs_visible, truth_vs_centre, v_err, v_rot, v_lat = [], [], [], [], []
    fails: list[str] = []
    v_fails: list[str] = []
    err_clear: list[float] = []
    n_touch = fails_clear = 0
    lat_cpu: list[float] = []
    err_test: list[float] = []  # pairs not used for training the classifier
    for k_s, s in enumerate(samples):
        truth = s.masks_left.get(class_name)

        with _Clock() as clk:
            largest_component(clf.predict_mask(s.left.color, class_name), 15)
        lat_classify.append(clk.cpu)
        # stereo
        left, right = s.left, s.right
        if roi is not None:
            c_l = centroid(truth) if truth is not None else None
            c_r = centroid(s.masks_right[class_name]) if class_name in s.masks_right else None
            if c_l is None or c_r is None:
                fails.append("no truth mask for the ROI")
                continue
            left, _ = _roi_crop(left, c_l, roi)
            right, _ = _roi_crop(right, c_r, roi)
        P1, P2 = projection_matrices(left.intrinsics.K, right.intrinsics.K, s.T_right_left)
        loc = StereoCentroidLocator(clf, P1, P2, class_name)
        with _Clock() as clk:
            obs = loc.locate(left, right)
        lat.append(clk.wall)
        lat_cpu.append(clk.cpu)
        vloc = StereoCentroidLocator(clf, P1, P2, class_name, mode="vertices", target=target)
        with _Clock() as clk:
            vobs = vloc.locate(left, right)
        v_lat.append(clk.cpu)
        if vobs.found:
            v_err.append(float(np.linalg.norm(vobs.p_left - s.T_left_object[:3, 3])))
            if vobs.T_left_object is not None:
                v_rot.append(symmetric_pose_error(vobs.T_left_object, s.T_left_object, target.size)[1])
        else:
            v_fails.append(vobs.reason)
        touching = s.touches_same_colour
        n_touch += int(touching)
        if not obs.found:
            fails.append(obs.reason)
            fails_clear += int(not touching)
            continue
        truth_p = _visible_surface_centroid(s, target)
        if truth_p is not None:
            err_visible.append(float(np.linalg.norm(obs.p_left - truth_p)))
        err_centre.append(float(np.linalg.norm(obs.p_left - s.T_left_object[:3, 3])))
        if truth is not None and class_name in s.masks_right:
            P1f, P2f = projection_matrices(s.left.intrinsics.K, s.right.intrinsics.K, s.T_right_left)
            p_true_masks = triangulate_points(
                P1f, P2f, np.array([centroid(truth)]), np.array([centroid(s.masks_right[class_name])])
            )[0]
            err.append(float(np.linalg.norm(obs.p_left - p_true_masks)))
            if k_s not in train_idx:
                err_test.append(err[-1])
            if not touching:
                err_clear.append(err[-1])
            if truth_p is not None:
                truth_vs_visible.append(float(np.linalg.norm(p_true_masks - truth_p)))
            truth_vs_centre.append(float(np.linalg.norm(p_true_masks - s.T_left_object[:3, 3])))
    hsv = _precision_recall(clf, samples, class_name, train_idx)
    all_p = [v["precision_min"] for v in hsv.values()]
    all_r = [v["recall_min"] for v in hsv.values()]
    i = samples[0].left.intrinsics
    return {
        "pairs": len(samples),
        "hsv_training_pairs": sorted(train_idx),
        "image": f"{i.width}x{i.height}",
        "roi": f"{roi[0]}x{roi[1]}" if roi else "full",
        "baseline_m": float(np.linalg.norm(samples[0].T_right_left[:3, 3])),
        "distance_m": _stats([s.T_left_object[2, 3] for s in samples]),
        "classifier": clf.to_dict(),
        "hsv": {
            "per_condition": hsv,
            "precision_min": float(np.min(all_p)) if all_p else None,
            "recall_min": float(np.min(all_r)) if all_r else None,
            "trained_on": list(train_conditions) if train_conditions else "all conditions (first frames)",
            "target": 0.95,
            "classify_cpu_ms_full_frame": _stats(lat_classify),
        },
        "hsv_trained_on_all_conditions": unseen,
        "stereo_centroid": {
            "method": "paper 001: HS classifier -> largest component -> area centroids -> triangulation",
            "truth": "the same triangulation of the exact (rendered truth) silhouettes' area centroids",
            "success_rate": 1.0 - len(fails) / max(len(samples), 1),
            "error_mm": _stats(err, 1e3),
            "error_non_training_pairs_mm": _stats(err_test, 1e3),
            "pairs_touching_same_colour_object": n_touch,
            "success_rate_not_touching": 1.0 - fails_clear / max(len(samples) - n_touch, 1),
            "error_not_touching_mm": _stats(err_clear, 1e3),
            "error_vs_visible_surface_centroid_mm": _stats(err_visible, 1e3),
            "error_vs_block_centre_mm": _stats(err_centre, 1e3),
            "truth_offset_from_visible_surface_centroid_mm": _stats(truth_vs_visible, 1e3),
            "truth_offset_from_block_centre_mm": _stats(truth_vs_centre, 1e3),
            "latency_per_pair_ms": _stats(lat),
            "latency_per_pair_cpu_ms": _stats(lat_cpu),
            "target_median_error_mm": 3.0,
            "paper_latency_ms": 50.0,
            "failures": sorted(set(fails))[:5],
        },
        "stereo_vertices": {
            "method": "outline corners matched along epipolar lines, triangulated, box model fitted (Kabsch)",
            "truth": "block centre (and block orientation, modulo symmetry)",
            "success_rate": 1.0 - len(v_fails) / max(len(samples), 1),
            "pose_rate": len(v_rot) / max(len(samples), 1),
            "centre_error_mm": _stats(v_err, 1e3),
            "rotation_error_deg": _stats(v_rot, 180 / np.pi),
            "latency_per_pair_cpu_ms": _stats(v_lat),
            "failures": sorted(set(v_fails))[:5],
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="frames / stereo pairs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=["planar", "hsv_stereo"], default=None)
    ap.add_argument("--source", choices=["synthetic", "mujoco", "both"], default="both")
    args = ap.parse_args(argv)
    doc: dict = {"machine": {"python": platform.python_version(), "platform": platform.platform()}}
    sources = ["synthetic", "mujoco"] if args.source == "both" else [args.source]
    for src in sources:
        if args.only in (None, "planar"):
            make = synthetic_planar_frames if src == "synthetic" else mujoco_planar_frames
            doc[f"planar_{src}"] = bench_planar(make(args.n, args.seed), seed=args.seed)
        if args.only in (None, "hsv_stereo"):
            make_s = synthetic_stereo_samples if src == "synthetic" else mujoco_stereo_samples
            doc[f"hsv_stereo_{src}"] = bench_hsv_stereo(make_s(args.n, args.seed + 1))
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
