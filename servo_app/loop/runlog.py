"""Run records: one CSV row per vision iteration, a summary JSON, events, and plots.

Layout of a run directory (``run.log_dir/<timestamp>-<name>/``)::

    iterations.csv   one row per vision iteration (each row one unbuffered write)
    events.jsonl     stops, resumes, symmetry choices, convergence (one JSON per line, same)
    summary.json     iterations, time, final error, converged, stops and why, settings
    error.png        translation / rotation error components vs iteration (paper Figs. 10, 11, 14)
    velocity.png     camera linear / angular velocity vs iteration (paper Figs. 12, 13)

Columns of ``iterations.csv`` (SI units: m, rad, s, m/s, rad/s):
``iteration, t, frame, status, state, phase`` (the acquisition phase: ``waiting``,
``image`` -- the colour blob drives the camera --, ``handover``, ``law``; empty
without an acquisition stage), ``e_tx, e_ty, e_tz, e_rx, e_ry, e_rz`` (PBVS
error -- translation and θu -- of the target estimate at the frame time, which the
servo drives to zero), ``e_t, e_r`` (their norms), ``raw_e_t, raw_e_r`` (the norms
for the frame's raw measurement), ``true_e_t, true_e_r``
(simulation only: error of the true camera pose, else empty),
``v_x, v_y, v_z, w_x, w_y, w_z`` (the law's camera twist command, camera frame, before
the caps), ``v_cap_x, v_cap_y, v_cap_z, w_cap_x, w_cap_y, w_cap_z`` (the same twist
after ``servo.mapping.v_max`` / ``omega_max``: what the joint mapping was asked for),
``q1..q7``, ``dq1..dq7`` (the command sample at that time), ``latency`` (result
time - frame time), ``processing`` (wall time of the vision step), ``reason``.

Writing is best-effort and never loses what is already on disk:

* every CSV row and event line reaches the OS in one unbuffered write, so an
  interrupted run (Ctrl-C, a crash) keeps every line recorded so far;
* when a write fails (disk full, read-only file system, I/O error) the file is
  cut back to its last complete line -- a reader only ever sees whole rows --,
  closed, and the error is kept in :attr:`RunLog.write_errors` (the session
  turns it into an event, a warning and a jerk-limited stop); rows stay in
  memory (:attr:`RunLog.rows`) for the summary;
* ``summary.json`` and the plots are written to a temporary file that is
  renamed into place, so each is either complete or absent, and a failed write
  removes its temporary file.

:meth:`RunLog.close` is idempotent.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

#: A vector argument: a sequence of floats or a 1-D array.
Vector = Sequence[float] | np.ndarray

ERR = ("e_tx", "e_ty", "e_tz", "e_rx", "e_ry", "e_rz")
VEL = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
VEL_CAPPED = ("v_cap_x", "v_cap_y", "v_cap_z", "w_cap_x", "w_cap_y", "w_cap_z")
COLUMNS: tuple[str, ...] = (
    "iteration",
    "t",
    "frame",
    "status",
    "state",
    "phase",
    *ERR,
    "e_t",
    "e_r",
    "raw_e_t",
    "raw_e_r",
    "true_e_t",
    "true_e_r",
    *VEL,
    *VEL_CAPPED,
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


def csv_line(values: Sequence[Any]) -> str:
    """One CSV record (``\r\n``-terminated, as the csv module writes it)."""
    buf = io.StringIO()
    csv.writer(buf).writerow(values)
    return buf.getvalue()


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


class LineFile:
    """An append-only file of whole lines (see the module docstring).

    Attributes:
        path: the file.
        fh: the open unbuffered binary file, or None once closed or failed.
        size: bytes on disk up to the end of the last complete line.
        lines: complete lines written.
        error: what went wrong (file name and the OS error), or None.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fh: BinaryIO | None = open(path, "wb", buffering=0)  # noqa: SIM115 - kept open for the run
        self.size = 0
        self.lines = 0
        self.error: str | None = None

    def write(self, line: str) -> bool:
        """Append one line (with its terminator) in full, or fail without leaving part of it."""
        if self.fh is None:
            return False
        data = memoryview(line.encode())
        try:
            while data:
                n = self.fh.write(data)
                if not n:
                    raise OSError(errno.EIO, "short write")
                data = data[n:]
        except OSError as exc:
            self._fail(exc)
            return False
        self.size += len(line.encode())
        self.lines += 1
        return True

    def _fail(self, exc: OSError) -> None:
        """Cut the file back to its last complete line and close it."""
        self.error = f"{self.path.name}: {exc}"
        fh, self.fh = self.fh, None
        if fh is None:
            return
        with contextlib.suppress(OSError):
            fh.truncate(self.size)
        with contextlib.suppress(OSError):
            fh.close()

    def close(self) -> None:
        """Sync to disk and close (a failure is recorded in :attr:`error`); idempotent."""
        fh, self.fh = self.fh, None
        if fh is None:
            return
        try:
            os.fsync(fh.fileno())
        except OSError as exc:
            self.error = self.error or f"{self.path.name}: {exc}"
        except (AttributeError, io.UnsupportedOperation, ValueError):
            pass  # not a real file (a test double): nothing to sync
        with contextlib.suppress(OSError):
            fh.close()


def write_atomic(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write ``path`` through ``write(file)`` into ``<path>.tmp``, synced, then renamed into place.

    Either the complete new file is at ``path`` or nothing changed there: on any failure
    (also an interrupt) the temporary file is removed and the exception propagates.
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


class RunLog:
    """Writer of one run's records (see module docstring). ``directory=None`` keeps rows in memory only.

    Raises:
        OSError: the directory or its files cannot be created (nothing is left behind).
    """

    def __init__(self, directory: str | Path | None) -> None:
        self.dir = None if directory is None else Path(directory)
        self.rows: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.write_errors: list[str] = []
        self._reported = 0
        self._csv: LineFile | None = None
        self._events: LineFile | None = None
        if self.dir is not None:
            self._open_files(self.dir)
        self.closed = False

    def _open_files(self, d: Path) -> None:
        d.mkdir(parents=True, exist_ok=True)
        try:
            self._csv = LineFile(d / "iterations.csv")
            if not self._csv.write(csv_line(COLUMNS)):
                raise OSError(errno.EIO, f"cannot write the CSV header: {self._csv.error}")
            self._events = LineFile(d / "events.jsonl")
        except OSError:
            for f in (self._csv, self._events):
                if f is not None:
                    f.close()
                    with contextlib.suppress(OSError):
                        f.path.unlink()
            raise

    # -- state ----------------------------------------------------------------------------
    @property
    def csv_file(self) -> LineFile | None:
        """The open ``iterations.csv`` (None in memory-only mode)."""
        return self._csv

    @property
    def events_file(self) -> LineFile | None:
        """The open ``events.jsonl`` (None in memory-only mode)."""
        return self._events

    @property
    def csv_rows(self) -> int:
        """Rows of ``iterations.csv`` on disk (whole rows; the header not counted)."""
        return 0 if self._csv is None else max(0, self._csv.lines - 1)

    def new_errors(self) -> list[str]:
        """Write errors not returned by an earlier call (each is reported once)."""
        self._collect_errors()
        out = self.write_errors[self._reported :]
        self._reported = len(self.write_errors)
        return out

    def _collect_errors(self) -> None:
        for f in (self._csv, self._events):
            if f is not None and f.error is not None and f.error not in self.write_errors:
                self.write_errors.append(f.error)

    # -- rows -------------------------------------------------------------------------------
    def iteration(
        self,
        *,
        t: float,
        frame: int,
        status: str,
        state: str,
        e: Vector | None,
        v_c: Vector,
        q: Vector,
        dq: Vector,
        latency: float,
        processing: float,
        reason: str = "",
        true_error: tuple[float, float] | None = None,
        raw_error: tuple[float, float] | None = None,
        v_c_capped: Vector | None = None,
        phase: str | None = None,
    ) -> dict[str, Any]:
        """Record one vision iteration; returns the row (kept in memory even when the disk fails)."""
        row: dict[str, Any] = {
            "iteration": len(self.rows),
            "t": t,
            "frame": frame,
            "status": status,
            "state": state,
            "phase": phase,
            "latency": latency,
            "processing": processing,
            "reason": reason,
        }
        if e is not None:
            err = np.asarray(e, dtype=float)
            row.update(zip(ERR, err.tolist(), strict=True))
            row["e_t"] = float(np.linalg.norm(err[:3]))
            row["e_r"] = float(np.linalg.norm(err[3:]))
        if raw_error is not None:
            row["raw_e_t"], row["raw_e_r"] = float(raw_error[0]), float(raw_error[1])
        if true_error is not None:
            row["true_e_t"], row["true_e_r"] = float(true_error[0]), float(true_error[1])
        row.update(zip(VEL, np.asarray(v_c, dtype=float).tolist(), strict=True))
        if v_c_capped is not None:
            row.update(zip(VEL_CAPPED, np.asarray(v_c_capped, dtype=float).tolist(), strict=True))
        row.update({f"q{i + 1}": float(v) for i, v in enumerate(q)})
        row.update({f"dq{i + 1}": float(v) for i, v in enumerate(dq)})
        self.rows.append(row)
        if self._csv is not None and not self.closed:
            self._csv.write(csv_line([_fmt(row.get(k)) for k in COLUMNS]))
        return row

    def event(self, t: float, kind: str, detail: str) -> None:
        ev = {"t": round(float(t), 6), "kind": kind, "detail": detail}
        self.events.append(ev)
        if self._events is not None and not self.closed:
            self._events.write(json.dumps(ev) + "\n")

    # -- end of run ----------------------------------------------------------------------
    def write_summary(self, summary: dict[str, Any]) -> Path | None:
        """Write ``summary.json`` atomically; None when there is no directory or the write failed."""
        if self.dir is None:
            return None
        path = self.dir / "summary.json"
        data = (json.dumps(summary, indent=2, default=_json_default) + "\n").encode()
        try:
            write_atomic(path, lambda fh: fh.write(data))
        except OSError as exc:
            self.write_errors.append(f"{path.name}: {exc}")
            return None
        return path

    def plot(self, title: str = "") -> list[Path]:
        """Write ``error.png`` and ``velocity.png`` (matplotlib Agg, each atomically); returns their paths."""
        if self.dir is None or not self.rows:
            return []
        return plot_rows(self.rows, self.dir, title)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for f in (self._csv, self._events):
            if f is not None:
                f.close()
        self._collect_errors()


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
        try:
            write_atomic(path, lambda fh: fig.savefig(fh, dpi=100, format="png"))
        finally:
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
