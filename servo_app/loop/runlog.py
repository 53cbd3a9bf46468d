"""Run records: one CSV row per vision iteration, a summary JSON, events, and plots.

Layout of a run directory (``run.log_dir/<timestamp>-<name>/``)::

    iterations.csv   one row per vision iteration (written and flushed row by row)
    events.jsonl     stops, resumes, symmetry choices, convergence (one JSON per line, flushed)
    summary.json     iterations, time, final error, converged, stops and why, settings
    error.png        translation / rotation error components vs iteration (paper Figs. 10, 11, 14)
    velocity.png     camera linear / angular velocity vs iteration (paper Figs. 12, 13)

Columns of ``iterations.csv`` (SI units: m, rad, s, m/s, rad/s):
``iteration, t, frame, status, state, e_tx, e_ty, e_tz, e_rx, e_ry, e_rz`` (PBVS
error -- translation and θu -- of the target estimate at the frame time, which the
servo drives to zero), ``e_t, e_r`` (their norms), ``raw_e_t, raw_e_r`` (the norms
for the frame's raw measurement), ``true_e_t, true_e_r``
(simulation only: error of the true camera pose, else empty),
``v_x .. w_z`` (camera twist command, camera frame), ``q1..q7``, ``dq1..dq7``
(the command sample at that time), ``latency`` (result time - frame time),
``processing`` (wall time of the vision step), ``reason``.

Rows are flushed as they are written, so an interrupted run (Ctrl-C, a crash)
keeps every iteration recorded so far; :meth:`RunLog.close` is idempotent.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ERR = ("e_tx", "e_ty", "e_tz", "e_rx", "e_ry", "e_rz")
VEL = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
COLUMNS: tuple[str, ...] = (
    "iteration",
    "t",
    "frame",
    "status",
    "state",
    *ERR,
    "e_t",
    "e_r",
    "raw_e_t",
    "raw_e_r",
    "true_e_t",
    "true_e_r",
    *VEL,
    *(f"q{i}" for i in range(1, 8)),
    *(f"dq{i}" for i in range(1, 8)),
    "latency",
    "processing",
    "reason",
)


def _fmt(x: Any) -> Any:
    if x is None:
        return ""
    if isinstance(x, (float, np.floating)):
        return "" if not math.isfinite(float(x)) else f"{float(x):.9g}"
    return x


def make_run_dir(base: str | Path, name: str = "servo") -> Path:
    """A fresh ``base/<YYYYmmdd-HHMMSS>-<name>[-k]`` directory."""
    base = Path(base)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        d = base / (f"{stamp}-{name}" if k == 0 else f"{stamp}-{name}-{k}")
        try:
            d.mkdir(parents=True, exist_ok=False)
            return d
        except FileExistsError:
            continue
    raise RuntimeError(f"could not create a run directory under {base}")


class RunLog:
    """Writer of one run's records (see module docstring). ``directory=None`` keeps rows in memory only."""

    def __init__(self, directory: str | Path | None) -> None:
        self.dir = None if directory is None else Path(directory)
        self.rows: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self._csv = self._events = None
        self._writer: csv.DictWriter | None = None
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(self.dir / "iterations.csv", "w", newline="")  # noqa: SIM115 - kept open
            self._writer = csv.DictWriter(self._csv, fieldnames=COLUMNS, extrasaction="ignore")
            self._writer.writeheader()
            self._csv.flush()
            self._events = open(self.dir / "events.jsonl", "w")  # noqa: SIM115
        self.closed = False

    # -- rows -------------------------------------------------------------------------------
    def iteration(
        self,
        *,
        t: float,
        frame: int,
        status: str,
        state: str,
        e: Sequence[float] | None,
        v_c: Sequence[float],
        q: Sequence[float],
        dq: Sequence[float],
        latency: float,
        processing: float,
        reason: str = "",
        true_error: tuple[float, float] | None = None,
        raw_error: tuple[float, float] | None = None,
    ) -> dict[str, Any]:
        """Record one vision iteration; returns the row."""
        row: dict[str, Any] = {
            "iteration": len(self.rows),
            "t": t,
            "frame": frame,
            "status": status,
            "state": state,
            "latency": latency,
            "processing": processing,
            "reason": reason,
        }
        if e is not None:
            e = np.asarray(e, dtype=float)
            row.update(zip(ERR, e.tolist(), strict=True))
            row["e_t"] = float(np.linalg.norm(e[:3]))
            row["e_r"] = float(np.linalg.norm(e[3:]))
        if raw_error is not None:
            row["raw_e_t"], row["raw_e_r"] = float(raw_error[0]), float(raw_error[1])
        if true_error is not None:
            row["true_e_t"], row["true_e_r"] = float(true_error[0]), float(true_error[1])
        row.update(zip(VEL, np.asarray(v_c, dtype=float).tolist(), strict=True))
        row.update({f"q{i + 1}": float(v) for i, v in enumerate(q)})
        row.update({f"dq{i + 1}": float(v) for i, v in enumerate(dq)})
        self.rows.append(row)
        if self._writer is not None and not self.closed:
            self._writer.writerow({k: _fmt(row.get(k)) for k in COLUMNS})
            self._csv.flush()  # type: ignore[union-attr]
        return row

    def event(self, t: float, kind: str, detail: str) -> None:
        ev = {"t": round(float(t), 6), "kind": kind, "detail": detail}
        self.events.append(ev)
        if self._events is not None and not self.closed:
            self._events.write(json.dumps(ev) + "\n")
            self._events.flush()

    # -- end of run ----------------------------------------------------------------------
    def write_summary(self, summary: dict[str, Any]) -> Path | None:
        if self.dir is None:
            return None
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
        tmp.replace(path)
        return path

    def plot(self, title: str = "") -> list[Path]:
        """Write ``error.png`` and ``velocity.png`` (matplotlib Agg); returns their paths."""
        if self.dir is None or not self.rows:
            return []
        return plot_rows(self.rows, self.dir, title)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for fh in (self._csv, self._events):
            if fh is not None:
                fh.flush()
                fh.close()


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _column(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([float(r[key]) if r.get(key) not in (None, "") else np.nan for r in rows])


def plot_rows(rows: Sequence[dict[str, Any]], out_dir: Path, title: str = "") -> list[Path]:
    """Error and velocity vs iteration, in the style of the paper's figures."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    it = _column(rows, "iteration")

    def two_panels(
        name: str,
        keys: Sequence[str],
        labels: Sequence[str],
        scale: tuple[Any, Any],
        ylabels: tuple[str, str],
        default_title: str,
    ) -> Path:
        fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for panel, sl in enumerate((slice(0, 3), slice(3, 6))):
            for k, lab in zip(keys[sl], labels[sl], strict=True):
                ax[panel].plot(it, scale[panel](_column(rows, k)), label=lab)
            ax[panel].set_ylabel(ylabels[panel])
            ax[panel].grid(True, alpha=0.3)
            ax[panel].legend(loc="upper right", fontsize=8)
        ax[1].set_xlabel("iteration")
        fig.suptitle(title or default_title)
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path

    return [
        two_panels(
            "error.png",
            ERR,
            ("Δx", "Δy", "Δz", "θux", "θuy", "θuz"),
            (lambda v: 1e3 * v, np.degrees),
            ("translation error (mm)", "rotation error θu (deg)"),
            "PBVS error per vision iteration",
        ),
        two_panels(
            "velocity.png",
            VEL,
            VEL,
            (lambda v: v, lambda v: v),
            ("camera linear velocity (m/s)", "camera angular velocity (rad/s)"),
            "camera velocity command per vision iteration",
        ),
    ]


def plot_overlay(runs: Sequence[tuple[str, Sequence[dict[str, Any]]]], out_dir: Path) -> list[Path]:
    """Error norms of several runs vs iteration (the paper's eight-positions figures)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, rows in runs:
        it = _column(rows, "iteration")
        ax[0].semilogy(it, 1e3 * _column(rows, "e_t"), label=name)
        ax[1].semilogy(it, np.degrees(_column(rows, "e_r")), label=name)
    ax[0].set_ylabel("‖translation error‖ (mm)")
    ax[1].set_ylabel("rotation error θ (deg)")
    ax[1].set_xlabel("iteration")
    ax[0].axhline(0.5, color="k", lw=0.8, ls="--")
    ax[1].axhline(0.5, color="k", lw=0.8, ls="--")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(loc="upper right", fontsize=7, ncol=2)
    fig.suptitle("servo convergence from the benchmark's initial offsets")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    p = out_dir / "convergence.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return [p]
