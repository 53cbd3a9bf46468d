"""MujocoRobot / MujocoCamera / MujocoAGV over one shared SimWorld: tracking, AGV, clocks."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers import registry
from drivers.errors import DriverError, FrameTimeout, LimitViolation, RobotError
from drivers.mujoco import world as world_module
from drivers.mujoco.agv import MujocoAGV
from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.robot import MujocoRobot
from drivers.mujoco.world import shared_world
from drivers.transforms import compose, invert
from tests.fakes.mujoco_context import mujoco_context as _ctx


def _profile(n: int) -> np.ndarray:
    """Smooth joint-velocity profile (rad/s), zero velocity/acceleration at both ends."""
    s = np.arange(1, n + 1)[:, None] / n
    amp = np.array([0.8, 0.6, 0.8, 0.8, 1.0, 1.0, 1.2])
    return amp * np.sin(np.pi * s) ** 2 * np.sin(2 * np.pi * s + np.arange(7))


def test_registry_resolves_the_mujoco_backends():
    assert registry.resolve("camera", "mujoco") is MujocoCamera
    assert registry.resolve("robot", "mujoco") is MujocoRobot
    assert registry.resolve("agv", "mujoco") is MujocoAGV


def test_velocity_tracking_of_a_smooth_profile():
    """Documented tolerance: |dq - dq_cmd| <= |dq_cmd_k - dq_cmd_k-1| + 2e-3 rad/s (one 1 ms sample
    of lag), and |q - integral of dq_cmd| <= 1.5e-3 rad."""
    prof = _profile(1500)
    with MujocoRobot(None, _ctx()) as robot:
        robot.activate()
        q_cmd = robot.state().q.copy()
        prev = np.zeros(7)
        worst_v, worst_q = 0.0, 0.0
        for dq in prof:
            robot.command_velocity(dq)
            q_cmd += dq * robot.control_period
            st = robot.state()
            worst_v = max(worst_v, float(np.max(np.abs(st.dq - dq) - np.abs(dq - prev))))
            worst_q = max(worst_q, float(np.max(np.abs(st.q - q_cmd))))
            prev = dq
        assert st.t == pytest.approx(1.5)
        robot.stop()
        assert np.abs(robot.state().dq).max() < 5e-3
    assert worst_v < 2e-3, f"velocity error beyond one sample of lag: {worst_v:.2e} rad/s"
    assert worst_q < 1.5e-3, f"position drift {worst_q:.2e} rad"


def test_libfranka_style_limit_errors_and_recovery():
    with MujocoRobot(None, _ctx()) as robot:
        robot.activate()
        with pytest.raises(LimitViolation, match="acceleration"):
            robot.command_velocity(np.full(7, 0.5))  # a 0.5 rad/s step in 1 ms
        assert robot.error() == "joint_motion_generator_velocity_discontinuity"
        with pytest.raises(RobotError):
            robot.command_velocity(np.zeros(7))
        robot.recover()
        assert robot.error() is None
        world = robot.world
        q = robot.state().q.copy()
        q[3] = -0.0698 - 1e-5  # at joint 4's upper limit
        world.set_arm_q(q + np.array([0, 0, 0, 2e-5, 0, 0, 0]))
        dq = np.zeros(7)
        dq[3] = 0.004
        with pytest.raises(LimitViolation, match="panda_joint4"):
            robot.command_velocity(dq)
        assert robot.error() == "joint_position_limits_violation"
        assert robot.state().error == "joint_position_limits_violation"
    with MujocoRobot(MujocoRobot.Params(discontinuity="off"), _ctx()) as robot:
        robot.activate()
        robot.command_velocity(np.full(7, 0.5))
        assert robot.error() is None


def test_agv_carries_the_block_along_a_commanded_path():
    ctx = _ctx(distractors={"enabled": False})
    with MujocoAGV(None, ctx) as agv:
        world = shared_world(ctx)
        T_agv_obj0 = compose(invert(world.truth.T_base_agv()), world.truth.T_base_object())
        legs = [(0.15, 0.0, 1.5), (0.1, 0.6, 2.0), (-0.1, -0.4, 1.0), (0.0, 0.0, 1.0)]
        x = y = th = v = w = 0.0
        dt = world.dt
        a = world.params.agv
        for vc, wc, dur in legs:
            agv.command(vc, wc)
            for _ in range(round(dur / dt)):
                world.step(1)
                v = min(max(vc, v - a.accel_max * dt), v + a.accel_max * dt)
                w = min(max(wc, w - a.alpha_max * dt), w + a.alpha_max * dt)
                x += v * np.cos(th) * dt
                y += v * np.sin(th) * dt
                th += w * dt
        odo = agv.odometry()
        assert np.hypot(odo.x, odo.y) > 0.3  # it really moved
        assert np.hypot(odo.x - x, odo.y - y) < 0.01 and abs(odo.theta - th) < 0.01
        assert abs(odo.v) < 1e-3 and abs(odo.omega) < 1e-3 and odo.t == pytest.approx(world.time)
        T_odom_agv = np.eye(4)
        T_odom_agv[:2, :2] = [[np.cos(odo.theta), -np.sin(odo.theta)], [np.sin(odo.theta), np.cos(odo.theta)]]
        T_odom_agv[:2, 3] = [odo.x, odo.y]
        assert np.allclose(world.truth.T_base_odom() @ T_odom_agv, world.truth.T_base_agv(), atol=1e-6)
        T_agv_obj = compose(invert(world.truth.T_base_agv()), world.truth.T_base_object())
        assert np.linalg.norm(T_agv_obj[:3, 3] - T_agv_obj0[:3, 3]) < 1e-3  # the block stayed on it
        cos = np.clip((np.trace(T_agv_obj0[:3, :3].T @ T_agv_obj[:3, :3]) - 1) / 2, -1, 1)
        assert np.degrees(np.arccos(cos)) < 0.5
        with pytest.raises(ValueError):
            agv.command(a.v_max * 2, 0.0)


def _run(seed: int, n: int = 400) -> tuple[np.ndarray, list]:
    ctx = _ctx(seed=seed)
    prof = _profile(n) * 0.3
    frames = []
    with MujocoRobot(None, ctx) as robot, MujocoCamera(None, ctx) as cam:
        robot.activate()
        for dq in prof:
            robot.command_velocity(dq)
            f = cam.latest()
            if f is not None:
                frames.append(f)
        q = robot.state().q
    return q, frames


def test_lockstep_is_deterministic_and_seeded():
    q1, f1 = _run(5)
    q2, f2 = _run(5)
    q3, f3 = _run(6)
    assert np.array_equal(q1, q2) and np.array_equal(q1, q3)  # physics does not depend on the seed
    assert [f.index for f in f1] == [f.index for f in f2] == list(range(len(f1)))
    assert len(f1) == 13  # steps to t = 0.4 s at 30 Hz: frames 0..12 (12/30 s = 0.4 s)
    for a, b in zip(f1, f2, strict=True):
        assert np.array_equal(a.color, b.color)
        assert np.array_equal(a.depth, b.depth, equal_nan=True)
        assert a.t_host == b.t_host
    assert not np.array_equal(f1[-1].color, f3[-1].color)


def test_lockstep_frame_schedule_read_and_latest():
    ctx = _ctx()
    with MujocoCamera(None, ctx) as cam, MujocoRobot(None, ctx) as robot:
        robot.activate()
        world = shared_world(ctx)
        f0 = cam.latest()
        assert f0 is None  # nothing captured before the first step
        times = []
        for _ in range(200):
            robot.command_velocity(np.zeros(7))
            f = cam.latest()
            if f is not None:
                times.append((f.index, f.t_device))
                assert cam.latest() is None  # each frame is returned once
        assert [i for i, _ in times] == list(range(7))  # t = 0.001 .. 0.2 s
        for i, t in times:
            assert i / 30 - 1e-9 <= t <= i / 30 + 1e-3 + 1e-9
        t_before = world.time
        f = cam.read()  # advances simulated time to the next capture
        assert f.index == 7 and world.time == pytest.approx(7 / 30, abs=1e-3) and world.time > t_before
        assert f.t_host == pytest.approx(world.now())
        with pytest.raises(FrameTimeout):
            cam.read(timeout=0.01)  # next frame is 33 ms away
        with pytest.raises(DriverError, match="already open"):
            MujocoCamera(None, ctx).open()


def test_cameras_intrinsics_mono_and_stereo_baseline():
    ctx = _ctx(basler={"mono": True})
    with (
        MujocoCamera(MujocoCamera.Params(camera="basler"), ctx) as basler,
        MujocoCamera(MujocoCamera.Params(camera="stereo_left", width=320, height=240), ctx) as left,
        MujocoCamera(MujocoCamera.Params(camera="stereo_right"), ctx) as right,
    ):
        fb, fl, fr = basler.read(), left.read(), right.read()
        world = shared_world(ctx)
        assert fb.is_mono and fb.color.shape == (494, 659) and fb.depth is None
        assert basler.intrinsics.fx == pytest.approx(0.006 / 7.4e-6)
        assert fl.color.shape == (240, 320, 3) and left.intrinsics.fx == pytest.approx(350.0)
        assert fr.color.shape == (480, 640, 3) and not basler.has_depth
        T_lr = compose(
            invert(world.truth.T_base_camera("stereo_left")), world.truth.T_base_camera("stereo_right")
        )
        assert np.allclose(T_lr[:3, 3], [0.0635, 0, 0], atol=1e-9) and np.allclose(T_lr[:3, :3], np.eye(3))


def test_frame_truth_matches_the_capture_instant():
    ctx = _ctx()
    with MujocoCamera(None, ctx) as cam, MujocoRobot(None, ctx) as robot:
        robot.activate()
        world = shared_world(ctx)
        for dq in _profile(100) * 0.2:
            robot.command_velocity(dq)
        f = cam.read()
        ft = world.truth.frame("sr300", f.index)
        assert ft.t == pytest.approx(f.t_device)
        assert np.allclose(ft.T_camera_object, world.truth.T_camera_object("sr300"), atol=1e-9)  # at rest now
        assert np.allclose(ft.T_base_camera, ft.T_base_flange @ world.truth.T_flange_camera(), atol=1e-9)


@pytest.mark.slow
def test_realtime_mode_tracks_the_wall_clock():
    ctx = _ctx(clock="realtime")
    with MujocoCamera(None, ctx) as cam, MujocoRobot(None, ctx) as robot:
        robot.activate()
        world = shared_world(ctx)
        t0, s0 = time.monotonic(), world.time
        frames = []
        # until the world has run 0.3 s of its own accord and delivered frames (a loaded machine may
        # take longer; the deadline only stops a hung world)
        while (world.time - s0 < 0.3 or len(frames) < 5) and time.monotonic() - t0 < 30.0:
            robot.command_velocity(np.zeros(7))
            f = cam.latest()
            if f is not None and (not frames or f.index != frames[-1].index):
                frames.append(f)
            time.sleep(0.002)
        frames.append(cam.read(timeout=5.0))
        wall, sim = time.monotonic() - t0, world.time - s0
        with pytest.raises(DriverError, match="lockstep"):
            world.step()
        lag = time.monotonic() - robot.state().t  # the state is stamped on the wall clock
        assert -0.01 <= lag < 1.0, lag  # generous: a loaded machine may deschedule the physics thread
    # simulated time advanced with no steps (lockstep would not have) and never ran ahead of the wall:
    # a world that lagged when the window opened catches up at most its allowed backlog inside it
    assert 0.3 <= sim <= 1.05 * wall + world_module._REALTIME_MAX_LAG + 0.01, (sim, wall)
    assert len(frames) >= 5
    idx = [f.index for f in frames]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    assert all(f.t_host <= time.monotonic() for f in frames)


def test_a_lagging_arm_ends_in_a_reflex():
    params = MujocoRobot.Params(discontinuity="off", reflex_threshold=0.005)
    with MujocoRobot(params, _ctx()) as robot:
        robot.activate()
        dq = np.zeros(7)
        dq[0] = 2.0  # a 2 rad/s step on joint 1: torque-limited (87 N m), it lags ~0.01 rad
        with pytest.raises(RobotError, match="joint_reflex"):
            for _ in range(200):
                robot.command_velocity(dq)
        assert robot.error() == "joint_reflex"
        robot.recover()
        robot.command_velocity(np.zeros(7))
        assert robot.error() is None
