"""Run the cases of a :class:`~servo_app.experiments.cases.Plan` as lockstep MuJoCo runs.

Each case is one ``ServoSession`` + ``run_lockstep`` on a fresh world (``open_devices``), with
the case's config overrides (pipeline, law, ``run.seed`` = ``sim.seed`` = the experiment's seed)
and ``RunOptions`` (start offset, servo update, feed-forward, target, time limit). Perception runs
on every camera frame (30 Hz in the sim) with the lockstep clock's fixed 30 ms latency, so a run
is deterministic: its wall and CPU cost never change what it does. The estimator is wrapped to
measure each ``estimate()``'s CPU time (:class:`CpuTimedEstimator`), kept under the record's
``timing`` only.

A run's record (:func:`record`) holds the case, the convergence (declared and true,
:func:`~servo_app.experiments.metrics.convergence`), the time-optimal bound of a static run
(``servo_app.control.time_optimal`` from the start to the final joint positions under the
smoother's limits, as ``bench servo`` reports it), the moving target's tracking and the timing.
Each run's log (``iterations.csv``, ``events.jsonl``, ``summary.json``) is kept under
``<out>/runs/<case>/``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from servo_app.config import AppConfig, apply_overrides
from servo_app.experiments import metrics
from servo_app.experiments.cases import (
    FULL,
    LAWS,
    MOVING_START_S,
    PIPELINES,
    QUICK,
    SCENE_OVERRIDES,
    Budget,
    Case,
    Offset6,
    Plan,
    build_plan,
    draw_starts,
)

if TYPE_CHECKING:
    from servo_app.loop.session import RunOptions

#: A progress line sink.
Say = Callable[[str], None]


def say_stderr(text: str) -> None:
    """One progress line on stderr."""
    print(f"experiment paper: {text}", file=sys.stderr, flush=True)


class CpuTimedEstimator:
    """A pose estimator that records the CPU time of each ``estimate(frame)`` call.

    The rest of the estimator (``reset()``, attributes) is the wrapped one's. ``cpu_ms`` maps
    the frame index to the CPU time of this process spent in that call (ms): with numeric
    libraries on one thread (``servo_app.threads``) and the lockstep driver waiting for the
    result, that is the pipeline's own cost, whatever else the machine runs.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.cpu_ms: dict[int, float] = {}

    def estimate(self, frame: Any) -> Any:
        c0 = time.process_time()
        try:
            return self.inner.estimate(frame)
        finally:
            self.cpu_ms[int(getattr(frame, "index", -1))] = 1e3 * (time.process_time() - c0)

    def reset(self) -> None:
        self.inner.reset()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@dataclass
class RunResult:
    """One case's outcome: its JSON record and its per-iteration series (for the figures)."""

    case: Case
    record: dict[str, Any]
    series: metrics.Series | None


def case_config(base: AppConfig, case: Case, seed: int, moving_speed: float) -> AppConfig:
    """The case's config: ``base`` with :data:`~servo_app.experiments.cases.SCENE_OVERRIDES`, the
    pipeline's and the law's overrides, the seed and the AGV's cruise speed (moving target)."""
    over: dict[str, Any] = {
        **SCENE_OVERRIDES,
        **PIPELINES[case.pipeline].overrides,
        **LAWS[case.law].overrides,
        "run.seed": seed,
    }
    if base.sim is not None:
        over["sim.seed"] = seed
        if case.target == "moving":
            over["sim.agv.path.speed"] = moving_speed
    return apply_overrides(base, over)


def frame_rate_hz(cfg: AppConfig, pipeline: str) -> float:
    """The sim camera's frame rate (Hz) for ``pipeline`` (30 when the config has no sim section)."""
    p = cfg.sim_params
    if p is None:
        return 30.0
    cam = p.basler if PIPELINES[pipeline].camera == "basler" else p.sr300  # type: ignore[attr-defined]
    return float(cam.fps)


def tolerance(cfg: AppConfig) -> metrics.Tolerance:
    """``servo.convergence``'s tolerance (m, rad)."""
    servo: Any = cfg.servo  # the model is assembled from the registries at import time
    c = servo.convergence
    return metrics.Tolerance(float(c.translation_tol_m), float(c.rotation_tol_rad))


def run_options(case: Case, moving_speed: float, log_dir: Path | None) -> RunOptions:
    """The ``RunOptions`` of a case: start offset (m, deg), servo update, feed-forward, target and
    AGV speed (m/s; ignored for a static target), time limit (s); ``log_dir`` None: in memory only."""
    from servo_app.loop.session import RunOptions

    law = LAWS[case.law]
    moving = case.target == "moving"
    return RunOptions(
        servo_update=law.servo_update,
        servo_every=law.servo_every,
        feed_forward=law.feed_forward,
        offset=case.offset,
        target=case.target,
        target_speed=moving_speed,
        target_start_s=MOVING_START_S if moving else 0.0,
        max_time_s=case.max_time_s,
        log_dir=log_dir,
        write_log=log_dir is not None,
        plots=False,
        name=case.name,
    )


def record(
    case: Case,
    summary: Mapping[str, Any],
    rows: Sequence[Mapping[str, Any]],
    events: Sequence[Mapping[str, Any]],
    *,
    tol: metrics.Tolerance,
    frame_rate: float,
    time_optimal_s: float | None,
    cpu_ms: Mapping[int, float],
    wall_s: float,
    cpu_s: float,
    s: metrics.Series | None = None,
) -> dict[str, Any]:
    """The JSON record of one run (see the module docstring); everything but ``timing`` is a
    deterministic function of the run.

    Args:
        case: the case.
        summary: the run's summary (``ServoSession.finish``).
        rows, events: the run log's rows and events.
        tol: the convergence tolerance (m, rad).
        frame_rate: the camera's frame rate (Hz), to express the time-optimal bound in iterations.
        time_optimal_s: the time-optimal bound of a static run (s), None otherwise.
        cpu_ms: CPU ms per frame index of the estimator (:class:`CpuTimedEstimator`).
        wall_s, cpu_s: the run's wall and CPU time (s).
        s: the run's series (for the peak end-effector speed), if computed.
    """
    conv = metrics.convergence(summary)
    final_true = summary.get("final_true_error")
    loss = summary.get("target_loss") or {}
    out: dict[str, Any] = {
        **case_fields(case),
        "convergence": conv,
        "converged": conv["converged"],
        "iterations": len(rows),
        "sim_time_s": metrics.r4(summary.get("time_s")),
        "end_reason": str(summary.get("end_reason")),
        "lost_fraction": loss.get("lost_fraction"),
        "final_true_error": None
        if not final_true
        else {"t_mm": metrics.r4(final_true["t_mm"]), "r_deg": metrics.r4(final_true["r_deg"])},
        "limit_violations": (summary.get("stream") or {}).get("limit_violations"),
        "error": None,
    }
    if s is not None:
        out["peak_ee_speed"] = metrics.peak_ee_speed(s)
    if case.target == "static":
        t_conv = conv["time_s"]
        out["time_optimal"] = {
            "bound_s": metrics.r4(time_optimal_s),
            "bound_iterations": None
            if time_optimal_s is None
            else math.ceil(time_optimal_s * frame_rate - 1e-9),
            "ratio": None
            if t_conv is None or not time_optimal_s
            else metrics.r4(float(t_conv) / time_optimal_s, 3),
        }
    else:
        out["tracking"] = metrics.tracking(rows, events, conv["time_s"], tol)
    out["timing"] = metrics.timing(rows, cpu_ms, wall_s, cpu_s)
    return out


def case_fields(case: Case) -> dict[str, Any]:
    """What a record says of its case: name, pipeline, law, target, start (index and offset: m,
    deg), figures, time limit (s) and the expectation."""
    return {
        "case": case.name,
        "pipeline": case.pipeline,
        "law": case.law,
        "target": case.target,
        "start": case.start,
        "offset": list(case.offset),
        "figures": list(case.figures),
        "max_time_s": case.max_time_s,
        "expect_converged": case.expect_converged,
        "expectation": case.expectation,
    }


def failed_record(case: Case, error: str) -> dict[str, Any]:
    """The record of a case whose run raised (``error``: one line)."""
    conv = metrics.convergence({})
    return {
        **case_fields(case),
        "convergence": conv,
        "converged": False,
        "iterations": 0,
        "error": error,
        "timing": metrics.timing([], {}, 0.0, 0.0),
    }


def run_case(
    base: AppConfig,
    case: Case,
    plan: Plan,
    out_dir: Path | None,
    kin: metrics.Jacobian | None = None,
    warn: Say = say_stderr,
    stop_flag: Any = None,
) -> RunResult:
    """Run one case (see the module docstring); ``out_dir`` None keeps the run log in memory;
    ``stop_flag`` (a ``servo_app.loop.signals.StopFlag``) ends the run with a jerk-limited stop.

    A run that raises (a device error, an impossible set-up) gives a record with ``error`` set
    and ``converged`` false; the experiment goes on. An interrupted run (Ctrl-C, SIGTERM: the
    lockstep driver first brings the arm to rest) raises ``KeyboardInterrupt``.
    """
    from servo_app.control.time_optimal import time_optimal
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.session import ServoSession
    from servo_app.loop.wiring import build_estimator

    w0, c0 = time.perf_counter(), time.process_time()
    try:
        cfg = case_config(base, case, plan.seed, plan.moving_speed)
        log_dir = None if out_dir is None else out_dir / "runs" / case.name
        options = run_options(case, plan.moving_speed, log_dir)
        with open_devices(cfg) as devices:
            est = CpuTimedEstimator(build_estimator(cfg))
            session = ServoSession(
                cfg, devices, options, estimator=est, warn=lambda m: warn(f"{case.name}: warning: {m}")
            )
            summary = run_lockstep(session, stop_flag=stop_flag)
            rows, events = list(session.log.rows), list(session.log.events)
            limits = session.smoother.limits
        if str(summary.get("end_reason")) == "signal":  # Ctrl-C / SIGTERM: the arm is at rest; stop here
            raise KeyboardInterrupt
        bound = None
        if case.target == "static":
            bound = time_optimal(
                np.asarray(summary["q_start"]), np.asarray(summary["q_final"]), limits
            ).duration
        s = metrics.series(rows, kin)
        rec = record(
            case,
            summary,
            rows,
            events,
            tol=tolerance(cfg),
            frame_rate=frame_rate_hz(cfg, case.pipeline),
            time_optimal_s=bound,
            cpu_ms=est.cpu_ms,
            wall_s=time.perf_counter() - w0,
            cpu_s=time.process_time() - c0,
            s=s,
        )
        return RunResult(case, rec, s)
    except Exception as exc:  # one case failing must not lose the others
        warn(f"{case.name}: failed: {type(exc).__name__}: {exc}")
        return RunResult(case, failed_record(case, f"{type(exc).__name__}: {exc}"), None)


#: Sim time of a start's acceptance run (s): the first frames from the start, the arm held.
SEE_TIME_S = 0.1


def start_check(base: AppConfig, seed: int) -> Callable[[Offset6, int], str | None]:
    """A start's acceptance test for :func:`~servo_app.experiments.cases.draw_starts`.

    ``check(offset, index)`` is None when the arm can be set up at ``offset`` and each pipeline
    that will run from it -- RGB-D and planar, and for start 0 also the traditional one -- fuses
    a pose of the block in its first frames there (a :data:`SEE_TIME_S` run with the classic law,
    which has no image-based acquisition to move the camera first); else the reason. The paper's
    runs start "after effectively identifying the target object"; a start some pipeline cannot
    see the block from would measure the pipeline's cold start, not the servo.
    """
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.scene import SceneError
    from servo_app.loop.session import ServoSession
    from servo_app.loop.status import VisionStatus

    def check(offset: Offset6, index: int) -> str | None:
        names = ["rgbd", "planar"] + (["traditional"] if index == 0 else [])
        for name in names:
            case = Case(name, "classic", "static", index, offset, SEE_TIME_S, ())
            cfg = case_config(base, case, seed, 0.05)
            with open_devices(cfg) as devices:
                try:
                    session = ServoSession(cfg, devices, run_options(case, 0.05, None), warn=lambda _m: None)
                except SceneError as exc:
                    return f"unreachable: {exc}"
                run_lockstep(session)
                rows = list(session.log.rows)
            if not any(VisionStatus(r["status"]).fused for r in rows):
                why = next((r["reason"] for r in rows if r.get("reason")), "no frame")
                return f"{name}: no pose in the first {len(rows)} frames ({why})"
        return None

    return check


def make_plan(
    base: AppConfig, *, seed: int, quick: bool, budget: Budget | None = None, check_starts: bool = True
) -> Plan:
    """Draw the starts (in view of both cameras, accepted by :func:`start_check`) and build the plan
    (``budget``: override the full / quick budget); the rejected draws are in ``Plan.rejected``."""
    from drivers.mujoco.scene import camera_intrinsics

    p = base.sim_params
    if p is None:
        raise ValueError(
            f"experiment paper needs a MuJoCo sim config (a sim: section); {base.source} has none"
        )
    b = budget or (QUICK if quick else FULL)
    cams = [camera_intrinsics(p, "sr300"), camera_intrinsics(p, "basler")]  # type: ignore[arg-type]
    accept = start_check(base, seed) if check_starts else None
    servo: Any = base.servo
    rejected: list[tuple[Offset6, str]] = []
    starts = draw_starts(b.starts, seed, cams, servo.T_cdes_object, base.target.size_m, accept, rejected)
    speed = float(p.agv.path.speed)  # type: ignore[attr-defined]
    plan = build_plan(starts, seed=seed, quick=quick, moving_speed=speed, budget=b)
    plan.rejected.extend(rejected)
    return plan


def vision_latency_s() -> float:
    """The lockstep clock's vision latency of every run (``RunOptions.vision_latency_s``'s default, s)."""
    from servo_app.loop.session import RunOptions

    return float(RunOptions.model_fields["vision_latency_s"].default)


def describe(rec: Mapping[str, Any]) -> str:
    """One progress line for a finished run."""
    if rec.get("error"):
        return f"{rec['case']}: ERROR {rec['error']}"
    c = rec["convergence"]
    te = c["true_error_at_convergence"]
    true = "" if not te else f"; true error {te['t_mm']:.3f} mm / {te['r_deg']:.3f} deg"
    when = f" at iteration {c['iterations']} ({c['time_s']:.2f} s)" if c["declared"] else ""
    cost = rec["timing"]
    return (
        f"{rec['case']}: {c['outcome']}{when}{true}; {rec['iterations']} iterations; "
        f"perception {cost['perception_cpu_ms']['median']} ms CPU; wall {cost['wall_s']:.0f} s"
    )


def run_plan(
    base: AppConfig,
    plan: Plan,
    out_dir: Path | None,
    say: Say = say_stderr,
    kin: metrics.Jacobian | None = None,
    stop_flag: Any = None,
) -> list[RunResult]:
    """Every case of ``plan`` in order, one progress line each.

    Raises:
        KeyboardInterrupt: ``stop_flag`` was set (Ctrl-C, SIGTERM), after the current run
            stopped with a jerk-limited stop.
    """
    if kin is None:
        from servo_app.control import PandaKinematics

        kin = PandaKinematics()
    results: list[RunResult] = []
    n = len(plan.cases)
    for i, case in enumerate(plan.cases, 1):
        say(f"[{i}/{n}] {case.name} ...")
        r = run_case(base, case, plan, out_dir, kin, warn=say, stop_flag=stop_flag)
        results.append(r)
        say(f"[{i}/{n}] {describe(r.record)}")
        if stop_flag is not None and stop_flag.requested:
            raise KeyboardInterrupt(f"interrupted after {i} of {n} runs")
    return results


def machine() -> dict[str, Any]:
    """CPU model, cores (online, and usable by this process), python and platform, load average."""
    import platform

    from servo_app.bench.machine import cpu_model, load_average, usable_cores

    model = cpu_model() or platform.processor() or platform.machine()
    usable = usable_cores()
    return {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average": load_average(),
    }
