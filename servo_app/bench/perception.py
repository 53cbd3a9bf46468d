"""``rgbd-servo bench perception``: accuracy and latency of the perception pipelines.

Sections of the JSON result:

* ``rgbd``: the paper-000 RGB-D pipeline (``RGBDPipeline``) on >= 100
  SR300 frames rendered by the MuJoCo world (``perception_scenes``: distances
  0.25-0.6 m, varied block pose, similar-colour distractors when the world has
  them, depth and colour noise on). Frames come in short sequences: the first
  of each is a cold start (``reset()``), the others run in tracking mode.
  Errors are against ``world.truth`` and minimised over the block's symmetry
  group; success = found with error <= 10 mm and <= 5 deg. Latency: wall-clock
  medians per mode and per stage, measured with the process pinned to one CPU
  core (``os.sched_setaffinity``) so that open3d/BLAS threads cannot use a
  second one; the CPU time of the calls is reported too (less sensitive to
  other processes on a shared machine), and ``--repeat N`` pools the latency
  of N passes over the frames (with each pass's medians, and the load average
  before and after).
* ``traditional``: the full-scene FPFH+RANSAC+ICP baseline on the same
  frames, in the same run, and the latency ratios.
* ``segmentation`` (paper Fig. 4): IoU / precision / recall against the truth
  mask of the normalized-cut mask and of the conventional Otsu binarization.
* ``planar`` and ``hsv_stereo``: ``servo_app.bench.perception_planar`` on
  MuJoCo Basler frames and sim stereo pairs.

``--source mock`` (or when the MuJoCo world cannot be built) renders the
frames with the mock camera's ray-caster instead and says so in ``source``.

``--scenes randomized`` runs the held-out randomized-scene benchmark of
``servo_app.bench.perception_random`` instead of the sections above.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget
from servo_app.perception.binarize import binarize
from servo_app.perception.block_model import box_symmetries
from servo_app.perception.rgbd_pipeline import RGBDParams, RGBDPipeline
from servo_app.perception.traditional import TraditionalPipeline

#: success = found and within these errors
SUCCESS_MM = 10.0
SUCCESS_DEG = 5.0
TARGETS = {
    "success_rate": 0.99,
    "median_translation_mm": 2.0,
    "median_rotation_deg": 1.0,
    "tracking_median_latency_ms": 15.0,
    "cold_start_median_latency_ms": 100.0,
    "ratio_to_traditional": 0.3,
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenes",
        choices=["fixed", "randomized"],
        default="fixed",
        help="fixed: the sections below (MuJoCo world); randomized: the held-out randomized-scene benchmark",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=None,
        help="RGB-D frames (default 100, >= 100 for the accuracy targets; randomized scenes: default 500)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes and noise")
    parser.add_argument(
        "--sequence-length", type=int, default=3, help="frames per sequence (1 cold + tracking)"
    )
    parser.add_argument("--source", choices=["auto", "mujoco", "mock"], default="auto", help="frame renderer")
    parser.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="timing passes over the RGB-D frames (accuracy from the first; latency over all passes)",
    )
    parser.add_argument("--planar-frames", type=int, default=30, help="Basler frames for the planar section")
    parser.add_argument(
        "--stereo-pairs", type=int, default=30, help="stereo pairs for the HSV/stereo section"
    )
    parser.add_argument(
        "--skip",
        action="append",
        default=[],
        choices=["traditional", "segmentation", "planar", "hsv_stereo"],
        help="leave a section out (repeatable)",
    )
    from servo_app.bench.perception_random import add_arguments as add_randomized_arguments

    add_randomized_arguments(parser)


def _stats(values, scale: float = 1.0) -> dict:
    a = np.asarray(list(values), dtype=np.float64) * scale
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "median": round(float(np.median(a)), 4),
        "p90": round(float(np.percentile(a, 90)), 4),
        "max": round(float(a.max()), 4),
    }


def symmetric_error(T_est: np.ndarray, T_true: np.ndarray, size) -> tuple[float, float]:
    """(translation m, rotation rad) to the nearest symmetry-equivalent truth pose."""
    from drivers.transforms import pose_error

    best = (np.inf, np.inf)
    for S in box_symmetries(tuple(size)):
        Ts = T_true.copy()
        Ts[:3, :3] = T_true[:3, :3] @ S
        e = pose_error(T_est, Ts)
        if e[1] < best[1]:
            best = e
    return best


@contextmanager
def one_core():
    """Pin this process (all its threads) to one CPU core for the duration; yields the core or None."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = max(before)  # core 0 usually also serves interrupts
    try:
        os.sched_setaffinity(0, {core})
        yield core
    finally:
        os.sched_setaffinity(0, before)


# -----------------------------------------------------------------------------------------
# frames
def _mujoco_frames(args: argparse.Namespace):
    from servo_app.bench.perception_scenes import rgbd_sequences

    n_seq = int(np.ceil(args.frames / max(args.sequence_length, 1)))
    frames, info = rgbd_sequences(n_seq, max(args.sequence_length, 1), args.seed)
    return frames, {"source": "mujoco", **info}


def _mock_frames(args: argparse.Namespace, target: BoxTarget):
    """Mock-camera ray-cast frames (fallback): block on a plane, similar-colour distractors, noise."""
    from drivers.mock.render import BoxRenderer, Scene, SceneBox, ScenePlane
    from drivers.transforms import R_from_euler_paper, compose, make_T
    from drivers.types import Frame, Intrinsics
    from servo_app.bench.perception_scenes import TruthFrame

    rng = np.random.default_rng(args.seed)
    K = Intrinsics(617.2, 617.2, 318.4, 241.6, 640, 480)
    renderer = BoxRenderer(K)
    L = max(args.sequence_length, 1)
    n_seq = int(np.ceil(args.frames / L))
    out = []
    size = np.asarray(target.size)
    seq = 0
    while seq < n_seq:
        z = rng.uniform(0.25, 0.6)
        tilt = rng.uniform(-0.5, 0.5, 2)
        R = (
            R_from_euler_paper(tilt[0], tilt[1], 0.0)
            @ np.diag([1.0, -1.0, -1.0])
            @ R_from_euler_paper(0.0, 0.0, rng.uniform(-np.pi, np.pi))
        )
        T = make_T(R, [rng.uniform(-0.04, 0.04) * z / 0.4, rng.uniform(-0.03, 0.03) * z / 0.4, z])
        T_plane = T.copy()
        T_plane[:3, 3] = T[:3, 3] - T[:3, 2] * size[2] / 2
        d_off = make_T(R_from_euler_paper(0, 0, rng.uniform(-3, 3)), [rng.choice([-1, 1]) * 0.14, 0.05, 0.0])
        distractor = SceneBox(
            (0.05, 0.05, 0.05), (245, 120, 180), compose(T_plane, d_off) @ make_T(np.eye(3), [0, 0, 0.025])
        )
        ok = True
        frames = []
        for k in range(L):
            if k:
                step = make_T(
                    R_from_euler_paper(*np.radians(rng.normal(0, 0.6, 3))), rng.normal(0, 0.0025, 3)
                )
                T, T_plane, distractor = (
                    step @ T,
                    step @ T_plane,
                    SceneBox(distractor.size, distractor.color, step @ distractor.T_camera_box),
                )
            r = renderer.render(
                Scene(
                    boxes=(SceneBox(target.size, target.color_rgb, T), distractor),
                    plane=ScenePlane(T_plane, (120, 125, 118)),
                )
            )
            mask = r.mask(0)
            b = 3
            if (
                mask.sum() < 50
                or mask[:b].any()
                or mask[-b:].any()
                or mask[:, :b].any()
                or mask[:, -b:].any()
            ):
                ok = False
                break
            zt = r.depth.astype(np.float64)
            zn = zt + rng.normal(0, 1, zt.shape) * (0.0005 + 0.0025 * np.nan_to_num(zt) ** 2)
            zn[rng.random(zt.shape) < 0.002] = np.nan
            col = np.clip(r.color + rng.normal(0, 2.0, r.color.shape), 0, 255).astype(np.uint8)
            idx = len(out) + k
            frame = Frame(col, zn.astype(np.float32), K, idx, float(idx))
            frames.append(TruthFrame(frame, T.copy(), mask, seq, k, int(r.mask(1).sum())))
        if ok:
            out.extend(frames)
            seq += 1
    return out, {"source": "mock", "note": "MuJoCo world unavailable or not requested: mock ray-cast frames"}


def _load_frames(args: argparse.Namespace, target: BoxTarget):
    if args.source in ("auto", "mujoco"):
        try:
            return _mujoco_frames(args)
        except Exception as exc:  # no GL, no mujoco: fall back (auto) or report (mujoco)
            if args.source == "mujoco":
                raise
            frames, info = _mock_frames(args, target)
            info["mujoco_error"] = f"{type(exc).__name__}: {exc}"
            return frames, info
    return _mock_frames(args, target)


# -----------------------------------------------------------------------------------------
# sections
def _timed(fn, frame):
    w0, c0 = time.perf_counter(), time.thread_time()
    pose = fn(frame)
    return pose, (time.perf_counter() - w0) * 1e3, (time.thread_time() - c0) * 1e3


def bench_rgbd(frames, target: BoxTarget, params: RGBDParams | None = None, repeat: int = 1) -> dict:
    """RGB-D pipeline over the sequences (cold start on the first frame of each).

    Accuracy and failures come from the first pass; the latency statistics pool
    ``repeat`` passes over the same frames (a shared machine's load varies between
    passes; ``pass_median_ms`` lists each pass's tracking and cold medians).
    """
    pipe = RGBDPipeline(target, params)
    warm = frames[0].frame
    for _ in range(2):  # imports, first-call allocations (not a "cold start" of the pipeline)
        pipe.reset()
        pipe.estimate(warm)
    acc = {m: {"wall": [], "cpu": [], "stages": defaultdict(list)} for m in ("cold", "tracking")}
    et, er, fails, found = [], [], defaultdict(int), 0
    succ = 0
    pass_medians: list[dict[str, float]] = []
    for k in range(max(1, repeat)):
        walls: dict[str, list[float]] = {"cold": [], "tracking": []}
        for tf in frames:
            if tf.step == 0:
                pipe.reset()
            mode = "tracking" if pipe.tracking else "cold"
            pose, wall, cpu = _timed(pipe.estimate, tf.frame)
            a = acc[mode]
            a["wall"].append(wall)
            a["cpu"].append(cpu)
            walls[mode].append(wall)
            for key, v in pose.quality.timings_ms.items():
                a["stages"][key].append(v)
            if k > 0:
                continue
            if not pose.found:
                fails[pose.quality.reason.split(":")[0]] += 1
                continue
            found += 1
            t, r = symmetric_error(pose.T_camera_object, tf.T_camera_object, target.size)
            et.append(t)
            er.append(r)
            if t * 1e3 <= SUCCESS_MM and np.degrees(r) <= SUCCESS_DEG:
                succ += 1
            else:
                fails["wrong_pose"] += 1
        pass_medians.append({m: round(float(np.median(v)), 3) for m, v in walls.items() if v})
    n = len(frames)
    out = {
        "frames": n,
        "success_rate": round(succ / max(n, 1), 4),
        "found_rate": round(found / max(n, 1), 4),
        "success_definition": f"found and error <= {SUCCESS_MM} mm and <= {SUCCESS_DEG} deg",
        "failures": dict(fails),
        "translation_mm": _stats(et, 1e3),
        "rotation_deg": _stats(er, 180 / np.pi),
        "timing_passes": max(1, repeat),
        "pass_median_ms": pass_medians,
    }
    for m, a in acc.items():
        out[m] = {
            "latency_ms": _stats(a["wall"]),
            "cpu_ms": _stats(a["cpu"]),
            "stage_median_ms": {k: round(float(np.median(v)), 3) for k, v in a["stages"].items()},
        }
    return out


def bench_traditional(frames, target: BoxTarget) -> dict:
    trad = TraditionalPipeline(target)
    trad.estimate(frames[0].frame)  # warm-up
    wall, cpu, et, er = [], [], [], []
    stages: dict[str, list[float]] = defaultdict(list)
    succ, found = 0, 0
    for tf in frames:
        pose, w, c = _timed(trad.estimate, tf.frame)
        wall.append(w)
        cpu.append(c)
        for k, v in pose.quality.timings_ms.items():
            stages[k].append(v)
        if not pose.found:
            continue
        found += 1
        t, r = symmetric_error(pose.T_camera_object, tf.T_camera_object, target.size)
        et.append(t)
        er.append(r)
        succ += int(t * 1e3 <= SUCCESS_MM and np.degrees(r) <= SUCCESS_DEG)
    n = len(frames)
    return {
        "frames": n,
        "success_rate": round(succ / max(n, 1), 4),
        "found_rate": round(found / max(n, 1), 4),
        "translation_mm": _stats(et, 1e3),
        "rotation_deg": _stats(er, 180 / np.pi),
        "latency_ms": _stats(wall),
        "cpu_ms": _stats(cpu),
        "stage_median_ms": {k: round(float(np.median(v)), 3) for k, v in stages.items()},
    }


def bench_segmentation(frames, target: BoxTarget) -> dict:
    """Fig. 4: normalized-cut mask (cold start, full pipeline) vs Otsu binarization, against truth."""
    pipe = RGBDPipeline(target, keep_debug=True)
    res: dict[str, dict[str, list[float]]] = {
        "ncut": {"iou": [], "precision": [], "recall": []},
        "otsu": {"iou": [], "precision": [], "recall": []},
    }
    for tf in frames:
        if tf.step != 0:
            continue
        pipe.reset()
        pipe.estimate(tf.frame)
        m_ncut = pipe.debug.mask if pipe.debug.mask is not None else np.zeros_like(tf.mask)
        m_otsu = binarize(tf.frame.color, "target", target.color_rgb)
        for name, m in (("ncut", m_ncut), ("otsu", m_otsu)):
            inter = float(np.count_nonzero(m & tf.mask))
            res[name]["iou"].append(inter / max(float(np.count_nonzero(m | tf.mask)), 1.0))
            res[name]["precision"].append(inter / max(float(np.count_nonzero(m)), 1.0))
            res[name]["recall"].append(inter / max(float(np.count_nonzero(tf.mask)), 1.0))
    return {name: {k: _stats(v) for k, v in d.items()} for name, d in res.items()} | {
        "note": "otsu = Otsu threshold on similarity to the target colour (no depth, no graph)"
    }


def _planar_sections(args: argparse.Namespace, source: str) -> dict:
    from servo_app.bench import perception_planar as pp

    out: dict = {}
    if "planar" not in args.skip:
        frames = None
        if source == "mujoco":
            from servo_app.bench.perception_scenes import planar_frames

            frames = planar_frames(args.planar_frames, args.seed)
        else:
            frames = pp.synthetic_planar_frames(args.planar_frames, args.seed)
        out["planar"] = pp.bench_planar(frames, seed=args.seed) | {"source": source}
    if "hsv_stereo" not in args.skip:
        if source == "mujoco":
            from servo_app.bench.perception_scenes import stereo_samples

            samples = stereo_samples(args.stereo_pairs, args.seed)
            res = pp.bench_hsv_stereo(samples, seed=args.seed)
        else:
            res = pp.bench_hsv_stereo(pp.synthetic_stereo_samples(args.stereo_pairs, args.seed + 1))
        res.pop("classifier", None)
        out["hsv_stereo"] = res | {"source": source}
    return out


def _meets(rgbd: dict, ratio: float | None) -> dict:
    return {
        "success_rate": rgbd["success_rate"] >= TARGETS["success_rate"],
        "median_translation_mm": rgbd["translation_mm"].get("median", np.inf)
        <= TARGETS["median_translation_mm"],
        "median_rotation_deg": rgbd["rotation_deg"].get("median", np.inf) <= TARGETS["median_rotation_deg"],
        "tracking_median_latency_ms": rgbd["tracking"]["latency_ms"].get("median", np.inf)
        <= TARGETS["tracking_median_latency_ms"],
        "cold_start_median_latency_ms": rgbd["cold"]["latency_ms"].get("median", np.inf)
        <= TARGETS["cold_start_median_latency_ms"],
        "ratio_to_traditional": None if ratio is None else ratio <= TARGETS["ratio_to_traditional"],
    }


def run(args: argparse.Namespace) -> dict:
    if getattr(args, "scenes", "fixed") == "randomized":
        from servo_app.bench.perception_random import run_randomized

        return run_randomized(args)
    if getattr(args, "frames", None) is None:
        args.frames = 100
    target = DEFAULT_TARGET
    t0 = time.perf_counter()
    frames, info = _load_frames(args, target)
    render_s = time.perf_counter() - t0
    if not frames:
        return {"error": "no frames could be generated", **info}
    doc: dict = {
        **info,
        "frames": len(frames),
        "sequences": len({f.sequence for f in frames}),
        "image": f"{frames[0].frame.intrinsics.width}x{frames[0].frame.intrinsics.height}",
        "distance_m": _stats(f.T_camera_object[2, 3] for f in frames),
        "frames_with_similar_colour_distractor": int(sum(f.distractor_px > 0 for f in frames)),
        "render_s": round(render_s, 2),
        "load_average": [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "targets": TARGETS,
    }
    with one_core() as core:
        doc["pinned_core"] = core
        doc["rgbd"] = bench_rgbd(frames, target, repeat=getattr(args, "repeat", 1))
        if "traditional" not in args.skip:
            doc["traditional"] = bench_traditional(frames, target)
    ratio = None
    if "traditional" in doc:
        trad_ms = doc["traditional"]["latency_ms"].get("median")
        trk_ms = doc["rgbd"]["tracking"]["latency_ms"].get("median")
        cold_ms = doc["rgbd"]["cold"]["latency_ms"].get("median")
        if trad_ms:
            ratio = round(trk_ms / trad_ms, 4) if trk_ms else None
            doc["ratio_tracking_to_traditional"] = ratio
            doc["ratio_cold_to_traditional"] = round(cold_ms / trad_ms, 4) if cold_ms else None
    doc["meets_targets"] = _meets(doc["rgbd"], ratio)
    if hasattr(os, "getloadavg"):
        doc["load_average_after_timing"] = [round(v, 2) for v in os.getloadavg()]
    if "segmentation" not in args.skip:
        doc["segmentation"] = bench_segmentation(frames, target)
    doc.update(_planar_sections(args, info["source"]))
    return doc
