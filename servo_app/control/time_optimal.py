"""Time-optimal bound for a joint motion (ruckig position interface).

The servo benchmark compares its time-to-converge with the shortest possible
rest-to-rest joint motion from the start to the final configuration under the
same velocity/acceleration/jerk limits (all joints synchronised to finish
together, which for rest-to-rest motions does not lengthen the slowest joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ruckig

from drivers.types import RobotLimits


@dataclass(frozen=True)
class TimeOptimal:
    """Result of :func:`time_optimal`.

    Attributes:
        duration: time of the synchronised time-optimal trajectory (s).
        independent_durations: each joint's own minimum duration (s).
        limiting_joint: 0-based index of the joint that sets ``duration``.
    """

    duration: float
    independent_durations: np.ndarray
    limiting_joint: int


def time_optimal(
    q_start: np.ndarray,
    q_goal: np.ndarray,
    limits: RobotLimits,
    *,
    dq_start: np.ndarray | None = None,
    ddq_start: np.ndarray | None = None,
) -> TimeOptimal:
    """Shortest jerk-limited trajectory from ``q_start`` to ``q_goal`` (at rest there).

    The start is at rest unless ``dq_start`` / ``ddq_start`` are given.

    Pass the same limits the smoother uses (``limits.scaled(safety_factor)``).

    Raises:
        ValueError: wrong shapes, non-finite values, or ruckig rejects the input.
    """
    n = limits.n
    arrays = {"q_start": q_start, "q_goal": q_goal, "dq_start": dq_start, "ddq_start": ddq_start}
    vals: dict[str, np.ndarray] = {}
    for name, x in arrays.items():
        arr = np.zeros(n) if x is None else np.asarray(x, dtype=np.float64)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be {n} finite values, got {x}")
        vals[name] = arr
    inp = ruckig.InputParameter(n)
    inp.current_position = vals["q_start"].tolist()
    inp.current_velocity = vals["dq_start"].tolist()
    inp.current_acceleration = vals["ddq_start"].tolist()
    inp.target_position = vals["q_goal"].tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = np.asarray(limits.dq_max, dtype=float).tolist()
    inp.max_acceleration = np.asarray(limits.ddq_max, dtype=float).tolist()
    inp.max_jerk = np.asarray(limits.dddq_max, dtype=float).tolist()
    traj = ruckig.Trajectory(n)
    try:
        res = ruckig.Ruckig(n).calculate(inp, traj)
    except ruckig.RuckigError as exc:  # ruckig raises on invalid input in its Python bindings
        raise ValueError(f"ruckig rejected the time-optimal input: {exc}") from exc
    if res not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"ruckig could not compute a time-optimal trajectory: {res}")
    indep = np.array(traj.independent_min_durations)
    return TimeOptimal(float(traj.duration), indep, int(np.argmax(indep)))


def time_optimal_duration(q_start: np.ndarray, q_goal: np.ndarray, limits: RobotLimits) -> float:
    """Duration (s) of the rest-to-rest time-optimal motion (see :func:`time_optimal`)."""
    return time_optimal(q_start, q_goal, limits).duration
