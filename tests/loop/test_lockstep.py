"""Servo loop scenarios on the mock backends (lockstep, sim clock).

Every scenario asserts the limits on EVERY 1 ms command sample (check_stream),
the stop/resume behaviour and the outcome. The pose comes from the mock
scene's ground truth (TruthEstimator), optionally with scripted faults.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from drivers.transforms import make_T
from servo_app.config import parse_config
from servo_app.control import PandaKinematics, check_stream
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.scene import make_scene
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.signals import StopFlag, handle_signals
from servo_app.loop.truth_estimator import ScriptedEstimator, TruthEstimator
from servo_app.loop.wiring import hand_eye
from tests.fakes.configs import mock_config_data, with_updates

OFFSET = (0.03, -0.02, -0.04, 3.0, -4.0, 8.0)
FAST = {"servo.pbvs.gain": 6.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}


def run_mock(
    *,
    updates: dict | None = None,
    wrap=None,
    hooks=(),
    flag: StopFlag | None = None,
    **options,
):
    """One lockstep run; returns (session, summary). ``wrap(truth_estimator) -> estimator``."""
    cfg = parse_config(with_updates(mock_config_data(), {**FAST, **(updates or {})}), "<test>")
    opts = {"estimator": "truth", "write_log": False, "offset": OFFSET, "max_time_s": 3.0, **options}
    with open_devices(cfg) as dev:
        kin = PandaKinematics()
        scene = make_scene(dev, kin, hand_eye(cfg))
        est = TruthEstimator(scene.truth)
        est = wrap(est) if wrap is not None else est
        session = ServoSession(cfg, dev, RunOptions(**opts), estimator=est, scene=scene)
        summary = run_lockstep(session, hooks=hooks, stop_flag=flag)
        session.robot_history = dev.robot.history()
        session.robot_error = dev.robot.error()
    return session, summary


def assert_stream_ok(session: ServoSession) -> np.ndarray:
    samples = session.stream()
    assert len(samples) > 100
    assert check_stream(samples, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []
    # what the arm executed is the same stream (nothing else was sent)
    executed = session.robot_history.dq[session.robot_history.kind == "command"]
    np.testing.assert_array_equal(executed, samples[: len(executed)])
    return samples


def kinds(summary: dict) -> list[tuple[str, str]]:
    return [(s["kind"], s["reason"].split(":")[0]) for s in summary["stops"]]


def test_nominal_converges_within_tolerance_and_limits():
    session, s = run_mock()
    samples = assert_stream_ok(session)
    assert s["converged"] and s["terminal"] == "converged"
    assert s["final_true_error"]["t_mm"] <= 0.5 and s["final_true_error"]["r_deg"] <= 0.5
    assert s["stops"] == [{"t": pytest.approx(s["stops"][0]["t"]), "kind": "terminal", "reason": "converged"}]
    assert np.all(samples[-1] == 0.0)  # ended at rest
    assert s["time_to_converge_s"] < 2.0


def test_target_lost_stops_jerk_limited_then_resumes():
    session, s = run_mock(wrap=lambda e: ScriptedEstimator(e, lost=range(8, 20)))
    samples = assert_stream_ok(session)
    k = kinds(s)
    assert ("stop", "lost") in k and ("resume", "target reacquired; law restarted") in k
    assert s["converged"]
    stop_k = round(1000 * next(x["t"] for x in s["stops"] if x["kind"] == "stop"))
    resume_k = round(1000 * next(x["t"] for x in s["stops"] if x["kind"] == "resume"))
    assert np.abs(samples[stop_k]).max() > 1e-3  # it was moving: the stop is a deceleration
    at_rest = np.flatnonzero(np.all(samples[stop_k:resume_k] == 0.0, axis=1))
    assert at_rest.size > 100 and at_rest[0] < 150  # at rest within 150 ms, then held until the resume
    assert np.all(samples[stop_k + at_rest[0] : resume_k] == 0.0)


def test_stale_frame_stops_and_resumes_when_frames_return():
    session, s = run_mock(updates={"camera.params.faults": {"drop_frames": list(range(10, 20))}})
    assert_stream_ok(session)
    k = kinds(s)
    assert ("stop", "stale") in k and ("resume", "target reacquired; law restarted") in k
    assert s["converged"]


def test_one_frame_pose_jump_is_rejected_and_tracking_resumes():
    jump = make_T(np.eye(3), [0.08, 0.0, 0.0])
    session, s = run_mock(wrap=lambda e: ScriptedEstimator(e, jumps={10: jump}))
    assert_stream_ok(session)
    assert ("stop", "jump") in kinds(s)
    assert s["converged"] and s["final_true_error"]["t_mm"] <= 0.5  # the outlier was never fused


def test_persistent_pose_jump_reacquires_the_new_pose():
    jump = make_T(np.eye(3), [0.0, 0.06, 0.0])
    session, s = run_mock(wrap=lambda e: ScriptedEstimator(e, jumps={10: jump}, persistent=True))
    assert_stream_ok(session)
    assert ("stop", "jump") in kinds(s)
    statuses = [r["status"] for r in session.log.rows]
    assert "jump" in statuses and statuses.count("reacquired") >= 2  # start + re-acquisition
    assert s["converged"]  # onto the (scripted) new pose: measured error within tolerance
    assert s["final_error"]["t_mm"] <= 0.5


def test_camera_disconnect_is_a_recoverable_device_stop():
    def hook(sess, t):
        cam = sess.devices.camera
        if 0.25 <= t < 0.251:
            cam.faults.disconnect()
        if 0.55 <= t < 0.551:
            cam.faults.reconnect()

    session, s = run_mock(hooks=[hook])
    assert_stream_ok(session)
    k = kinds(s)
    assert ("stop", "camera") in k and ("resume", "target reacquired; law restarted") in k
    assert s["converged"]


def test_robot_error_ends_the_run_and_the_stream_up_to_it_is_valid():
    faults = {"errors": [{"name": "communication_constraints_violation", "at_command": 300}]}
    session, s = run_mock(updates={"robot.params.faults": faults})
    samples = assert_stream_ok(session)
    assert s["terminal"].startswith("robot_error") and not s["converged"]
    assert len(samples) == 300 and session.robot_error == "communication_constraints_violation"


def test_stop_flag_is_a_jerk_limited_terminal_stop():
    flag = StopFlag()

    def hook(sess, t):
        if t >= 0.3:
            flag.request("SIGINT")

    session, s = run_mock(hooks=[hook], flag=flag)
    samples = assert_stream_ok(session)
    assert s["terminal"] == "signal: SIGINT" and not s["converged"]
    assert np.abs(samples[299]).max() > 1e-3 and np.all(samples[-1] == 0.0)
    assert len(samples) < 300 + 400  # came to rest shortly after the request
    assert len(session.log.rows) >= 8  # the record so far is kept


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_real_signals_go_through_the_handler(signum):
    flag = StopFlag()
    before = signal.getsignal(signum)

    def hook(sess, t):
        if 0.2 <= t < 0.201:
            os.kill(os.getpid(), signum)

    with handle_signals(flag):
        session, s = run_mock(hooks=[hook], flag=flag)
    assert s["terminal"] == f"signal: {signal.Signals(signum).name}"
    assert_stream_ok(session)
    assert signal.getsignal(signum) is before  # handler restored


def test_max_time_stops_at_rest():
    session, s = run_mock(max_time_s=0.4)
    samples = assert_stream_ok(session)
    assert s["terminal"] == "max_time" and np.all(samples[-1] == 0.0)


def test_per_frame_classic_mode_converges():
    session, s = run_mock(servo_update="per_frame", max_time_s=4.0)
    assert_stream_ok(session)
    assert s["converged"]


def test_runs_are_deterministic():
    a, _ = run_mock(max_time_s=0.5)
    b, _ = run_mock(max_time_s=0.5)
    np.testing.assert_array_equal(a.stream(), b.stream())


@pytest.mark.parametrize("feed_forward", [True, False])
def test_moving_target_tracking(feed_forward):
    session, _ = run_mock(
        offset=(0.0,) * 6,
        target="moving",
        target_speed=0.05,
        target_start_s=0.2,
        feed_forward=feed_forward,
        max_time_s=2.5,
        updates={"servo.pbvs.gain": 3.0},
    )
    assert_stream_ok(session)
    rows = [r for r in session.log.rows if r["t"] >= 1.5]
    err = np.mean([r["true_e_t"] for r in rows])
    if feed_forward:
        assert err < 2e-3, err
    else:
        assert 0.01 < err < 0.03, err  # lag ≈ v/λ = 17 mm for a P law


def test_the_log_has_the_capped_twist_beside_the_raw_one():
    session, _ = run_mock(
        max_time_s=0.5, updates={"servo.mapping.v_max": 0.02, "servo.mapping.omega_max": 0.05}
    )
    rows = [r for r in session.log.rows if r.get("v_cap_x") is not None and r["t"] > 0.2]
    assert rows
    raw = np.array([[r[k] for k in ("v_x", "v_y", "v_z")] for r in rows])
    capped = np.array([[r[k] for k in ("v_cap_x", "v_cap_y", "v_cap_z")] for r in rows])
    assert np.linalg.norm(capped, axis=1).max() <= 0.02 + 1e-9
    assert np.linalg.norm(raw, axis=1).max() > 0.03  # the law asked for more: the cap acted
    k = np.linalg.norm(capped, axis=1) / np.linalg.norm(raw, axis=1)
    np.testing.assert_allclose(capped, raw * k[:, None], atol=1e-12)  # same direction, scaled
