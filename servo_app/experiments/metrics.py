"""What one run says: convergence, tracking of a moving target, per-iteration series, timing.

Inputs are a run's own record: ``session.log.rows`` (one row per vision iteration, the columns of
:mod:`servo_app.loop.runlog`: ``e_tx .. e_rz`` the PBVS error of the target estimate -- c*t_c in
m, θu in rad, desired camera frame c* --, ``true_e_t`` / ``true_e_r`` the simulator's truth of
the same error's norms, ``q1..q7`` rad, ``dq1..dq7`` rad/s, ``processing`` s) and the summary
of :meth:`~servo_app.loop.session.ServoSession.finish`. Everything here is a pure function of
those (plus measured CPU times, kept apart under ``timing``), so unit tests build synthetic rows.

**Convergence** is reported twice: *declared* -- the run's own convergence monitor on the target
estimate (``servo.convergence``) -- and *true* -- the simulator's error of the frame that declared
it within the same tolerance (``summary.true_error_at_convergence``). A case *converged* when
both hold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

Row = Mapping[str, Any]

ERR_KEYS = ("e_tx", "e_ty", "e_tz", "e_rx", "e_ry", "e_rz")


class Jacobian(Protocol):
    """What :func:`ee_twist` needs of the kinematics: the flange Jacobian (6x7) at q (rad)."""

    def jacobian(self, q: np.ndarray, reference: Any = ...) -> np.ndarray: ...


@dataclass(frozen=True)
class Tolerance:
    """The convergence tolerance (``servo.convergence``): translation (m) and rotation (rad)."""

    translation_m: float
    rotation_rad: float

    def met(self, t_m: float, r_rad: float) -> bool:
        """Both errors within the tolerance."""
        return t_m <= self.translation_m and r_rad <= self.rotation_rad

    def as_dict(self) -> dict[str, float]:
        return {
            "t_mm": round(1e3 * self.translation_m, 4),
            "r_deg": round(math.degrees(self.rotation_rad), 4),
        }


def _num(row: Row, key: str) -> float:
    v = row.get(key)
    return float("nan") if v is None or v == "" else float(v)


def column(rows: Sequence[Row], key: str) -> np.ndarray:
    """``rows[i][key]`` as floats, NaN where missing."""
    return np.array([_num(r, key) for r in rows], dtype=np.float64)


def r4(x: float | None, nd: int = 4) -> float | None:
    """``x`` rounded to ``nd`` decimals (None and non-finite values: None)."""
    if x is None or not math.isfinite(float(x)):
        return None
    return round(float(x), nd)


def stats(values: Sequence[float] | np.ndarray, nd: int = 3) -> dict[str, float | None]:
    """Median, p90, mean, min, max of the finite values (None when there are none)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if not len(a):
        return {"median": None, "p90": None, "mean": None, "min": None, "max": None, "n": 0}
    return {
        "median": r4(float(np.median(a)), nd),
        "p90": r4(float(np.percentile(a, 90)), nd),
        "mean": r4(float(a.mean()), nd),
        "min": r4(float(a.min()), nd),
        "max": r4(float(a.max()), nd),
        "n": len(a),
    }


# -- convergence --------------------------------------------------------------------------------
def convergence(summary: Mapping[str, Any]) -> dict[str, Any]:
    """Declared and true convergence of one run (see the module docstring).

    Returns ``declared`` (bool), ``iterations`` and ``time_s`` of the declared convergence
    (the first iteration / time from which the filtered estimate stayed in the tolerance; None
    when not declared), ``true_error_at_convergence`` (``t_mm``, ``r_deg``, ``within_tolerance``;
    None), ``true_within_tolerance`` and ``converged`` (declared and true), and ``outcome``:
    ``converged``, ``declared, true error beyond the tolerance`` or ``not converged``.
    """
    declared = bool(summary.get("converged"))
    true = summary.get("true_error_at_convergence")
    within = bool(true and true.get("within_tolerance"))
    if declared and within:
        outcome = "converged"
    elif declared:
        outcome = "declared, true error beyond the tolerance"
    else:
        outcome = "not converged"
    return {
        "declared": declared,
        "iterations": summary.get("iterations_to_converge") if declared else None,
        "time_s": summary.get("time_to_converge_s") if declared else None,
        "true_error_at_convergence": None
        if not true
        else {
            "t_mm": r4(true.get("t_mm")),
            "r_deg": r4(true.get("r_deg")),
            "within_tolerance": bool(true.get("within_tolerance")),
        },
        "true_within_tolerance": within,
        "converged": declared and within,
        "outcome": outcome,
    }


def tracking(
    rows: Sequence[Row], events: Sequence[Mapping[str, Any]], t_converged: float | None, tol: Tolerance
) -> dict[str, Any]:
    """A moving target after the first declared convergence at ``t_converged`` (s from the run start):
    the simulator's true error there (mm, deg: mean, max), the share of frames within the
    tolerance, and how often the run declared itself no longer converged (``unconverged`` events)."""
    out: dict[str, Any] = {
        "t_first_converged_s": r4(t_converged),
        "frames_after": 0,
        "true_within_tolerance_fraction": None,
        "true_error_after_mm": stats([]),
        "true_error_after_deg": stats([]),
        "unconverged_events": 0,
        "first_unconverged_s": None,
    }
    if t_converged is None:
        return out
    after = [r for r in rows if float(r["t"]) >= t_converged and r.get("true_e_t") not in (None, "")]
    tt = column(after, "true_e_t")
    tr = column(after, "true_e_r")
    within = [tol.met(a, b) for a, b in zip(tt, tr, strict=True)]
    unconv = [
        float(e["t"]) for e in events if e.get("kind") == "unconverged" and float(e["t"]) >= t_converged
    ]
    out.update(
        frames_after=len(after),
        true_within_tolerance_fraction=None if not within else round(sum(within) / len(within), 4),
        true_error_after_mm=stats(1e3 * tt),
        true_error_after_deg=stats(np.degrees(tr)),
        unconverged_events=len(unconv),
        first_unconverged_s=r4(min(unconv)) if unconv else None,
    )
    return out


# -- series -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Series:
    """Per-iteration data of one run for the figures (NaN where a frame had no estimate).

    Attributes:
        iteration: vision iteration index (the run log's row).
        t: time of the row from the run start (s).
        e_t, e_r: norms of the estimate's PBVS error (m, rad).
        true_e_t, true_e_r: the simulator's truth of the same norms (m, rad).
        delta: Δx, Δy, Δz of the estimate's error c*t_c (m, desired camera frame), n x 3.
        theta: θx, θy, θz of the error rotation, the paper's Euler angles (eq. 17,
            R = Rz(θz) Ry(θy) Rx(θx); rad), n x 3.
        ee: end-effector (flange) twist J(q)·dq: linear (m/s) and angular (rad/s) velocity in the
            robot base frame's axes, n x 6.
    """

    iteration: np.ndarray
    t: np.ndarray
    e_t: np.ndarray
    e_r: np.ndarray
    true_e_t: np.ndarray
    true_e_r: np.ndarray
    delta: np.ndarray
    theta: np.ndarray
    ee: np.ndarray


def paper_angles(thetau: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """θu vectors (n x 3, rad) -> the paper's Euler angles (θx, θy, θz) of the same rotations (rad):
    ``R = Rz(θz) Ry(θy) Rx(θx)`` (eq. 17, as :func:`drivers.transforms.euler_paper_from_R`);
    rows with a NaN stay NaN."""
    import warnings

    from scipy.spatial.transform import Rotation

    tu = np.asarray(thetau, dtype=np.float64).reshape(-1, 3)
    out = np.full((len(tu), 3), np.nan)
    ok = np.all(np.isfinite(tu), axis=1)
    if ok.any():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
            out[ok] = Rotation.from_rotvec(tu[ok]).as_euler("xyz")
    return out


def ee_twist(rows: Sequence[Row], kin: Jacobian) -> np.ndarray:
    """The commanded end-effector twist of each row (n x 6): J(q)·dq at the flange, base-frame axes
    (``local_world_aligned``), m/s and rad/s."""
    out = np.full((len(rows), 6), np.nan)
    for i, r in enumerate(rows):
        q = np.array([_num(r, f"q{j}") for j in range(1, 8)])
        dq = np.array([_num(r, f"dq{j}") for j in range(1, 8)])
        if np.all(np.isfinite(q)) and np.all(np.isfinite(dq)):
            out[i] = kin.jacobian(q, "local_world_aligned") @ dq
    return out


def series(rows: Sequence[Row], kin: Jacobian | None = None) -> Series:
    """The :class:`Series` of a run's rows (``kin`` None: ``ee`` all NaN)."""
    e = np.column_stack([column(rows, k) for k in ERR_KEYS]) if rows else np.zeros((0, 6))
    return Series(
        iteration=column(rows, "iteration"),
        t=column(rows, "t"),
        e_t=column(rows, "e_t"),
        e_r=column(rows, "e_r"),
        true_e_t=column(rows, "true_e_t"),
        true_e_r=column(rows, "true_e_r"),
        delta=e[:, :3],
        theta=paper_angles(e[:, 3:]),
        ee=ee_twist(rows, kin) if kin is not None else np.full((len(rows), 6), np.nan),
    )


def peak_ee_speed(s: Series) -> dict[str, float | None]:
    """Largest end-effector speed of a run: linear (m/s) and angular (rad/s)."""
    lin = np.linalg.norm(s.ee[:, :3], axis=1) if len(s.ee) else np.zeros(0)
    ang = np.linalg.norm(s.ee[:, 3:], axis=1) if len(s.ee) else np.zeros(0)
    return {
        "linear_m_s": r4(float(np.nanmax(lin)) if np.isfinite(lin).any() else None),
        "angular_rad_s": r4(float(np.nanmax(ang)) if np.isfinite(ang).any() else None),
    }


# -- timing -------------------------------------------------------------------------------------
def timing(rows: Sequence[Row], cpu_ms: Mapping[int, float], wall_s: float, cpu_s: float) -> dict[str, Any]:
    """Measured cost of a run (not deterministic; never compared between runs).

    ``perception_cpu_ms``: CPU time of each frame's ``estimate()`` (ms, this process's CPU clock);
    ``processing_wall_ms``: the run log's ``processing`` column (wall time of each vision step, ms);
    ``wall_s`` / ``cpu_s``: the whole run (set-up, physics, rendering, perception, control).
    The first frame (a cold start: the segmentation of the whole image) is left out of both
    per-iteration figures and given separately.
    """
    frames = [int(r["frame"]) for r in rows if int(r.get("frame", -1)) >= 0]
    cpu = [cpu_ms[f] for f in frames if f in cpu_ms]
    wall = [1e3 * _num(r, "processing") for r in rows]
    return {
        "perception_cpu_ms": stats(cpu[1:], 2),
        "perception_cpu_ms_first": r4(cpu[0], 2) if cpu else None,
        "processing_wall_ms": stats(wall[1:], 2),
        "wall_s": round(wall_s, 2),
        "cpu_s": round(cpu_s, 2),
    }
