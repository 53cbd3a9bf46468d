"""Real-time runner on the wall clock (mock devices), and perception in a child process."""

from __future__ import annotations

import functools

import numpy as np

from drivers.types import Frame, Intrinsics
from servo_app.config import parse_config
from servo_app.control import PandaKinematics, check_stream
from servo_app.devices import open_devices
from servo_app.loop.realtime import ProcessEstimator, run_realtime
from servo_app.loop.scene import make_scene
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.stages import hand_eye_from_config
from servo_app.loop.testing import FixedPoseEstimator, mock_config_data, with_updates
from servo_app.loop.truth_estimator import TruthEstimator


def test_realtime_run_on_the_wall_clock_tracks_and_stops_cleanly():
    data = with_updates(
        mock_config_data(),
        {
            "camera.params.clock": "wall",
            "robot.params.clock": "wall",
            "run.clock": "realtime",
            "servo.gain.lambda": 6.0,
            "servo.v_max": 0.5,
            "servo.omega_max": 1.0,
        },
    )
    cfg = parse_config(data, "<rt>")
    flag = StopFlag()
    with open_devices(cfg) as dev:
        scene = make_scene(dev, PandaKinematics(), hand_eye_from_config(cfg))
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
