"""The PID step-response and joint-margin sections of ``bench servo`` (no rendering)."""

from __future__ import annotations

import json

from servo_app.bench.servo_margins import near_limit_drives, over_runs
from servo_app.bench.servo_step import bench_step
from tests.fakes.configs import mock_config


def test_step_section_compares_pid_with_pbvs():
    r = bench_step(mock_config())
    json.dumps(r)  # plain JSON
    for case in ("nominal", "bias"):
        pid, ref = r[case]["pid"]["translation"], r[case]["pbvs_constant"]["translation"]
        assert pid["rise_time_s"] < 0.5 * (ref["rise_time_s"] or 1e9)
        assert pid["settling_time_s"] is not None and pid["overshoot_pct"] < 1.0
    # the constant disturbance: the integral removes it, the P law keeps an error ~ bias/λ
    assert r["bias"]["pid"]["translation"]["steady_state_error"] < 1e-4
    assert r["bias"]["pbvs_constant"]["translation"]["steady_state_error"] > 5e-3


def test_joint_margin_section_holds_the_margin():
    r = near_limit_drives(mock_config(), drives=2, seconds=1.0)
    assert r["margin_held"] and r["min_rad"] >= r["margin_rad"] - 1e-9
    assert r["stream_limit_violations"] == 0 and len(r["per_joint_min_rad"]) == 7


def test_over_runs_reports_the_closest_run():
    a = {"min_rad": 0.3, "joint": 2, "margin_rad": 0.05, "margin_held": True}
    b = {"min_rad": 0.04, "joint": 6, "margin_rad": 0.05, "margin_held": False}
    r = over_runs([("static-0", a), ("moving", b)])
    assert r == {
        "runs": 2,
        "min_rad": 0.04,
        "run": "moving",
        "joint": 6,
        "margin_rad": 0.05,
        "margin_held": False,
    }
    assert over_runs([])["min_rad"] is None
