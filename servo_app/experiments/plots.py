"""The paper's figures from the experiment's runs (matplotlib, Agg backend, PNG).

One file per paper figure, the law variants as rows of panels:

* ``fig10_translation_error.png`` -- ‖Δt‖ of the estimate's PBVS error (mm, log scale) against the
  vision iteration, one curve per start, planar and RGB-D side by side (paper Fig. 10);
* ``fig11_rotation_error.png`` -- the same for the rotation angle θ of θu (deg) (Fig. 11);
* ``fig12_speed_traditional.png`` / ``fig13_speed_proposed.png`` -- end-effector linear (m/s) and
  angular (rad/s) velocity against the iteration, base-frame axes, the traditional and the
  paper's RGB-D pipeline from start 0 (Figs. 12, 13);
* ``fig14_error_components.png`` -- Δx, Δy, Δz (mm, c*t_c) and the paper's Euler angles θx, θy,
  θz (deg) of the estimate's error against time (s), side by side: (a) planar static,
  (b) planar moving, (c) RGB-D static, (d) RGB-D moving (Fig. 14);
* ``beyond_laws.png`` -- per start, the time to converge of each law and the time-optimal
  bound (s), planar and RGB-D (not in the paper).

Dashed lines mark the convergence tolerance; a dotted vertical line the declared convergence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_app.experiments.cases import LAWS
from servo_app.experiments.metrics import Series, Tolerance
from servo_app.experiments.run import RunResult

#: Curve colours of the starts (the paper's eight positions).
COLOURS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")
AXES = ("x", "y", "z")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _laws(results: Sequence[RunResult]) -> list[str]:
    present = {r.case.law for r in results}
    return [name for name in LAWS if name in present]


def _find(
    results: Sequence[RunResult], pipeline: str, law: str, target: str, start: int | None = None
) -> list[RunResult]:
    return [
        r
        for r in results
        if r.series is not None
        and r.case.pipeline == pipeline
        and r.case.law == law
        and r.case.target == target
        and (start is None or r.case.start == start)
    ]


def _conv_iteration(r: RunResult) -> float | None:
    c = r.record.get("convergence") or {}
    it = c.get("iterations")
    return None if it is None else float(it)


def _conv_time(r: RunResult) -> float | None:
    c = r.record.get("convergence") or {}
    t = c.get("time_s")
    return None if t is None else float(t)


def _positive(v: np.ndarray) -> np.ndarray:
    """Values for a log axis: non-positive -> NaN."""
    out = np.asarray(v, dtype=np.float64).copy()
    out[~(out > 0)] = np.nan
    return out


def fig_errors(
    results: Sequence[RunResult], out_dir: Path, tol: Tolerance, which: str, number: str
) -> Path | None:
    """Fig. 10 (``which`` = ``translation``) or Fig. 11 (``rotation``): error norm vs iteration."""
    laws = [law for law in _laws(results) if _find(results, "rgbd", law, "static")]
    if not laws:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(laws), 2, figsize=(11, 3.6 * len(laws)), sharey=True, squeeze=False)
    for i, law in enumerate(laws):
        for j, pipeline in enumerate(("planar", "rgbd")):
            ax = axes[i][j]
            runs = sorted(_find(results, pipeline, law, "static"), key=lambda r: r.case.start)
            if not runs:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            for r in runs:
                s = r.series
                assert s is not None
                y = 1e3 * s.e_t if which == "translation" else np.degrees(s.e_r)
                colour = COLOURS[r.case.start % len(COLOURS)]
                ax.semilogy(
                    s.iteration, _positive(y), color=colour, lw=1.0, label=f"position {r.case.start + 1}"
                )
                it = _conv_iteration(r)
                if it is not None:
                    ax.axvline(it, color=colour, lw=0.6, ls=":")
            limit = 1e3 * tol.translation_m if which == "translation" else math.degrees(tol.rotation_rad)
            ax.axhline(limit, color="k", lw=0.8, ls="--")
            ax.grid(True, which="both", alpha=0.3)
            camera = "planar camera (planar pipeline)" if pipeline == "planar" else "RGB-D camera (rgbd)"
            ax.set_title(f"{camera}, {law} law", fontsize=10)
            ax.set_xlabel("iteration")
            if j == 0:
                ax.set_ylabel(
                    "‖translation error‖ (mm)" if which == "translation" else "rotation error θ (deg)"
                )
            if runs and i == 0 and j == 1:
                ax.legend(fontsize=7, ncol=2, loc="upper right")
    what = "translation" if which == "translation" else "rotation"
    fig.suptitle(f"Fig. {number} (sim): change of manipulator {what} error in different positions")
    fig.tight_layout()
    name = "fig10_translation_error.png" if which == "translation" else "fig11_rotation_error.png"
    return _save(plt, fig, out_dir / name)


def fig_speed(results: Sequence[RunResult], out_dir: Path, pipeline: str) -> Path | None:
    """Fig. 12 (``traditional``) or Fig. 13 (``rgbd``): end-effector speed vs iteration, start 0."""
    rows = [(law, _find(results, pipeline, law, "static", 0)) for law in _laws(results)]
    rows = [(law, runs) for law, runs in rows if runs]
    if not rows:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 3.4 * len(rows)), squeeze=False)
    for i, (law, runs) in enumerate(rows):
        r = runs[0]
        s = r.series
        assert s is not None
        for j, (sl, unit, sym) in enumerate(((slice(0, 3), "m/s", "v"), (slice(3, 6), "rad/s", "ω"))):
            ax = axes[i][j]
            for k, axis in enumerate(AXES):
                ax.plot(s.iteration, s.ee[:, sl][:, k], lw=1.0, label=f"{sym}{axis}")
            it = _conv_iteration(r)
            if it is not None:
                ax.axvline(it, color="k", lw=0.6, ls=":")
            ax.grid(True, alpha=0.3)
            ax.set_xlabel("iteration")
            ax.set_ylabel(f"end-effector {'linear' if j == 0 else 'angular'} velocity ({unit})")
            ax.set_title(f"{law} law", fontsize=10)
            ax.legend(fontsize=7, loc="upper right")
    if pipeline == "traditional":
        title, name = (
            "Fig. 12 (sim): manipulator speed, traditional RGB-D pipeline",
            "fig12_speed_traditional.png",
        )
    else:
        title, name = "Fig. 13 (sim): manipulator speed, proposed RGB-D pipeline", "fig13_speed_proposed.png"
    fig.suptitle(title)
    fig.tight_layout()
    return _save(plt, fig, out_dir / name)


#: Fig. 14's panels: letter, pipeline, target, caption.
FIG14 = (
    ("a", "planar", "static", "planar camera, static target"),
    ("b", "planar", "moving", "planar camera, moving target"),
    ("c", "rgbd", "static", "RGB-D camera, static target"),
    ("d", "rgbd", "moving", "RGB-D camera, moving target"),
)


def _components(ax_t: Any, ax_r: Any, s: Series, t_conv: float | None) -> None:
    """Δx, Δy, Δz (mm) on ``ax_t`` and θx, θy, θz (deg) on ``ax_r`` against time (s)."""
    for k, axis in enumerate(AXES):
        ax_t.plot(s.t, 1e3 * s.delta[:, k], lw=1.0, color=f"C{k}", label=f"Δ{axis}")
        ax_r.plot(s.t, np.degrees(s.theta[:, k]), lw=1.0, color=f"C{k}", label=f"θ{axis}")
    ax_t.set_ylabel("translation error (mm)")
    ax_r.set_ylabel("rotation error (deg)")
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("time (s)")
        ax.axhline(0.0, color="k", lw=0.5)
        if t_conv is not None:
            ax.axvline(t_conv, color="k", lw=0.8, ls=":")
        ax.legend(fontsize=7, loc="lower right")


def fig_components(results: Sequence[RunResult], out_dir: Path) -> Path | None:
    """Fig. 14 (a)-(d): error components vs time; per law a translation and a rotation column."""
    laws = [law for law in _laws(results) if any(_find(results, p, law, t, 0) for _, p, t, _ in FIG14)]
    if not laws:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(FIG14), 2 * len(laws), figsize=(8.5 * len(laws), 13), squeeze=False)
    for j, law in enumerate(laws):
        for i, (letter, pipeline, target, caption) in enumerate(FIG14):
            ax_t, ax_r = axes[i][2 * j], axes[i][2 * j + 1]
            runs = _find(results, pipeline, law, target, 0)
            ax_t.set_title(f"({letter}) {caption}, {law} law: Δ", fontsize=9)
            ax_r.set_title(f"({letter}) {caption}, {law} law: θ", fontsize=9)
            if not runs:
                for ax in (ax_t, ax_r):
                    ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
                    ax.set_xticks([])
                    ax.set_yticks([])
                continue
            s = runs[0].series
            assert s is not None
            _components(ax_t, ax_r, s, _conv_time(runs[0]))
    fig.suptitle(
        "Fig. 14 (sim): error of the arm, planar and RGB-D cameras, static and moving target "
        "(dotted: declared convergence)"
    )
    fig.tight_layout()
    return _save(plt, fig, out_dir / "fig14_error_components.png")


def fig_beyond(results: Sequence[RunResult], out_dir: Path) -> Path | None:
    """Per start: time to converge of each law and the time-optimal bound (s), planar and RGB-D."""
    laws = _laws(results)
    pipelines = [p for p in ("planar", "rgbd") if any(r.case.pipeline == p for r in results)]
    if not pipelines:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(pipelines), figsize=(6 * len(pipelines), 4), squeeze=False, sharey=True)
    width = 0.8 / (len(laws) + 1)
    for j, pipeline in enumerate(pipelines):
        ax = axes[0][j]
        starts = sorted(
            {r.case.start for r in results if r.case.pipeline == pipeline and r.case.target == "static"}
        )
        x = np.arange(len(starts))
        bound = np.full(len(starts), np.nan)
        for k, law in enumerate(laws):
            y = np.full(len(starts), np.nan)
            for r in _find(results, pipeline, law, "static"):
                i = starts.index(r.case.start)
                t = _conv_time(r)
                y[i] = np.nan if t is None else t
                b = (r.record.get("time_optimal") or {}).get("bound_s")
                if b is not None:
                    bound[i] = b
            ax.bar(x + k * width, y, width, label=f"{law} law")
        ax.bar(x + len(laws) * width, bound, width, color="k", alpha=0.6, label="time-optimal bound")
        ax.set_xticks(x + len(laws) * width / 2, [str(s + 1) for s in starts])
        ax.set_xlabel("position")
        ax.set_title("planar camera" if pipeline == "planar" else "RGB-D camera", fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        if j == 0:
            ax.set_ylabel("time to converge (s)")
        ax.legend(fontsize=7)
    fig.suptitle("Beyond the paper: classic vs default law vs the time-optimal bound")
    fig.tight_layout()
    return _save(plt, fig, out_dir / "beyond_laws.png")


def _save(plt: Any, fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def draw_all(results: Sequence[RunResult], out_dir: Path, tol: Tolerance) -> list[Path]:
    """Every figure the results allow (a figure without runs is left out); returns the files."""
    paths = [
        fig_errors(results, out_dir, tol, "translation", "10"),
        fig_errors(results, out_dir, tol, "rotation", "11"),
        fig_speed(results, out_dir, "traditional"),
        fig_speed(results, out_dir, "rgbd"),
        fig_components(results, out_dir),
        fig_beyond(results, out_dir),
    ]
    return [p for p in paths if p is not None]
