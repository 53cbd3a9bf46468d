"""The whole experiment: plan, run every case, draw the figures, write ``results.json`` and ``report.md``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from servo_app.config import AppConfig
from servo_app.experiments import plots, report
from servo_app.experiments.cases import Budget
from servo_app.experiments.run import (
    Say,
    frame_rate_hz,
    machine,
    make_plan,
    run_plan,
    say_stderr,
    tolerance,
    vision_latency_s,
)


def run_experiment(
    base: AppConfig,
    out_dir: Path,
    *,
    seed: int = 0,
    quick: bool = False,
    say: Say = say_stderr,
    budget: Budget | None = None,
    figures: bool = True,
    stop_flag: Any = None,
) -> dict[str, Any]:
    """Run the experiment into ``out_dir``; returns the results document (also written there).

    Args:
        base: the sim config (``config/sim.yaml``).
        out_dir: output directory (figures, ``results.json``, ``report.md``, ``runs/<case>/``).
        seed: seed of the starts, ``run.seed`` and ``sim.seed``.
        quick: the ``--quick`` plan.
        say: progress line sink.
        budget: override the full / quick budget (tests).
        figures: draw the PNG figures.
        stop_flag: a ``servo_app.loop.signals.StopFlag``: when set, the current run stops
            (jerk-limited) and ``KeyboardInterrupt`` is raised; no report is written.
    """
    w0, c0 = time.perf_counter(), time.process_time()
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = make_plan(base, seed=seed, quick=quick, budget=budget)
    say(f"{len(plan.cases)} runs from {len(plan.starts)} starts, seed {seed}, into {out_dir}")
    results = run_plan(base, plan, out_dir, say, stop_flag=stop_flag)
    tol = tolerance(base)
    paths = plots.draw_all(results, out_dir, tol) if figures else []
    doc = report.build_results(
        plan,
        [r.record for r in results],
        config=str(base.source),
        tol=tol,
        frame_rate_hz=frame_rate_hz(base, "rgbd"),
        vision_latency_s=vision_latency_s(),
        machine=machine(),
        wall_s=time.perf_counter() - w0,
        cpu_s=time.process_time() - c0,
        plots=[str(p) for p in paths],
    )
    report.write(doc, out_dir)
    return doc
