"""The experiment's starts and case list (no sim)."""

from __future__ import annotations

import math

import numpy as np

from drivers.mujoco.scene import camera_intrinsics
from drivers.transforms import thetau_from_R
from servo_app.config import load_config, resolve_config_arg
from servo_app.experiments.cases import (
    DEG_RANGE,
    FULL,
    QUICK,
    T_RANGE_M,
    build_plan,
    draw_starts,
    in_view,
    moving_lag_m,
)
from servo_app.loop.scene import offset_transform


def _starts(n: int, seed: int = 0):
    cfg = load_config(resolve_config_arg("sim"))
    cams = [camera_intrinsics(cfg.sim_params, "sr300"), camera_intrinsics(cfg.sim_params, "basler")]
    return draw_starts(n, seed, cams, cfg.servo.T_cdes_object, cfg.target.size_m), cams, cfg


def test_starts_are_seeded_in_the_papers_range_and_in_view_of_both_cameras():
    starts, cams, cfg = _starts(8)
    assert starts == _starts(8)[0]
    assert starts != _starts(8, seed=1)[0]
    assert len(set(starts)) == 8
    for off in starts:
        T = offset_transform(off)
        assert T_RANGE_M[0] - 1e-3 <= np.linalg.norm(T[:3, 3]) <= T_RANGE_M[1] + 1e-3
        angle = math.degrees(np.linalg.norm(thetau_from_R(T[:3, :3])))
        assert DEG_RANGE[0] - 0.1 <= angle <= DEG_RANGE[1] + 0.1
        assert in_view(off, cams, cfg.servo.T_cdes_object, cfg.target.size_m)


def test_rejected_draws_are_replaced_and_kept_with_the_reason():
    plain, cams, cfg = _starts(3)
    rejected: list = []

    def accept(offset, index):
        return "planar: no pose" if offset == plain[0] else None

    starts = draw_starts(3, 0, cams, cfg.servo.T_cdes_object, cfg.target.size_m, accept, rejected)
    assert starts[:2] == plain[1:] and starts[2] not in plain
    assert rejected == [(plain[0], "planar: no pose")]


def test_full_plan_cases():
    starts = [(0.1, 0.0, 0.0, 10.0, 0.0, 0.0)] * 8
    plan = build_plan(starts, seed=3, quick=False)
    names = [c.name for c in plan.cases]
    assert len(names) == len(set(names))
    static = [c for c in plan.cases if c.target == "static" and c.pipeline != "traditional"]
    assert len(static) == 8 * 2 * 2
    assert {c.law for c in plan.cases} == {"classic", "default"}
    assert sorted(c.law for c in plan.cases if c.pipeline == "traditional") == ["classic", "default"]
    moving = [c for c in plan.cases if c.target == "moving"]
    assert len(moving) == 4 and all(c.start == 0 for c in moving)
    # a constant gain without feed-forward cannot converge on the moving target
    assert {c.law for c in moving if not c.expect_converged} == {"classic"}
    assert all(c.expect_converged for c in plan.cases if c.target == "static" and c.pipeline != "traditional")
    assert not any(c.expect_converged for c in plan.cases if c.pipeline == "traditional")
    figs = {f for c in plan.cases for f in c.figures}
    assert figs == {"10", "11", "12", "13", "14a", "14b", "14c", "14d"}
    assert math.isclose(moving_lag_m(0.05, 0.5), 0.1)


def test_quick_plan_is_a_subset_of_the_full_plan():
    starts = [(0.1, 0.0, 0.0, 10.0, 0.0, 0.0), (0.0, 0.12, 0.0, 0.0, 15.0, 0.0)] * 4
    full = {c.name: c for c in build_plan(starts, seed=0, quick=False).cases}
    quick = build_plan(starts, seed=0, quick=True).cases
    assert len(quick) < len(full)
    assert {c.start for c in quick} <= set(range(QUICK.starts))
    for c in quick:
        assert c.name in full
        if c.target == "static" and c.pipeline != "traditional":
            assert c.max_time_s <= FULL.static_max_s
