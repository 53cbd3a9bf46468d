"""Paper 2's stereo end-point loop: PID vs fuzzy (``rgbd-servo bench stereo``).

``config/stereo-sim.yaml`` in the lockstep sim, with the ``endpoint`` estimator (a fixed
stereo head sees the gripper marker and the objects). Starts are seeded offsets around the
default start (``servo_app.loop.session.DEFAULT_OFFSET``: marker pose relative to the
pre-grasp pose, tx ty tz m, rx ry rz deg) perturbed by ``--spread`` (m, deg, one sigma); start
``k`` servos to object ``k mod 4``, so every object is a goal; each start runs with both laws.
A start the head cannot see (marker out of a view, unreachable) is redrawn.

Reported per law (``pid``, ``fuzzy``):

* ``converged``: count / total;
* ``time_s``: time to convergence (s, sim clock): median, max;
* ``overshoot_mm``: how far the marker went past the goal along the start's error direction
  (servo estimate, mm: ``max(0, -min_t e(t)·ê₀)``): median, max;
* ``final_error_mm``: the true marker-to-pre-grasp distance at the end (simulator ground
  truth, mm): median, max.

``law_us``: CPU µs per evaluation of each law's controller -- the fuzzy rule base
(``Fuzzy.evaluate``: error and rate to feature rate) and a whole ``compute`` (measurement to
camera twist) of both laws -- median of batches over a decaying error;

and ``perception_ms``: CPU time of the stereo perception per pair
(:class:`~servo_app.perception.stereo_objects.StereoObjectLocator` with the estimator's 5
classes, and the whole ``endpoint`` estimate) at 320×240 and 640×480, median of ``--repeat``
pairs rendered at the default start.

With ``--head-error TX TY TZ RX RY RZ`` (m, deg) the estimator believes the head calibration off by
that much (``perception.endpoint.head_error``); with ``--compensate`` paper 2's compensation is
fitted once, before the runs, by the automatic marker motion of ``rgbd-servo calibrate
compensation`` (:func:`~servo_app.endpoint.compensation_motion.fit_in_sim`, through the erroneous
calibration) and every run uses it. The report then also has ``head_error`` and ``compensation``
(its residuals before and after, mm, and the pairs fitted).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from servo_app.config import AppConfig, apply_overrides, load_config

CONFIG = Path(__file__).resolve().parents[2] / "config" / "stereo-sim.yaml"
OBJECTS = ("red", "green", "blue", "cyan")
LAWS = ("pid", "fuzzy")
#: Image sizes of the perception timing (width, height px).
SIZES = ((320, 240), (640, 480))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(CONFIG), help="the stereo sim config (default: stereo-sim.yaml)")
    p.add_argument("--starts", type=int, default=12, help="seeded starts (each with both laws); default 12")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the start offsets (and of the compensation poses)"
    )
    p.add_argument(
        "--spread",
        type=float,
        nargs=2,
        default=(0.02, 5.0),
        metavar=("M", "DEG"),
        help="one sigma of the start perturbation: translation m per axis, rotation deg per axis",
    )
    p.add_argument("--repeat", type=int, default=20, help="pairs timed per image size")
    p.add_argument("--max-time", type=float, default=15.0, help="longest run, s (sim clock)")
    p.add_argument("--quick", action="store_true", help="2 starts, 5 timed pairs (tests)")
    p.add_argument(
        "--head-error",
        type=float,
        nargs=6,
        default=None,
        metavar=("TX", "TY", "TZ", "RX", "RY", "RZ"),
        help="error of the head calibration the estimator believes: m, m, m, deg, deg, deg "
        "(perception.endpoint.head_error), e.g. 0.02 0 0 0 2 0",
    )
    p.add_argument(
        "--compensate",
        action="store_true",
        help="fit paper 2's compensation once (the marker motion of 'calibrate compensation') and "
        "run with it",
    )
    p.add_argument("--compensation-poses", type=int, default=10, help="poses of that motion (default 10)")


def _say(text: str) -> None:
    """A progress line on stderr (stdout carries the JSON)."""
    print(f"bench stereo: {text}", file=sys.stderr, flush=True)


def draw_starts(n: int, seed: int, spread: tuple[float, float]) -> list[tuple[float, ...]]:
    """``n`` offsets (tx ty tz m, rx ry rz deg): the default start plus a seeded normal perturbation."""
    from servo_app.loop.session import DEFAULT_OFFSET

    rng = np.random.default_rng(seed)
    base = np.asarray(DEFAULT_OFFSET, dtype=np.float64)
    out = []
    for _ in range(n):
        d = np.concatenate([rng.normal(0.0, spread[0], 3), rng.normal(0.0, spread[1], 3)])
        out.append(tuple(round(float(v), 4) for v in base + d))
    return out


def _overshoot_mm(rows: list[dict[str, Any]]) -> float:
    """Largest excursion past the goal along the first row's error direction (mm, servo estimate)."""
    e = np.array(
        [[r.get("e_tx"), r.get("e_ty"), r.get("e_tz")] for r in rows if r.get("e_tx") not in (None, "")],
        dtype=np.float64,
    )
    e = e[np.all(np.isfinite(e), axis=1)]
    if len(e) < 2 or np.linalg.norm(e[0]) < 1e-9:
        return 0.0
    u = e[0] / np.linalg.norm(e[0])
    return float(max(0.0, -float((e @ u).min())) * 1e3)


def _one(cfg: AppConfig, offset: tuple[float, ...], max_time: float) -> dict[str, Any] | None:
    """One lockstep run from ``offset``; None if the start cannot be set up (not seen, unreachable)."""
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.scene import SceneError
    from servo_app.loop.session import RunOptions, ServoSession

    with open_devices(cfg) as dev:
        try:
            session = ServoSession(cfg, dev, RunOptions(write_log=False, offset=offset, max_time_s=max_time))
        except SceneError:
            return None
        s = run_lockstep(session)
        rows = session.log.rows
    true = s.get("final_true_error") or {}
    return {
        "converged": bool(s["converged"]),
        "time_s": s.get("time_to_converge_s"),
        "overshoot_mm": round(_overshoot_mm(rows), 3),
        "final_error_mm": None if true.get("t_mm") is None else round(float(true["t_mm"]), 3),
        "end_reason": s["end_reason"],
    }


def _stats(values: list[float | None]) -> dict[str, float | None]:
    v = [float(x) for x in values if x is not None]
    if not v:
        return {"median": None, "max": None}
    return {"median": round(statistics.median(v), 3), "max": round(max(v), 3)}


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "converged": f"{sum(r['converged'] for r in runs)}/{len(runs)}",
        "time_s": _stats([r["time_s"] for r in runs]),
        "overshoot_mm": _stats([r["overshoot_mm"] for r in runs]),
        "final_error_mm": _stats([r["final_error_mm"] for r in runs]),
        "runs": runs,
    }


def perception_ms(cfg: AppConfig, repeat: int) -> dict[str, Any]:
    """CPU ms per stereo pair (median of ``repeat``) of the locator (5 classes) and the whole estimate."""
    from drivers.types import StereoFrame
    from servo_app.devices import open_devices
    from servo_app.loop.session import DEFAULT_OFFSET, RunOptions, ServoSession

    out: dict[str, Any] = {}
    for w, h in SIZES:
        c = apply_overrides(
            cfg, {"camera.params.width": w, "camera.params.height": h, "perception.endpoint.object": "green"}
        )
        with open_devices(c) as dev:
            session = ServoSession(c, dev, RunOptions(write_log=False, offset=DEFAULT_OFFSET))
            frame = dev.camera.read(timeout=5.0)
            assert isinstance(frame, StereoFrame), "camera.params.camera: stereo delivers pairs"
            est = session.estimator
            est.estimate(frame)  # builds the locator
            loc = est._locator  # type: ignore[attr-defined]
            t_loc, t_est = [], []
            for _ in range(repeat):
                t0 = time.process_time()
                loc.locate(frame.color, frame.right_color)
                t1 = time.process_time()
                est.estimate(frame)
                t_est.append((time.process_time() - t1) * 1e3)
                t_loc.append((t1 - t0) * 1e3)
        out[f"{w}x{h}"] = {
            "classes": len(loc.names),
            "locate_ms": round(statistics.median(t_loc), 2),
            "estimate_ms": round(statistics.median(t_est), 2),
        }
        _say(f"perception {w}x{h}: {out[f'{w}x{h}']}")
    return out


def law_us(cfg: AppConfig, n: int = 2000, batches: int = 5) -> dict[str, Any]:
    """CPU µs per law evaluation: ``fuzzy.evaluate`` (the rule base) and ``compute`` of each law.

    Each batch runs ``n`` evaluations along an error decaying from the default start's offset
    (m, rad) at the 1 kHz period; the median batch is reported.
    """
    from drivers.transforms import R_from_thetau, invert, make_T
    from servo_app.loop.wiring import build_law

    e0 = np.array([0.05, -0.04, 0.06, 0.2, -0.15, 0.1])
    out: dict[str, Any] = {}
    for law_name in LAWS:
        c = apply_overrides(cfg, {"servo.law": law_name})
        per_compute: list[float] = []
        per_eval: list[float] = []
        for _ in range(batches):
            law = build_law(c)
            servo: Any = c.servo  # built from the stage models at import
            T_cdes_object = servo.T_cdes_object
            errors = [e0 * np.exp(-k / n * 3.0) for k in range(n)]
            poses = [invert(make_T(R_from_thetau(e[3:]), e[:3])) @ T_cdes_object for e in errors]
            t0 = time.process_time()
            for k, T in enumerate(poses):
                law.compute(T, k * 1e-3)
            per_compute.append((time.process_time() - t0) / n * 1e6)
            evaluate = getattr(law, "evaluate", None)
            if evaluate is not None:
                rate = np.zeros(6)
                t0 = time.process_time()
                for e in errors:
                    evaluate(e, rate)
                per_eval.append((time.process_time() - t0) / n * 1e6)
        out[law_name] = {"compute_us": round(statistics.median(per_compute), 1)}
        if per_eval:
            out[law_name]["evaluate_us"] = round(statistics.median(per_eval), 1)
    _say(f"law cost: {out}")
    return out


def _compensate(cfg: AppConfig, poses: int, seed: int, folder: Path) -> tuple[AppConfig, dict[str, Any]]:
    """``cfg`` running with a compensation fitted on its own devices (written to ``folder``), and the
    fit's summary: RMS residual before and after (mm), the largest after (mm), the pairs."""
    from servo_app.endpoint.compensation_motion import compensation_document, fit_in_sim, save_compensation

    fit = fit_in_sim(cfg, poses=poses, seed=seed, say=lambda text: _say(f"compensation: {text}"))
    path = save_compensation(folder / "stereo_compensation.yaml", compensation_document(fit))
    c = fit.compensation
    summary = {
        "rms_before_mm": round(1e3 * c.rms_before_m, 3),
        "rms_after_mm": round(1e3 * c.rms_after_m, 3),
        "max_after_mm": round(1e3 * max(fit.after_m), 3),
        "pairs": c.n,
    }
    _say(f"compensation fitted: {summary}")
    return apply_overrides(cfg, {"perception.endpoint.compensation_file": str(path)}), summary


def run(args: argparse.Namespace) -> dict[str, Any]:
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench-stereo-") as folder:
        return _run(args, Path(folder))


def _run(args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    n = 2 if args.quick else args.starts
    repeat = 5 if args.quick else args.repeat
    cfg = load_config(Path(args.config))
    head_error = getattr(args, "head_error", None)
    if head_error is not None:
        cfg = apply_overrides(cfg, {"perception.endpoint.head_error": [float(v) for v in head_error]})
    compensation = None
    if getattr(args, "compensate", False):
        cfg, compensation = _compensate(cfg, int(getattr(args, "compensation_poses", 10)), args.seed, folder)
    spread = (float(args.spread[0]), float(args.spread[1]))
    candidates = draw_starts(4 * n, args.seed, spread)
    results: dict[str, list[dict[str, Any]]] = {law: [] for law in LAWS}
    starts: list[dict[str, Any]] = []
    for off in candidates:
        if len(starts) == n:
            break
        obj = OBJECTS[len(starts) % len(OBJECTS)]
        per_law = {}
        for law in LAWS:
            c = apply_overrides(cfg, {"perception.endpoint.object": obj, "servo.law": law})
            r = _one(c, off, args.max_time)
            if r is None:
                break
            per_law[law] = r | {"object": obj, "start": list(off)}
            _say(
                f"start {len(starts)} {obj} {law}: converged {r['converged']} in {r['time_s']} s, "
                f"true error {r['final_error_mm']} mm"
            )
        if len(per_law) < len(LAWS):
            _say(f"start {off} cannot be set up: redrawn")
            continue
        for law in LAWS:
            results[law].append(per_law[law])
        starts.append({"object": obj, "offset": list(off)})
    return {
        "config": str(args.config),
        "head_error": None if head_error is None else [float(v) for v in head_error],
        "compensation": compensation,
        "starts": starts,
        **{law: _summary(results[law]) for law in LAWS},
        "law_us": law_us(cfg),
        "perception_ms": perception_ms(cfg, repeat),
    }
