"""Synthetic run logs for the experiment's report tests: rows, summaries and events as a run writes them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from servo_app.experiments import metrics
from servo_app.experiments.cases import Case
from servo_app.experiments.run import record

TOL = metrics.Tolerance(0.0005, math.radians(0.5))


def rows(n: int, *, e0: float = 0.12, r0: float = 0.4, rate: float = 0.03, dt: float = 1 / 30) -> list[dict]:
    """``n`` rows of an exponentially converging run (m, rad), true error 5 % below the estimate."""
    out = []
    for i in range(n):
        k = math.exp(-rate * i)
        e = np.array([0.6, -0.5, 0.62]) * e0 * k / math.sqrt(0.6**2 + 0.5**2 + 0.62**2)
        r = np.array([0.0, 0.0, r0 * k])
        row: dict[str, Any] = {
            "iteration": i,
            "t": round(dt * (i + 1), 6),
            "frame": i,
            "status": "ok",
            "state": "tracking",
            "processing": 0.03,
            "e_t": float(np.linalg.norm(e)),
            "e_r": float(np.linalg.norm(r)),
            "true_e_t": 0.95 * float(np.linalg.norm(e)),
            "true_e_r": 0.95 * float(np.linalg.norm(r)),
        }
        row.update(zip(metrics.ERR_KEYS, [*e.tolist(), *r.tolist()], strict=True))
        row.update({f"q{j}": 0.1 * j for j in range(1, 8)})
        row.update({f"dq{j}": -0.01 * k for j in range(1, 8)})
        out.append(row)
    return out


def summary(run_rows: list[dict], *, converged_at: int | None) -> dict:
    """The summary fields the experiment reads; convergence declared at row ``converged_at``."""
    conv = None
    if converged_at is not None:
        r = run_rows[converged_at]
        conv = {
            "frame": r["frame"],
            "t_mm": round(1e3 * r["true_e_t"], 4),
            "r_deg": round(math.degrees(r["true_e_r"]), 4),
            "within_tolerance": TOL.met(r["true_e_t"], r["true_e_r"]),
        }
    last = run_rows[-1]
    return {
        "converged": converged_at is not None,
        "iterations_to_converge": converged_at,
        "time_to_converge_s": None if converged_at is None else run_rows[converged_at]["t"],
        "true_error_at_convergence": conv,
        "final_true_error": {"t_mm": 1e3 * last["true_e_t"], "r_deg": math.degrees(last["true_e_r"])},
        "time_s": last["t"],
        "end_reason": "converged" if converged_at is not None else "max_time",
        "target_loss": {"lost_fraction": 0.0},
        "stream": {"limit_violations": 0},
    }


def first_within(run_rows: list[dict]) -> int | None:
    """The first row whose estimate is within the tolerance."""
    return next((r["iteration"] for r in run_rows if TOL.met(r["e_t"], r["e_r"])), None)


def make_record(
    case: Case, n: int = 400, rate: float = 0.03, converge: bool = True, cpu: float = 30.0
) -> dict:
    """The experiment's record of a synthetic run of ``case``."""
    rs = rows(n, rate=rate)
    at = first_within(rs) if converge else None
    s = summary(rs, converged_at=at)
    events = [] if at is None else [{"t": rs[at]["t"], "kind": "converged", "detail": ""}]
    return record(
        case,
        s,
        rs,
        events,
        tol=TOL,
        frame_rate=30.0,
        time_optimal_s=1.5 if case.target == "static" else None,
        cpu_ms={r["frame"]: cpu + 0.01 * r["frame"] for r in rs},
        wall_s=12.0,
        cpu_s=10.0,
    )
