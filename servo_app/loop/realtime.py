"""Real-time runner (hardware, or the MuJoCo/mock backends on the wall clock).

Threads of one run:

* **control** (:class:`~servo_app.loop.control_thread.ControlThread`, 1 kHz):
  read the joint state, apply the vision results that arrived (a lock-free
  mailbox), stop requests, ``ControlCore.tick``, ``robot.command_velocity``.
  Paced by absolute wall-clock deadlines (the Franka backends run their own
  robot-clocked loop and bridge the two clocks with a short queue);
* **vision**: newest frame -> :class:`~servo_app.loop.vision.VisionWorker` ->
  mailbox. The joint positions at the frame's capture time come from a short
  history the control thread keeps;
* **perception process** (``vision_mode: process``, the default): the
  perception pipeline itself runs in a child process
  (:class:`ProcessEstimator`); the vision thread only ships the frame and
  waits on a pipe, i.e. it does not hold the GIL while the pose is computed;
* the **main thread** supervises: writes the log rows, prints progress,
  turns Ctrl-C/SIGTERM into a stop request.

Threads or a process? The 1 kHz loop itself must be a thread of the process
that owns the robot connection (it reads the state every cycle). The cost of
a cycle (servo update + smoother step) is measured by ``bench servo``; what
disturbs its period is the GIL: a perception pipeline running Python code in
a thread of the same process holds the GIL for up to the switch interval at a
time, and numpy/OpenCV/Open3D calls that do not release it block the control
thread for their whole duration. ``bench servo`` measures the period jitter
of the 1 kHz loop with perception at camera rate in a thread and in a
process; its result (see the benchmark JSON / the report) is why perception
runs in its own process by default on hardware. The switch interval is lowered
to 0.2 ms for the run in both modes.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.errors import DriverError, RobotError
from drivers.types import Frame
from servo_app.config import AppConfig, dump_config, parse_config
from servo_app.loop.control_thread import ControlThread, Mailbox
from servo_app.loop.session import ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.stages import PoseEstimator, estimator_from_config
from servo_app.perception.types import ObjectPose, PoseQuality

#: GIL switch interval while a real-time run is active (s).
SWITCH_INTERVAL_S = 2e-4


# =============================================================================================
# Perception in a child process
# =============================================================================================
def build_estimator(config_data: dict, source: str, pipeline: str | None) -> PoseEstimator:
    """Estimator factory used in the child process (the config travels as plain data)."""
    cfg = parse_config(config_data, source)
    return estimator_from_config(cfg, pipeline)


def estimator_factory(cfg: AppConfig, pipeline: str | None = None) -> Callable[[], PoseEstimator]:
    """A picklable factory of the configured estimator (for :class:`ProcessEstimator`)."""
    return functools.partial(build_estimator, dump_config(cfg), cfg.source, pipeline)


def _child_main(conn: Any, factory: Callable[[], PoseEstimator], nice: int, threads: int | None) -> None:
    # Lower priority and (optionally) single-threaded numerics, set before the perception
    # libraries are imported: the child must not starve the 1 kHz thread of the parent.
    if threads is not None:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
            os.environ[var] = str(threads)
    if nice > 0:
        with contextlib.suppress(OSError):
            os.nice(nice)
    try:
        est = factory()
        conn.send(("ready", None))
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        kind, payload = msg
        try:
            if kind == "reset":
                est.reset()
                conn.send(("ok", None))
                continue
            pose = est.estimate(payload)
            T = None if pose.T_camera_object is None else np.asarray(pose.T_camera_object)
            conn.send(("pose", (T, pose.quality.__dict__, pose.t_frame)))
        except Exception as exc:  # reported to the parent as a not-found result
            conn.send(
                (
                    "pose",
                    (None, {"found": False, "reason": f"internal_error: {type(exc).__name__}: {exc}"}, 0.0),
                )
            )


class ProcessEstimator:
    """A pose estimator running in a child process (spawned; its state lives there).

    The child runs at a lower priority (``nice``) with ``threads`` numeric threads
    (OpenMP/BLAS), so that it cannot starve the control thread of this process.

    ``estimate(frame)`` sends the frame through a pipe and blocks (without the
    GIL) until the pose comes back, or ``timeout_s`` passes (then "not found").
    """

    def __init__(
        self,
        factory: Callable[[], PoseEstimator],
        *,
        timeout_s: float = 5.0,
        start_timeout_s: float = 120.0,
        nice: int = 10,
        threads: int | None = 1,
    ):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child_main, args=(child, factory, nice, threads), name="perception", daemon=True
        )
        self._proc.start()
        child.close()
        self.timeout_s = timeout_s
        try:
            if not self._conn.poll(start_timeout_s):
                raise RuntimeError("the perception process did not start in time")
            kind, detail = self._conn.recv()
        except (EOFError, OSError, RuntimeError) as exc:
            self.close()
            raise RuntimeError(f"the perception process failed to start: {exc!r}") from exc
        if kind != "ready":
            self.close()
            raise RuntimeError(f"the perception process failed to start: {detail}")

    def reset(self) -> None:
        self._conn.send(("reset", None))
        if self._conn.poll(self.timeout_s):
            self._conn.recv()

    def estimate(self, frame: Frame) -> ObjectPose:
        try:
            self._conn.send(("estimate", frame))
            if not self._conn.poll(self.timeout_s):
                return ObjectPose.not_found(
                    f"internal_error: perception process gave no answer in {self.timeout_s} s"
                )
            _, (T, quality, t_frame) = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            return ObjectPose.not_found(f"internal_error: perception process is gone ({exc})")
        q = PoseQuality(**quality)
        return ObjectPose(None if not q.found else T, q, t_frame or frame.t_host)

    def close(self) -> None:
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send(None)
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._conn.close()


# =============================================================================================
# The runner
# =============================================================================================
class _QHistory:
    """(t, q) of the last ``keep`` control cycles; lookup of q at a time (nearest earlier sample)."""

    def __init__(self, keep: int = 400) -> None:
        self._d: collections.deque = collections.deque(maxlen=keep)

    def add(self, t: float, q: np.ndarray) -> None:
        self._d.append((t, q))

    def at(self, t: float) -> np.ndarray | None:
        items = list(self._d)
        if not items:
            return None
        for ti, qi in reversed(items):
            if ti <= t:
                return qi
        return items[0][1]


def run_realtime(
    session: ServoSession,
    *,
    stop_flag: StopFlag | None = None,
    capture_latency_s: float = 0.0,
    on_tick: Callable[[ServoSession, float], None] | None = None,
) -> dict:
    """Run ``session`` on the wall clock with a control thread and a vision thread; returns the summary.

    The capture time of a frame is the scene's when it knows it (the MuJoCo world),
    else ``Frame.t_host - capture_latency_s`` (the camera's transport delay).
    """
    s = session
    robot, camera, core, worker = s.devices.robot, s.devices.camera, s.core, s.worker
    flag = stop_flag or StopFlag()
    results = Mailbox()
    log_rows: collections.deque = collections.deque()
    q_hist = _QHistory()
    now = time.monotonic
    s.t0 = t0 = now()
    t_end = t0 + s.max_time
    vision_times: list[float] = []
    vision_stop = threading.Event()
    saved_switch = sys.getswitchinterval()
    sys.setswitchinterval(min(saved_switch, SWITCH_INTERVAL_S))
    motion_started = [s.options.target != "moving"]

    def step() -> bool:
        st = robot.state()
        t = now()
        for kind, payload in results.drain():
            if kind == "result":
                core.apply(payload, t)
                log_rows.append((payload, t, st.q))
            elif kind == "camera_error":
                core.on_camera_error(payload, t)
            elif kind == "camera_ok":
                core.on_camera_ok(t)
        if on_tick is not None:
            on_tick(s, t - t0)
        if flag.requested:
            core.request_stop(flag.reason, t)
        if t >= t_end:
            core.request_stop("max_time", t)
        if core.done or t >= t_end + 5.0:
            return False
        dq = core.tick(st.q, t)
        try:
            robot.command_velocity(dq)
        except (RobotError, DriverError) as exc:
            core.on_robot_error(f"{type(exc).__name__}: {exc}", t)
            return False
        if s.options.record_samples:
            s.samples.append(dq)
        q_hist.add(t, st.q)
        return True

    def vision_loop() -> None:
        camera_ok = True
        while not vision_stop.is_set():
            try:
                s.scene.sync(now())
                frame = camera.latest()
            except DriverError as exc:
                if camera_ok:
                    results.put(("camera_error", f"{type(exc).__name__}: {exc}"))
                camera_ok = False
                vision_stop.wait(0.01)
                continue
            if frame is None:
                vision_stop.wait(0.002)
                continue
            if not camera_ok:
                results.put(("camera_ok", None))
                camera_ok = True
            t_cap = s.scene.capture_time(frame)
            t_frame = t_cap if t_cap is not None else frame.t_host - capture_latency_s
            q = q_hist.at(t_frame)
            if q is None:
                q = robot.state().q
            s.remember_truth(frame.index, frame)
            w0 = time.perf_counter()
            res = worker.process(frame, q, t_frame)
            vision_times.append(time.perf_counter() - w0)
            results.put(("result", res))

    period = 1.0 / s.cfg.servo.control_rate_hz
    # Paced on the wall clock: the Franka backends run their own robot-clocked 1 kHz loop and
    # bridge the two clocks with a small queue (drivers.velocity_follower).
    control = ControlThread(step, period)
    vision = threading.Thread(target=vision_loop, name="servo-vision", daemon=True)
    try:
        vision.start()
        control.start()
        while control.is_alive():
            control.join(0.02)
            _drain_log(s, log_rows)
            if not motion_started[0] and now() - t0 >= s.options.target_start_s:
                s.scene.start_target_motion(s.options.target_speed)
                motion_started[0] = True
    except KeyboardInterrupt:
        flag.request("signal: KeyboardInterrupt")
        control.join(5.0)
        raise
    finally:
        vision_stop.set()
        vision.join(5.0)
        control.stop()
        control.join(2.0)
        _drain_log(s, log_rows)
        sys.setswitchinterval(saved_switch)
        s.t_end = now()
        if s.options.target == "moving":
            with contextlib.suppress(DriverError):
                s.scene.stop_target_motion()
        vt = np.asarray(vision_times) if vision_times else np.zeros(1)
        s.timing = {
            "control": control.timing.summary(period),
            "vision_ms_p50": round(1e3 * float(np.percentile(vt, 50)), 2),
            "vision_ms_p99": round(1e3 * float(np.percentile(vt, 99)), 2),
            "vision_frames": len(vision_times),
            "vision_mode": s.options.vision_mode,
        }
        if control.error is not None:
            s.notes.append(f"control thread raised {type(control.error).__name__}: {control.error}")
            core.on_robot_error(f"control thread raised {control.error!r}", now())
    return s.finish("realtime")


def _drain_log(s: ServoSession, rows: collections.deque) -> None:
    while rows:
        r, t, q = rows.popleft()
        s.record_result(r, t, q)
