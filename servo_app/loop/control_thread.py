"""The 1 kHz side of the servo loop: ``ControlCore`` (clock-agnostic logic) and ``ControlThread``.

``ControlCore.tick(q, t) -> dq`` is called once per control period by a runner
(the lockstep driver, or :class:`ControlThread` in real time) and returns the
sample to send; ``ControlCore.apply(result, t)`` hands it a vision result
when the runner makes one available. Vision never runs inside ``tick``: a
tick costs one servo update (law + mapping, ``servo_every`` ticks apart) plus
one smoother step, whatever the camera does.

Stops. Every stop is the smoother's jerk-limited deceleration to zero (the
stream stays within the limits on every sample); the core keeps the reasons:

* recoverable *holds* (:class:`~servo_app.loop.status.Hold`, limits in
  ``servo.safety``) -- ``LOST`` (``lost_frames`` consecutive frames without a
  pose), ``STALE`` (the newest fused measurement is older than
  ``stale_frame_s``), ``JUMP`` (a measurement jumped; until re-acquired),
  ``CAMERA`` (a device error while reading frames, or a camera that has delivered
  nothing for ``camera_loss_s``: the runners report that), ``AGV_LINK`` / ``AGV_FAULT``
  (the AGV's status, read by :class:`~servo_app.loop.agv_watch.AgvWatch`). When
  every hold has cleared the smoother resumes and the law restarts (smooth start,
  fresh symmetry choice);
* *terminal* stops (:class:`~servo_app.loop.status.EndReason`) -- ``CONVERGED``
  (static target: the estimate's error, averaged over ``window_frames`` frames,
  stayed within ``enter_fraction`` of ``servo.convergence``'s tolerances for
  ``settle_frames`` frames, on poses that passed the estimator's model check and
  while the pose law alone drives the camera; a frame whose pose the target filter's gate
  rejected (``OUTLIER``: the estimate is unchanged) neither counts nor resets it;
  :class:`~servo_app.control.supervision.ConvergenceMonitor`),
  ``MAX_TIME``, ``SIGNAL`` (Ctrl-C / SIGTERM), ``INTERNAL_ERROR``, ``CAMERA_LOST``
  (the ``CAMERA`` hold lasted ``camera_loss_s`` since the last frame),
  ``PERCEPTION_FAILED``, ``LOG_WRITE_ERROR``; the run ends once at rest.
  ``ROBOT_ERROR`` is terminal at once (the arm refuses commands; its own reflex
  stops it).

Acquisition. With an image-based acquisition stage
(:mod:`servo_app.control.acquisition`, owned by the servo update) every result's
colour blob is handed to it; a ``PARTIAL`` result (a blob, no pose) in its image
phase is a measurement like a fused one for the holds (no ``LOST``, the stale clock
restarts), and so is a pose the vision side rejected (``JUMP``, ``REACQUIRING``) while the
image phase drives on the blob: no ``JUMP`` hold there. Each change of phase is an event
(``acquiring``, ``handover``, ``acquired``). After the hand-over a ``PARTIAL`` result counts
as lost unless its blob confirms the target estimate
(:meth:`~servo_app.control.acquisition.ImageAcquisition.confirms`: centroid near the
estimate's projection, for at most ``confirm_frames`` frames): the law then goes on with
the estimate; convergence always needs checked poses.

Other threads (vision, supervision) never call the core directly: they *post*
requests (:meth:`ControlCore.post_stop`, ``post_hold``, ``post_clear``,
``post_event``), which the core applies at its next tick, with that tick's time.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from servo_app.control import ConvergenceParams, JointSmoother, SafetyParams, SmootherMode, UnreachableGoal
from servo_app.control.acquisition import AcquisitionPhase, CameraModel, ImageAcquisition
from servo_app.control.latency import LatencyGovernor, LatencyParams
from servo_app.control.supervision import ConvergenceMonitor
from servo_app.control.target_filter import TargetEstimate
from servo_app.loop.rt_tuning import LoopTuning, ThreadScheduling, configure_current_thread, wait_until
from servo_app.loop.servo_update import ServoOutput, ServoUpdate
from servo_app.loop.status import EndReason, EventKind, Hold, VisionStatus
from servo_app.loop.vision import VisionResult


@dataclass(frozen=True)
class Event:
    """Something the run log should record: a stop, a resume, a symmetry choice... (t in s)."""

    t: float
    kind: EventKind
    detail: str


@dataclass
class CoreCounters:
    ticks: int = 0
    servo_updates: int = 0
    results: int = 0
    fused: int = 0
    lost: int = 0
    partial: int = 0
    jumps: int = 0
    stops: int = 0
    resumes: int = 0
    servo_errors: int = 0


class ControlCore:
    """Stop/resume logic, servo updates and the smoother, one tick at a time (see module docstring).

    Args:
        smoother: the 1 kHz smoother (its limits are the limits of the stream).
        servo: the predictive servo update; ``None`` = per_frame mode (targets come with the results).
        safety: ``servo.safety``: the stale-pose and lost-frame holds.
        convergence: ``servo.convergence``: tolerances (m, rad) on the error and ``settle_frames``.
        stop_on_converge: end the run when converged (static target).
        servo_every: ticks between predictive servo updates (1 = every tick).
        camera_loss_s: end the run (``CAMERA_LOST``) when the camera hold has lasted this long
            since the last frame (s); None = hold until the camera comes back.
        latency: ``servo.latency``: the stale limit and the gain follow the measured vision
            latency (``servo_app.control.latency``); None = the fixed ``stale_frame_s``.
    """

    def __init__(
        self,
        smoother: JointSmoother,
        servo: ServoUpdate | None,
        *,
        safety: SafetyParams | None = None,
        convergence: ConvergenceParams | None = None,
        stop_on_converge: bool = True,
        servo_every: int = 1,
        camera_loss_s: float | None = None,
        latency: LatencyParams | None = None,
    ) -> None:
        if servo_every < 1:
            raise ValueError(f"servo_every must be >= 1, got {servo_every}")
        self.smoother = smoother
        self.servo = servo
        self.safety = safety or SafetyParams()
        self.latency = LatencyGovernor(latency or LatencyParams(adapt=False), self.safety.stale_frame_s)
        self.convergence = convergence or ConvergenceParams()
        self.stop_on_converge = stop_on_converge
        self.servo_every = int(servo_every)
        self.events: list[Event] = []
        self.counters = CoreCounters()
        self.estimate: TargetEstimate | None = None
        self.t_measurement: float | None = None
        self.holds: dict[Hold, str] = {}
        self.end: EndReason | None = None
        self.end_detail = ""
        self.robot_failed = False
        self.converged_at: float | None = None
        self.last_output: ServoOutput | None = None
        self.last_dq = np.zeros(smoother.n)
        self.last_v_c = np.zeros(6)
        self.last_v_c_capped = np.zeros(6)
        self.camera_loss_s = camera_loss_s
        self.t_camera_ok: float | None = None
        self._posted: collections.deque[Callable[[float], None]] = collections.deque()
        self._unchecked_noted = False
        self._lost_streak = 0
        self.monitor = ConvergenceMonitor(self.convergence)
        self.converged_frame: int | None = None  # index of the frame that declared convergence
        self.partial_used = False  # the last result was a colour blob the acquisition acted on
        self._restart = False
        self._per_frame_target: np.ndarray | None = None
        #: called with the reason and the object's estimated centre (base frame, m) when the image phase
        #: finds the goal of a blob's pose unreachable while other blobs were seen (the session sets it
        #: to ``VisionWorker.request_exclusion``)
        self.exclude_blob: Callable[[str, np.ndarray], None] | None = None
        self._other_blobs = 0  # other blobs the newest vision result saw or remembered
        self._exclusion_pending = False  # asked the vision side to exclude a blob, not done yet

    # -- state ----------------------------------------------------------------------------
    @property
    def terminal(self) -> str | None:
        """How the run ends, for people: ``"converged"``, ``"signal: SIGINT"``... (None while running)."""
        if self.end is None:
            return None
        return f"{self.end.value}: {self.end_detail}" if self.end_detail else self.end.value

    @property
    def done(self) -> bool:
        """True when the run is over: terminal stop reached rest, or the robot failed."""
        return self.robot_failed or (self.end is not None and self.smoother.mode is SmootherMode.STOPPED)

    @property
    def state(self) -> str:
        """``waiting`` | ``tracking`` | ``stopping:<why>`` | ``stopped:<why>`` | ``robot_error``."""
        if self.robot_failed:
            return "robot_error"
        mode = self.smoother.mode
        why = self.terminal or ",".join(self.holds) or self.smoother.stop_reason
        if mode is SmootherMode.STOPPING:
            return f"stopping:{why}"
        if mode is SmootherMode.STOPPED:
            return f"stopped:{why}"
        return "waiting" if self.estimate is None else "tracking"

    def _event(self, t: float, kind: EventKind, detail: str) -> None:
        self.events.append(Event(float(t), kind, detail))

    @property
    def acquisition(self) -> ImageAcquisition | None:
        """The servo update's image-based acquisition stage, if any."""
        return None if self.servo is None else self.servo.acquisition

    @property
    def phase(self) -> str:
        """Acquisition phase (``waiting``, ``image``, ``handover``, ``law``); ``law`` without the stage."""
        acq = self.acquisition
        return "law" if acq is None else str(acq.phase)

    def _acquisition_events(self, notes: list[tuple[str, str]], t: float) -> None:
        for kind, detail in notes:
            self._event(t, EventKind(kind), detail)

    # -- stops ----------------------------------------------------------------------------
    def _hold(self, kind: Hold, detail: str, t: float) -> None:
        if kind in self.holds:
            return
        self.holds[kind] = detail
        if self.end is None:
            self.counters.stops += 1
            self._event(t, EventKind.STOP, f"{kind}: {detail}")
            self.smoother.stop(f"{kind}: {detail}")

    def _clear(self, kind: Hold) -> None:
        self.holds.pop(kind, None)

    def _release(self, kind: Hold, t: float) -> None:
        """Clear one hold; resume if it was the last."""
        if kind in self.holds:
            self._clear(kind)
            self._maybe_resume(t)

    def _maybe_resume(self, t: float) -> None:
        if self.holds or self.end is not None or self.smoother.mode is SmootherMode.TRACKING:
            return
        self.smoother.resume()
        self._restart = True
        self.counters.resumes += 1
        self._event(t, EventKind.RESUME, "target reacquired; law restarted")

    def request_stop(self, reason: EndReason, t: float, detail: str = "") -> None:
        """Terminal jerk-limited stop (signal, max time, converged...); the first reason wins."""
        if self.end is not None:
            return
        self.end, self.end_detail = EndReason(reason), detail
        text = self.terminal or ""
        self._event(t, EventKind.TERMINAL, text)
        self.smoother.stop(text)

    def on_robot_error(self, message: str, t: float) -> None:
        """The arm refused a command: it is in its error state (its reflex stopped it)."""
        if not self.robot_failed:
            self.robot_failed = True
            if self.end is None:
                self.end, self.end_detail = EndReason.ROBOT_ERROR, message
            self._event(t, EventKind.ROBOT_ERROR, message)

    def on_camera_error(self, message: str, t: float) -> None:
        """Reading frames failed (timeout, disconnect): hold until frames come back."""
        self._hold(Hold.CAMERA, message, t)

    def on_camera_ok(self, t: float) -> None:
        """A frame arrived at ``t`` (s): the camera works (clears the camera hold)."""
        self.t_camera_ok = t
        self._release(Hold.CAMERA, t)

    def _check_camera_loss(self, t: float) -> None:
        """End the run when the camera hold has lasted ``camera_loss_s`` since the last frame."""
        if self.camera_loss_s is None or Hold.CAMERA not in self.holds or self.end is not None:
            return
        since = t if self.t_camera_ok is None else self.t_camera_ok
        if t - since > self.camera_loss_s:
            detail = f"no frame for {t - since:.2f} s ({self.holds[Hold.CAMERA]})"
            self.request_stop(EndReason.CAMERA_LOST, t, detail)

    # -- requests from other threads --------------------------------------------------------
    def post_stop(self, reason: EndReason, detail: str = "") -> None:
        """Thread-safe :meth:`request_stop`, applied at the next tick."""
        self._posted.append(lambda t: self.request_stop(reason, t, detail))

    def post_hold(self, kind: Hold, detail: str) -> None:
        """Thread-safe hold (a recoverable jerk-limited stop), applied at the next tick."""
        self._posted.append(lambda t: self._hold(kind, detail, t))

    def post_clear(self, kind: Hold) -> None:
        """Thread-safe release of a hold (resumes if it was the last), applied at the next tick."""
        self._posted.append(lambda t: self._release(kind, t))

    def post_event(self, kind: EventKind, detail: str) -> None:
        """Thread-safe run-log event, stamped with the time of the next tick."""
        self._posted.append(lambda t: self._event(t, kind, detail))

    def apply_posted(self, t: float) -> None:
        """Apply every posted request now (``tick`` does; runners call it once more at the end)."""
        while True:
            try:
                request = self._posted.popleft()
            except IndexError:
                return
            request(t)

    # -- vision results ---------------------------------------------------------------------
    def apply(self, r: VisionResult, t: float) -> None:
        """Take a vision result into account at time ``t`` (s, when it became available)."""
        self.counters.results += 1
        if r.symmetry_note:
            self._event(t, EventKind.NOTE, r.symmetry_note)
        if r.note:
            self._event(t, EventKind.NOTE, r.note)
        self._other_blobs = r.other_blobs
        if r.blob_excluded:
            self._exclusion_pending = False
        acq = self.acquisition
        if acq is not None:
            if r.blob_excluded:
                if (seen := r.recalled) is not None:
                    acq.forget_point(
                        seen.blob, CameraModel.from_intrinsics(seen.intrinsics), seen.T_base_camera
                    )
                else:
                    acq.forget_point()
            pose_ok = r.fused and r.pose_checked
            self._acquisition_events(acq.observe(r.t_frame, r.blob, r.camera, r.T_base_camera, pose_ok), t)
        image = acq is not None and acq.phase is AcquisitionPhase.IMAGE
        confirmed = (
            acq is not None
            and not image
            and self.estimate is not None
            and acq.confirms(r.blob, r.camera, r.T_base_camera, self.estimate.at(r.t_frame))
        )
        # the image phase drives on the blob alone: a pose it rejected (a jump, its re-acquisition)
        # is no reason to hold there, the blob still is the observation it acts on
        rejected_pose = r.status in (VisionStatus.JUMP, VisionStatus.REACQUIRING)
        blob_drives = image and (
            (r.blob is not None and (r.status is VisionStatus.PARTIAL or rejected_pose))
            or (acq is not None and acq.recalling and r.blob is None and r.status is VisionStatus.LOST)
        )
        self.partial_used = blob_drives or (r.status is VisionStatus.PARTIAL and confirmed)
        if self.partial_used:
            # a partial observation the image phase acts on, or that confirms the estimate the law
            # follows after the hand-over: the target is not lost (convergence still needs a pose)
            self.counters.partial += 1
            if r.status is VisionStatus.JUMP:
                self.counters.jumps += 1
            self._lost_streak = 0
            self.monitor.reset()
            self.t_measurement = r.t_frame
            self._clear(Hold.LOST)
            self._clear(Hold.JUMP)
            if t - r.t_frame <= self.latency.stale_limit_s:
                self._clear(Hold.STALE)
            self._maybe_resume(t)
            return
        if r.fused:
            self.counters.fused += 1
            self._lost_streak = 0
            assert r.estimate is not None
            self.estimate = r.estimate
            self.t_measurement = r.t_frame
            if self.latency.observe(t, r.t_frame):
                self._event(t, EventKind.NOTE, self.latency.report().describe())
            self._clear(Hold.LOST)
            self._clear(Hold.JUMP)
            if t - r.t_frame <= self.latency.stale_limit_s:
                self._clear(Hold.STALE)
            if r.status is VisionStatus.REACQUIRED and self.smoother.mode is SmootherMode.TRACKING:
                self._restart = True
            if r.dq_target is not None:
                self._per_frame_target = r.dq_target
                if r.v_c is not None:
                    self.last_v_c = r.v_c
                if r.v_c_capped is not None:
                    self.last_v_c_capped = r.v_c_capped
            self._convergence(r)
            self._maybe_resume(t)
            return
        if r.status is VisionStatus.OUTLIER:
            # inside the jump limits, only beyond the filter's gate (planar PnP's other solution):
            # the estimate is unchanged; the frame neither counts towards convergence nor resets it
            return
        self.monitor.reset()
        if r.status in (VisionStatus.LOST, VisionStatus.ERROR, VisionStatus.PARTIAL):
            self.counters.lost += 1
            self._lost_streak += 1
            if self._lost_streak >= self.safety.lost_frames:
                self._hold(Hold.LOST, r.reason or "target not found", t)
        elif r.status in (VisionStatus.JUMP, VisionStatus.REACQUIRING):
            if r.status is VisionStatus.JUMP:
                self.counters.jumps += 1
            self._hold(Hold.JUMP, r.reason, t)

    def _convergence(self, r: VisionResult) -> None:
        conv = self.convergence
        if not r.pose_checked:  # a pose the estimator's model check did not pass never counts
            self.monitor.reset()
            if not self._unchecked_noted:
                self._unchecked_noted = True
                self._event(
                    r.t_frame, EventKind.NOTE, "convergence not counted: pose without a passed model check"
                )
            return
        if self.phase != "law" or r.e is None:  # the image phase (or the hand-over) still drives
            self.monitor.reset()
            return
        change = self.monitor.update(r.e, r.t_frame)
        if change == "left":
            t_mm, r_rad = self.monitor.filtered
            self._event(
                r.t_frame,
                EventKind.UNCONVERGED,
                f"filtered error {1e3 * t_mm:.2f} mm / {math.degrees(r_rad):.2f} deg beyond "
                f"{conv.exit_fraction:g}x the tolerance",
            )
        if not self.monitor.converged:
            return
        if self.converged_at is None:
            self.converged_at = self.monitor.since
            self.converged_frame = r.index
            t_mm, r_rad = self.monitor.filtered
            self._event(
                r.t_frame,
                EventKind.CONVERGED,
                f"filtered error {1e3 * t_mm:.3f} mm / {math.degrees(r_rad):.3f} deg within "
                f"{conv.describe()} since t={self.monitor.since:.3f} s (frame {r.index})",
            )
        if self.stop_on_converge:
            self.request_stop(EndReason.CONVERGED, r.t_frame)

    # -- 1 kHz ---------------------------------------------------------------------------------
    def tick(self, q: np.ndarray, t: float) -> np.ndarray:
        """The command sample (rad/s) for the period starting at ``t`` with the arm at ``q``."""
        c = self.counters
        c.ticks += 1
        self.apply_posted(t)
        if self.t_camera_ok is None:
            self.t_camera_ok = t  # the camera-loss clock starts with the run
        self._check_camera_loss(t)
        if self.t_measurement is not None and t - self.t_measurement > self.latency.stale_limit_s:
            self._hold(Hold.STALE, f"newest pose is {1e3 * (t - self.t_measurement):.0f} ms old", t)
        if self.end is None and not self.holds and self.smoother.mode is SmootherMode.TRACKING:
            self._update_target(q, t)
        dq = self.smoother.update(q)
        self.last_dq = dq
        return dq

    def brake_tick(self, q: np.ndarray) -> np.ndarray:
        """A tick of the smoother alone (rad/s): the runners' way to finish a stop after a failure.

        Used when the core's own logic raised: the smoother, already stopping (call
        :meth:`request_stop` first), keeps decelerating on its jerk-limited profile.
        """
        self.smoother.stop("internal error")
        dq = self.smoother.update(q)
        self.last_dq = dq
        return dq

    def _exclude_unreachable(self, t: float, exc: UnreachableGoal) -> bool:
        """In the image phase, with other blobs seen: a pose whose desired camera pose is outside the
        workspace (under the table: not the view of a block resting on it) is of another object, fitted
        as the block: have the vision side exclude it, drop its estimate and go on; True when it did
        (else the run ends). A goal out of the arm's reach always ends the run."""
        acq = self.acquisition
        if acq is None or acq.phase is not AcquisitionPhase.IMAGE or self.exclude_blob is None:
            return False
        if exc.kind != "outside_workspace":  # a block beyond the arm's reach is a block: say so, stop
            return False
        if self._exclusion_pending:  # the request is on its way: hold on until the estimate is dropped
            self.estimate = None
            return True
        if self._other_blobs <= 0:
            return False
        if self.estimate is None:
            return False
        self.exclude_blob(f"{exc.kind}: {exc}", self.estimate.at(t)[:3, 3])
        self._exclusion_pending = True
        self.estimate = None
        acq.forget_point()
        self._event(
            t,
            EventKind.NOTE,
            f"the blob's pose gives an unreachable goal ({exc}); other blobs were seen: excluding it",
        )
        return True

    def _update_target(self, q: np.ndarray, t: float) -> None:
        if self.servo is None:
            if self._per_frame_target is not None:
                self.smoother.set_target(self._per_frame_target)
                self._per_frame_target = None
            return
        acq = self.acquisition
        if acq is not None:
            self._acquisition_events(acq.advance(t), t)
        if not self.servo.ready(self.estimate):
            return
        if not (self._restart or self.last_output is None or self.counters.ticks % self.servo_every == 0):
            return
        if self._restart:
            self.servo.reset()
            self._restart = False
        try:
            out = self.servo.update(q, t, self.estimate)
        except UnreachableGoal as exc:  # the goal is out of reach or outside the workspace: say so, stop
            if self._exclude_unreachable(t, exc):
                return
            self.request_stop(EndReason(exc.kind), t, str(exc))
            return
        except Exception as exc:  # never let a numerical problem escape the 1 kHz loop
            self.counters.servo_errors += 1
            self.request_stop(EndReason.INTERNAL_ERROR, t, f"servo update raised {type(exc).__name__}: {exc}")
            return
        self.counters.servo_updates += 1
        if out.command is not None and out.command.symmetry:
            self._event(t, EventKind.NOTE, out.command.symmetry)
        self.last_output = out
        k = self.latency.gain_factor  # late information: act more slowly
        self.last_v_c = out.v_c * k
        self.last_v_c_capped = out.v_c_capped * k
        self.smoother.set_target(out.dq * k)


# =============================================================================================
# Real-time thread
# =============================================================================================
#: Period deviations / lateness above this count as "over budget": about the slack of a libfranka cycle (s).
CYCLE_BUDGET_S = 5e-4


def _ms(x: float) -> float:
    return round(1e3 * float(x), 4)


class TimingStats:
    """Wall-clock timing of a periodic loop (seconds), recorded without per-cycle allocation.

    * ``periods``: time between consecutive cycle starts; its *deviation* is
      ``|period - nominal|`` (a late cycle counts twice: its long period and the
      short one that catches up);
    * ``lateness``: cycle start minus its absolute deadline (sleep-paced loops
      only; includes the constant part of the wake-up delay that the deviation
      cancels out);
    * ``work``: time spent in ``step()``.
    """

    def __init__(self) -> None:
        self.periods = array("d")
        self.lateness = array("d")
        self.work = array("d")

    def summary(self, nominal: float) -> dict:
        if not len(self.periods):
            return {"cycles": 0}
        # copies (a view would pin the arrays' buffers: a running loop could no longer append)
        p = np.array(self.periods, dtype=np.float64)
        dev = np.abs(p - nominal)
        w = np.array(self.work, dtype=np.float64) if len(self.work) else np.zeros(1)
        q = np.percentile(dev, [50, 99, 99.9])
        out: dict = {
            "cycles": int(p.size),
            "period_ms_mean": _ms(p.mean()),
            "period_dev_ms_p50": _ms(q[0]),
            "period_dev_ms_p99": _ms(q[1]),
            "period_dev_ms_p999": _ms(q[2]),
            "period_dev_ms_max": _ms(dev.max()),
            "cycles_over_0_5ms": int(np.count_nonzero(dev > CYCLE_BUDGET_S)),
            "work_ms_p50": _ms(np.percentile(w, 50)),
            "work_ms_p99": _ms(np.percentile(w, 99)),
            "work_ms_max": _ms(w.max()),
            "overruns": int(np.count_nonzero(p > 1.5 * nominal)),
        }
        if len(self.lateness):
            la = np.array(self.lateness, dtype=np.float64)
            ql = np.percentile(la, [50, 99, 99.9])
            out.update(
                {
                    "late_ms_p50": _ms(ql[0]),
                    "late_ms_p99": _ms(ql[1]),
                    "late_ms_p999": _ms(ql[2]),
                    "late_ms_max": _ms(la.max()),
                    "late_over_0_5ms": int(np.count_nonzero(la > CYCLE_BUDGET_S)),
                }
            )
        return out


class ControlThread(threading.Thread):
    """Runs ``step()`` every ``period`` s on the wall clock (absolute deadlines, no drift).

    ``step`` returns False to end the loop. When ``wait_cycle`` is given (a
    robot that clocks its own 1 kHz loop, e.g. ``drivers.franka``) the thread
    is paced by it instead of by sleeping. Timing of every cycle is recorded
    in :attr:`timing` (see :class:`TimingStats`). A cycle that starts more than
    50 ms late (debugger, suspend) re-anchors the deadlines; smaller delays are
    caught up with back-to-back cycles, so the number of commands per second
    stays the robot's.

    ``tuning`` (:class:`~servo_app.loop.rt_tuning.LoopTuning`) sets the wait
    (sleep, then busy-wait the last ``spin_s``), the timer slack, and optionally
    SCHED_FIFO and CPU pinning; they are applied from inside the thread when it
    starts, best effort, and what was in effect is in :attr:`scheduling`.

    Why a thread (and not a process) for the 1 kHz loop: it must own the robot
    connection and read the joint state every cycle, and its work per cycle is
    small (``bench servo`` measures it). What can delay it is the GIL held by
    other Python threads -- the switch interval is lowered to 0.2 ms while it
    runs, and the perception runner (``servo_app.loop.realtime``) can move
    perception into its own process for that reason.
    """

    def __init__(
        self,
        step: Callable[[], bool],
        period: float = 1e-3,
        *,
        wait_cycle: Callable[[float], bool] | None = None,
        name: str = "servo-1kHz",
        record: int = 200_000,
        tuning: LoopTuning | None = None,
    ) -> None:
        super().__init__(name=name, daemon=True)
        self._step = step
        self.period = float(period)
        self._wait_cycle = wait_cycle
        self._stop_evt = threading.Event()
        self.timing = TimingStats()
        self._record = record
        self.tuning = tuning if tuning is not None else LoopTuning()
        if self.tuning.spin_s >= self.period:
            raise ValueError(
                f"spin_s ({self.tuning.spin_s} s) must be shorter than the period ({self.period} s)"
            )
        self.scheduling: ThreadScheduling | None = None
        self.error: BaseException | None = None

    def stop(self) -> None:
        self._stop_evt.set()

    def run(self) -> None:
        try:
            self.scheduling = configure_current_thread(self.tuning)
            self._loop()
        except BaseException as exc:  # reported by the runner
            self.error = exc

    def _loop(self) -> None:
        period, spin, record = self.period, self.tuning.spin_s, self._record
        periods, lateness, work = self.timing.periods, self.timing.lateness, self.timing.work
        perf, stopped, wait_cycle, step = (
            time.perf_counter,
            self._stop_evt.is_set,
            self._wait_cycle,
            self._step,
        )
        deadline = perf()
        prev = None
        while not stopped():
            if wait_cycle is not None:
                if not wait_cycle(0.1):
                    continue
                start = perf()
            else:
                deadline += period
                if deadline - perf() < -0.05:  # hopelessly late (debugger, suspend): re-anchor
                    start = perf()
                    late = start - deadline
                    deadline = start
                else:
                    wait_until(deadline, spin)
                    start = perf()
                    late = start - deadline
                if len(lateness) < record:
                    lateness.append(late)
            if prev is not None and len(periods) < record:
                periods.append(start - prev)
            prev = start
            keep_going = step()
            if len(work) < record:
                work.append(perf() - start)
            if not keep_going:
                break


class Mailbox:
    """Thread-safe FIFO of vision results for the control thread (append / drain, never blocks)."""

    def __init__(self, maxlen: int = 64) -> None:
        self._q: collections.deque = collections.deque(maxlen=maxlen)

    def put(self, item: object) -> None:
        self._q.append(item)

    def drain(self) -> list:
        out = []
        while True:
            try:
                out.append(self._q.popleft())
            except IndexError:
                return out
