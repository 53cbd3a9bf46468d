"""``bench servo`` section ``acquisition``: servo from anywhere, judged by the simulator's truth.

Seeded random starts of the camera up to 25 cm and 45 deg from the desired pose
(``|t|`` in 12-25 cm, rotation 15-45 deg about a random axis, in the desired camera
frame), kept when at least part of the block is in the image
(:func:`servo_app.loop.scene.block_view`) and the start is reachable: the block is
then often cut by the image border, nearer than the SR300's range, or both. Each is a
lockstep MuJoCo run with the config's own law and gains, per camera: ``rgbd`` (the
SR300-like camera, ``perception.estimator`` of the config), ``planar`` (the
Basler-like camera, the ``planar`` estimator) and ``planar_level`` (the same with
``target.rests_level``, the level-support prior). Reported per camera: how many converged,
how many went through the image phase and handed over, the true error of the frame
that declared convergence (median, p95, max; mm and deg), the share within the
tolerance, and the largest step of the commanded camera twist between frames during
the hand-over. Goal: every start converges, the true error within the tolerance in
>= 95 % of the runs.

The default seed (1000) is held out: tune on others (``--acquisition-seed``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from drivers.transforms import R_from_thetau, invert, make_T, xyz_rpy_from_T
from drivers.types import Intrinsics
from servo_app.config import AppConfig, apply_overrides
from servo_app.loop.scene import SceneError, block_view, offset_transform
from servo_app.loop.servo_update import ApproachCap

#: Held-out seed of the acquisition starts (tune on other seeds).
HELDOUT_SEED = 1000
#: Ranges of the starts: translation (m) and rotation (deg) from the desired camera pose.
T_RANGE = (0.12, 0.25)
DEG_RANGE = (15.0, 45.0)
#: Camera name in the sim -> config overrides.
#: ``planar_level``: the planar camera with the level-support prior (``target.rests_level``), right
#: here because the sim's table and AGV deck are level; what a lab whose support is level gets.
CAMERAS: dict[str, dict[str, Any]] = {
    "rgbd": {},
    "planar": {"camera.params.camera": "basler", "perception.estimator": "planar"},
    "planar_level": {
        "camera.params.camera": "basler",
        "perception.estimator": "planar",
        "target.rests_level": True,
    },
}
VEL = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--acquisition-starts", type=int, default=20, help="acquisition: starts per camera")
    p.add_argument(
        "--acquisition-seed", type=int, default=HELDOUT_SEED, help="acquisition: seed of the starts"
    )
    p.add_argument(
        "--acquisition-cameras", nargs="+", choices=tuple(CAMERAS), default=list(CAMERAS), help="cameras"
    )
    p.add_argument("--acquisition-time", type=float, default=20.0, help="acquisition: per-run time limit (s)")


def draw_start(rng: np.random.Generator) -> tuple[float, ...]:
    """One offset (tx ty tz m, rx ry rz deg) with |t| in ``T_RANGE`` and θ in ``DEG_RANGE``."""
    d = rng.normal(size=3)
    t = d / np.linalg.norm(d) * rng.uniform(*T_RANGE)
    a = rng.normal(size=3)
    tu = a / np.linalg.norm(a) * math.radians(rng.uniform(*DEG_RANGE))
    _, rpy = xyz_rpy_from_T(make_T(R_from_thetau(tu), t))
    return (*(round(float(v), 4) for v in t), *(round(math.degrees(float(v)), 2) for v in rpy))


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {
        "median": round(float(np.median(a)), 4),
        "p95": round(float(np.percentile(a, 95)), 4),
        "max": round(float(a.max()), 4),
    }


def _twist_step(rows: list[dict[str, Any]], t0: float | None, window: float = 1.0) -> float | None:
    """Largest change of the commanded twist (m/s and rad/s, one norm) between consecutive frames
    within ``window`` s after ``t0`` (s)."""
    if t0 is None:
        return None
    near = [r for r in rows if t0 - 0.1 <= r["t"] <= t0 + window and all(k in r for k in VEL)]
    v = np.array([[r[k] for k in VEL] for r in near], dtype=float)
    if len(v) < 2:
        return None
    return round(float(np.linalg.norm(np.diff(v, axis=0), axis=1).max()), 4)


def bench_acquisition(base: AppConfig, args: argparse.Namespace, out_dir: Path, run) -> dict[str, Any]:
    """The section (see the module docstring); ``run(cfg, args, name, out_dir, **options)`` runs one start."""
    from drivers.mujoco.scene import camera_intrinsics

    n, seed = args.acquisition_starts, args.acquisition_seed
    tol = base.servo.convergence
    out: dict[str, Any] = {
        "seed": seed,
        "starts_per_camera": n,
        "ranges": {"translation_m": list(T_RANGE), "rotation_deg": list(DEG_RANGE)},
        "tolerance": {"t_mm": 1e3 * tol.translation_tol_m, "r_deg": math.degrees(tol.rotation_tol_rad)},
        "convergence": tol.model_dump(mode="json"),
        "acquisition_params": base.servo.acquisition.model_dump(mode="json"),
        "goal": "every start converges; true error at convergence within the tolerance in >= 95 % of runs",
        "cameras": {},
    }
    for camera in args.acquisition_cameras:
        cfg = apply_overrides(base, CAMERAS[camera]) if CAMERAS[camera] else base
        intr: Intrinsics = camera_intrinsics(
            cfg.sim_params, CAMERAS[camera].get("camera.params.camera", "sr300")
        )
        rng = np.random.default_rng(seed)
        runs: list[dict[str, Any]] = []
        refused: list[dict[str, Any]] = []
        for _ in range(100 * n):
            if len(runs) == n:
                break
            off = draw_start(rng)
            view = block_view(
                intr, invert(offset_transform(off)) @ cfg.servo.T_cdes_object, cfg.target.size_m
            )
            if view.refusal:
                refused.append({"offset": list(off), "reason": view.refusal})
                continue
            k = len(runs)
            try:
                s = run(
                    cfg,
                    args,
                    f"acquisition-{camera}-{k}",
                    out_dir,
                    offset=off,
                    max_time_s=args.acquisition_time,
                    approach=ApproachCap(),
                )
            except SceneError as exc:  # unreachable: draw the next one
                refused.append({"offset": list(off), "reason": str(exc)})
                continue
            acq = s.get("acquisition") or {}
            conv = s.get("true_error_at_convergence")
            rec = {
                "offset": list(off),
                "view": view.as_dict(),
                "converged": s["converged"],
                "time_to_converge_s": s["time_to_converge_s"],
                "image_phase": acq.get("image_phase"),
                "handed_over": acq.get("handed_over"),
                "t_handover_s": acq.get("t_handover_s"),
                "twist_step_at_handover": _twist_step(s["_rows"], acq.get("t_handover_s")),
                "true_error_at_convergence": conv,
                "end_reason": s["end_reason"],
                "holds": len([st for st in s["stops"] if st["kind"] == "stop"]),
                "limit_violations": s["stream"]["limit_violations"],
                "joint_margin_held": s["joint_limits"]["margin_held"],
                "log_dir": s["log_dir"],
            }
            runs.append(rec)
            print(
                f"bench servo: acquisition {camera} #{k} {list(off)} "
                f"corners in view {view.corners_inside}/8, "
                f"nearest {view.z_min_m:.3f} m -> converged {rec['converged']} "
                f"(handover {rec['t_handover_s']} s), true error at convergence {conv}",
                flush=True,
                file=sys.stderr,
            )
        conv_t = [r["true_error_at_convergence"]["t_mm"] for r in runs if r["true_error_at_convergence"]]
        conv_r = [r["true_error_at_convergence"]["r_deg"] for r in runs if r["true_error_at_convergence"]]
        within = [
            r["true_error_at_convergence"]["within_tolerance"] for r in runs if r["true_error_at_convergence"]
        ]
        steps = [r["twist_step_at_handover"] for r in runs if r["twist_step_at_handover"] is not None]
        out["cameras"][camera] = {
            "converged": sum(bool(r["converged"]) for r in runs),
            "runs": len(runs),
            "partial_starts": sum(
                r["view"]["corners_inside"] < 8 or r["view"]["z_min_m"] < 0.2 for r in runs
            ),
            "handed_over": sum(bool(r["handed_over"]) for r in runs),
            "true_error_at_convergence_mm": _stats(conv_t),
            "true_error_at_convergence_deg": _stats(conv_r),
            "within_tolerance_fraction": None if not within else round(sum(within) / len(within), 3),
            "twist_step_at_handover_max": None if not steps else max(steps),
            "limit_violations": sum(r["limit_violations"] for r in runs),
            "joint_margin_held": all(r["joint_margin_held"] for r in runs),
            "refused_draws": len(refused),
            "refused_examples": refused[:3],
            "starts": runs,
        }
    return out
