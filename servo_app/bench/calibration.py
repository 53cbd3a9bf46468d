"""``rgbd-servo bench calibration``: hand-eye accuracy against OpenCV's five methods, and honest 1 sigma.

Synthetic eye-in-hand data (:func:`calibration.synthetic.synthetic_dataset`): a random
mount ``X = T_flange_camera`` and board, ``n`` camera poses orbiting the board centre
(tilt up to 10 or 35 deg, roll up to 30 deg), the 24 ChArUco corners projected with
0.3 px Gaussian noise, ``T_camera_target`` by solvePnP. The robot poses carry FK error:
each measured ``T_base_flange`` is the true one times ``exp(d)`` with ``d`` drawn per
axis in the flange frame, ``sigma_t`` = 0 / 0.2 / 0.5 / 1 mm and ``sigma_R`` = 0.1 deg per
mm of ``sigma_t``. Cases vary one factor at a time around 0.5 mm, 15 poses, tilt <= 35 deg:
the noise, tilt <= 10 deg, 8 and 25 poses, one gross outlier (one robot pose off by
20 mm and 5 deg), intrinsics off by +0.5 % (the solvers get fx, fy 0.5 % too large, the
PnP poses included). The project's solver (:func:`calibration.handeye.solve_hand_eye`,
its defaults: Panda noise model, estimated from the data) and OpenCV's TSAI, PARK,
HORAUD, ANDREFF and DANIILIDIS (``cv2.calibrateHandEye`` on all poses) run on the same
data in this process.

Per case: the medians over the seeds of the rotation (deg) and translation (mm) error
of ``X``; ``best_opencv``: the OpenCV method with the lowest median error (score:
translation mm + rotation deg x 10); ``ratio_rot`` / ``ratio_trans``: the project's
median over the *lowest* OpenCV median of that component (whichever method has it, so
at least as strict as against ``best_opencv``). ``coverage_1sigma`` / ``coverage_2sigma``:
over every trial of every case, the share whose true error is within the reported 1 /
2 sigma, the lower of the rotation and translation shares (both in
``coverage_detail``).

Seeds: the report uses seeds 1000 + (0 .. --seeds - 1) (``--split heldout``, the
default). The solver's constants were tuned on seeds 0 .. 99 (``--split tuning``) only.
BLAS/OpenMP threads are pinned to one (``servo_app.threads``), like the other benches.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass, replace
from typing import Any

from servo_app.threads import THREAD_VARS, pin_numeric_threads

pin_numeric_threads()  # before numpy/OpenCV load (a no-op when the CLI did it already)

import numpy as np  # noqa: E402

#: OpenCV hand-eye methods compared (all five).
OPENCV_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
#: Seed offsets of the two splits.
SPLITS = {"heldout": 1000, "tuning": 0}


@dataclass(frozen=True)
class Case:
    """One benchmark case (robot noise per axis, mm; tilt, deg)."""

    name: str
    robot_mm: float = 0.5
    n_poses: int = 15
    max_tilt_deg: float = 35.0
    outlier: bool = False
    focal_error: float = 0.0  # relative error of the solvers' fx, fy

    @property
    def robot_deg(self) -> float:
        return 0.1 * self.robot_mm


CASES: tuple[Case, ...] = (
    Case("robot 0 mm", robot_mm=0.0),
    Case("robot 0.2 mm", robot_mm=0.2),
    Case("robot 0.5 mm", robot_mm=0.5),
    Case("robot 1 mm", robot_mm=1.0),
    Case("robot 0.5 mm, tilt <= 10 deg", max_tilt_deg=10.0),
    Case("robot 0.5 mm, 8 poses", n_poses=8),
    Case("robot 0.5 mm, 25 poses", n_poses=25),
    Case("robot 0 mm, 8 poses", robot_mm=0.0, n_poses=8),
    Case("robot 1 mm, 25 poses", robot_mm=1.0, n_poses=25),
    Case("robot 0.5 mm, 1 gross outlier", outlier=True),
    Case("robot 0.5 mm, intrinsics +0.5 %", focal_error=0.005),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=20, help="seeds per case (default 20)")
    parser.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="heldout",
        help="heldout: seeds 1000+ (the report); tuning: seeds 0+ (for tuning only)",
    )
    parser.add_argument("--cases", help="comma-separated case names (default: all)")


def _perturb(T: np.ndarray, rng: np.random.Generator, sigma_m: float, sigma_rad: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    from drivers.transforms import make_T

    d_r = rng.normal(scale=sigma_rad, size=3) if sigma_rad > 0 else np.zeros(3)
    d_t = rng.normal(scale=sigma_m, size=3) if sigma_m > 0 else np.zeros(3)
    return T @ make_T(Rotation.from_rotvec(d_r).as_matrix(), d_t)


def _gross(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``T`` off by 20 mm and 5 deg in random directions (flange frame)."""
    from scipy.spatial.transform import Rotation

    from drivers.transforms import make_T

    u, v = rng.normal(size=3), rng.normal(size=3)
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    return T @ make_T(Rotation.from_rotvec(u * math.radians(5.0)).as_matrix(), v * 0.020)


def _trial(case: Case, seed: int) -> dict[str, Any]:
    """One dataset: errors (mm, deg) of the project and of each OpenCV method, and the reported 1 sigma."""
    import cv2

    from calibration.handeye import solve_hand_eye
    from calibration.handeye_inputs import HandEyeError, HandEyeSample
    from calibration.synthetic import synthetic_dataset
    from calibration.target import estimate_pose
    from drivers.transforms import make_T, pose_error

    rng = np.random.default_rng(seed)
    tilt = math.radians(case.max_tilt_deg)
    ds = synthetic_dataset(
        rng, case.n_poses, max_tilt_rad=tilt, min_tilt_rad=min(math.radians(10.0), tilt / 3), pixel_noise=0.3
    )
    G = [_perturb(g, rng, case.robot_mm * 1e-3, math.radians(case.robot_deg)) for g in ds.T_base_flange]
    if case.outlier:
        k = int(rng.integers(len(G)))
        G[k] = _gross(G[k], rng)
    intr, C = ds.intrinsics, list(ds.T_camera_target)
    if case.focal_error:
        f = 1.0 + case.focal_error
        intr = replace(intr, fx=intr.fx * f, fy=intr.fy * f)
        C = []
        for uv, obj in zip(ds.image_points, ds.object_points, strict=True):
            T, _ = estimate_pose(obj, uv, intr)
            assert T is not None
            C.append(T)
    samples = [
        HandEyeSample(g, c, u, o, f"{k}")
        for k, (g, c, u, o) in enumerate(zip(G, C, ds.image_points, ds.object_points, strict=True))
    ]
    out: dict[str, Any] = {"opencv": {}}
    for name in OPENCV_METHODS:
        try:
            R, t = cv2.calibrateHandEye(
                [T[:3, :3] for T in G],
                [T[:3, 3] for T in G],
                [T[:3, :3] for T in C],
                [T[:3, 3] for T in C],
                method=getattr(cv2, f"CALIB_HAND_EYE_{name}"),
            )
            e_t, e_r = pose_error(ds.T_flange_camera, make_T(R, np.ravel(t)))
        except (cv2.error, ValueError):
            e_t, e_r = float("inf"), float("inf")
        out["opencv"][name] = (e_t * 1e3, math.degrees(e_r)) if np.isfinite(e_t) else (math.inf, math.inf)
    try:
        r = solve_hand_eye(samples, intrinsics=intr)
    except HandEyeError as exc:  # counted as a failure, never silently dropped
        out.update(project=(math.inf, math.inf), std=(math.nan, math.nan), ok=False, error=str(exc))
        return out
    e_t, e_r = pose_error(ds.T_flange_camera, r.T_flange_camera)
    out.update(
        project=(e_t * 1e3, math.degrees(e_r)),
        std=(r.std_translation_mm, r.std_rotation_deg),
        ok=r.ok,
        method=r.method,
        dropped=len(r.dropped),
    )
    return out


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else math.nan


def _case(case: Case, seeds: list[int]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    trials = [_trial(case, s) for s in seeds]
    proj_t = _median([t["project"][0] for t in trials])
    proj_r = _median([t["project"][1] for t in trials])
    cv = {
        m: {
            "trans_mm": round(_median([t["opencv"][m][0] for t in trials]), 4),
            "rot_deg": round(_median([t["opencv"][m][1] for t in trials]), 5),
        }
        for m in OPENCV_METHODS
    }
    best = min(OPENCV_METHODS, key=lambda m: cv[m]["trans_mm"] + 10.0 * cv[m]["rot_deg"])
    min_t = min(v["trans_mm"] for v in cv.values())
    min_r = min(v["rot_deg"] for v in cv.values())
    doc = {
        "name": case.name,
        "robot_sigma": {"mm": case.robot_mm, "deg": case.robot_deg},
        "n_poses": case.n_poses,
        "max_tilt_deg": case.max_tilt_deg,
        "gross_outliers": int(case.outlier),
        "focal_error": case.focal_error,
        "project": {"rot_deg": round(proj_r, 5), "trans_mm": round(proj_t, 4)},
        "best_opencv": {"method": best, **cv[best]},
        "ratio_rot": round(proj_r / min_r, 3),
        "ratio_trans": round(proj_t / min_t, 3),
        "opencv": cv,
        "verdict_ok": sum(bool(t["ok"]) for t in trials),
        "failed": [t["error"] for t in trials if "error" in t],
        "joint_used": sum("joint" in t.get("method", "") for t in trials),
        "dropped_poses": sum(t.get("dropped", 0) for t in trials),
    }
    return doc, trials


def run(args: argparse.Namespace) -> dict[str, Any]:
    pin_numeric_threads()
    n_seeds = int(getattr(args, "seeds", 20))
    split = getattr(args, "split", "heldout")
    seeds = [SPLITS[split] + k for k in range(n_seeds)]
    names = getattr(args, "cases", None)
    cases = CASES
    if names:
        want = {n.strip() for n in names.split(",")}
        unknown = want - {c.name for c in CASES}
        if unknown:
            known = ", ".join(c.name for c in CASES)
            raise SystemExit(f"unknown case(s): {', '.join(sorted(unknown))}; known: {known}")
        cases = tuple(c for c in CASES if c.name in want)
    t0 = time.perf_counter()
    docs, cov = [], []
    for case in cases:
        doc, trials = _case(case, seeds)
        docs.append(doc)
        for t in trials:
            (et, er), (st, sr) = t["project"], t["std"]
            cov.append((et <= st, er <= sr, et <= 2 * st, er <= 2 * sr))
    c = np.array(cov, dtype=float) if cov else np.zeros((0, 4))
    detail = {
        "translation_1sigma": round(float(c[:, 0].mean()), 3),
        "rotation_1sigma": round(float(c[:, 1].mean()), 3),
        "translation_2sigma": round(float(c[:, 2].mean()), 3),
        "rotation_2sigma": round(float(c[:, 3].mean()), 3),
        "trials": len(c),
    }
    goal_cases = [d for d in docs if d["robot_sigma"]["mm"] <= 0.5]
    return {
        "split": split,
        "seeds": [seeds[0], seeds[-1]],
        "cases": docs,
        "coverage_1sigma": min(detail["translation_1sigma"], detail["rotation_1sigma"]),
        "coverage_2sigma": min(detail["translation_2sigma"], detail["rotation_2sigma"]),
        "coverage_detail": detail,
        "goals": {
            "ratio_le_0.8_when_robot_le_0.5mm": all(
                d["ratio_rot"] <= 0.8 and d["ratio_trans"] <= 0.8 for d in goal_cases
            ),
            "ratio_le_1.0_everywhere": all(d["ratio_rot"] <= 1.0 and d["ratio_trans"] <= 1.0 for d in docs),
            "coverage_1sigma_ge_0.6": min(detail["translation_1sigma"], detail["rotation_1sigma"]) >= 0.6,
            "coverage_2sigma_ge_0.95": min(detail["translation_2sigma"], detail["rotation_2sigma"]) >= 0.95,
        },
        "threads_env": {v: os.environ.get(v) for v in THREAD_VARS},
        "cases_s": round(time.perf_counter() - t0, 1),
    }
