"""Real-time runner on the wall clock (mock devices), and perception in a child process."""

from __future__ import annotations

import functools
import os
import signal
import sys
import time

import numpy as np
import pytest

from drivers.transforms import make_T
from drivers.types import Frame, Intrinsics
from servo_app.config import ConfigError, parse_config
from servo_app.control import PandaKinematics, check_stream
from servo_app.devices import open_devices
from servo_app.loop import rt_tuning
from servo_app.loop.realtime import ProcessEstimator, loop_tuning_from_config, run_realtime
from servo_app.loop.scene import make_scene
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.truth_estimator import TruthEstimator
from servo_app.loop.wiring import hand_eye
from servo_app.perception.types import ObjectPose, PoseQuality
from tests.fakes.configs import FixedPoseEstimator, mock_config_data, with_updates


def _refuse(*args, **kwargs):
    raise PermissionError(1, "Operation not permitted")


def test_realtime_run_on_the_wall_clock_tracks_and_stops_cleanly(monkeypatch):
    # FIFO requested on a machine that refuses it (an unprivileged user): warned, and the run goes on
    monkeypatch.setattr(os, "sched_setscheduler", _refuse, raising=False)
    data = with_updates(
        mock_config_data(),
        {
            "camera.params.clock": "wall",
            "robot.params.clock": "wall",
            "run.clock": "realtime",
            "servo.pbvs.gain": 6.0,
            "servo.mapping.v_max": 0.5,
            "servo.mapping.omega_max": 1.0,
            "run.realtime_priority": 70,
        },
    )
    cfg = parse_config(data, "<rt>")
    flag = StopFlag()
    with open_devices(cfg) as dev:
        scene = make_scene(dev, PandaKinematics(), hand_eye(cfg))
        est = TruthEstimator(scene.truth, delay_s=0.01)  # simulated processing time in the vision thread
        opts = RunOptions(
            estimator="truth",
            write_log=False,
            offset=(0.02, 0.0, -0.02, 0.0, 0.0, 4.0),
            max_time_s=1.5,
            vision_mode="thread",
            stop_on_converge=False,
        )
        session = ServoSession(cfg, dev, opts, estimator=est, scene=scene)
        s = run_realtime(session, stop_flag=flag)
        executed = dev.robot.history()
    samples = session.stream()
    assert s["clock"] == "realtime" and s["terminal"] == "max_time"
    assert s["iterations"] >= 10 and s["fused"] >= 10
    assert check_stream(samples, session.smoother.limits, session.smoother.dt) == []
    np.testing.assert_array_equal(executed.dq[executed.kind == "command"], samples)
    assert np.all(samples[-1] == 0.0)
    assert s["timing"]["control"]["cycles"] > 100 and s["timing"]["vision_frames"] >= 10
    sched = s["timing"]["control_scheduling"]
    assert sched["requested"]["realtime_priority"] == 70 and not sched["realtime"]
    assert any("SCHED_FIFO" in w for w in sched["warnings"])
    assert s["timing"]["gc"]["freeze"] and s["timing"]["gc"]["frozen_objects"] > 0
    # it moved towards the goal: the error shrank
    rows = session.log.rows
    assert rows[-1]["e_t"] < 0.5 * rows[0]["e_t"]


def test_process_estimator_round_trip():
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.02, 0.3]
    est = ProcessEstimator(functools.partial(FixedPoseEstimator, T))
    try:
        intr = Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24)
        frame = Frame(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32), intr, 7, 12.5)
        pose = est.estimate(frame)
        assert pose.found and pose.quality.inliers == 7 and pose.t_frame == 12.5
        np.testing.assert_array_equal(pose.T_camera_object, T)
        est.reset()
    finally:
        est.close()
    assert not est._proc.is_alive()


class DigestEstimator:
    """Test estimator (runs in the child): reports what it received, to check the frame transfer."""

    def __init__(self, sleep_first_s: float = 0.0) -> None:
        self.sleep_first_s = sleep_first_s
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def estimate(self, frame: Frame) -> ObjectPose:
        self.calls += 1
        if self.calls == 1 and self.sleep_first_s:
            time.sleep(self.sleep_first_s)
        T = np.eye(4)
        T[0, 3] = float(frame.color.astype(np.int64).sum())
        T[1, 3] = -1.0 if frame.depth is None else float(np.nansum(frame.depth.astype(np.float64)))
        T[2, 3] = float(frame.index)
        T[0, 0] = float(frame.color.flags.writeable and (frame.depth is None or frame.depth.flags.writeable))
        n_nan = 0 if frame.depth is None else int(np.isnan(frame.depth).sum())
        return ObjectPose(T, PoseQuality(found=True, inliers=n_nan), frame.t_host)


def _frame(rng, index, mono=False, depth=True, sliced=False):
    h, w = 24, 32
    intr = Intrinsics(50.0, 50.0, 15.5, 11.5, w, h)
    color = rng.integers(0, 256, size=(h, w) if mono else (h, w, 3), dtype=np.uint8)
    if sliced:  # a non-contiguous view (e.g. a crop of a wider buffer)
        color = np.ascontiguousarray(np.repeat(color, 2, axis=1))[:, ::2]
        assert not color.flags.c_contiguous
    d = None
    if depth:
        d = rng.uniform(0.2, 1.5, size=(h, w)).astype(np.float32)
        d[0, :3] = np.nan
    return Frame(color, d, intr, index, 100.0 + index, 7.0)


def test_process_estimator_transfers_frames_exactly():
    rng = np.random.default_rng(3)
    est = ProcessEstimator(DigestEstimator)
    try:
        for k, kw in enumerate(({}, {"mono": True, "depth": False}, {"sliced": True}, {})):
            f = _frame(rng, 10 + k, **kw)
            pose = est.estimate(f)
            assert pose.found and pose.t_frame == f.t_host
            T = pose.T_camera_object
            assert T[0, 3] == float(f.color.astype(np.int64).sum())
            expected_depth = -1.0 if f.depth is None else float(np.nansum(f.depth.astype(np.float64)))
            assert T[1, 3] == pytest.approx(expected_depth, rel=1e-12)
            assert T[2, 3] == f.index and T[0, 0] == 1.0  # writable arrays in the child
            assert pose.quality.inliers == (3 if f.depth is not None else 0)  # the NaNs arrived as NaN
    finally:
        est.close()


def test_process_estimator_drops_the_late_answer_to_a_timed_out_request():
    rng = np.random.default_rng(4)
    est = ProcessEstimator(functools.partial(DigestEstimator, sleep_first_s=0.8), timeout_s=0.3)
    try:
        first = est.estimate(_frame(rng, 1))
        assert not first.found and "no answer" in first.quality.reason
        est.timeout_s = 5.0
        second = est.estimate(_frame(rng, 2))
        assert second.found and second.T_camera_object[2, 3] == 2.0  # not frame 1's late answer
    finally:
        est.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux CPU affinity")
def test_process_estimator_pins_every_thread_of_the_child():
    cpu = min(os.sched_getaffinity(0))
    est = ProcessEstimator(DigestEstimator)
    try:
        assert est.set_cpus([cpu]) == [cpu]
        for tid in os.listdir(f"/proc/{est.pid}/task"):
            assert os.sched_getaffinity(int(tid)) == {cpu}
        assert est.estimate(_frame(np.random.default_rng(5), 3)).found  # still works when pinned
    finally:
        est.close()
    assert est.set_cpus([cpu]) is None  # the process is gone: reported, not raised


def test_loop_tuning_from_config_and_validation():
    cfg = parse_config(mock_config_data(), "<t>")
    t = loop_tuning_from_config(cfg)
    assert t.realtime_priority is None and t.cpus is None and t.spin_s == cfg.run.control_spin_s > 0
    cfg = parse_config(
        with_updates(
            mock_config_data(),
            {
                "run.realtime_priority": 80,
                "run.control_cpu": 1,
                "run.control_spin_s": 0.0,
                "run.freeze_gc": False,
            },
        ),
        "<t>",
    )
    t = loop_tuning_from_config(cfg)
    assert (t.realtime_priority, t.cpus, t.spin_s, t.freeze_gc) == (80, (1,), 0.0, False)
    for key, bad in (
        ("run.realtime_priority", 0),
        ("run.realtime_priority", 100),
        ("run.control_spin_s", 1e-3),
    ):
        with pytest.raises(ConfigError, match=key.split(".")[1]):
            parse_config(with_updates(mock_config_data(), {key: bad}), "<t>")
    assert rt_tuning.LoopTuning().as_dict()["spin_s"] == type(cfg.run).model_fields["control_spin_s"].default


def test_a_killed_perception_process_is_seen_dead_and_restarted():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.3]
    est = ProcessEstimator(functools.partial(FixedPoseEstimator, T))
    frame = _frame(np.random.default_rng(6), 1)
    try:
        first = est.pid
        assert est.alive and est.exitcode is None and est.estimate(frame).found
        os.kill(first, signal.SIGKILL)
        est._proc.join(30.0)
        assert not est.alive and est.exitcode == -signal.SIGKILL
        gone = est.estimate(frame)
        assert not gone.found and "perception process is gone" in gone.quality.reason
        est.restart()
        assert est.alive and est.pid != first and est.estimate(frame).found
    finally:
        est.close()
    assert not est.alive


def test_the_perception_process_ignores_ctrl_c():
    est = ProcessEstimator(DigestEstimator)
    try:
        os.kill(est.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole process group
        assert est.estimate(_frame(np.random.default_rng(7), 2)).found and est.alive
    finally:
        est.close()


def _wall_clock_config(**updates):
    data = with_updates(
        mock_config_data(),
        {
            "camera.params.clock": "wall",
            "robot.params.clock": "wall",
            "run.clock": "realtime",
            "servo.pbvs.gain": 3.0,
            **updates,
        },
    )
    return parse_config(data, "<rt>")


@pytest.mark.slow
def test_realtime_run_restarts_a_killed_perception_process_and_servos_on():
    cfg = _wall_clock_config()
    T = cfg.servo.T_cdes_object @ make_T(np.eye(3), [0.005, 0.0, 0.0])  # a constant 5 mm error
    est = ProcessEstimator(functools.partial(FixedPoseEstimator, T))
    flag = StopFlag()
    seen: dict = {}

    def on_tick(session, t):  # the control thread: count, kill once, stop once poses are back
        core = session.core
        if "killed" not in seen and core.counters.fused >= 5:
            seen["killed"] = core.counters.fused
            os.kill(est.pid, signal.SIGKILL)
        elif (
            "killed" in seen and session.recovery.restarts == 1 and core.counters.fused >= seen["killed"] + 5
        ):
            flag.request("test: poses are back")

    try:
        with open_devices(cfg) as dev:
            opts = RunOptions(write_log=False, offset=None, max_time_s=120.0, feed_forward=False)
            session = ServoSession(cfg, dev, opts, estimator=est)
            s = run_realtime(session, stop_flag=flag, on_tick=on_tick)
    finally:
        est.close()
    assert s["terminal"] == "signal: test: poses are back", (s["terminal"], s["stops"])
    assert s["perception_process"]["deaths"] == 1 and s["perception_process"]["restarts"] == 1
    restart = [e for e in session.core.events if e.kind == "perception_restart"]
    assert len(restart) == 1 and "exit code -9" in restart[0].detail
    samples = session.stream()
    assert check_stream(samples, session.smoother.limits, session.smoother.dt) == []
    assert np.all(samples[-1] == 0.0)


def test_realtime_run_holds_the_arm_while_the_agv_link_is_down():
    cfg = _wall_clock_config(
        agv={"backend": "mock", "params": {"clock": "wall", "faults": {"link_loss": [{"start": 0.0}]}}}
    )
    with open_devices(cfg) as dev:
        scene = make_scene(dev, PandaKinematics(), hand_eye(cfg))
        opts = RunOptions(
            estimator="truth",
            write_log=False,
            offset=(0.02, 0.0, -0.02, 0.0, 0.0, 4.0),
            max_time_s=4.0,  # time for the link watch to notice on a loaded machine
            vision_mode="thread",
        )
        session = ServoSession(cfg, dev, opts, estimator=TruthEstimator(scene.truth), scene=scene)
        s = run_realtime(session)
    assert s["terminal"] == "max_time"
    stops = [e for e in s["stops"] if e["kind"] == "stop"]
    assert stops and stops[0]["reason"].startswith("agv_link: AGV link lost"), s["stops"]
    assert s["agv_status"]["link_losses"] == 1 and not s["agv_status"]["last"]["link_ok"]
    assert s["resumes"] == 0 and np.all(session.stream()[-1] == 0.0)


def test_ctrl_c_while_the_perception_process_starts_does_not_kill_it():
    import multiprocessing as mp
    import threading

    hit: list[int] = []
    stop = threading.Event()

    def interrupt_children():  # a terminal's Ctrl-C, while the child is still importing
        while not stop.is_set():
            for child in mp.active_children():
                if child.name == "perception" and child.pid not in hit:
                    os.kill(child.pid, signal.SIGINT)
                    hit.append(child.pid)
            time.sleep(0.001)

    t = threading.Thread(target=interrupt_children, daemon=True)
    t.start()
    try:
        est = ProcessEstimator(DigestEstimator)
    finally:
        stop.set()
        t.join(5.0)
    try:
        assert hit == [est.pid] and est.alive
        assert est.estimate(_frame(np.random.default_rng(8), 3)).found
    finally:
        est.close()
