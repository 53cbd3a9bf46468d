"""Joint-limit margins (the ``joint_margins`` section of ``rgbd-servo bench servo``).

Two checks that every joint stays at least ``servo.mapping.joint_margin_rad``
from its position limits:

* ``runs`` -- the closest approach over every lockstep run of the benchmark
  (each summary's ``joint_limits``: the 1 kHz command stream integrated from the
  start), with the run and joint where it happened;
* ``near_limits`` -- ``drives`` closed-loop drives of the run's own mapping and
  smoother (``build_mapper`` / ``build_smoother``) at 1 kHz, each from a random
  start with one joint 0-0.3 rad outside its margin and a sequence of random
  camera twists beyond the Cartesian caps (0.5 s each), the arm integrating the
  command samples: the minimum distance (rad) to each limit over all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.transforms import make_T
from drivers.types import PANDA_LIMITS, PANDA_Q_READY, RobotLimits
from servo_app.config import AppConfig
from servo_app.control import PandaKinematics, check_stream

#: Camera twist draw: uniform in ±these, m/s (v) and rad/s (ω), twice the default caps.
TWIST_SCALE = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])


def near_limit_drives(
    cfg: AppConfig,
    drives: int = 20,
    seed: int = 0,
    seconds: float = 3.0,
    segment_s: float = 0.5,
    limits: RobotLimits = PANDA_LIMITS,
) -> dict[str, Any]:
    """Mapper + smoother at the control rate from random starts near the limits (module docstring)."""
    from servo_app.loop.wiring import build_mapper, build_smoother

    rng = np.random.default_rng(seed)
    margin = cfg.servo.mapping.joint_margin_rad
    dt = cfg.servo.smoother.dt
    T_flange_camera = make_T(np.diag([1.0, -1.0, -1.0]), [0.05, 0.0, 0.05])
    kin = PandaKinematics()
    lo, hi = np.asarray(limits.q_min) + margin, np.asarray(limits.q_max) - margin
    per_joint = np.full(limits.n, np.inf)
    worst: dict[str, Any] = {"min_rad": np.inf}
    violations = 0
    guarded = 0
    ticks = round(seconds / dt)
    every = max(1, round(segment_s / dt))
    for k in range(drives):
        q = np.clip(PANDA_Q_READY + rng.uniform(-0.4, 0.4, limits.n), lo, hi)
        j = int(rng.integers(limits.n))
        upper = bool(rng.integers(2))
        q[j] = hi[j] - rng.uniform(0.0, 0.3) if upper else lo[j] + rng.uniform(0.0, 0.3)
        mapper = build_mapper(cfg, kin, limits, T_flange_camera)
        smoother = build_smoother(cfg, limits, q)
        samples = np.zeros((ticks, limits.n))
        d_min = np.full(limits.n, np.inf)
        v_c = np.zeros(6)
        for i in range(ticks):
            if i % every == 0:
                v_c = rng.uniform(-1.0, 1.0, 6) * TWIST_SCALE
            smoother.set_target(mapper.map(v_c, q).dq)
            samples[i] = dq = smoother.update(q)
            guarded += bool(smoother.guarded_joints)
            q = q + dq * dt
            d_min = np.minimum(d_min, np.minimum(q - np.asarray(limits.q_min), np.asarray(limits.q_max) - q))
        violations += len(check_stream(samples, smoother.limits, dt))
        per_joint = np.minimum(per_joint, d_min)
        if d_min.min() < worst["min_rad"]:
            worst = {"min_rad": float(d_min.min()), "drive": k, "joint": int(np.argmin(d_min)) + 1}
    worst["min_rad"] = round(worst["min_rad"], 5)
    return {
        "drives": drives,
        "seconds_each": seconds,
        "seed": seed,
        "min_rad": worst["min_rad"],
        "worst": worst,
        "per_joint_min_rad": per_joint.round(5).tolist(),
        "margin_rad": margin,
        "margin_held": bool(per_joint.min() >= margin - 1e-9),
        "guard_ticks": guarded,
        "stream_limit_violations": violations,
    }


def over_runs(records: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """Closest approach to a joint limit over the benchmark's runs (``(name, summary["joint_limits"])``)."""
    if not records:
        return {"runs": 0, "min_rad": None, "margin_held": None}
    name, jl = min(records, key=lambda r: r[1]["min_rad"])
    return {
        "runs": len(records),
        "min_rad": jl["min_rad"],
        "run": name,
        "joint": jl["joint"],
        "margin_rad": jl["margin_rad"],
        "margin_held": all(r[1]["margin_held"] for r in records),
    }


def bench_joint_margins(
    cfg: AppConfig, records: list[tuple[str, dict[str, Any]]], drives: int = 20, seed: int = 0
) -> dict[str, Any]:
    """The ``joint_margins`` section: over the benchmark's runs and near-limit drives."""
    near = near_limit_drives(cfg, drives, seed)
    runs = over_runs(records)
    return {
        "runs": runs,
        "near_limits": near,
        "margin_held": near["margin_held"] and runs["margin_held"] is not False,
    }
