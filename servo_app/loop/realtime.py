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

Scheduling (``run.*`` config keys, :mod:`servo_app.loop.rt_tuning`): the control
thread sleeps until ``control_spin_s`` before each deadline and busy-waits the
rest; with ``realtime_priority`` it asks for SCHED_FIFO (best effort: refused ->
one warning, normal scheduling; what it got is ``timing.control_scheduling`` of
the summary); with ``control_cpu`` it is pinned to that CPU and the perception
process to the others. The objects alive at the start are frozen out of the
garbage collector for the run (``freeze_gc``; collections are in ``timing.gc``).
Frames reach the perception process as raw array bytes, not pickles (pickling a
640x480 RGB-D frame holds the GIL ~0.6 ms). Measured on a loaded 2-core VM
(``bench servo``, jitter section): SCHED_FIFO is what takes the p99 period
deviation from milliseconds to microseconds; without it the other tasks of the
machine decide.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from drivers.errors import DriverError, RobotError
from drivers.types import Frame
from servo_app.config import AppConfig, dump_config, parse_config
from servo_app.loop.control_thread import ControlThread, Mailbox
from servo_app.loop.rt_tuning import GcWatch, LoopTuning, warn_once
from servo_app.loop.session import ServoSession
from servo_app.loop.signals import StopFlag
from servo_app.loop.status import EndReason
from servo_app.loop.wiring import build_estimator
from servo_app.perception.registry import PoseEstimator
from servo_app.perception.types import ObjectPose, PoseQuality
from servo_app.threads import THREAD_VARS

#: GIL switch interval while a real-time run is active (s).
SWITCH_INTERVAL_S = 2e-4


# =============================================================================================
# Perception in a child process
# =============================================================================================
def estimator_in_child(config_data: dict, source: str, name: str | None) -> PoseEstimator:
    """Estimator factory used in the child process (the config travels as plain data)."""
    return build_estimator(parse_config(config_data, source), name)


def estimator_factory(cfg: AppConfig, name: str | None = None) -> Callable[[], PoseEstimator]:
    """A picklable factory of the estimator ``name`` (default: the config's) for ``ProcessEstimator``."""
    return functools.partial(estimator_in_child, dump_config(cfg), cfg.source, name)


# Wire format of a frame (parent -> child): ("estimate", seq, meta) with
# meta = (intrinsics, index, t_host, t_device, [(shape, dtype), ...]), then one raw
# ``send_bytes`` per image array (colour, then depth if any). The arrays go through
# the pipe straight from their buffers: pickling a 640x480 RGB-D frame (2.2 MB)
# instead would hold the parent's GIL ~0.6 ms per frame, i.e. stall the 1 kHz thread.
# Every request carries a sequence number echoed by the reply, so a late answer to a
# request that timed out is recognised and dropped.
def _send_frame(conn: Any, seq: int, frame: Frame) -> None:
    arrays = [np.ascontiguousarray(frame.color)]
    if frame.depth is not None:
        arrays.append(np.ascontiguousarray(frame.depth))
    specs = [(a.shape, a.dtype.str) for a in arrays]
    conn.send(("estimate", seq, (frame.intrinsics, frame.index, frame.t_host, frame.t_device, specs)))
    for a in arrays:
        conn.send_bytes(a.reshape(-1).view(np.uint8))  # itemsize 1: no copy in send_bytes


def _recv_frame(conn: Any, meta: tuple) -> Frame:
    intrinsics, index, t_host, t_device, specs = meta
    arrays = []
    for shape, dtype in specs:
        a = np.empty(shape, np.dtype(dtype))
        conn.recv_bytes_into(memoryview(a).cast("B"))
        arrays.append(a)
    depth = arrays[1] if len(arrays) > 1 else None
    return Frame(arrays[0], depth, intrinsics, index, t_host, t_device)


def _child_main(conn: Any, factory: Callable[[], PoseEstimator], nice: int, threads: int | None) -> None:
    # Ctrl-C in the terminal reaches the whole process group: the parent turns it into a
    # jerk-limited stop and then closes this process; here it must not kill perception
    # mid-frame (or mid-import, with a traceback). SIGINT was blocked since the spawn
    # (``_sigint_blocked``): ignore it, then let the (discarded) pending one through.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    # Lower priority and (optionally) single-threaded numerics, set before the perception
    # libraries are imported: the child must not starve the 1 kHz thread of the parent.
    if threads is not None:
        for var in THREAD_VARS:
            os.environ[var] = str(threads)
    if nice > 0:
        with contextlib.suppress(OSError):
            os.nice(nice)
    try:
        est = factory()
        conn.send(("ready", 0, None))
    except Exception as exc:
        conn.send(("error", 0, f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        kind, seq, payload = msg
        try:
            if kind == "reset":
                est.reset()
                conn.send(("ok", seq, None))
                continue
            frame = _recv_frame(conn, payload)
        except (EOFError, OSError):
            return
        try:
            pose = est.estimate(frame)
            T = None if pose.T_camera_object is None else np.asarray(pose.T_camera_object)
            conn.send(("pose", seq, (T, pose.quality.__dict__, pose.t_frame)))
        except Exception as exc:  # reported to the parent as a not-found result
            reason = f"internal_error: {type(exc).__name__}: {exc}"
            conn.send(("pose", seq, (None, {"found": False, "reason": reason}, 0.0)))


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in the calling thread while a child is spawned: the child inherits the mask, so a
    Ctrl-C while it imports (before it can ignore SIGINT) stays pending instead of killing it."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class ProcessEstimator:
    """A pose estimator running in a child process (spawned; its state lives there).

    The child runs at a lower priority (``nice``) with ``threads`` numeric threads
    (OpenMP/BLAS), so that it cannot starve the control thread of this process.

    ``estimate(frame)`` sends the frame through a pipe (its arrays as raw bytes,
    see ``_send_frame``) and blocks (without the GIL) until the pose comes back,
    or ``timeout_s`` passes (then "not found"; the late answer is discarded when
    it arrives). :meth:`set_cpus` pins the child's threads. The child ignores
    SIGINT (the parent owns the run's Ctrl-C). When the child dies, ``alive``
    turns False and every estimate is "not found"; :meth:`restart` starts a
    fresh child from the same factory
    (:class:`~servo_app.loop.recovery.PerceptionRecovery` decides when).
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
        self._factory = factory
        self._nice = nice
        self._threads = threads
        self.timeout_s = timeout_s
        self.start_timeout_s = start_timeout_s
        self._seq = 0
        self._cpus: list[int] | None = None
        self._start()

    def _start(self) -> None:
        """Spawn the child and wait for its "ready" (it built the estimator).

        Raises:
            RuntimeError: the child failed to start (it is gone again; nothing is left running).
        """
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child_main,
            args=(child, self._factory, self._nice, self._threads),
            name="perception",
            daemon=True,
        )
        try:
            with _sigint_blocked():
                self._proc.start()
            child.close()
            if not self._conn.poll(self.start_timeout_s):
                raise RuntimeError("the perception process did not start in time")
            kind, _, detail = self._conn.recv()
        except (EOFError, OSError, RuntimeError) as exc:
            self.close()
            raise RuntimeError(f"the perception process failed to start: {exc!r}") from exc
        except BaseException:  # interrupted while waiting: leave no child behind
            self.close()
            raise
        if kind != "ready":
            self.close()
            raise RuntimeError(f"the perception process failed to start: {detail}")

    @property
    def pid(self) -> int | None:
        """Process id of the perception process."""
        return self._proc.pid

    @property
    def alive(self) -> bool:
        """The perception process is running."""
        return self._proc.is_alive()

    @property
    def exitcode(self) -> int | None:
        """Exit code of the perception process (negative: killed by that signal), None while it runs."""
        return self._proc.exitcode

    def restart(self) -> None:
        """Close the current child (dead or not) and start a fresh one (same factory, CPUs).

        Raises:
            RuntimeError: the new child failed to start.
        """
        self.close()
        self._start()
        if self._cpus is not None:
            self.set_cpus(self._cpus)

    def set_cpus(self, cpus: Iterable[int]) -> list[int] | None:
        """Pin every thread of the perception process to ``cpus`` (Linux; best effort).

        Returns the CPU set now in effect for its main thread, or None when it could
        not be set (a warning is logged once).
        """
        cpus = sorted(set(cpus))
        self._cpus = cpus
        pid = self._proc.pid
        if pid is None:
            return None
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            tids = [pid]
        try:
            for tid in tids:
                with contextlib.suppress(ProcessLookupError):  # a thread that just ended
                    os.sched_setaffinity(tid, cpus)
            return sorted(os.sched_getaffinity(pid))
        except (AttributeError, OSError, ValueError, TypeError) as exc:
            warn_once(f"perception process: pinning to CPUs {cpus} failed ({exc}); not pinned")
            return None

    def _reply(self, seq: int) -> Any | None:
        """The payload of the reply to request ``seq``, None on timeout (stale replies are dropped)."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._conn.poll(remaining):
                return None
            _, rseq, payload = self._conn.recv()
            if rseq == seq:
                return payload

    def reset(self) -> None:
        self._seq += 1
        with contextlib.suppress(EOFError, OSError):
            self._conn.send(("reset", self._seq, None))
            self._reply(self._seq)

    def estimate(self, frame: Frame) -> ObjectPose:
        self._seq += 1
        try:
            _send_frame(self._conn, self._seq, frame)
            reply = self._reply(self._seq)
        except (EOFError, OSError) as exc:
            return ObjectPose.not_found(f"internal_error: perception process is gone ({exc})")
        if reply is None:
            return ObjectPose.not_found(
                f"internal_error: perception process gave no answer in {self.timeout_s} s"
            )
        T, quality, t_frame = reply
        q = PoseQuality(**quality)
        return ObjectPose(None if not q.found else T, q, t_frame or frame.t_host)

    def close(self) -> None:
        """Ask the child to end, terminate it if it does not, close the pipe (idempotent)."""
        with contextlib.suppress(OSError, BrokenPipeError, ValueError):
            self._conn.send(None)
        if self._proc.pid is not None:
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


def loop_tuning_from_config(cfg: AppConfig) -> LoopTuning:
    """The control thread's :class:`~servo_app.loop.rt_tuning.LoopTuning` from the ``run`` section."""
    r = cfg.run
    return LoopTuning(
        spin_s=r.control_spin_s,
        realtime_priority=r.realtime_priority,
        cpus=None if r.control_cpu is None else (r.control_cpu,),
        freeze_gc=r.freeze_gc,
    )


def _pin_perception(estimator: object, tuning: LoopTuning) -> list[int] | None:
    """Keep a perception process off the control thread's CPUs (when the control thread is pinned)."""
    if (
        tuning.cpus is None
        or not isinstance(estimator, ProcessEstimator)
        or not hasattr(os, "sched_getaffinity")
    ):
        return None
    others = sorted(set(os.sched_getaffinity(0)) - set(tuning.cpus))
    if not others:
        warn_once(
            f"perception process: no CPU left besides the control thread's {list(tuning.cpus)}; not pinned"
        )
        return None
    return estimator.set_cpus(others)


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

    Failures end in a jerk-limited stop before the arm is deactivated: an exception in
    the control step's logic is an ``INTERNAL_ERROR`` stop finished on the smoother
    alone; one in the vision thread or the supervision loop is posted to the core as the
    same stop; a ``KeyboardInterrupt`` in the main thread is a stop request, and the
    main thread keeps supervising until the control thread has brought the arm to rest.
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

    def apply_mail(t: float, q: np.ndarray) -> None:
        for kind, payload in results.drain():
            if kind == "result":
                core.apply(payload, t)
                log_rows.append((payload, t, q))
            elif kind == "camera_error":
                core.on_camera_error(payload, t)
            elif kind == "camera_ok":
                core.on_camera_ok(t)

    def stop_on_failure(where: str, exc: BaseException, t: float) -> None:
        s.notes.append(f"{where} raised {type(exc).__name__}: {exc}")
        core.request_stop(EndReason.INTERNAL_ERROR, t, f"{where} raised {type(exc).__name__}: {exc}")

    def step() -> bool:
        try:
            st = robot.state()
        except DriverError as exc:  # the arm is gone: its own reflex stops it
            core.on_robot_error(f"reading the state failed: {type(exc).__name__}: {exc}", now())
            return False
        t = now()
        try:
            apply_mail(t, st.q)
            if on_tick is not None:
                on_tick(s, t - t0)
        except Exception as exc:
            stop_on_failure("the control step", exc, t)
        if flag.requested:
            core.request_stop(flag.reason, t, flag.detail)
        if t >= t_end:
            core.request_stop(EndReason.MAX_TIME, t)
        if core.done or t >= t_end + 5.0:
            return False
        try:
            dq = core.tick(st.q, t)
        except Exception as exc:
            stop_on_failure("the control tick", exc, t)
            dq = core.brake_tick(st.q)
        try:
            robot.command_velocity(dq)
        except (RobotError, DriverError) as exc:
            core.on_robot_error(f"{type(exc).__name__}: {exc}", t)
            return False
        if s.options.record_samples:
            s.samples.append(dq)
        q_hist.add(t, st.q)
        return True

    idle_since = [now()]  # when the vision thread last started waiting for a frame

    def vision_step(camera_ok: bool) -> bool:
        """Read the newest frame and process it; returns whether the camera is deemed working."""
        try:
            s.scene.sync(now())
            frame = camera.latest()
        except DriverError as exc:
            if camera_ok:
                results.put(("camera_error", f"{type(exc).__name__}: {exc}"))
            vision_stop.wait(0.01)
            return False
        if frame is None:
            silence = now() - idle_since[0]  # counted while waiting only: busy perception is not silence
            if camera_ok and silence > s.camera_loss_s:
                results.put(("camera_error", f"camera silent: no frame for {silence:.2f} s"))
                return False
            vision_stop.wait(0.002)
            return camera_ok
        results.put(("camera_ok", None))  # every frame: the core's camera-loss clock restarts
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
        s.record_frame(frame, q, t_frame, res)
        s.view_frame(frame, q, t_frame, res)
        s.recovery.check()  # a dead perception process: restart it (the arm holds meanwhile) or end
        idle_since[0] = now()
        return True

    def vision_loop() -> None:
        camera_ok = True
        try:
            while not vision_stop.is_set():
                camera_ok = vision_step(camera_ok)
        except Exception as exc:  # no more poses: end the run with a stop, not an idle hold
            s.notes.append(f"the vision thread raised {type(exc).__name__}: {exc}")
            core.post_stop(EndReason.INTERNAL_ERROR, f"the vision thread raised {type(exc).__name__}: {exc}")

    def supervise() -> None:
        """One pass of the main thread: log rows, the AGV's status, the moving target's start."""
        _drain_log(s, log_rows)
        s.poll_agv(now())
        if not motion_started[0] and now() - t0 >= s.options.target_start_s:
            s.scene.start_target_motion(s.options.target_speed)
            motion_started[0] = True

    period = s.cfg.servo.smoother.dt
    tuning = loop_tuning_from_config(s.cfg)
    # Paced on the wall clock: the Franka backends run their own robot-clocked 1 kHz loop and
    # bridge the two clocks with a small queue (drivers.velocity_follower).
    control = ControlThread(step, period, tuning=tuning)
    vision = threading.Thread(target=vision_loop, name="servo-vision", daemon=True)
    perception_cpus = _pin_perception(s.estimator, tuning)
    run_scope = contextlib.ExitStack()
    gc_watch = run_scope.enter_context(GcWatch(tuning.freeze_gc))
    try:
        robot.activate()  # from here on the arm may move
        vision.start()
        control.start()
        while control.is_alive():
            try:
                control.join(0.02)
                supervise()
            except KeyboardInterrupt:  # no handler installed: a stop request; keep supervising
                flag.request("KeyboardInterrupt")
            except Exception as exc:
                s.notes.append(f"the supervision loop raised {type(exc).__name__}: {exc}")
                core.post_stop(EndReason.INTERNAL_ERROR, f"the supervision loop raised {exc!r}")
    finally:
        vision_stop.set()
        vision.join(5.0)
        control.stop()
        control.join(2.0)
        s.deactivate_robot()
        _drain_log(s, log_rows)
        run_scope.close()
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
            "control_scheduling": None if control.scheduling is None else control.scheduling.as_dict(),
            "perception_cpus": perception_cpus,
            "gc": gc_watch.summary(),
        }
        if control.error is not None:
            s.notes.append(f"control thread raised {type(control.error).__name__}: {control.error}")
            core.on_robot_error(f"control thread raised {control.error!r}", now())
    return s.finish("realtime")


def _drain_log(s: ServoSession, rows: collections.deque) -> None:
    while rows:
        r, t, q = rows.popleft()
        s.record_result(r, t, q)
