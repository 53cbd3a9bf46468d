"""1 kHz joint-velocity smoother on ruckig's velocity interface.

``JointSmoother`` turns the latest (vision-rate) joint-velocity target into a
command stream whose every sample satisfies, with the *scaled* limits
(``limits.scaled(safety_factor)``) and finite differences over ``dt``::

    |q̇_k| <= q̇max,   |q̇_k - q̇_{k-1}| <= q̈max·dt,   |q̈_k - q̈_{k-1}| <= q⃛max·dt

starting from rest (q̇_{-1} = q̈_{-1} = 0). Use :func:`check_stream` to verify a
recorded stream.

Why these hold by construction:

* Every sample is a point of a ruckig profile computed from the current
  (velocity, acceleration) state, so acceleration is continuous with
  ``|q̈(t)| <= q̈max`` and ``|q⃛(t)| <= q⃛max``. The finite-difference acceleration
  over a sample is the mean of q̈(t) over that interval (<= q̈max), and the
  difference of two consecutive means is the mean of ``q̈(t) - q̈(t-dt)`` (<= q⃛max·dt).
* Ruckig's velocity interface does **not** enforce ``max_velocity``, so
  targets are limited to ``|q̇| <= q̇max`` by scaling the whole target vector
  (which keeps its direction). A target within the limit can still be
  overshot while a large acceleration ramps down (by up to q̈²/(2q⃛)), so the
  invariant ``q̇ + q̈|q̈|/(2q⃛) ∈ [-q̇max, q̇max]`` ("the velocity reached if the
  acceleration were ramped to 0 now") is checked on every candidate sample.
  A time-optimal per-DoF profile (``Synchronization.No``) from a state
  satisfying it toward a target within the limit never leaves it (its
  velocity peaks where q̈ = 0, at the invariant's value or at the target), so
  if a time-synchronised candidate breaks it the sample is recomputed
  unsynchronised. The invariant implies ``|q̇| <= q̇max``.
* Joint position guard (when a position is known: ``update(q_measured)`` or
  ``reset(q)``): if braking from the candidate sample would stop beyond
  ``[q_min + position_margin, q_max - position_margin]`` (moving outward), that
  joint's target is set to 0 for this sample, i.e. it follows its time-optimal
  braking profile. A run gives it the joint mapping's margin
  (``servo.mapping.joint_margin_rad``): the mapping's targets respect that
  margin, but a target is reached only after a jerk-limited delay (longer with
  ``synchronization="time"``, where a joint is slowed to finish with the one of
  the largest change), so only this guard, which knows the current velocity and
  acceleration, can keep every sample's braking stop outside it. Once a stop
  point is inside the bounds it stays inside (each guarded sample is the first
  sample of the braking profile from the previous state), so a joint that starts
  outside the margin never enters it; one that starts inside may only move away.

Stop/resume: :meth:`JointSmoother.stop` drives every joint to zero along the
time-optimal jerk-limited profile, then holds (mode ``stopped``) until
:meth:`JointSmoother.resume`; targets set meanwhile are kept for the resume.

Final sample: the stream reaches exactly 0 at the end of a stop and holds 0 --
a legitimate velocity command. An exact zero as the
*last* sample of a libfranka motion once triggered communication errors (the
workaround was 1e-6): pass ``stopped_value=1e-6`` to hold that value instead
(the 0 -> 1e-6 step is far inside the limits). The robot backend owns the
``motion_finished`` sample itself.

Thread-safety: ``set_target``, ``stop`` and ``resume`` may be called from another
thread than ``update``; they only swap references, which is atomic in CPython.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
import ruckig
from pydantic import Field

from drivers.ruckig_velocity import velocity_input
from drivers.types import RobotLimits, joint_vector
from servo_app.params import Float, StageParams

_SYNC = {
    "time": ruckig.Synchronization.Time,
    "phase": ruckig.Synchronization.Phase,
    "none": ruckig.Synchronization.No,
}
#: Ruckig is fed acceleration/jerk limits (and targets) shrunk by this factor so
#: that its floating-point round-off stays below the limits that are guaranteed.
_SHRINK = 1.0 - 1e-6


class SmootherError(RuntimeError):
    """Ruckig failed on an input that should always be valid (a bug, not a user error)."""


class SmootherMode(str, Enum):
    TRACKING = "tracking"
    STOPPING = "stopping"
    STOPPED = "stopped"


@dataclass(frozen=True)
class Violation:
    """One limit violation in a command stream (see :func:`check_stream`)."""

    index: int  # sample index
    joint: int  # 0-based joint index
    kind: str  # "non_finite" | "velocity" | "acceleration" | "jerk" | "position"
    value: float  # |q̇|, |Δq̇|/dt, |Δq̈|/dt or q
    limit: float


def check_stream(
    samples: np.ndarray,
    limits: RobotLimits,
    dt: float = 1e-3,
    *,
    v0: np.ndarray | None = None,
    a0: np.ndarray | None = None,
    q0: np.ndarray | None = None,
    rtol: float = 1e-9,
    max_reports: int = 100,
) -> list[Violation]:
    """Limit violations of a joint-velocity stream (N x n, rad/s, one row per ``dt``).

    Finite differences: ``q̈_k = (q̇_k - q̇_{k-1})/dt``, ``q⃛_k = (q̈_k - q̈_{k-1})/dt``
    with ``q̇_{-1} = v0`` and ``q̈_{-1} = a0`` (default 0: the robot starts at rest).
    With ``q0`` the integrated positions ``q0 + dt·cumsum(q̇)`` are checked against
    ``[q_min, q_max]`` too. Returns at most ``max_reports`` violations (empty = OK).
    """
    v = np.atleast_2d(np.asarray(samples, dtype=np.float64))
    n = limits.n
    if v.shape[1] != n:
        raise ValueError(f"samples have {v.shape[1]} columns, limits are for {n} joints")
    v0 = np.zeros(n) if v0 is None else np.asarray(v0, dtype=float)
    a0 = np.zeros(n) if a0 is None else np.asarray(a0, dtype=float)
    tol = 1.0 + rtol
    out: list[Violation] = []

    def report(kind: str, value: np.ndarray, limit: np.ndarray) -> None:
        bad = np.argwhere(value > limit * tol)
        for i, j in bad[: max_reports - len(out)]:
            out.append(Violation(int(i), int(j), kind, float(value[i, j]), float(limit[j])))

    finite = np.isfinite(v)
    if not finite.all():
        for i, j in np.argwhere(~finite)[:max_reports]:
            out.append(Violation(int(i), int(j), "non_finite", float(v[i, j]), 0.0))
        return out
    a = np.diff(v, axis=0, prepend=v0[None]) / dt
    jerk = np.diff(a, axis=0, prepend=a0[None]) / dt
    report("velocity", np.abs(v), np.asarray(limits.dq_max, dtype=float))
    report("acceleration", np.abs(a), np.asarray(limits.ddq_max, dtype=float))
    report("jerk", np.abs(jerk), np.asarray(limits.dddq_max, dtype=float))
    if q0 is not None:
        q = np.asarray(q0, dtype=float) + dt * np.cumsum(v, axis=0)
        report("position", q, np.asarray(limits.q_max, dtype=float))
        report("position", -q, -np.asarray(limits.q_min, dtype=float))
    return out


class SmootherParams(StageParams):
    """``servo.smoother``: the rate of the command stream and the share of the arm's limits it may use."""

    safety_factor: Float = Field(
        0.5,
        gt=0,
        le=1,
        description="fraction of the arm's joint velocity/acceleration/jerk limits every command respects "
        "(the joint mapping uses the same scaled velocity limits)",
    )
    control_rate_hz: Float = Field(1000.0, ge=10, le=1000, description="command rate, Hz (libfranka: 1000)")

    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.control_rate_hz

    def limits(self, base: RobotLimits) -> RobotLimits:
        """``base`` with velocity, acceleration and jerk scaled by ``safety_factor`` (what samples meet)."""
        return base.scaled(self.safety_factor)


class JointSmoother:
    """Jerk-limited joint-velocity command stream at ``1/dt`` Hz (see module docstring).

    Args:
        limits: robot limits (unscaled, e.g. ``PANDA_LIMITS``).
        dt: control period (s), 1 ms for libfranka.
        safety_factor: velocity/acceleration/jerk limits are multiplied by this (0, 1].
        position_margin: the position guard keeps this far from the joint limits (rad).
        synchronization: ruckig synchronization, "time" (all joints reach the
            target together, default), "phase" or "none".
        stopped_value: value held on every joint while stopped (0, or e.g. 1e-6).
        q0: initial joint positions (rad) enabling the position guard without
            measurements; ``None`` = unknown until ``update(q_measured)``.
    """

    def __init__(
        self,
        limits: RobotLimits,
        dt: float = 1e-3,
        safety_factor: float = 0.5,
        *,
        position_margin: float = 0.01,
        synchronization: str = "time",
        stopped_value: float = 0.0,
        q0: np.ndarray | None = None,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt}")
        if synchronization not in _SYNC:
            raise ValueError(f"synchronization must be one of {sorted(_SYNC)}, got {synchronization!r}")
        if not 0.0 <= stopped_value <= 1e-4:
            raise ValueError(f"stopped_value must be in [0, 1e-4] rad/s, got {stopped_value}")
        self.dt = float(dt)
        self.limits = limits.scaled(safety_factor)  # the limits every sample satisfies
        self.n = limits.n
        V = np.asarray(self.limits.dq_max, dtype=float)
        self._A = np.asarray(self.limits.ddq_max, dtype=float) * _SHRINK
        self._J = np.asarray(self.limits.dddq_max, dtype=float) * _SHRINK
        self._V = V
        #: largest target speed per joint (rad/s)
        self.v_target_max = V * _SHRINK
        self._two_j = 2 * self._J
        self._q_hi = np.asarray(self.limits.q_max, dtype=float) - position_margin
        self._q_lo = np.asarray(self.limits.q_min, dtype=float) + position_margin
        if np.any(self._q_lo >= self._q_hi):
            raise ValueError(f"position_margin {position_margin} leaves no room between joint limits")
        self._stopped_out = np.full(self.n, float(stopped_value))
        self._sync = _SYNC[synchronization]

        self._otg = ruckig.Ruckig(self.n, self.dt)
        self._inp = self._make_input(self._sync)
        self._out = ruckig.OutputParameter(self.n)
        self._brake_otg = ruckig.Ruckig(self.n)
        self._brake_inp = self._make_input(ruckig.Synchronization.No)
        self._brake_inp.target_velocity = [0.0] * self.n
        self._brake_traj = ruckig.Trajectory(self.n)
        self.reset(q0)

    @classmethod
    def from_params(
        cls,
        limits: RobotLimits,
        params: SmootherParams,
        *,
        position_margin: float = 0.01,
        q0: np.ndarray | None = None,
        stopped_value: float = 0.0,
        synchronization: str = "time",
    ) -> JointSmoother:
        """The smoother of ``servo.smoother`` for an arm with (unscaled) ``limits``."""
        return cls(
            limits,
            params.dt,
            params.safety_factor,
            position_margin=position_margin,
            synchronization=synchronization,
            stopped_value=stopped_value,
            q0=q0,
        )

    def _make_input(self, sync: ruckig.Synchronization) -> ruckig.InputParameter:
        inp = velocity_input(self._V, self._A, self._J)
        inp.synchronization = sync
        return inp

    # -- state --------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None) -> None:
        """Back to rest (q̇ = q̈ = 0), tracking a zero target.

        ``q`` (rad) sets the known position for the position guard (``None`` = unknown).
        """
        self._q_known = q is not None
        pos = [0.0] * self.n if q is None else self._vec(q, "q").tolist()
        self._inp.current_position = pos
        self._inp.current_velocity = [0.0] * self.n
        self._inp.current_acceleration = [0.0] * self.n
        self._zero = [0.0] * self.n
        self._target: list[float] = self._zero
        self._mode = SmootherMode.TRACKING
        self.stop_reason = ""
        self.target_scale = 1.0
        self.velocity = np.zeros(self.n)
        self.acceleration = np.zeros(self.n)
        self.position = np.array(pos)
        self.guarded_joints: tuple[int, ...] = ()
        self.unsynchronized = False
        self.n_updates = 0

    @property
    def mode(self) -> SmootherMode:
        return self._mode

    @property
    def target(self) -> np.ndarray:
        """The (limited) target velocity that will be tracked when not stopped (rad/s)."""
        return np.array(self._target)

    def _vec(self, x: np.ndarray, name: str) -> np.ndarray:
        return joint_vector(x, self.n, name)

    def set_target(self, dq_target: np.ndarray) -> float:
        """New joint-velocity target (rad/s); returns the scale (<= 1) applied to fit the limits.

        The whole vector is scaled so every ``|dq_j| <= v_target_max_j`` (direction kept).
        While stopped the target is stored and used after :meth:`resume`.

        Raises:
            ValueError: wrong shape or non-finite values (the previous target is kept).
        """
        x = self._vec(dq_target, "dq_target")
        peak = float((np.abs(x) / self.v_target_max).max())
        k = 1.0 if peak <= 1.0 else 1.0 / peak
        self.target_scale = k
        self._target = (x * k).tolist()
        return k

    def stop(self, reason: str = "") -> None:
        """Decelerate to zero (jerk-limited, time-optimal), then hold until :meth:`resume`."""
        if self._mode is SmootherMode.TRACKING:
            self._mode = SmootherMode.STOPPING
            self.stop_reason = reason

    def resume(self) -> None:
        """Track the latest target again (also from the middle of a stop)."""
        self._mode = SmootherMode.TRACKING
        self.stop_reason = ""

    # -- 1 kHz step ---------------------------------------------------------
    def update(self, q_measured: np.ndarray | None = None) -> np.ndarray:
        """Next command sample (rad/s) for one period ``dt``.

        ``q_measured`` (rad) replaces the internally integrated position for the
        position guard; with ``None`` the integrated commanded position is used.

        Raises:
            ValueError: ``q_measured`` has a wrong shape or is non-finite.
            SmootherError: ruckig failed (should not happen with valid limits).
        """
        inp, out = self._inp, self._out
        if q_measured is not None:
            inp.current_position = self._vec(q_measured, "q_measured").tolist()
            self._q_known = True
        mode = self._mode
        if mode is SmootherMode.STOPPED:
            self.n_updates += 1
            return self._stopped_out.copy()
        target = self._target if mode is SmootherMode.TRACKING else self._zero
        inp.target_velocity = target
        self.unsynchronized = False
        self.guarded_joints = ()

        res = self._ruckig_update()
        if res not in (ruckig.Result.Working, ruckig.Result.Finished) or not self._invariant_ok(out):
            res = self._step_unsynchronized(target)
        if self._q_known:
            res = self._position_guard(target, res)

        v = np.array(out.new_velocity)
        self.velocity = v
        self.acceleration = np.array(out.new_acceleration)
        self.position = np.array(out.new_position)
        out.pass_to_input(inp)
        self.n_updates += 1
        if mode is SmootherMode.STOPPING and res == ruckig.Result.Finished:
            self._settle_stopped()
            return np.zeros(self.n)
        return v.copy()

    # -- internals ------------------------------------------------------------
    def _ruckig_update(self) -> ruckig.Result:
        try:
            return self._otg.update(self._inp, self._out)
        except ruckig.RuckigError as exc:
            raise SmootherError(f"ruckig velocity update raised: {exc}") from exc

    def _invariant_ok(self, out: ruckig.OutputParameter) -> bool:
        v = np.array(out.new_velocity)
        a = np.array(out.new_acceleration)
        reach = a * np.abs(a) / self._two_j  # signed velocity still gained while |a| ramps to 0
        return bool((np.abs(v + reach) <= self._V).all() and (np.abs(v) <= self._V).all())

    def _step_unsynchronized(self, target: list[float]) -> ruckig.Result:
        inp = self._inp
        inp.synchronization = ruckig.Synchronization.No
        inp.target_velocity = target
        try:
            res = self._ruckig_update()
        finally:
            inp.synchronization = self._sync
        self.unsynchronized = True
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise SmootherError(f"ruckig velocity update failed: {res}")
        return res

    @staticmethod
    def _stop_distance_bound(v: np.ndarray, a: np.ndarray, A: np.ndarray, J: np.ndarray) -> np.ndarray:
        """Upper bound of the distance (rad) a time-optimal stop from (v, a) travels."""
        v1 = np.abs(v) + a * a / (2 * J)
        return v1 * (np.abs(a) / J + v1 / A + A / J)

    def _position_guard(self, target: list[float], res: ruckig.Result) -> ruckig.Result:
        out = self._out
        q_prev = np.array(self._inp.current_position)
        q = np.array(out.new_position)
        v = np.array(out.new_velocity)
        a = np.array(out.new_acceleration)
        D = self._stop_distance_bound(v, a, self._A, self._J)
        near = (q + D > self._q_hi) | (q - D < self._q_lo)
        if not near.any():
            return res
        b = self._brake_inp
        b.current_position = out.new_position
        b.current_velocity = out.new_velocity
        b.current_acceleration = out.new_acceleration
        try:
            r = self._brake_otg.calculate(b, self._brake_traj)
        except ruckig.RuckigError as exc:
            raise SmootherError(f"ruckig braking calculation raised: {exc}") from exc
        if r not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise SmootherError(f"ruckig braking calculation failed: {r}")
        q_stop = np.array(self._brake_traj.at_time(self._brake_traj.duration)[0])
        bad = ((q_stop > self._q_hi) & (q_stop > q_prev)) | ((q_stop < self._q_lo) & (q_stop < q_prev))
        if not bad.any():
            return res
        guarded = [0.0 if bad[j] else target[j] for j in range(self.n)]
        res = self._step_unsynchronized(guarded)
        self.guarded_joints = tuple(int(j) for j in np.flatnonzero(bad))
        return res

    def _settle_stopped(self) -> None:
        self._inp.current_velocity = [0.0] * self.n
        self._inp.current_acceleration = [0.0] * self.n
        self.velocity = np.zeros(self.n)
        self.acceleration = np.zeros(self.n)
        self._mode = SmootherMode.STOPPED
