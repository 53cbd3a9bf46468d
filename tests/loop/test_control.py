"""ControlCore (holds, resumes, staleness, convergence, terminal stops, tick by tick, no devices) and
the real-time side: ControlThread, its wait and scheduling (servo_app.loop.rt_tuning), timing stats.

No test asserts a timing threshold (the machine is shared and noisy): they check orders (never
before a deadline), counts, and what the scheduling calls did.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import sys
import threading
import time

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control import ConvergenceParams, JointSmoother, SafetyParams, SmootherMode, check_stream
from servo_app.control.target_filter import TargetEstimate
from servo_app.loop import rt_tuning
from servo_app.loop.control_thread import ControlCore, ControlThread, Mailbox, TimingStats
from servo_app.loop.rt_tuning import GcWatch, LoopTuning, configure_current_thread, wait_until
from servo_app.loop.status import EndReason, EventKind, Hold
from servo_app.loop.vision import VisionResult
from servo_app.perception.types import PoseQuality

DT = 1e-3


#: The quality record of a pose that passed the estimator's model check.
CHECKED = PoseQuality(found=True, inliers=500, fitness=0.95, rmse=0.001, scale=1.0)


def result(t, status="ok", e=(0.01, 0, 0, 0, 0, 0), dq=None, quality=CHECKED):
    fused = status in ("ok", "reacquired")
    est = TargetEstimate(np.eye(4), np.zeros(3), np.zeros(3), t, t) if fused else None
    return VisionResult(
        0,
        t,
        status,
        "",
        e=None if est is None else np.asarray(e, float),
        estimate=est,
        dq_target=None if dq is None else np.asarray(dq, float),
        quality=quality if fused else None,
    )


def core(convergence: ConvergenceParams | None = None, **safety):
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    return ControlCore(sm, None, safety=SafetyParams(**safety), convergence=convergence)


def run(c, t0, n, samples):
    for k in range(n):
        samples.append(c.tick(PANDA_Q_READY, t0 + k * DT))
    return t0 + n * DT


def test_per_frame_targets_stop_on_loss_and_resume():
    c = core(lost_frames=2, stale_frame_s=5.0)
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
    c = core(stale_frame_s=0.1)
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
    # window_frames=1, enter_fraction=1: each frame's own error against the tolerance (the filter and
    # the hysteresis are tested with ConvergenceMonitor in tests/control/test_acquisition.py)
    c = core(
        ConvergenceParams(
            settle_frames=3,
            translation_tol_m=5e-4,
            rotation_tol_rad=math.radians(0.5),
            window_frames=1,
            enter_fraction=1.0,
        )
    )
    small = (1e-4, 0, 0, 0, 0, 1e-3)
    c.apply(result(0.0, e=small, dq=np.zeros(7)), 0.0)
    c.apply(result(0.033, e=(0.01, 0, 0, 0, 0, 0), dq=np.zeros(7)), 0.033)  # breaks the streak
    for k in range(2, 5):
        c.apply(result(k * 0.033, e=small, dq=np.zeros(7)), k * 0.033)
    assert c.converged_at == pytest.approx(0.066) and c.terminal == "converged"
    run(c, 0.2, 5, [])
    assert c.done


def test_a_filter_outlier_neither_counts_towards_convergence_nor_resets_it():
    c = core(ConvergenceParams(settle_frames=2, window_frames=3, enter_fraction=1.0))
    small = (1e-4, 0, 0, 0, 0, 1e-3)
    for k in range(3):
        c.apply(result(k * 0.033, e=small, dq=np.zeros(7)), k * 0.033)
    assert c.converged_at is None  # the window is full: 1 of 2 settle frames
    c.apply(result(0.1, "outlier"), 0.1)  # planar PnP's other solution, rejected by the gate
    assert c.converged_at is None and not c.holds
    c.apply(result(0.133, e=small, dq=np.zeros(7)), 0.133)
    assert c.converged_at == pytest.approx(0.066)  # the streak went on across the outlier
    c = core(ConvergenceParams(settle_frames=2, window_frames=3, enter_fraction=1.0))
    for k in range(3):
        c.apply(result(k * 0.033, e=small, dq=np.zeros(7)), k * 0.033)
    c.apply(result(0.1, "lost"), 0.1)  # a frame without a pose still resets it
    c.apply(result(0.133, e=small, dq=np.zeros(7)), 0.133)
    assert c.converged_at is None


def _acquiring_core():
    """A core whose servo update has an image-based acquisition stage (only ``acquisition`` and
    ``ready`` are used here: no servo update is computed)."""
    from types import SimpleNamespace

    from servo_app.control.acquisition import AcquisitionParams, CameraModel, ImageAcquisition
    from servo_app.perception.types import BlobObservation

    acq = ImageAcquisition(AcquisitionParams(handover_frames=1, blend_s=0.0), (0.08, 0.05, 0.04), 0.3)
    servo = SimpleNamespace(acquisition=acq, ready=lambda estimate: False)
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    c = ControlCore(sm, servo, safety=SafetyParams(lost_frames=2, stale_frame_s=5.0))  # type: ignore[arg-type]
    cam = CameraModel(600.0, 600.0, 320.0, 240.0)
    T_b_c = np.eye(4)

    def with_blob(r: VisionResult, centred: bool) -> VisionResult:
        from dataclasses import replace

        u = 320.0 if centred else 600.0
        blob = BlobObservation(u, 240.0, 8000, (0, 0, 10, 10), not centred, 0.28, 640, 480)
        return replace(r, blob=blob, camera=cam, T_base_camera=T_b_c)

    return c, acq, with_blob


def test_a_rejected_pose_does_not_hold_the_image_phase_that_drives_on_the_blob():
    from servo_app.control.acquisition import AcquisitionPhase

    c, acq, with_blob = _acquiring_core()
    c.apply(with_blob(result(0.0, "partial"), centred=False), 0.0)
    assert acq.phase is AcquisitionPhase.IMAGE and c.partial_used
    for k, status in enumerate(("jump", "reacquiring", "jump")):
        t = 0.033 * (k + 1)
        c.apply(with_blob(result(t, status), centred=False), t)
        assert not c.holds and c.partial_used, (status, c.holds)
    assert c.counters.jumps == 2
    # without a blob (nothing for the image phase to act on) a jump holds as before
    c.apply(result(0.2, "jump"), 0.2)
    assert "jump" in c.holds
    # after the hand-over the law acts on the pose: a jump holds
    c, acq, with_blob = _acquiring_core()
    c.apply(with_blob(result(0.0, "ok", e=(1e-4, 0, 0, 0, 0, 0)), centred=True), 0.0)
    acq.advance(0.0)
    assert acq.phase is AcquisitionPhase.LAW
    c.apply(with_blob(result(0.033, "jump"), centred=True), 0.033)
    assert "jump" in c.holds and not c.partial_used


def test_terminal_stop_wins_and_robot_error_is_immediate():
    c = core()
    c.apply(result(0.0, dq=np.full(7, 0.3)), 0.0)
    run(c, 0.0, 100, [])
    c.request_stop(EndReason.SIGNAL, 0.1, "SIGINT")
    c.request_stop(EndReason.MAX_TIME, 0.1)
    assert c.end is EndReason.SIGNAL and c.terminal == "signal: SIGINT" and not c.done
    c.apply(result(0.1, dq=np.full(7, 0.3)), 0.1)  # a new target does not restart a terminal stop
    assert c.smoother.mode is not SmootherMode.TRACKING
    c2 = core()
    c2.on_robot_error("reflex", 0.0)
    assert c2.done and c2.state == "robot_error" and c2.end is EndReason.ROBOT_ERROR


def test_camera_error_hold():
    c = core()
    c.apply(result(0.0, dq=np.zeros(7)), 0.0)
    c.on_camera_error("DeviceDisconnected: gone", 0.01)
    assert Hold.CAMERA in c.holds and c.events[-1].kind is EventKind.STOP
    c.on_camera_ok(0.02)
    assert Hold.CAMERA not in c.holds


def test_an_unchecked_pose_never_counts_towards_convergence():
    conv = ConvergenceParams(settle_frames=3, window_frames=1)
    small = (1e-5, 0, 0, 0, 0, 1e-5)
    unchecked = (
        None,  # no quality record at all
        PoseQuality(found=True),  # found, but nothing of the model check in it (fitness 0, no inliers)
        PoseQuality(found=True, inliers=500, fitness=float("nan")),
        PoseQuality(found=True, inliers=500, fitness=0.9, scale=-1.0),
    )
    for quality in unchecked:
        c = core(conv)
        for k in range(10):
            c.apply(result(k * 0.033, e=small, dq=np.zeros(7), quality=quality), k * 0.033)
        assert c.converged_at is None and c.end is None, quality
        notes = [e.detail for e in c.events if e.kind is EventKind.NOTE]
        assert notes == ["convergence not counted: pose without a passed model check"]  # said once
    c = core(conv)  # an unchecked pose also breaks a streak of checked ones
    for k, quality in enumerate((CHECKED, CHECKED, None, CHECKED, CHECKED)):
        c.apply(result(k * 0.033, e=small, dq=np.zeros(7), quality=quality), k * 0.033)
    assert c.converged_at is None
    c.apply(result(0.2, e=small, dq=np.zeros(7)), 0.2)
    assert c.converged_at == pytest.approx(0.099) and c.end is EndReason.CONVERGED


def test_posted_requests_are_applied_at_the_next_tick_with_its_time():
    c = core(stale_frame_s=5.0)
    c.apply(result(0.0, dq=np.full(7, 0.2)), 0.0)
    t = run(c, 0.0, 100, [])
    poster = threading.Thread(target=lambda: c.post_hold(Hold.AGV_LINK, "AGV link lost"))
    poster.start()
    poster.join()
    assert not c.holds  # not yet: only the control side changes the core
    run(c, t, 1, [])
    assert c.holds == {Hold.AGV_LINK: "AGV link lost"} and c.events[-1].t == pytest.approx(t)
    samples: list = []
    t = run(c, t + DT, 400, samples)
    assert np.all(samples[-1] == 0.0)
    c.post_clear(Hold.AGV_LINK)
    c.post_event(EventKind.NOTE, "AGV link back")
    run(c, t, 1, [])
    assert not c.holds and c.smoother.mode is SmootherMode.TRACKING
    assert [e.kind for e in c.events[-2:]] == [EventKind.RESUME, EventKind.NOTE]
    c.post_stop(EndReason.LOG_WRITE_ERROR, "iterations.csv: disk full")
    c.apply_posted(t + 0.01)  # what the runners do once more at the end
    assert c.terminal == "log_write_error: iterations.csv: disk full"


def test_a_camera_failing_longer_than_its_grace_ends_the_run():
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    c = ControlCore(sm, None, safety=SafetyParams(stale_frame_s=5.0), camera_loss_s=0.5)
    c.apply(result(0.0, dq=np.full(7, 0.2)), 0.0)
    c.on_camera_ok(0.0)
    t = run(c, 0.0, 100, [])
    c.on_camera_error("DeviceDisconnected: unplugged", t)
    t = run(c, t, 300, [])
    c.on_camera_ok(t)  # back within the grace: a hold, not the end
    assert c.end is None and Hold.CAMERA not in c.holds
    t_last = t
    c.on_camera_error("DeviceDisconnected: unplugged", t)
    t = run(c, t, 480, [])
    assert c.end is None
    run(c, t, 40, [])
    assert c.end is EndReason.CAMERA_LOST and c.terminal.startswith("camera_lost: no frame for 0.50")
    terminal = next(e for e in c.events if e.kind is EventKind.TERMINAL)
    assert terminal.t - t_last == pytest.approx(0.5, abs=2 * DT)


def test_the_capped_twist_of_a_per_frame_result_is_kept():
    c = core()
    r = VisionResult(
        0,
        0.0,
        "ok",
        e=np.zeros(6),
        estimate=TargetEstimate(np.eye(4), np.zeros(3), np.zeros(3), 0.0, 0.0),
        dq_target=np.zeros(7),
        v_c=np.full(6, 2.0),
        v_c_capped=np.full(6, 0.5),
        quality=CHECKED,
    )
    c.apply(r, 0.0)
    assert np.all(c.last_v_c == 2.0) and np.all(c.last_v_c_capped == 0.5)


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


def test_control_thread_default_tuning_spins_and_never_starts_a_cycle_early():
    n = [0]

    def step():
        n[0] += 1
        return n[0] < 40

    th = ControlThread(step, 2e-3)  # default tuning: hybrid sleep + spin
    assert th.tuning.spin_s > 0
    th.start()
    th.join(5.0)
    assert n[0] == 40 and th.error is None
    late = np.array(th.timing.lateness)
    assert late.size == 40 and np.all(late >= 0.0)  # a cycle never starts before its deadline
    s = th.timing.summary(2e-3)
    assert s["cycles"] == 39 and "late_ms_p99" in s and "period_dev_ms_p999" in s


def test_timing_summary_while_the_loop_runs_does_not_disturb_it():
    n = [0]
    half = threading.Event()

    def step():
        n[0] += 1
        if n[0] == 20:
            half.set()
        return n[0] < 60

    th = ControlThread(step, 1e-3)
    th.start()
    assert half.wait(5.0)
    mid = th.timing.summary(1e-3)  # e.g. live progress
    th.join(5.0)
    assert th.error is None and n[0] == 60 and mid["cycles"] >= 19
    assert th.timing.summary(1e-3)["cycles"] == 59


@pytest.mark.parametrize("spin", [0.0, 2e-4, 5e-3])
def test_wait_until_returns_at_or_after_the_deadline_in_order(spin):
    t = time.perf_counter()
    deadlines = [t + k * 1e-3 for k in range(1, 6)]
    returned = []
    for d in deadlines:
        wait_until(d, spin)
        returned.append(time.perf_counter())
    assert all(r >= d for r, d in zip(returned, deadlines, strict=True))
    assert returned == sorted(returned)
    past = time.perf_counter() - 1.0
    wait_until(past, spin)  # a past deadline: returns without sleeping (no exception, no hang)


def test_timing_stats_deviation_lateness_and_budget_counts():
    st = TimingStats()
    periods = [1e-3] * 96 + [1.2e-3, 0.8e-3, 1.7e-3, 0.3e-3]  # two cycles beyond the 0.5 ms budget
    st.periods.extend(periods)
    st.lateness.extend([0.0] * 97 + [0.2e-3, 0.7e-3, 0.0])
    st.work.extend([1e-4] * 100)
    s = st.summary(1e-3)
    assert s["cycles"] == 100
    assert s["period_dev_ms_p50"] == 0.0
    assert s["period_dev_ms_max"] == pytest.approx(0.7)
    assert s["cycles_over_0_5ms"] == 2 and s["overruns"] == 1  # only 1.7 ms > 1.5 x nominal
    assert s["late_over_0_5ms"] == 1 and s["late_ms_max"] == pytest.approx(0.7)
    assert (
        s["period_dev_ms_p50"] <= s["period_dev_ms_p99"] <= s["period_dev_ms_p999"] <= s["period_dev_ms_max"]
    )
    assert TimingStats().summary(1e-3) == {"cycles": 0}


def test_loop_tuning_validation():
    with pytest.raises(ValueError, match="realtime_priority"):
        LoopTuning(realtime_priority=0)
    with pytest.raises(ValueError, match="realtime_priority"):
        LoopTuning(realtime_priority=100)
    with pytest.raises(ValueError, match="spin_s"):
        LoopTuning(spin_s=-1e-4)
    with pytest.raises(ValueError, match="cpus"):
        LoopTuning(cpus=())
    with pytest.raises(ValueError, match="shorter than the period"):
        ControlThread(lambda: False, 1e-3, tuning=LoopTuning(spin_s=2e-3))
    plain = LoopTuning.plain()
    assert plain.spin_s == 0 and plain.realtime_priority is None and not plain.freeze_gc


def _fail_setscheduler(*args, **kwargs):
    raise PermissionError(1, "Operation not permitted")


def test_fifo_request_refused_is_a_warning_once_and_the_loop_runs(monkeypatch, caplog):
    monkeypatch.setattr(os, "sched_setscheduler", _fail_setscheduler, raising=False)  # unprivileged user
    monkeypatch.setattr(rt_tuning, "_warned", set())
    caplog.set_level(logging.WARNING, logger="servo_app.loop.rt_tuning")
    threads = []
    for _ in range(2):
        n = [0]

        def step(n=n):
            n[0] += 1
            return n[0] < 10

        th = ControlThread(step, 1e-3, tuning=LoopTuning(realtime_priority=50))
        th.start()
        th.join(5.0)
        assert n[0] == 10 and th.error is None
        threads.append(th)
    for th in threads:
        assert th.scheduling is not None and not th.scheduling.realtime
        assert th.scheduling.requested["realtime_priority"] == 50
        assert any("not permitted" in w for w in th.scheduling.warnings)
    fifo_logs = [r for r in caplog.records if "SCHED_FIFO" in r.getMessage()]
    assert len(fifo_logs) == 1  # logged once per process, reported per thread


def _in_thread(fn):
    out = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as exc:  # surfaced to the test
            out["error"] = exc

    th = threading.Thread(target=run)
    th.start()
    th.join(5.0)
    if "error" in out:
        raise out["error"]
    return out["value"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling API")
def test_fifo_and_pinning_apply_to_the_calling_thread_only():
    before = (os.sched_getscheduler(0), sorted(os.sched_getaffinity(0)))
    cpu = max(os.sched_getaffinity(0))
    state = _in_thread(lambda: configure_current_thread(LoopTuning(realtime_priority=10, cpus=(cpu,))))
    assert state.cpus == [cpu]
    if state.warnings and any("SCHED_FIFO" in w for w in state.warnings):
        assert not state.realtime  # unprivileged here: refused, reported, normal scheduling
    else:
        assert state.realtime and state.policy == "SCHED_FIFO" and state.priority == 10
    assert (os.sched_getscheduler(0), sorted(os.sched_getaffinity(0))) == before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl timer slack")
def test_timer_slack_is_set_for_the_thread():
    def set_and_read():
        configure_current_thread(LoopTuning(timer_slack_ns=1000))
        return rt_tuning.get_timer_slack()

    before = rt_tuning.get_timer_slack()
    assert _in_thread(set_and_read) == 1000
    assert rt_tuning.get_timer_slack() == before  # this thread's slack is untouched


def test_gc_watch_freezes_for_the_run_and_times_collections():
    assert gc.get_freeze_count() == 0
    with GcWatch(freeze=True) as w:
        assert gc.get_freeze_count() > 0
        gc.collect(0)
        gc.collect(1)
    assert gc.get_freeze_count() == 0
    s = w.summary()
    assert s["freeze"] and s["frozen_objects"] > 0
    assert s["collections"][0] >= 1 and s["collections"][1] >= 1
    assert all(p >= 0 for p in s["pause_ms_max"])
    n_before = len(gc.callbacks)
    with GcWatch(freeze=False) as w2:
        assert gc.get_freeze_count() == 0
    assert len(gc.callbacks) == n_before and w2.summary()["frozen_objects"] == 0


def _image_phase_core_with_unreachable_goal(kind: str = "outside_workspace"):
    """A core in the image phase with a fused estimate whose goal the servo update finds outside
    the workspace (the pose of another object of the block's colour)."""
    from types import SimpleNamespace

    from servo_app.control import UnreachableGoal
    from servo_app.control.acquisition import AcquisitionParams, ImageAcquisition

    acq = ImageAcquisition(AcquisitionParams(handover_frames=3, blend_s=0.0), (0.08, 0.05, 0.04), 0.3)

    def update(q, t, estimate):
        raise UnreachableGoal(kind, f"{kind}: scripted")  # type: ignore[arg-type]

    servo = SimpleNamespace(
        acquisition=acq, ready=lambda estimate: estimate is not None, update=update, reset=lambda: None
    )
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    c = ControlCore(sm, servo, safety=SafetyParams(lost_frames=2, stale_frame_s=5.0))  # type: ignore[arg-type]
    requests: list = []
    c.exclude_blob = lambda reason, point: requests.append((reason, point))
    return c, acq, requests


def test_an_unreachable_goal_in_the_image_phase_excludes_the_blob_when_others_were_seen():
    from dataclasses import replace

    from servo_app.control.acquisition import AcquisitionPhase, CameraModel
    from servo_app.perception.types import BlobObservation

    blob = BlobObservation(600.0, 240.0, 8000, (560, 200, 639, 280), True, 0.28, 640, 480)
    cam = CameraModel(600.0, 600.0, 320.0, 240.0)
    for others, ends in ((2, False), (0, True)):
        c, acq, requests = _image_phase_core_with_unreachable_goal()
        r = replace(
            result(0.0, "reacquired"), blob=blob, camera=cam, T_base_camera=np.eye(4), other_blobs=others
        )
        c.apply(r, 0.0)
        assert acq.phase is AcquisitionPhase.IMAGE and c.estimate is not None
        c.tick(PANDA_Q_READY, 0.001)
        if ends:  # the only blob: the run ends as before, saying why
            assert c.end is EndReason.OUTSIDE_WORKSPACE and requests == []
            continue
        assert c.end is None and c.estimate is None and acq.p_base is None
        assert len(requests) == 1 and requests[0][0].startswith("outside_workspace")
        np.testing.assert_allclose(requests[0][1], np.zeros(3))  # the estimate's centre, base frame
        assert any("unreachable goal" in e.detail for e in c.events)
        # until the vision side confirms the exclusion, a new estimate of it is dropped, not re-requested
        c.apply(r, 0.033)
        c.tick(PANDA_Q_READY, 0.034)
        assert c.end is None and len(requests) == 1
        c.apply(replace(result(0.066, "partial"), blob_excluded=True, other_blobs=1), 0.066)
        assert not c._exclusion_pending
    # a goal beyond the arm's reach is a block too far, not another object: the run ends, others or not
    c, acq, requests = _image_phase_core_with_unreachable_goal("out_of_reach")
    c.apply(
        replace(result(0.0, "reacquired"), blob=blob, camera=cam, T_base_camera=np.eye(4), other_blobs=2), 0.0
    )
    c.tick(PANDA_Q_READY, 0.001)
    assert c.end is EndReason.OUT_OF_REACH and requests == []
