"""ControlCore: holds, resumes, staleness, convergence and terminal stops, tick by tick (no devices)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control import JointSmoother, SmootherMode, check_stream
from servo_app.loop.control_thread import ControlCore, ControlThread, Mailbox
from servo_app.loop.target_filter import TargetEstimate
from servo_app.loop.vision import VisionResult

DT = 1e-3


def result(t, status="ok", e=(0.01, 0, 0, 0, 0, 0), dq=None):
    est = (
        TargetEstimate(np.eye(4), np.zeros(3), np.zeros(3), t, t) if status in ("ok", "reacquired") else None
    )
    return VisionResult(
        0,
        t,
        status,
        "",
        e=None if est is None else np.asarray(e, float),
        estimate=est,
        dq_target=None if dq is None else np.asarray(dq, float),
    )


def core(**kw):
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    return ControlCore(sm, None, **kw)


def run(c, t0, n, samples):
    for k in range(n):
        samples.append(c.tick(PANDA_Q_READY, t0 + k * DT))
    return t0 + n * DT


def test_per_frame_targets_stop_on_loss_and_resume():
    c = core(lost_frames=2, stale_s=10.0)
    target = np.full(7, 0.3)
    samples: list = []
    c.apply(result(0.0, dq=target), 0.0)
    t = run(c, 0.0, 200, samples)
    assert c.state == "tracking" and np.allclose(samples[-1], target)
    c.apply(result(t, "lost"), t)
    assert not c.holds  # one miss is tolerated
    c.apply(result(t, "lost"), t)
    assert "lost" in c.holds and c.smoother.mode is SmootherMode.STOPPING
    t = run(c, t, 300, samples)
    assert c.state.startswith("stopped") and np.all(samples[-1] == 0)
    c.apply(result(t, dq=target), t)
    assert c.smoother.mode is SmootherMode.TRACKING and c.counters.resumes == 1
    run(c, t, 200, samples)
    assert np.allclose(samples[-1], target)
    assert check_stream(np.array(samples), c.smoother.limits, DT) == []


def test_stale_measurement_holds_until_a_fresh_one():
    c = core(stale_s=0.1)
    samples: list = []
    c.apply(result(0.0, dq=np.full(7, 0.2)), 0.0)
    t = run(c, 0.0, 150, samples)
    assert "stale" in c.holds
    c.apply(result(t - 0.2, dq=np.full(7, 0.2)), t)  # arrives, but already too old
    assert "stale" in c.holds
    c.apply(result(t - 0.01, dq=np.full(7, 0.2)), t)
    assert "stale" not in c.holds and c.smoother.mode is SmootherMode.TRACKING
    assert check_stream(np.array(samples), c.smoother.limits, DT) == []


def test_jump_holds_until_reacquired():
    c = core()
    c.apply(result(0.0, dq=np.full(7, 0.1)), 0.0)
    c.apply(result(0.03, "jump"), 0.03)
    c.apply(result(0.06, "reacquiring"), 0.06)
    assert "jump" in c.holds and c.counters.jumps == 1
    c.apply(result(0.09, "reacquired", dq=np.full(7, 0.1)), 0.09)
    assert not c.holds


def test_convergence_needs_settle_frames_and_ends_the_run():
    c = core(settle_frames=3, thresholds=(5e-4, math.radians(0.5)))
    small = (1e-4, 0, 0, 0, 0, 1e-3)
    c.apply(result(0.0, e=small, dq=np.zeros(7)), 0.0)
    c.apply(result(0.033, e=(0.01, 0, 0, 0, 0, 0), dq=np.zeros(7)), 0.033)  # breaks the streak
    for k in range(2, 5):
        c.apply(result(k * 0.033, e=small, dq=np.zeros(7)), k * 0.033)
    assert c.converged_at == pytest.approx(0.066) and c.terminal == "converged"
    run(c, 0.2, 5, [])
    assert c.done


def test_terminal_stop_wins_and_robot_error_is_immediate():
    c = core()
    c.apply(result(0.0, dq=np.full(7, 0.3)), 0.0)
    run(c, 0.0, 100, [])
    c.request_stop("signal: SIGINT", 0.1)
    c.request_stop("max_time", 0.1)
    assert c.terminal == "signal: SIGINT" and not c.done
    c.apply(result(0.1, dq=np.full(7, 0.3)), 0.1)  # a new target does not restart a terminal stop
    assert c.smoother.mode is not SmootherMode.TRACKING
    c2 = core()
    c2.on_robot_error("reflex", 0.0)
    assert c2.done and c2.state == "robot_error"


def test_camera_error_hold():
    c = core()
    c.apply(result(0.0, dq=np.zeros(7)), 0.0)
    c.on_camera_error("DeviceDisconnected: gone", 0.01)
    assert "camera" in c.holds
    c.on_camera_ok(0.02)
    assert "camera" not in c.holds


def test_control_thread_runs_at_its_period_and_mailbox_is_fifo():
    box = Mailbox()
    for i in range(5):
        box.put(i)
    assert box.drain() == [0, 1, 2, 3, 4] and box.drain() == []
    n = [0]

    def step():
        n[0] += 1
        return n[0] < 50

    th = ControlThread(step, 2e-3)
    th.start()
    th.join(5.0)
    assert n[0] == 50 and th.error is None
    s = th.timing.summary(2e-3)
    assert s["cycles"] == 49 and s["period_ms_mean"] > 1.0
