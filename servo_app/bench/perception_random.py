"""``rgbd-servo bench perception --scenes randomized``: the held-out randomized-scene benchmark.

The estimators are judged on scenes of ``servo_app.bench.random_scenes`` (procedural
tables, same-colour clutter, varied light, SR300 depth artefacts), which share none of
their assumptions. Two disjoint seed splits:

* ``tuning``: seeds 0-99 (at most 100 sequences): tune on these;
* ``heldout`` (default): seeds >= 1000: judge on these, never tune on them.

``--frames N`` frames (default 500) are spread equally over the table families
(``random_scenes.FAMILIES``, seed mod 7 = family) in sequences of
``--sequence-length`` frames (default 3: a cold start after ``reset()``, then tracking;
a family's last sequence may be shorter); about ``--no-block-fraction`` of the
sequences contain no block. Each estimator of ``--estimators`` is built by
``servo_app.loop.wiring.build_estimator`` from ``--config`` (default the shipped
``config/sim.yaml``: its ``perception`` section and ``target``) and runs every frame.

Scoring against the truth, minimised over the block's symmetry group
(``servo_app.bench.perception.symmetric_error``), per block frame:

* ``success``: found, error <= 2 mm and <= 1 deg;
* ``wrong_found``: found with an error > 10 mm or > 5 deg, plus every pose reported on
  a no-block frame (a phantom; also counted in ``phantoms``);
* ``inaccurate``: found, between the two; ``not_found``: no pose on a block frame;
  ``rejected``: no pose on a no-block frame (correct).

So ``success + inaccurate + wrong_found + not_found + rejected = frames``.
``success_rate`` is over the block frames. Latency is the wall-clock time of each
``estimate`` call (``cold``: first frame of a sequence, ``tracking``: the others),
with the process pinned to one CPU core (``perception.one_core``) and BLAS/OpenMP
pools single-threaded: unless those thread variables are already 1, the benchmark runs
in a spawned worker process that sets them before numpy, OpenCV and open3d are
imported (``--in-process`` skips that). Rendering happens outside the timed calls.

JSON: ``<split>.<estimator>`` with the counts, ``success_rate``, latency and error
medians (``errors_mm`` also along and across the optical axis, next to the
``depth_scale_floor``: |depth scale error| x distance, what the sensor's scale error
alone moves a depth-only estimate), ``reasons`` (histogram of the not-found reason
prefixes before ':'), the same under ``families.<family>``, ``reasons_no_block`` and
``by_condition`` (success rate on occluded / same-colour clutter / touching /
motion-blurred ... frames);
plus ``machine``, ``seeds`` and the render time per frame. ``--dump DIR`` writes a few
failure frames per estimator (colour PNG, depth as 16-bit PNG in 1/8 mm with 0 =
invalid, mask PNG, truth and result JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from servo_app.bench.machine import cpu_model, load_average, usable_cores
from servo_app.threads import THREAD_VARS

if TYPE_CHECKING:
    from servo_app.bench.random_scenes import RandomFrame
    from servo_app.perception.types import ObjectPose

#: seed ranges [start, stop) of the splits (stop None = unbounded); they never overlap
SPLITS: dict[str, tuple[int, int | None]] = {"tuning": (0, 100), "heldout": (1000, None)}
SUCCESS_MM, SUCCESS_DEG = 2.0, 1.0
WRONG_MM, WRONG_DEG = 10.0, 5.0
DEFAULT_FRAMES = 500
DEFAULT_ESTIMATORS = "rgbd,hsv,traditional"
#: boolean frame conditions reported in ``by_condition``
CONDITIONS = (
    "occluded",
    "similar_clutter",
    "touching",
    "motion_blur",
    "table_edge",
    "shadows",
    "dim",
    "bright",
    "depth_scale_over_2mm",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the randomized benchmark (``--frames`` and ``--sequence-length`` are shared)."""
    parser.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="heldout",
        help="randomized scenes: seeds 0-99 (tuning) or >= 1000 (heldout, default)",
    )
    parser.add_argument(
        "--estimators",
        default=DEFAULT_ESTIMATORS,
        help=f"randomized scenes: comma-separated estimator names (default {DEFAULT_ESTIMATORS})",
    )
    parser.add_argument(
        "--config",
        default=None,
        help="randomized scenes: config giving the perception section and target (default config/sim.yaml)",
    )
    parser.add_argument(
        "--no-block-fraction",
        type=float,
        default=0.1,
        help="randomized scenes: fraction of sequences without the block (default 0.1)",
    )
    parser.add_argument(
        "--dump", default=None, metavar="DIR", help="randomized scenes: write failure frames here"
    )
    parser.add_argument(
        "--dump-max",
        type=int,
        default=14,
        help="randomized scenes: failure frames dumped per estimator (spread over the families)",
    )
    parser.add_argument(
        "--in-process",
        action="store_true",
        help="randomized scenes: do not spawn the single-threaded worker (latency less trustworthy)",
    )


# -----------------------------------------------------------------------------------------
# seeds
def split_seeds(split: str, family_index: int, n_families: int) -> range:
    """Seeds of ``split`` whose family index (seed mod ``n_families``) is ``family_index``."""
    start, stop = SPLITS[split]
    first = start + (family_index - start) % n_families
    return range(first, stop if stop is not None else first + n_families * 10**6, n_families)


def plan_sequences(split: str, frames: int, length: int) -> tuple[list[tuple[int, int]], list[str]]:
    """(seed, sequence length) pairs for ``frames`` frames spread equally over the families.

    Each family gets ``frames // 7`` frames (the first ``frames % 7`` families one more),
    cut into sequences of ``length`` (the last may be shorter). Sorted by seed, so the
    families interleave. The notes say when a bounded split has too few seeds.
    """
    from servo_app.bench.random_scenes import FAMILIES

    nf = len(FAMILIES)
    out: list[tuple[int, int]] = []
    notes: list[str] = []
    for i, fam in enumerate(FAMILIES):
        need = frames // nf + (1 if i < frames % nf else 0)
        lengths = []
        while need > 0:
            lengths.append(min(length, need))
            need -= lengths[-1]
        seeds = split_seeds(split, i, nf)
        if len(seeds) < len(lengths):
            notes.append(
                f"split {split!r} has only {len(seeds)} sequences of family {fam}: "
                f"{sum(lengths[: len(seeds)])} of {sum(lengths)} frames"
            )
            lengths = lengths[: len(seeds)]
        out.extend(zip(seeds, lengths, strict=False))
    return sorted(out), notes


# -----------------------------------------------------------------------------------------
# scoring
@dataclass(frozen=True)
class Record:
    """One estimator's result on one frame (errors in mm / deg, latency in ms)."""

    family: str
    seed: int
    step: int
    has_block: bool
    found: bool
    outcome: str  # success | inaccurate | wrong | not_found | phantom | rejected
    reason: str  # not-found reason prefix ("" when found)
    error_mm: float | None
    error_deg: float | None
    axial_mm: float | None  # |error along the camera's optical axis|
    lateral_mm: float | None  # error across it
    scale_floor_mm: float  # |depth scale error| x distance: what the depth scale alone displaces
    wall_ms: float
    cpu_ms: float
    conditions: tuple[str, ...]


def frame_conditions(meta: dict[str, Any]) -> tuple[str, ...]:
    """The ``CONDITIONS`` that hold for a frame, from its ``RandomFrame.meta``."""
    level = meta.get("camera", {}).get("light_level", 1.0)
    flags = {
        "occluded": meta.get("occluded", False),
        "similar_clutter": meta.get("similar_clutter", 0) > 0,
        "touching": meta.get("touching", False),
        "motion_blur": meta.get("motion_blur_px", 0.0) >= 1.0,
        "table_edge": meta.get("table", {}).get("edge_in_scene", False),
        "shadows": meta.get("lights", {}).get("shadows", False),
        "dim": level < 0.75,
        "bright": level > 1.5,
        # the depth scale error alone moves the block by more than the success tolerance
        "depth_scale_over_2mm": abs(meta.get("depth_scale_error", 0.0)) * meta.get("camera_distance_m", 0.0)
        > SUCCESS_MM * 1e-3,
    }
    return tuple(k for k in CONDITIONS if flags[k])


def score(
    rf: RandomFrame, pose: ObjectPose, wall_ms: float, cpu_ms: float, size: tuple[float, float, float]
) -> Record:
    """Classify ``pose`` (an ``ObjectPose``) on the ``RandomFrame`` ``rf`` (see module docstring)."""
    import numpy as np

    from servo_app.bench.perception import symmetric_error

    reason = "" if pose.found else (pose.quality.reason.split(":")[0].strip() or "unspecified")
    err_mm = err_deg = axial = lateral = None
    T_true, T_est = rf.T_camera_object, pose.T_camera_object
    if T_true is None:
        outcome = "phantom" if pose.found else "rejected"
    elif T_est is None:
        outcome = "not_found"
    else:
        t, r = symmetric_error(T_est, T_true, size)
        err_mm, err_deg = float(t * 1e3), float(np.degrees(r))
        d = (T_est[:3, 3] - T_true[:3, 3]) * 1e3  # the symmetries keep the centre
        axial, lateral = float(abs(d[2])), float(np.hypot(d[0], d[1]))
        if err_mm <= SUCCESS_MM and err_deg <= SUCCESS_DEG:
            outcome = "success"
        elif err_mm > WRONG_MM or err_deg > WRONG_DEG:
            outcome = "wrong"
        else:
            outcome = "inaccurate"
    return Record(
        family=rf.family,
        seed=rf.seed,
        step=rf.step,
        has_block=rf.T_camera_object is not None,
        found=pose.found,
        outcome=outcome,
        reason=reason,
        error_mm=err_mm,
        error_deg=err_deg,
        axial_mm=axial,
        lateral_mm=lateral,
        scale_floor_mm=abs(rf.meta.get("depth_scale_error", 0.0))
        * rf.meta.get("camera_distance_m", 0.0)
        * 1e3,
        wall_ms=wall_ms,
        cpu_ms=cpu_ms,
        conditions=frame_conditions(rf.meta),
    )


def _latency(values: list[float]) -> dict[str, float | int]:
    import numpy as np

    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=np.float64)
    return {
        "n": int(a.size),
        "median": round(float(np.median(a)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
    }


def _median(values: list[float | None]) -> float | None:
    import numpy as np

    a = [v for v in values if v is not None]
    return round(float(np.median(a)), 4) if a else None


def summarize(records: list[Record]) -> dict[str, Any]:
    """Counts, rates, latency and error statistics of ``records``, and the not-found reasons."""
    n = len(records)
    count = Counter(r.outcome for r in records)
    block = sum(r.has_block for r in records)
    found = [r for r in records if r.found and r.has_block]
    return {
        "frames": n,
        "block_frames": block,
        "no_block_frames": n - block,
        "success": count["success"],
        "success_rate": round(count["success"] / block, 4) if block else None,
        "wrong_found": count["wrong"] + count["phantom"],
        "phantoms": count["phantom"],
        "inaccurate": count["inaccurate"],
        "not_found": count["not_found"],
        "rejected": count["rejected"],
        "found_rate": round(len(found) / block, 4) if block else None,
        "cold": {"latency_ms": _latency([r.wall_ms for r in records if r.step == 0])},
        "tracking": {"latency_ms": _latency([r.wall_ms for r in records if r.step > 0])},
        "cpu_ms_median": _median([r.cpu_ms for r in records]),
        "errors_mm": {
            "median": _median([r.error_mm for r in found]),
            "axial_median": _median([r.axial_mm for r in found]),
            "lateral_median": _median([r.lateral_mm for r in found]),
            "depth_scale_floor_median": _median([r.scale_floor_mm for r in found]),
            "n": len(found),
        },
        "errors_deg": {"median": _median([r.error_deg for r in found]), "n": len(found)},
        "reasons": dict(Counter(r.reason for r in records if r.outcome == "not_found").most_common()),
    }


def estimator_report(records: list[Record], families: tuple[str, ...]) -> dict[str, Any]:
    """``summarize`` overall and per family, the failure reasons and the per-condition success."""
    out = summarize(records)
    out["families"] = {f: summarize([r for r in records if r.family == f]) for f in families}
    out["reasons_no_block"] = dict(
        Counter(r.reason or "phantom" for r in records if not r.has_block).most_common()
    )
    by: dict[str, Any] = {}
    for c in CONDITIONS:
        sel = [r for r in records if r.has_block and c in r.conditions]
        if sel:
            ok = sum(r.outcome == "success" for r in sel)
            wrong = sum(r.outcome == "wrong" for r in sel)
            by[c] = {"frames": len(sel), "success_rate": round(ok / len(sel), 4), "wrong_found": wrong}
    out["by_condition"] = by
    return out


# -----------------------------------------------------------------------------------------
# machine and dumps
def machine_info() -> dict[str, Any]:
    """CPU model (``/proc/cpuinfo``), core counts and thread settings of this process."""
    return {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "cores_available": usable_cores(),
        "threads_env": {v: os.environ.get(v) for v in THREAD_VARS},
    }


def dump_frame(directory: Path, name: str, rf: RandomFrame, pose: ObjectPose, record: Record) -> None:
    """Write ``<name>_color.png``, ``_depth.png`` (uint16, 1/8 mm, 0 = invalid), ``_mask.png``, ``.json``."""
    import cv2
    import numpy as np

    from drivers.mujoco.depth_noise import SR300_DEPTH_UNIT

    directory.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(directory / f"{name}_color.png"), cv2.cvtColor(rf.frame.color, cv2.COLOR_RGB2BGR))
    assert rf.frame.depth is not None  # the generator always renders depth
    d = np.nan_to_num(rf.frame.depth / SR300_DEPTH_UNIT, nan=0.0)
    cv2.imwrite(str(directory / f"{name}_depth.png"), np.clip(np.rint(d), 0, 65535).astype(np.uint16))
    cv2.imwrite(str(directory / f"{name}_mask.png"), rf.mask.astype(np.uint8) * 255)
    K = rf.frame.intrinsics
    doc = {
        "family": rf.family,
        "seed": rf.seed,
        "sequence": rf.sequence,
        "step": rf.step,
        "T_camera_object": None if rf.T_camera_object is None else rf.T_camera_object.tolist(),
        "intrinsics": {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height},
        "depth_png_unit_m": SR300_DEPTH_UNIT,
        "meta": rf.meta,
        "result": {
            "outcome": record.outcome,
            "found": pose.found,
            "reason": pose.quality.reason,
            "T_camera_object": None if pose.T_camera_object is None else pose.T_camera_object.tolist(),
            "error_mm": record.error_mm,
            "error_deg": record.error_deg,
            "wall_ms": round(record.wall_ms, 3),
        },
    }
    (directory / f"{name}.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")


# -----------------------------------------------------------------------------------------
# the run
def _estimator_names(text: str) -> list[str]:
    from servo_app.perception.registry import ESTIMATORS

    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError("--estimators: give at least one estimator name")
    for n in names:
        ESTIMATORS.resolve(n)  # raises, listing the known names
    return names


def _bench(args: argparse.Namespace) -> dict[str, Any]:
    """The benchmark in this process (see module docstring)."""
    import cv2
    import numpy as np

    from servo_app.bench.perception import one_core
    from servo_app.bench.random_scenes import FAMILIES, RandomSceneGenerator, RandomSceneParams
    from servo_app.config import load_config
    from servo_app.config.loader import default_config_path
    from servo_app.loop.wiring import build_estimator

    cv2.setNumThreads(1)
    split = args.split
    frames = DEFAULT_FRAMES if args.frames is None else int(args.frames)
    length = max(1, int(args.sequence_length))
    config_path = Path(args.config) if args.config else default_config_path("sim")
    cfg = load_config(config_path)
    target = cfg.target.box()
    names = _estimator_names(args.estimators)
    estimators = {n: build_estimator(cfg, n) for n in names}
    plan, notes = plan_sequences(split, frames, length)
    machine = machine_info()
    machine["load_average_before"] = load_average()
    records: dict[str, list[Record]] = {n: [] for n in names}
    dumped: Counter[str | tuple[str, str]] = Counter()
    dump_dir = Path(args.dump) if args.dump else None
    render_ms: list[float] = []
    seeds_used: dict[str, list[int]] = defaultdict(list)
    no_block: list[int] = []
    pinned = None
    params = RandomSceneParams(no_block_fraction=float(args.no_block_fraction))
    with RandomSceneGenerator(target, params) as gen:
        for index, (seed, seq_len) in enumerate(plan):
            t0 = time.perf_counter()
            seq = gen.sequence(seed, seq_len, sequence=index)
            render_ms.append((time.perf_counter() - t0) * 1e3 / len(seq))
            seeds_used[seq[0].family].append(seed)
            if seq[0].T_camera_object is None:
                no_block.append(seed)
            if index == 0:  # imports and first-call allocations, not part of any measurement
                for est in estimators.values():
                    for _ in range(2):
                        est.reset()
                        est.estimate(seq[0].frame)
            with one_core() as core:
                pinned = core
                results = []
                for name, est in estimators.items():
                    for rf in seq:
                        if rf.step == 0:
                            est.reset()
                        w0, c0 = time.perf_counter(), time.thread_time()
                        pose = est.estimate(rf.frame)
                        wall, cpu = (time.perf_counter() - w0) * 1e3, (time.thread_time() - c0) * 1e3
                        results.append((name, rf, pose, wall, cpu))
            for name, rf, pose, wall, cpu in results:
                rec = score(rf, pose, wall, cpu, target.size)
                records[name].append(rec)
                failed = rec.outcome in ("not_found", "wrong", "phantom")
                per_family = -(-args.dump_max // len(FAMILIES))  # spread the dumps over the families
                full = dumped[name] >= args.dump_max or dumped[(name, rf.family)] >= per_family
                if dump_dir is not None and failed and not full:
                    dumped[name] += 1
                    dumped[(name, rf.family)] += 1
                    tag = f"{name}_{rf.family}_s{rf.seed}_k{rf.step}_{rec.outcome}"
                    dump_frame(dump_dir, tag, rf, pose, rec)
    machine["load_average_after"] = load_average()
    machine["pinned_core"] = pinned
    n_frames = sum(len(v) for v in records.values()) // max(len(records), 1)
    start, stop = SPLITS[split]
    doc: dict[str, Any] = {
        "scenes": "randomized",
        "split": split,
        split: {n: estimator_report(recs, FAMILIES) for n, recs in records.items()},
        "frames": n_frames,
        "sequences": len(plan),
        "sequence_length": length,
        "no_block_sequences": len(no_block),
        "estimators": names,
        "config": str(config_path),
        "target": {"size_m": list(target.size), "color_rgb": list(target.color_rgb)},
        "seeds": {
            "split_range": [start, stop],
            "used": sorted(s for v in seeds_used.values() for s in v),
            "per_family": {f: seeds_used.get(f, []) for f in FAMILIES},
            "no_block": no_block,
        },
        "definitions": {
            "success": f"found, error <= {SUCCESS_MM} mm and <= {SUCCESS_DEG} deg (symmetry-minimised)",
            "wrong_found": f"found, error > {WRONG_MM} mm or > {WRONG_DEG} deg; or any no-block-frame pose",
            "phantoms": "poses reported on no-block frames (included in wrong_found)",
            "success_rate": "success / block frames",
            "latency": "wall-clock per estimate() call, process pinned to one core; cold = first frame",
            "block_in_image": "block frames: the whole block >= 4 px inside the image, >= 85 % visible",
        },
        "render_ms_per_frame": {
            "median": round(float(np.median(render_ms)), 2) if render_ms else None,
            "mean": round(float(np.mean(render_ms)), 2) if render_ms else None,
        },
        "machine": machine,
        "notes": notes,
    }
    if dump_dir is not None:
        doc["dump"] = {"dir": str(dump_dir), "frames": {n: dumped[n] for n in names}}
    return doc


def _threads_pinned() -> bool:
    return all(os.environ.get(v) == "1" for v in THREAD_VARS[:3])


def _worker(conn: Any, args: dict[str, Any]) -> None:  # pragma: no cover - runs in the spawned process
    try:
        doc = _bench(argparse.Namespace(**args))
        doc["machine"]["worker"] = "spawned process, BLAS/OpenMP/OpenCV threads = 1"
        conn.send(("ok", doc))
    except BaseException as exc:
        import traceback

        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def with_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` completed with the defaults of every option the benchmark reads."""
    ap = argparse.ArgumentParser(add_help=False)
    add_arguments(ap)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--sequence-length", type=int, default=3)
    out = ap.parse_args([])
    out.__dict__.update(vars(args))
    return out


def run_randomized(args: argparse.Namespace) -> dict[str, Any]:
    """The randomized benchmark (see module docstring); returns its JSON document.

    ``args`` as parsed by ``rgbd-servo bench perception``; options it lacks take their defaults.
    """
    args = with_defaults(args)
    _estimator_names(args.estimators)  # fail fast, before any worker starts
    if getattr(args, "in_process", False) or _threads_pinned():
        doc = _bench(args)
        doc["machine"]["worker"] = "this process" + (
            "" if _threads_pinned() else " (thread pools not pinned)"
        )
        return doc
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    saved = {v: os.environ.get(v) for v in THREAD_VARS}
    os.environ.update({v: "1" for v in THREAD_VARS})  # inherited by the worker, read when its libraries load
    try:
        parent, child = ctx.Pipe(duplex=False)
        plain = {
            k: v for k, v in vars(args).items() if isinstance(v, (str, int, float, bool, list, type(None)))
        }
        proc = ctx.Process(target=_worker, args=(child, plain), name="perception-random-bench")
        proc.start()
        child.close()
        try:
            status, payload = parent.recv()
        except EOFError:
            proc.join()
            status, payload = "error", f"the benchmark worker died (exit code {proc.exitcode})"
        proc.join()
    finally:
        for v, val in saved.items():
            if val is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = val
    if status != "ok":
        raise RuntimeError(f"randomized perception benchmark failed: {payload}")
    return payload
