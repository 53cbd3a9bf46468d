"""Deterministic single-thread driver on the simulation clock (MuJoCo lockstep or the mock clock).

One loop iteration = one control period (1 ms)::

    results whose simulated latency has elapsed -> core.apply (and the log)
    stop requests (signal flag, max time, hooks); the AGV's status when due
    dq = core.tick(q, t);  robot.command_velocity(dq)       # advances the sim clock by 1 ms
    scene.sync(t); frame = camera.latest()                  # frames appear at the camera rate
    if the (simulated) vision worker is free: process the newest frame now (wall time is free),
        its result becomes visible ``vision_latency_s`` of sim time later;
        a dead perception process is restarted (or the run ends, see ``recovery``)

So the 1 kHz stream is never delayed by vision in sim time, whatever the
perception costs in wall time: a frame captured at t is applied at
t + latency, frames that arrive while the worker is "busy" are skipped (one
slot, newest wins), exactly like a worker thread that always takes the newest
frame. With ``latency_from_wall`` the latency of each frame is the measured
wall time of its processing instead (not deterministic). Same config + same
seed -> identical runs.

Failures end in a jerk-limited stop too: a ``KeyboardInterrupt`` (no signal
handler installed) is a stop request like a handled Ctrl-C, and the loop goes on
until the arm is at rest; an exception in any stage of the loop is an
``INTERNAL_ERROR`` terminal stop finished on the smoother alone
(:meth:`~servo_app.loop.control_thread.ControlCore.brake_tick`), after which the
record is written and the summary returned (``SystemExit`` and the like are
re-raised after that).
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from drivers.errors import DriverError, RobotError
from servo_app.control import SmootherMode
from servo_app.loop.session import ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.status import EndReason

Hook = Callable[[ServoSession, float], None]

#: Extra sim time after a terminal stop before the driver gives up waiting for rest (s).
_STOP_GRACE_S = 5.0

log = logging.getLogger(__name__)


def run_lockstep(
    session: ServoSession, *, stop_flag: StopFlag | None = None, hooks: Sequence[Hook] = ()
) -> dict:
    """Run ``session`` to completion on the sim clock; returns the summary (see ``ServoSession.finish``).

    ``hooks`` are called every tick with ``(session, t - t0)`` (tests use them to inject events).
    """
    return _Lockstep(session, stop_flag or StopFlag(), hooks).run()


class _Lockstep:
    """The state of one lockstep run (see the module docstring); times in s on the sim clock."""

    def __init__(self, session: ServoSession, flag: StopFlag, hooks: Sequence[Hook]) -> None:
        self.s = session
        self.flag = flag
        self.hooks = tuple(hooks)
        self.st = session.devices.robot.state()
        session.t0 = self.t0 = self.st.t
        self.t_end = self.t0 + session.max_time
        self.in_flight: collections.deque[tuple[float, Any]] = collections.deque()
        self.pending: tuple[Any, float, np.ndarray] | None = None
        self.busy_until = -1.0
        self.wall0 = time.perf_counter()
        self.vision_wall = 0.0
        self.motion_started = session.options.target != "moving"
        self.active = False
        self.t_last_frame = self.t0
        self.silent_reported = False

    # -- the run ------------------------------------------------------------------------------
    def run(self) -> dict:
        try:
            self.s.devices.robot.activate()  # from here on the arm may move
            self.active = True
            self._until_done()
        except Exception as exc:
            self._abort(exc)
        except BaseException as exc:  # SystemExit...: stop and record first
            self._abort(exc)
            self._close()
            raise
        return self._close()

    def _until_done(self) -> None:
        while True:
            try:
                while self._step():
                    pass
                return
            except KeyboardInterrupt:  # no handler installed: the same stop as a handled Ctrl-C
                self.flag.request("KeyboardInterrupt")

    def _step(self) -> bool:
        """One control period; False when the run is over."""
        s, core = self.s, self.s.core
        t, q = self.st.t, self.st.q
        self._deliver_results(t, q)
        for hook in self.hooks:
            hook(s, t - self.t0)
        self._start_target_motion(t)
        self._stop_requests(t)
        s.poll_agv(t)
        if core.done or t >= self.t_end + _STOP_GRACE_S:
            return False
        if not self._command(core.tick(q, t), t):
            return False
        self.st = s.devices.robot.state()
        s.scene.sync(self.st.t)
        self._poll_camera()
        self._vision_step()
        return True

    # -- the parts of a period --------------------------------------------------------------
    def _deliver_results(self, t: float, q: np.ndarray) -> None:
        """Apply (and log) the vision results whose simulated latency has elapsed at ``t``."""
        while self.in_flight and self.in_flight[0][0] <= t + 1e-9:
            _, res = self.in_flight.popleft()
            self.s.core.apply(res, t)
            self.s.record_result(res, t, q)

    def _start_target_motion(self, t: float) -> None:
        o = self.s.options
        if not self.motion_started and t - self.t0 >= o.target_start_s:
            self.s.scene.start_target_motion(o.target_speed)
            self.motion_started = True

    def _stop_requests(self, t: float) -> None:
        core = self.s.core
        if self.flag.requested:
            core.request_stop(self.flag.reason, t, self.flag.detail)
        if t >= self.t_end:
            core.request_stop(EndReason.MAX_TIME, t)

    def _command(self, dq: np.ndarray, t: float) -> bool:
        """Send one sample (and keep it); False when the arm refused it (its reflex stops it)."""
        try:
            self.s.devices.robot.command_velocity(dq)
        except (RobotError, DriverError) as exc:
            self.s.core.on_robot_error(f"{type(exc).__name__}: {exc}", t)
            return False
        if self.s.options.record_samples:
            self.s.samples.append(dq)
        return True

    def _poll_camera(self) -> None:
        s, st = self.s, self.st
        try:
            frame = s.devices.camera.latest()
        except DriverError as exc:
            s.core.on_camera_error(f"{type(exc).__name__}: {exc}", st.t)
            return
        if frame is None:
            self._check_silence(st.t)
            return
        self.t_last_frame, self.silent_reported = st.t, False
        s.core.on_camera_ok(st.t)
        s.remember_truth(frame.index, frame)
        self.pending = (frame, st.t, st.q)

    def _check_silence(self, t: float) -> None:
        """A camera that delivers nothing (and raises nothing) for ``camera_loss_s`` is a failing one."""
        silence = t - self.t_last_frame
        if not self.silent_reported and silence > self.s.camera_loss_s:
            self.silent_reported = True
            self.s.core.on_camera_error(f"camera silent: no frame for {silence:.2f} s", t)

    def _vision_step(self) -> None:
        """Process the newest frame if the simulated worker is free; its result is due later."""
        if self.pending is None or self.st.t < self.busy_until - 1e-9:
            return
        s = self.s
        frame, t_frame, q_frame = self.pending
        self.pending = None
        w0 = time.perf_counter()
        res = s.worker.process(frame, q_frame, t_frame)
        dt_wall = time.perf_counter() - w0
        s.record_frame(frame, q_frame, t_frame, res)
        s.view_frame(frame, q_frame, t_frame, res)
        self.vision_wall += dt_wall
        s.recovery.check()  # a dead perception process: restart it, or end the run
        latency = dt_wall if s.options.latency_from_wall else s.options.vision_latency_s
        self.busy_until = t_frame + latency
        self.in_flight.append((self.busy_until, res))

    # -- failures and the end ---------------------------------------------------------------
    def _abort(self, exc: BaseException) -> None:
        """An exception escaped a stage: terminal stop, finished on the smoother alone."""
        s = self.s
        log.error("servo loop: %s: %s; stopping the arm", type(exc).__name__, exc, exc_info=exc)
        s.notes.append(f"aborted by {type(exc).__name__}: {exc}")
        s.core.request_stop(EndReason.INTERNAL_ERROR, self.st.t, f"{type(exc).__name__}: {exc}")
        if self.active:
            self._brake()

    def _brake(self) -> None:
        """Command the smoother's jerk-limited deceleration until rest (at most ``_STOP_GRACE_S``)."""
        s, core = self.s, self.s.core
        deadline = self.st.t + _STOP_GRACE_S
        try:
            while (
                not core.robot_failed
                and core.smoother.mode is not SmootherMode.STOPPED
                and self.st.t < deadline
            ):
                if not self._command(core.brake_tick(self.st.q), self.st.t):
                    return
                self.st = s.devices.robot.state()
        except Exception as exc:  # the backend's own stop (deactivate) is what is left
            s.notes.append(f"braking after the failure raised {type(exc).__name__}: {exc}")

    def _close(self) -> dict:
        s = self.s
        s.deactivate_robot()
        _finalize(s, self.t0, self.wall0, self.vision_wall)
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
