"""``rgbd-servo bench servo``: convergence, time-optimal ratio, moving target, smoother cost, 1 kHz jitter.

Sections of the result:

* ``static`` -- eight initial camera offsets (10-20 cm, 10-30 deg, drawn with
  a fixed seed among the offsets that keep the whole block in view), each a
  lockstep MuJoCo run with the RGB-D pipeline until converged to the config's
  tolerance (0.5 mm / 0.5 deg): iterations, sim time, and the ratio of the
  time-to-converge to the time-optimal bound -- ruckig's position interface
  from the start to the final joint positions under the smoother's limits
  (``servo_app.control.time_optimal``). Goal: all converge, ratio <= 2.
* ``reference`` -- the first offset again with (a) the classic scheme: PBVS on
  each frame's pose, held until the next frame, constant λ = 0.5 and the config's
  caps; (b) the config's own (adaptive) gain with the predictive update. For scale.
* ``moving`` -- the AGV carries the block along ``sim.agv.path`` from
  ``sim.agv.start`` (the default: shuttling on a 0.24 m line through the static
  target's place) at 0.05, 0.10 and 0.20 m/s, the camera starting at the
  default offset; steady-state error after ``--moving-settle`` s (simulator
  truth, mean and max, mm and deg; and the servo estimate's), with velocity
  feed-forward and feedback only. Goal: true error mean <= 1 mm with
  feed-forward at 0.10 m/s.
* ``acquisition`` -- 20 seeded random starts up to 25 cm / 45 deg where only part of the
  block may be in view, per camera (rgbd, planar), with the config's own gains: converged
  count, hand-overs from the image phase, and the true error at declared convergence
  (median, p95, max) (:mod:`servo_app.bench.servo_acquisition`).
* ``smoother`` -- ``JointSmoother.update`` cost p50/p99 (goal p99 <= 200 us).
* ``step`` -- step response (5 cm / 10 deg) of the PID vs constant-gain and the config's
  PBVS, with and without a constant disturbance: rise time, overshoot, settling time,
  steady-state error (:mod:`servo_app.bench.servo_step`).
* ``joint_margins`` -- the closest approach to a joint limit over every run above, and
  over random closed-loop drives from starts near the limits; goal: never inside
  ``servo.mapping.joint_margin_rad`` (:mod:`servo_app.bench.servo_margins`).
* ``jitter`` -- timing of a 1 kHz loop doing the real per-cycle work (servo
  update + smoother step) while the RGB-D pipeline runs at camera rate on
  rendered frames: perception none / in a thread / in a process, each with
  the loop variants of :func:`jitter_variants` back to back (plain sleep;
  sleep + spin + GC freeze; + SCHED_FIFO; + CPU pinning), so that their
  ratios are measured under the same load. Reported per measurement: period
  deviation |period - 1 ms| and deadline lateness p50/p99/p99.9/max (ms), the
  cycles beyond 0.5 ms, work per cycle, the scheduling actually in effect,
  GC collections, and the CPU time the hypervisor stole meanwhile (goal p99
  deviation <= 0.3 ms). This decides where perception runs on hardware and
  whether the real-time priority is needed.
* ``view`` -- the live view's logging cost (``run --view``): ``--view-frames`` rendered frames
  through the config's estimator, each logged to a rerun ``.rrd`` file sink (no viewer):
  ``view.log_ms.median`` is the CPU ms per frame (goal <= 2 ms), with the whole process's CPU
  per frame (rerun's own threads too) beside it (:mod:`servo_app.view.cost`). Needs ``rerun-sdk``.

Settings of the static and moving runs ("fast" profile, reported in
``settings``): predictive servo update (law at 1 kHz on FK + the target
estimate), constant gain, Cartesian caps raised from the config's defaults,
30 ms simulated vision latency. Override with the flags.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.transforms import R_from_thetau, invert, make_T, xyz_rpy_from_T
from drivers.types import PANDA_LIMITS, Intrinsics
from servo_app.config import AppConfig, apply_overrides, load_config, resolve_config_arg
from servo_app.control import time_optimal
from servo_app.loop.scene import SceneError, offset_transform, visible
from servo_app.loop.servo_update import ApproachCap

#: The "fast" profile of the benchmark runs (config overrides).
FAST = {"servo.pbvs.gain": 20.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}
#: Braking-distance cap of the fast profile: m/s², rad/s² (servo_app.loop.servo_update.ApproachCap).
FAST_APPROACH = (1.5, 3.0)
#: Offset of the reference runs when the static section is skipped (m, deg).
DEFAULT_REFERENCE_OFFSET = (0.05, -0.04, -0.10, -7.0, 8.0, 20.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="sim", help="sim config (default: config/sim.yaml)")
    p.add_argument("--offsets", type=int, default=8, help="number of initial offsets (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the offset draw")
    p.add_argument("--gain", type=float, default=FAST["servo.pbvs.gain"], help="constant gain λ (1/s)")
    p.add_argument("--v-max", type=float, default=FAST["servo.mapping.v_max"], help="camera speed cap (m/s)")
    p.add_argument(
        "--omega-max", type=float, default=FAST["servo.mapping.omega_max"], help="camera rate cap (rad/s)"
    )
    ApproachCap.add_argument(p, FAST_APPROACH)
    p.add_argument(
        "--estimator",
        default=None,
        help="pose estimator (default: the config's perception.estimator) or 'truth' (simulator)",
    )
    p.add_argument("--latency", type=float, default=0.03, help="simulated vision latency (s)")
    p.add_argument("--max-time", type=float, default=6.0, help="per static run time limit (s)")
    p.add_argument("--moving-time", type=float, default=25.0, help="moving-target run length (s)")
    p.add_argument(
        "--moving-settle", type=float, default=5.0, help="moving target: steady state from this time on (s)"
    )
    p.add_argument(
        "--moving-speeds",
        type=float,
        nargs="+",
        default=list(MOVING_SPEEDS),
        help="moving target: AGV speeds along sim.agv.path (m/s)",
    )
    p.add_argument("--jitter-s", type=float, default=4.0, help="seconds per jitter measurement")
    p.add_argument(
        "--jitter-variants",
        nargs="+",
        choices=JITTER_VARIANTS,
        default=list(JITTER_VARIANTS),
        help="control-loop variants of the jitter section (default: all; see jitter_variants())",
    )
    p.add_argument(
        "--jitter-priority", type=int, default=80, help="SCHED_FIFO priority of the fifo variants (1..99)"
    )
    p.add_argument(
        "--jitter-servo-every",
        type=int,
        nargs="+",
        default=[4, 1],
        help="control ticks between servo updates in the jitter loop (default: 4 1)",
    )
    p.add_argument(
        "--skip",
        action="append",
        default=[],
        choices=(
            "static",
            "reference",
            "moving",
            "acquisition",
            "smoother",
            "jitter",
            "step",
            "joint_margins",
            "view",
        ),
    )
    p.add_argument("--view-frames", type=int, default=60, help="view: frames logged to measure the cost")
    from servo_app.bench.servo_acquisition import add_arguments as add_acquisition_arguments

    add_acquisition_arguments(p)
    p.add_argument(
        "--margin-drives", type=int, default=20, help="joint_margins: closed-loop drives near the limits"
    )
    p.add_argument("--out-dir", default="runs/bench-servo", help="run records and plots go here")


# -- offsets ---------------------------------------------------------------------------------------
def draw_offsets(
    n: int,
    seed: int,
    intr: Intrinsics,
    T_cdes_object: np.ndarray,
    size,
    *,
    t_range=(0.10, 0.20),
    deg=(10, 30),
) -> list[tuple[float, ...]]:
    """``n`` offsets (tx ty tz m, rx ry rz deg) with |t| and θ in range and the block fully in view."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, ...]] = []
    for _ in range(100000):
        if len(out) == n:
            break
        d = rng.normal(size=3)
        t = d / np.linalg.norm(d) * rng.uniform(*t_range)
        a = rng.normal(size=3)
        tu = a / np.linalg.norm(a) * math.radians(rng.uniform(*deg))
        _, rpy = xyz_rpy_from_T(make_T(R_from_thetau(tu), t))
        off = (*(round(float(v), 4) for v in t), *(round(math.degrees(float(v)), 2) for v in rpy))
        T_c_o = invert(offset_transform(off)) @ T_cdes_object
        if visible(intr, T_c_o, size, margin_frac=0.04, z_min=0.22):
            out.append(off)
    return out


def _config(args: argparse.Namespace) -> AppConfig:
    cfg = load_config(resolve_config_arg(args.config))
    return apply_overrides(
        cfg,
        {
            "servo.pbvs.gain": args.gain,
            "servo.mapping.v_max": args.v_max,
            "servo.mapping.omega_max": args.omega_max,
        },
    )


def _say(text: str) -> None:
    """A progress line on stderr (stdout carries the JSON)."""
    print(f"bench servo: {text}", file=sys.stderr, flush=True)


def _run(cfg: AppConfig, args: argparse.Namespace, name: str, out_dir: Path, **options: Any) -> dict:
    """One lockstep run named ``name`` (logged under ``out_dir/name``) with the bench's common options."""
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.session import RunOptions, ServoSession

    a, alpha = args.approach_accel
    options.setdefault("approach", ApproachCap(linear_accel=a, angular_accel=alpha))
    options.update(estimator=args.estimator, vision_latency_s=args.latency, name=name, log_dir=out_dir / name)

    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, RunOptions(**options))
        summary = run_lockstep(session)
        summary["_rows"] = session.log.rows
    _JOINT_LIMITS.append((name, summary["joint_limits"]))
    return summary


#: ``(run name, summary["joint_limits"])`` of every run of this process, for the joint_margins section.
_JOINT_LIMITS: list[tuple[str, dict]] = []


# -- static: 8 offsets ---------------------------------------------------------------------------
def bench_static(cfg: AppConfig, args: argparse.Namespace, out_dir: Path) -> dict:
    from drivers.mujoco.scene import camera_intrinsics
    from servo_app.loop.runlog import plot_overlay

    intr = camera_intrinsics(cfg.sim_params, "sr300")
    offsets = draw_offsets(args.offsets + 4, args.seed, intr, cfg.servo.T_cdes_object, cfg.target.size_m)
    limits = cfg.servo.smoother.limits(PANDA_LIMITS)
    runs, overlay = [], []
    for off in offsets:
        if len(runs) == args.offsets:
            break
        k = len(runs)
        try:
            s = _run(cfg, args, f"static-{k}", out_dir, offset=off, max_time_s=args.max_time)
        except SceneError as exc:  # unreachable start: draw the next one
            _say(f"offset {off} skipped: {exc}")
            continue
        to = time_optimal(np.array(s["q_start"]), np.array(s["q_final"]), limits)
        t_conv = s["time_to_converge_s"]
        t_off, r_off = np.asarray(off[:3]), offset_transform(off)[:3, :3]
        rec = {
            "offset": list(off),
            "offset_mm": round(1e3 * float(np.linalg.norm(t_off)), 1),
            "offset_deg": round(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r_off) - 1) / 2)))), 1),
            "converged": s["converged"],
            "iterations": s["iterations_to_converge"],
            "time_to_converge_s": t_conv,
            "time_optimal_s": round(to.duration, 4),
            "ratio": None if t_conv is None else round(t_conv / to.duration, 3),
            "final_error": s["final_error"],
            "final_true_error": s["final_true_error"],
            "stops": [st for st in s["stops"] if st["kind"] != "terminal"],
            "limit_violations": s["stream"]["limit_violations"],
            "wall_s": s["timing"]["wall_s"],
            "log_dir": s["log_dir"],
        }
        runs.append(rec)
        overlay.append((f"#{k} {rec['offset_mm']:.0f} mm {rec['offset_deg']:.0f}°", s["_rows"]))
        _say(
            f"static #{k}: {rec['offset_mm']} mm / {rec['offset_deg']} deg -> "
            f"converged {rec['converged']} in {t_conv} s, ratio {rec['ratio']}"
        )
    ratios = [r["ratio"] for r in runs if r["ratio"] is not None]
    its = [r["iterations"] for r in runs if r["iterations"] is not None]
    plots = [str(p) for p in plot_overlay(overlay, out_dir)] if overlay else []
    return {
        "runs": runs,
        "all_converged": bool(runs) and all(r["converged"] for r in runs),
        "ratio_median": None if not ratios else round(float(np.median(ratios)), 3),
        "ratio_max": None if not ratios else round(float(np.max(ratios)), 3),
        "iterations_median": None if not its else float(np.median(its)),
        "time_to_converge_median_s": None
        if not runs
        else round(float(np.median([r["time_to_converge_s"] or np.nan for r in runs])), 3),
        "goal_ratio": 2.0,
        "plots": plots,
    }


# -- reference: the classic scheme and the config's own gain ----------------------------------
def bench_reference(args: argparse.Namespace, offset: tuple[float, ...], out_dir: Path) -> dict:
    """Same first offset, (a) classic per-frame PBVS with λ = 0.5, (b) the config's gain, predictive."""
    from servo_app.loop.servo_update import ApproachCap

    base = load_config(resolve_config_arg(args.config))
    classic = apply_overrides(base, {"servo.pbvs.gain": 0.5})
    out: dict[str, Any] = {"offset": list(offset)}
    for name, cfg, mode in (
        ("classic_per_frame_lambda_0.5", classic, "per_frame"),
        ("config_gain_predictive", base, "predictive"),
    ):
        s = _run(
            cfg,
            args,
            f"reference-{name}",
            out_dir,
            offset=offset,
            servo_update=mode,
            approach=ApproachCap(),
            max_time_s=20.0,
        )
        out[name] = {
            "servo_update": mode,
            "law_params": s["law_params"],
            "v_max": cfg.servo.mapping.v_max,
            "omega_max": cfg.servo.mapping.omega_max,
            "converged": s["converged"],
            "iterations": s["iterations_to_converge"],
            "time_to_converge_s": s["time_to_converge_s"],
            "final_true_error": s["final_true_error"],
            "log_dir": s["log_dir"],
        }
        _say(f"reference {name}: {out[name]['iterations']} iterations")
    return out


# -- moving target ---------------------------------------------------------------------------------
#: Speeds of the moving-target section (m/s).
MOVING_SPEEDS = (0.05, 0.10, 0.20)
#: Goal of the moving-target section: mean true error with feed-forward at 0.10 m/s (mm).
MOVING_GOAL_MM = 1.0


def _moving_stats(rows: list[dict[str, Any]], t_settle: float) -> dict[str, Any]:
    """True (simulator) and estimated error of the frames after ``t_settle`` s: mean / max, mm and deg."""
    late = [r for r in rows if r["t"] >= t_settle]
    true = [r for r in late if r.get("true_e_t") is not None]
    tt = np.array([r["true_e_t"] for r in true])
    tr = np.array([r["true_e_r"] for r in true])
    est = np.array([r["e_t"] for r in late if r.get("e_t") is not None])

    def mm(a: np.ndarray, f: Any) -> float | None:
        return None if not a.size else round(1e3 * float(f(a)), 3)

    return {
        "true_error_mm_mean": mm(tt, np.mean),
        "true_error_mm_max": mm(tt, np.max),
        "true_error_deg_mean": None if not tr.size else round(math.degrees(float(tr.mean())), 3),
        "true_error_deg_max": None if not tr.size else round(math.degrees(float(tr.max())), 3),
        "estimate_error_mm_mean": mm(est, np.mean),
        "estimate_error_mm_max": mm(est, np.max),
        "frames": len(late),
        "frames_without_pose": len(late) - int(est.size),
    }


def bench_moving(cfg: AppConfig, args: argparse.Namespace, out_dir: Path) -> dict:
    """The AGV drives ``sim.agv.path`` from ``sim.agv.start`` at each speed, the camera at the default offset.

    Steady state = every frame after ``--moving-settle`` s; the true error is the simulator's
    (``true_e_t``/``true_e_r`` of the run log), with and without velocity feed-forward.
    """
    path = cfg.sim_params.agv.path  # type: ignore[attr-defined]
    t_settle = args.moving_settle
    out: dict[str, Any] = {
        "path": path.model_dump(mode="json"),
        "start": list(cfg.sim_params.agv.start),  # type: ignore[attr-defined]
        "duration_s": args.moving_time,
        "window_s": [t_settle, args.moving_time],
        "goal": f"true error mean <= {MOVING_GOAL_MM} mm with feed-forward at 0.10 m/s",
        "speeds": {},
    }
    for speed in args.moving_speeds:
        run_cfg = apply_overrides(cfg, {"sim.agv.path.speed": speed})
        per: dict[str, Any] = {}
        for name, ff in (("feed_forward", True), ("feedback_only", False)):
            tag = f"moving-{speed:.2f}-{name}"
            s = _run(
                run_cfg,
                args,
                tag,
                out_dir,
                feed_forward=ff,
                max_time_s=args.moving_time,
                target="moving",
                target_speed=speed,
                target_start_s=0.3,
            )
            per[name] = {
                **_moving_stats(s["_rows"], t_settle),
                "end_reason": s["end_reason"],
                "stops": [st for st in s["stops"] if st["kind"] != "terminal"],
                "limit_violations": s["stream"]["limit_violations"],
                "log_dir": s["log_dir"],
            }
            _say(
                f"moving {speed:.2f} m/s {name}: true error mean {per[name]['true_error_mm_mean']} mm, "
                f"max {per[name]['true_error_mm_max']} mm"
            )
        out["speeds"][f"{speed:.2f}"] = per
    ff10 = out["speeds"].get("0.10", {}).get("feed_forward", {}).get("true_error_mm_mean")
    out["goal_met"] = None if ff10 is None else bool(ff10 <= MOVING_GOAL_MM)
    return out


# -- jitter ----------------------------------------------------------------------------------------
#: Loop variants of the jitter section (``--jitter-variants``), each measured in the same run.
JITTER_VARIANTS = ("plain", "tuned", "fifo", "fifo_pinned")
#: What the jitter numbers mean (copied into the JSON).
JITTER_MEASURE = (
    "period_dev = |t_start[k] - t_start[k-1] - 1 ms| between consecutive cycle starts (a late cycle "
    "counts twice: its long period and the short catch-up one); late = t_start[k] - deadline[k] on "
    "the absolute 1 ms grid (includes the constant wake-up delay); cycles_over_0_5ms / late_over_0_5ms "
    "count cycles beyond about a libfranka cycle's slack; work = time in step()"
)


def jitter_variants(priority: int, ncpu: int | None = None) -> dict[str, tuple[Any, list[int] | None]]:
    """Name -> (LoopTuning of the control thread, CPUs of perception or None) for the jitter section.

    * ``plain``: sleep-only wait, normal scheduling, kernel timer slack, no GC freeze (the untuned loop);
    * ``tuned``: hybrid sleep/spin wait, 1 us timer slack, GC freeze -- what an unprivileged user gets;
    * ``fifo``: ``tuned`` + SCHED_FIFO ``priority`` for the control thread (needs the privilege);
    * ``fifo_pinned``: ``fifo`` + the control thread on the last CPU, perception on the others.
    """
    from servo_app.loop.rt_tuning import LoopTuning

    n = ncpu or os.cpu_count() or 1
    last = n - 1
    others = [c for c in range(n) if c != last] or None
    return {
        "plain": (LoopTuning.plain(), None),
        "tuned": (LoopTuning(), None),
        "fifo": (LoopTuning(realtime_priority=priority), None),
        "fifo_pinned": (
            LoopTuning(realtime_priority=priority, cpus=(last,) if others else None),
            others,
        ),
    }


def _frames_for_jitter(cfg: AppConfig, n: int = 6) -> list:
    from servo_app.devices import open_devices
    from servo_app.loop.session import RunOptions, ServoSession

    frames = []
    with open_devices(cfg) as dev:
        ServoSession(cfg, dev, RunOptions(estimator="truth", write_log=False, offset=(0.0,) * 6))
        while len(frames) < n:
            frames.append(dev.camera.read(1.0))
    return frames


def _control_step_factory(cfg: AppConfig, servo_every: int = 1):
    """A 1 kHz step doing the loop's real work on a static target estimate (no robot I/O).

    A servo update (law + mapping) every ``servo_every`` cycles, a smoother step every cycle.
    """
    from drivers.types import PANDA_Q_READY
    from servo_app.control import PandaKinematics
    from servo_app.control.target_filter import TargetEstimate
    from servo_app.loop.servo_update import ServoUpdate
    from servo_app.loop.wiring import build_law, build_mapper, build_smoother, hand_eye

    kin = PandaKinematics()
    X = hand_eye(cfg)
    q = [PANDA_Q_READY.copy()]
    T_b_c = kin.fk(q[0]) @ X
    T_b_o = T_b_c @ invert(offset_transform((0.03, -0.02, 0.05, 5, -5, 10))) @ cfg.servo.T_cdes_object
    est = TargetEstimate(T_b_o, np.zeros(3), np.zeros(3), 0.0, 0.0)
    servo = ServoUpdate(build_law(cfg), build_mapper(cfg, kin, PANDA_LIMITS, X), kin, X)
    sm = build_smoother(cfg, PANDA_LIMITS, q[0])
    t0 = time.monotonic()
    n = [0]

    def step() -> bool:
        if n[0] % servo_every == 0:
            sm.set_target(servo.update(q[0], time.monotonic() - t0, est).dq)
        n[0] += 1
        dq = sm.update(q[0])
        q[0] = q[0] + dq * 1e-3
        return True

    return step


class _Perception:
    """The RGB-D pipeline at camera rate (30 Hz) on rendered frames, in a thread or a child process."""

    def __init__(self, cfg: AppConfig, frames: list, mode: str) -> None:
        from servo_app.loop.realtime import ProcessEstimator, estimator_factory
        from servo_app.loop.wiring import build_estimator

        self.frames, self.mode = frames, mode
        self.est: Any = None
        if mode == "thread":
            self.est = build_estimator(cfg)
        elif mode == "process":
            self.est = ProcessEstimator(estimator_factory(cfg))
        if self.est is not None:
            self.est.estimate(frames[0])  # warm-up (imports, first cold-start frame)
        self.cpus: list[int] | None = None
        self.ms: list[float] = []
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None

    def start(self, cpus: list[int] | None) -> list[int] | None:
        """Start producing poses at 30 Hz; perception pinned to ``cpus`` (None = all CPUs)."""
        if self.est is None:
            return None
        all_cpus = list(range(os.cpu_count() or 1))
        self.cpus = None
        if self.mode == "process":
            self.cpus = self.est.set_cpus(cpus or all_cpus)
        self._stop.clear()
        self.ms = []
        self._worker = threading.Thread(target=self._run, args=(cpus,), daemon=True)
        self._worker.start()
        return self.cpus

    def _run(self, cpus: list[int] | None) -> None:
        if self.mode == "thread" and cpus is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, cpus)  # this thread only
            self.cpus = sorted(os.sched_getaffinity(0))
        i = 0
        next_t = time.perf_counter()
        while not self._stop.is_set():
            w0 = time.perf_counter()
            self.est.estimate(self.frames[i % len(self.frames)])
            self.ms.append(1e3 * (time.perf_counter() - w0))
            i += 1
            next_t += 1 / 30
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

    def stop(self) -> None:
        self._stop.set()
        if self._worker is not None:
            self._worker.join(10.0)
            self._worker = None

    def close(self) -> None:
        self.stop()
        if self.mode == "process":
            self.est.close()


def _cpu_steal_s() -> float | None:
    """Time stolen from this VM's CPUs by the hypervisor so far (s, all CPUs), None if unknown."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _jitter_once(
    cfg: AppConfig,
    perception: _Perception,
    seconds: float,
    servo_every: int,
    tuning: Any,
    perception_cpus: list[int] | None,
) -> dict:
    """One measurement: the control thread with ``tuning`` for ``seconds`` while ``perception`` runs."""
    from servo_app.loop.control_thread import ControlThread
    from servo_app.loop.realtime import SWITCH_INTERVAL_S
    from servo_app.loop.rt_tuning import GcWatch

    saved = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    control = ControlThread(_control_step_factory(cfg, servo_every), 1e-3, tuning=tuning)
    steal0 = _cpu_steal_s()
    try:
        with GcWatch(tuning.freeze_gc) as gcw:
            pinned = perception.start(perception_cpus)
            control.start()
            time.sleep(seconds)
            control.stop()
            control.join(2.0)
            perception.stop()
    finally:
        sys.setswitchinterval(saved)
        perception.stop()
    if control.error is not None:
        raise RuntimeError(f"jitter: control thread raised {control.error!r}")
    steal1 = _cpu_steal_s()
    out = control.timing.summary(1e-3)
    out["steal_ms"] = None if steal0 is None or steal1 is None else round(1e3 * (steal1 - steal0), 1)
    sched = control.scheduling.as_dict() if control.scheduling is not None else {}
    out["scheduling"] = {
        k: sched.get(k) for k in ("policy", "priority", "realtime", "cpus", "timer_slack_ns")
    }
    if sched.get("warnings"):
        out["scheduling"]["warnings"] = sched["warnings"]
    out["gc"] = gcw.summary()
    if perception.ms:
        out["perception_ms_p50"] = round(float(np.percentile(perception.ms, 50)), 2)
        out["perception_frames"] = len(perception.ms)
        out["perception_cpus"] = pinned if perception.mode == "process" else perception.cpus
    return out


def bench_jitter(
    cfg: AppConfig,
    seconds: float,
    *,
    variants: tuple[str, ...] = JITTER_VARIANTS,
    priority: int = 80,
    servo_every: tuple[int, ...] = (4, 1),
) -> dict:
    """1 kHz period deviation and lateness: perception none / thread / process x loop variants.

    For each perception mode the variants run back to back (same perception instance),
    so their ratios are measured under the same machine load.
    """
    table = jitter_variants(priority)
    frames = _frames_for_jitter(cfg)
    res: dict[str, Any] = {
        "goal_p99_ms": 0.3,
        "seconds_each": seconds,
        "measure": JITTER_MEASURE,
        "variants": {v: {**table[v][0].as_dict(), "perception_cpus": table[v][1]} for v in variants},
        "load_average_start": [round(v, 2) for v in os.getloadavg()],
    }
    for every in servo_every:
        res[f"servo_every_{every}"] = {}
    for mode in ("none", "thread", "process"):
        perception = _Perception(cfg, frames, mode)
        try:
            for every in servo_every:
                block: dict[str, Any] = {}
                for v in variants:
                    tuning, pcpus = table[v]
                    block[v] = r = _jitter_once(cfg, perception, seconds, every, tuning, pcpus)
                    _say(
                        f"jitter servo_every={every} perception={mode} {v}: "
                        f"dev p50/p99/p99.9/max {r['period_dev_ms_p50']}/{r['period_dev_ms_p99']}/"
                        f"{r['period_dev_ms_p999']}/{r['period_dev_ms_max']} ms, late p99 "
                        f"{r.get('late_ms_p99')} ms, >0.5 ms {r['cycles_over_0_5ms']}, "
                        f"{r['scheduling']['policy']}"
                    )
                res[f"servo_every_{every}"][mode] = block
        finally:
            perception.close()
    res["load_average"] = [round(v, 2) for v in os.getloadavg()]
    res["decision"] = _jitter_decision(res, variants, servo_every)
    return res


def _jitter_decision(res: dict, variants: tuple[str, ...], servo_every: tuple[int, ...]) -> list[str]:
    """Per servo_every: p99 period deviation of every variant per perception mode, and the verdict."""
    goal = res["goal_p99_ms"]
    lines = []
    for every in servo_every:
        b = res[f"servo_every_{every}"]
        p99 = {(m, v): b[m][v].get("period_dev_ms_p99", math.inf) for m in b for v in variants}
        parts = [f"{m}: " + ", ".join(f"{v} {p99[(m, v)]}" for v in variants) for m in b]
        modes = [m for m in ("thread", "process") if m in b]
        verdict = ""
        if modes:
            best = min(((m, v) for m in modes for v in variants), key=p99.get)
            met = [v for v in variants if p99[(best[0], v)] <= goal]
            verdict = (
                f" -> perception in a {best[0]} (best: {best[1]} {p99[best]} ms); goal p99 <= {goal} ms "
                + (f"met with: {', '.join(met)}" if met else "missed by every variant")
            )
        lines.append(f"servo_every={every}, p99 period deviation (ms) -- {'; '.join(parts)}{verdict}")
    return lines


def run(args: argparse.Namespace) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = _config(args)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {
        "settings": {
            "config": cfg.source,
            "estimator": args.estimator,
            "servo_update": "predictive",
            "gain": args.gain,
            "v_max": args.v_max,
            "omega_max": args.omega_max,
            "approach_accel": list(args.approach_accel),
            "safety_factor": cfg.servo.smoother.safety_factor,
            "vision_latency_s": args.latency,
            "tolerance": [cfg.servo.convergence.translation_tol_m, cfg.servo.convergence.rotation_tol_rad],
            "load_average_start": [round(v, 2) for v in os.getloadavg()],
        }
    }
    if "static" not in args.skip:
        result["static"] = bench_static(cfg, args, out_dir)
    if "reference" not in args.skip:
        first = result.get("static", {}).get("runs") or [{"offset": list(DEFAULT_REFERENCE_OFFSET)}]
        result["reference"] = bench_reference(args, tuple(first[0]["offset"]), out_dir)
    if "moving" not in args.skip:
        result["moving"] = bench_moving(cfg, args, out_dir)
    if "acquisition" not in args.skip:
        from servo_app.bench.servo_acquisition import bench_acquisition

        result["acquisition"] = bench_acquisition(
            load_config(resolve_config_arg(args.config)), args, out_dir, _run
        )
    if "smoother" not in args.skip:
        from servo_app.bench.smoother_bench import bench_smoother

        result["smoother"] = bench_smoother()
    if "step" not in args.skip:
        from servo_app.bench.servo_step import bench_step

        result["step"] = bench_step(load_config(resolve_config_arg(args.config)))  # the config's own gains
    if "joint_margins" not in args.skip:
        from servo_app.bench.servo_margins import bench_joint_margins

        result["joint_margins"] = bench_joint_margins(cfg, list(_JOINT_LIMITS), args.margin_drives, args.seed)
    if "view" not in args.skip:
        from servo_app.view.cost import bench_view

        result["view"] = bench_view(load_config(resolve_config_arg(args.config)), args.view_frames)
    if "jitter" not in args.skip:
        result["jitter"] = bench_jitter(
            cfg,
            args.jitter_s,
            variants=tuple(args.jitter_variants),
            priority=args.jitter_priority,
            servo_every=tuple(args.jitter_servo_every),
        )
    return result
