"""End of a run with the target lost: counted in the summary, a failure and a non-zero exit status.

Lockstep runs on the mock backends with the scene's ground truth; frames are
lost by index through ``ScriptedEstimator``. A moving-target run ends by
``max_time``, which used to mean success whatever happened to the target.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.commands.run import exit_status, format_summary
from servo_app.loop.session import joint_limit_distance, target_loss
from servo_app.loop.status import EndReason, RunFailure
from servo_app.loop.truth_estimator import ScriptedEstimator
from tests.loop.test_lockstep import run_mock

MOVING = {"offset": (0.0,) * 6, "target": "moving", "target_speed": 0.05, "target_start_s": 0.2}


def _rows(statuses: str, dt: float = 0.1) -> list[dict]:
    """Rows at ``dt`` s: ``o`` = ok, ``l`` = lost, ``e`` = error, ``j`` = jump (not a loss)."""
    names = {"o": "ok", "l": "lost", "e": "error", "j": "jump"}
    return [{"status": names[c], "t": k * dt} for k, c in enumerate(statuses)]


def test_counts_and_longest_gap():
    loss = target_loss(_rows("oollloojleloo"), t_end=1.3, max_lost_fraction=0.5, lost_frames=2)
    assert loss["frames"] == 13 and loss["lost_frames"] == 6  # lost and error count, jump does not
    assert loss["longest_gap_frames"] == 3 and loss["longest_gap_s"] == pytest.approx(0.3)
    assert not loss["lost_at_end"] and loss["failed"] is None


def test_a_gap_open_at_the_end_lasts_until_the_end_and_fails():
    loss = target_loss(_rows("ooooooooooll"), t_end=1.5, max_lost_fraction=0.5, lost_frames=2)
    assert loss["lost_at_end"] and loss["longest_gap_s"] == pytest.approx(0.5)  # 1.0 s -> t_end
    assert "lost at the end" in loss["failed"]
    # one lost last frame is not yet a loss (the arm holds after servo.safety.lost_frames)
    assert target_loss(_rows("oooooooool"), 1.0, 0.5, 2)["failed"] is None


def test_share_above_the_limit_fails():
    rows = _rows("olololoooo")
    assert target_loss(rows, 1.0, 0.3, 2)["failed"] is None
    failed = target_loss(rows, 1.0, 0.25, 2)["failed"]
    assert failed is not None and "3 of 10 frames" in failed and "run.max_lost_fraction" in failed


def test_moving_run_losing_the_target_for_good_exits_non_zero():
    session, s = run_mock(
        wrap=lambda e: ScriptedEstimator(e, lost=range(15, 10**6)), max_time_s=2.0, **MOVING
    )
    assert s["end_reason"] is EndReason.MAX_TIME  # the run itself ran its time ...
    loss = s["target_loss"]
    assert loss["lost_at_end"] and loss["lost_frames"] == loss["frames"] - 15
    assert loss["longest_gap_frames"] == loss["lost_frames"]
    assert loss["longest_gap_s"] == pytest.approx(s["time_s"] - session.log.rows[15]["t"], abs=1e-6)
    assert s["failure"]["reason"] is RunFailure.TARGET_LOST  # ... but failed
    assert exit_status(s, "moving") == 1
    text = format_summary(s)
    assert "FAILED:      target_lost: target lost in" in text and "lost at the end" in text


def test_moving_run_with_a_short_gap_succeeds_and_reports_it():
    _, s = run_mock(wrap=lambda e: ScriptedEstimator(e, lost=range(10, 14)), max_time_s=2.0, **MOVING)
    loss = s["target_loss"]
    assert loss["lost_frames"] == 4 and loss["longest_gap_frames"] == 4 and not loss["lost_at_end"]
    assert loss["longest_gap_s"] > 0
    assert s["failure"] is None and exit_status(s, "moving") == 0
    assert "target lost: 4 of" in format_summary(s)


def test_max_lost_fraction_comes_from_the_config():
    _, s = run_mock(
        wrap=lambda e: ScriptedEstimator(e, lost=range(10, 14)),
        max_time_s=2.0,
        updates={"run.max_lost_fraction": 0.01},
        **MOVING,
    )
    assert s["target_loss"]["max_lost_fraction"] == 0.01
    assert s["failure"] is not None and not s["target_loss"]["lost_at_end"]
    assert exit_status(s, "moving") == 1


def test_joint_limit_distance_of_the_command_stream():
    q0 = PANDA_Q_READY.copy()
    q0[6] = PANDA_LIMITS.q_max[6] - 0.2
    stream = np.zeros((1000, 7))
    stream[:, 6] = 0.1  # 0.1 rad in 1 s towards the upper limit of joint 7
    r = joint_limit_distance(stream, q0, PANDA_LIMITS.q_min, PANDA_LIMITS.q_max, 1e-3, 0.05)
    assert r["joint"] == 7 and r["min_rad"] == pytest.approx(0.1, abs=1e-5) and r["margin_held"]
    stream[:, 6] = 0.18
    r = joint_limit_distance(stream, q0, PANDA_LIMITS.q_min, PANDA_LIMITS.q_max, 1e-3, 0.05)
    assert r["min_rad"] == pytest.approx(0.02, abs=1e-5) and not r["margin_held"]


def test_a_run_reports_its_joint_limit_distance():
    _, s = run_mock()
    jl = s["joint_limits"]
    assert jl["margin_held"] and jl["min_rad"] >= jl["margin_rad"]
    assert len(jl["per_joint_rad"]) == 7 and min(jl["per_joint_rad"]) == jl["min_rad"]


def test_the_summary_reports_the_real_time_factor_of_the_run() -> None:
    _, s = run_mock(max_time_s=0.5, **MOVING)
    timing = s["timing"]
    assert timing["sim_s"] > 0 and timing["wall_s"] > 0
    assert timing["realtime_factor"] == pytest.approx(timing["sim_s"] / timing["wall_s"], rel=1e-2)
    line = next(ln for ln in format_summary(s).splitlines() if ln.strip().startswith("speed:"))
    assert (
        f"{timing['sim_s']:.3f} s simulated" in line
        and f"({timing['realtime_factor']:.2f}x real time)" in line
    )
