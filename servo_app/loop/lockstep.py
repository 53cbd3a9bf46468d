"""Deterministic single-thread driver on the simulation clock (MuJoCo lockstep or the mock clock).

One loop iteration = one control period (1 ms)::

    results whose simulated latency has elapsed -> core.apply (and the log)
    stop requests (signal flag, max time, hooks)
    dq = core.tick(q, t);  robot.command_velocity(dq)       # advances the sim clock by 1 ms
    scene.sync(t); frame = camera.latest()                  # frames appear at the camera rate
    if the (simulated) vision worker is free: process the newest frame now (wall time is free),
        its result becomes visible ``vision_latency_s`` of sim time later

So the 1 kHz stream is never delayed by vision in sim time, whatever the
perception costs in wall time: a frame captured at t is applied at
t + latency, frames that arrive while the worker is "busy" are skipped (one
slot, newest wins), exactly like a worker thread that always takes the newest
frame. With ``latency_from_wall`` the latency of each frame is the measured
wall time of its processing instead (not deterministic). Same config + same
seed -> identical runs.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Sequence

from drivers.errors import DriverError, RobotError
from servo_app.loop.session import ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.status import EndReason

Hook = Callable[[ServoSession, float], None]

#: Extra sim time after a terminal stop before the driver gives up waiting for rest (s).
_STOP_GRACE_S = 5.0


def run_lockstep(
    session: ServoSession, *, stop_flag: StopFlag | None = None, hooks: Sequence[Hook] = ()
) -> dict:
    """Run ``session`` to completion on the sim clock; returns the summary (see ``ServoSession.finish``).

    ``hooks`` are called every tick with ``(session, t - t0)`` (tests use them to inject events).
    """
    s = session
    robot, camera, core, worker = s.devices.robot, s.devices.camera, s.core, s.worker
    o = s.options
    flag = stop_flag or StopFlag()
    st = robot.state()
    s.t0 = t0 = st.t
    t_end = t0 + s.max_time
    in_flight: collections.deque = collections.deque()
    pending = None
    busy_until = -1.0
    wall0 = time.perf_counter()
    vision_wall = 0.0
    motion_started = o.target != "moving"
    try:
        robot.activate()  # from here on the arm may move
        while True:
            t, q = st.t, st.q
            while in_flight and in_flight[0][0] <= t + 1e-9:
                _, res = in_flight.popleft()
                core.apply(res, t)
                s.record_result(res, t, q)
            for hook in hooks:
                hook(s, t - t0)
            if not motion_started and t - t0 >= o.target_start_s:
                s.scene.start_target_motion(o.target_speed)
                motion_started = True
            if flag.requested:
                core.request_stop(flag.reason, t, flag.detail)
            if t >= t_end:
                core.request_stop(EndReason.MAX_TIME, t)
            if core.done or t >= t_end + _STOP_GRACE_S:
                break
            dq = core.tick(q, t)
            try:
                robot.command_velocity(dq)
            except (RobotError, DriverError) as exc:
                core.on_robot_error(f"{type(exc).__name__}: {exc}", t)
                break
            if o.record_samples:
                s.samples.append(dq)
            st = robot.state()
            s.scene.sync(st.t)
            try:
                frame = camera.latest()
            except DriverError as exc:
                core.on_camera_error(f"{type(exc).__name__}: {exc}", st.t)
                frame = None
            if frame is not None:
                core.on_camera_ok(st.t)
                s.remember_truth(frame.index, frame)
                pending = (frame, st.t, st.q)
            if pending is not None and st.t >= busy_until - 1e-9:
                frame, t_frame, q_frame = pending
                pending = None
                w0 = time.perf_counter()
                res = worker.process(frame, q_frame, t_frame)
                dt_wall = time.perf_counter() - w0
                vision_wall += dt_wall
                latency = dt_wall if o.latency_from_wall else o.vision_latency_s
                busy_until = t_frame + latency
                in_flight.append((busy_until, res))
    except BaseException as exc:  # Ctrl-C twice, a bug: still write what was recorded
        s.notes.append(f"aborted by {type(exc).__name__}: {exc}")
        s.deactivate_robot()
        _finalize(s, t0, wall0, vision_wall)
        s.finish("lockstep")
        raise
    s.deactivate_robot()
    _finalize(s, t0, wall0, vision_wall)
    return s.finish("lockstep")


def _finalize(s: ServoSession, t0: float, wall0: float, vision_wall: float) -> None:
    core = s.core
    try:
        s.t_end = s.devices.robot.state().t
    except DriverError:
        s.t_end = t0
    if s.options.target == "moving":
        try:
            s.scene.stop_target_motion()
        except DriverError as exc:
            s.notes.append(f"stopping the target failed: {exc}")
    wall = time.perf_counter() - wall0
    sim = s.t_end - t0
    s.timing = {
        "wall_s": round(wall, 3),
        "sim_s": round(sim, 4),
        "realtime_factor": round(sim / wall, 3) if wall > 0 else None,
        "vision_wall_s": round(vision_wall, 3),
        "ticks": core.counters.ticks,
        "servo_updates": core.counters.servo_updates,
    }
