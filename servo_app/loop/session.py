"""One servo run: options, the stages built from the config, the record, and the summary.

``ServoSession(cfg, devices, options)`` wires everything a runner needs
(:mod:`servo_app.loop.lockstep` for the sim clock, :mod:`servo_app.loop.realtime`
for hardware): kinematics, law, mapping, smoother, target filter, perception,
the vision worker, the control core, the scene (truth / set-up in sim), the
run log, the AGV status watch and the perception recovery policy. Runners then
call :meth:`ServoSession.record_result` for each applied vision result and
:meth:`ServoSession.finish` at the end.

The run log is best-effort (:mod:`servo_app.loop.runlog`): a write error
becomes a ``log_error`` event, one warning line and a terminal
``LOG_WRITE_ERROR`` stop (jerk-limited); the rows stay in memory for the summary.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from drivers.errors import DriverError
from servo_app.config import AppConfig
from servo_app.control import PandaKinematics, check_stream
from servo_app.control.acquisition import ImageAcquisition
from servo_app.control.target_filter import FilterParams
from servo_app.devices import Devices
from servo_app.loop.agv_watch import DEFAULT_PERIOD_S, AgvWatch
from servo_app.loop.control_thread import ControlCore, Event
from servo_app.loop.recovery import DEFAULT_MAX_RESTARTS, PerceptionRecovery
from servo_app.loop.runlog import RunLog, make_run_dir
from servo_app.loop.scene import EndpointGoal, Scene, make_scene, setup_offset, true_error
from servo_app.loop.servo_update import ApproachCap, ServoUpdate
from servo_app.loop.status import EndReason, EventKind, RunFailure, VisionStatus
from servo_app.loop.truth_estimator import TruthEstimator
from servo_app.loop.vision import VisionResult, VisionWorker
from servo_app.loop.wiring import (
    build_estimator,
    build_filter,
    build_law,
    build_mapper,
    build_smoother,
    default_filter_params,
    hand_eye,
    symmetry_group,
)
from servo_app.perception.colour_blob import BlobSettings, ColourBlobFinder
from servo_app.perception.registry import ESTIMATORS, PoseEstimator

#: ``RunOptions.estimator`` value for the simulator's ground truth instead of an estimator.
TRUTH = "truth"

#: Default initial camera offset from the desired pose: tx ty tz (m), rx ry rz (deg).
DEFAULT_OFFSET = (0.05, -0.04, -0.10, -7.0, 8.0, 20.0)

#: Default extra time (s) after ``servo.safety.stale_frame_s`` a failing camera gets before the run ends.
DEFAULT_CAMERA_LOSS_GRACE_S = 2.0

#: Default ``run.max_lost_fraction``: share of frames without the target above which a run fails.
DEFAULT_MAX_LOST_FRACTION = 0.2

#: Frame statuses that count as "target lost" (no pose of the target in that frame).
LOST_STATUSES = (VisionStatus.LOST, VisionStatus.ERROR)


def row_lost(row: dict[str, Any]) -> bool:
    """A logged frame without the target: no pose, except a colour blob the acquisition acted on
    (image phase, or a blob confirming the estimate: the arm did not hold for it)."""
    status = VisionStatus(row["status"])
    if status is VisionStatus.PARTIAL:
        return not row.get("partial_used", False)
    return status in LOST_STATUSES


Offset6 = tuple[float, float, float, float, float, float]


def run_setting(cfg: AppConfig, option: Any, key: str, default: Any) -> Any:
    """``option`` when given, else the config's ``run.<key>`` when its run section has that key, else
    ``default`` (a run-section key may be added to the config tree without touching the runners)."""
    if option is not None:
        return option
    return getattr(cfg.run, key, default)


def warn_stderr(message: str) -> None:
    """One warning line on stderr (the default ``warn`` of a session)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def target_loss(
    rows: list[dict[str, Any]], t_end: float, max_lost_fraction: float, lost_frames: int
) -> dict[str, Any]:
    """How long the target was lost over a run's frames, and whether that fails the run.

    Args:
        rows: the run log's rows, one per frame in order (``status``, ``phase``; ``t``, s from the run
            start); a frame is lost as :func:`row_lost` says.
        t_end: end of the run, s from the run start (closes a gap still open at the end).
        max_lost_fraction: ``run.max_lost_fraction``, share of frames (0..1).
        lost_frames: ``servo.safety.lost_frames``: a trailing gap this long is "lost at the end".

    Returns:
        ``frames``, ``lost_frames`` (status lost or error), ``lost_fraction``, the longest gap of
        consecutive lost frames (``longest_gap_frames``; ``longest_gap_s`` from its first lost frame to
        the next frame with the target, or to ``t_end``), ``lost_at_end``, ``max_lost_fraction`` and
        ``failed`` (a one-line reason, or None).
    """
    n_lost = longest = run = 0
    longest_s = 0.0
    t_gap = 0.0
    for r in rows:
        if row_lost(r):
            if run == 0:
                t_gap = float(r["t"])
            run += 1
            n_lost += 1
            continue
        if run:
            longest, longest_s = max(longest, run), max(longest_s, float(r["t"]) - t_gap)
        run = 0
    if run:
        longest, longest_s = max(longest, run), max(longest_s, t_end - t_gap)
    n = len(rows)
    fraction = n_lost / n if n else 0.0
    at_end = run >= max(1, lost_frames)
    reasons = []
    if fraction > max_lost_fraction:
        reasons.append(
            f"target lost in {n_lost} of {n} frames ({100 * fraction:.0f} %, more than "
            f"run.max_lost_fraction {100 * max_lost_fraction:.0f} %)"
        )
    if at_end:
        reasons.append(f"target lost at the end (the last {run} frames, {t_end - t_gap:.2f} s)")
    return {
        "frames": n,
        "lost_frames": n_lost,
        "lost_fraction": round(fraction, 4),
        "longest_gap_frames": longest,
        "longest_gap_s": round(longest_s, 4),
        "lost_at_end": at_end,
        "max_lost_fraction": max_lost_fraction,
        "failed": "; ".join(reasons) or None,
    }


def joint_limit_distance(
    stream: np.ndarray, q0: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, dt: float, margin: float
) -> dict[str, Any]:
    """Closest approach of the commanded joint positions to their limits (rad).

    The positions are ``q0 + dt·cumsum(stream)`` (the 1 kHz command samples, rad/s, integrated as
    :func:`~servo_app.control.check_stream` does) and ``q0`` itself. Returns ``min_rad`` (over
    joints and samples), ``joint`` (1-based) where it occurred, ``per_joint_rad``, ``margin_rad``
    (``servo.mapping.joint_margin_rad``) and ``margin_held`` (no sample inside the margin that
    was not already inside it at the start).
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q = q0[None] if not len(stream) else np.vstack([q0, q0 + dt * np.cumsum(stream, axis=0)])
    d = np.minimum(q - np.asarray(q_min), np.asarray(q_max) - q).min(axis=0)
    d0 = np.minimum(q0 - np.asarray(q_min), np.asarray(q_max) - q0)
    held = bool(np.all((d >= margin - 1e-9) | (d >= d0 - 1e-9)))
    j = int(np.argmin(d))
    return {
        "min_rad": round(float(d[j]), 5),
        "joint": j + 1,
        "per_joint_rad": d.round(5).tolist(),
        "margin_rad": margin,
        "margin_held": held,
    }


class RunOptions(BaseModel):
    """How to run (what the config does not say). Units: m, deg (offset only), s."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    estimator: str | None = Field(
        None,
        description="override perception.estimator: a registered estimator, or 'truth' for the simulator's "
        "ground truth (sim and mock only)",
    )
    truth_noise: tuple[float, float] = Field(
        (0.0, 0.0), description="truth estimator noise std: translation (m), rotation (rad)"
    )
    servo_update: Literal["predictive", "per_frame"] = Field(
        "predictive",
        description="predictive = law at the control rate on FK + target estimate; per_frame = classic "
        "law once per frame, held",
    )
    servo_every: int = Field(1, ge=1, le=100, description="control ticks between predictive servo updates")
    vision_latency_s: float = Field(
        0.03, ge=0, le=1.0, description="lockstep: sim time between a frame's capture and its result"
    )
    latency_from_wall: bool = Field(
        False, description="lockstep: use the measured wall time of each vision step as its latency"
    )
    stop_on_converge: bool | None = Field(
        None, description="end when converged (default: static target only)"
    )
    offset: Offset6 | None = Field(
        DEFAULT_OFFSET,
        description="initial camera offset from the desired pose (sim only): m, m, m, deg, deg, deg",
    )
    target: Literal["static", "moving"] = Field("static", description="moving = the AGV drives the block")
    target_speed: float = Field(0.05, ge=0, le=0.5, description="moving target speed (m/s)")
    target_start_s: float = Field(0.0, ge=0, description="moving target: start driving at this time (s)")
    max_time_s: float | None = Field(None, gt=0, description="override run.max_duration_s")
    feed_forward: bool | None = Field(None, description="override servo.feed_forward")
    approach: ApproachCap = Field(default_factory=ApproachCap, description="braking-distance cap")
    filter: FilterParams | None = Field(
        None, description="target filter noise model (default: per perception pipeline)"
    )
    log_dir: Path | None = Field(None, description="run directory (default run.log_dir/<stamp>-<name>)")
    write_log: bool = Field(True, description="write CSV/JSON/plots (False: keep in memory only)")
    plots: bool = Field(True, description="write PNG plots at the end")
    name: str = Field("servo", description="run name (directory suffix)")
    vision_mode: Literal["thread", "process"] = Field(
        "process", description="realtime: perception in a thread of this process or in its own process"
    )
    record_samples: bool = Field(True, description="keep every command sample (for check_stream)")
    perception_restarts: int | None = Field(
        None,
        ge=0,
        le=100,
        description="restarts of a dead perception process before the run ends "
        f"(default run.perception_restarts, else {DEFAULT_MAX_RESTARTS})",
    )
    camera_loss_grace_s: float | None = Field(
        None,
        ge=0,
        le=60,
        description="end the run when the camera has failed for servo.safety.stale_frame_s + this long "
        f"since its last frame, s (default run.camera_loss_grace_s, else {DEFAULT_CAMERA_LOSS_GRACE_S})",
    )
    agv_status_period_s: float = Field(
        DEFAULT_PERIOD_S, gt=0, le=1.0, description="read the AGV's status() this often (run clock, s)"
    )


def endpoint_goal(cfg: AppConfig, estimator: str) -> EndpointGoal | None:
    """The stereo end-point task's goal when the run uses the ``endpoint`` estimator, else None.

    Raises:
        ValueError: ``perception.endpoint.object`` is not set (``run --object``).
    """
    if estimator != "endpoint":
        return None
    p = cfg.perception.params("endpoint")
    obj = p.chosen()  # type: ignore[attr-defined]
    return EndpointGoal(
        obj.name,
        float(p.pregrasp_height_m),  # type: ignore[attr-defined]
        p.R_goal(),  # type: ignore[attr-defined]
        np.asarray(cfg.servo.T_cdes_object, dtype=np.float64),
    )


class ServoSession:
    """Everything one run needs, built from the config (see module docstring)."""

    def __init__(
        self,
        cfg: AppConfig,
        devices: Devices,
        options: RunOptions | None = None,
        *,
        estimator: PoseEstimator | None = None,
        scene: Scene | None = None,
        progress: Callable[[dict[str, Any]], None] | None = None,
        warn: Callable[[str], None] = warn_stderr,
    ) -> None:
        self.cfg = cfg
        self.devices = devices
        self.options = o = options or RunOptions()
        self.progress = progress
        self.warn = warn
        s = cfg.servo
        self.kin = PandaKinematics()
        self.X = hand_eye(cfg)
        self.group = symmetry_group(cfg)
        name = o.estimator or cfg.perception.estimator
        self.scene = (
            scene if scene is not None else make_scene(devices, self.kin, self.X, endpoint_goal(cfg, name))
        )
        self.setup: dict[str, Any] = {}
        # the image-based acquisition runs on the predictive update only (per_frame is the classic loop)
        acquire = s.acquisition.enabled and o.servo_update == "predictive"
        end_point = getattr(self.scene, "end_point", False)  # the "camera" is a tool seen by a fixed camera
        if o.offset is not None and self.scene.has_truth:
            self.setup = setup_offset(
                self.scene,
                self.kin,
                self.X,
                s.T_cdes_object,
                o.offset,
                None if end_point else devices.camera.intrinsics,
                None if end_point else cfg.target.size_m,
                require_full_view=not acquire,
            )
            self.scene.sync(devices.robot.state().t)
        self.q_start = devices.robot.state().q.copy()
        limits = devices.robot.limits
        self.smoother = build_smoother(cfg, limits, self.q_start)
        ff = s.feed_forward if o.feed_forward is None else o.feed_forward
        self.feed_forward = ff
        if name != TRUTH and name not in ESTIMATORS:
            raise ESTIMATORS.unknown(name)
        fparams = (
            o.filter
            if o.filter is not None
            else default_filter_params(
                cfg.perception.estimator if name == TRUTH else name, devices.camera.has_depth
            )
        )
        target_filter = build_filter(cfg, fparams, ff)
        if estimator is None:
            if name == TRUTH:
                if not self.scene.has_truth:
                    raise ValueError("the truth estimator needs a simulated scene (mujoco or mock backends)")
                estimator = TruthEstimator(
                    self.scene.truth,
                    translation_noise=o.truth_noise[0],
                    rotation_noise=o.truth_noise[1],
                    seed=cfg.run.seed,
                )
            else:
                estimator = build_estimator(cfg, name)
        self.estimator = estimator
        self.estimator_name = name
        law_args = {}
        servo = None
        if o.servo_update == "per_frame":
            law_args = {
                "law": build_law(cfg),
                "mapper": build_mapper(cfg, self.kin.clone(), limits, self.X),
            }
        else:
            acquisition = None
            if acquire:
                acquisition = ImageAcquisition(
                    s.acquisition, tuple(cfg.target.size_m), float(np.asarray(s.T_cdes_object)[2, 3])
                )
            servo = ServoUpdate(
                build_law(cfg),
                build_mapper(cfg, self.kin, limits, self.X),
                self.kin,
                self.X,
                feed_forward=ff,
                approach=o.approach,
                acquisition=acquisition,
            )
        self.servo = servo
        blob_finder = None
        if servo is not None and servo.acquisition is not None:
            a = s.acquisition
            blob_finder = ColourBlobFinder(
                tuple(cfg.target.color_rgb),
                BlobSettings(
                    max_chroma_distance=a.max_chroma_distance,
                    min_area_px=a.min_area_px,
                    border_px=a.border_px,
                    exclude_radius_m=a.exclude_radius_m,
                    face_area_m2=float(np.prod(np.sort(np.asarray(cfg.target.size_m))[1:])),
                    min_face_area_m2=float(np.prod(np.sort(np.asarray(cfg.target.size_m))[:2])),
                ),
            )
        self.worker = VisionWorker(
            estimator,
            self.kin.clone(),
            self.X,
            target_filter,
            s.T_cdes_object,
            self.group,
            safety=s.safety,
            blob_finder=blob_finder,
            level_max_tilt_rad=math.radians(cfg.target.level_max_tilt_deg)
            if cfg.target.rests_level
            else None,
            table_z_m=ws.table_z_m if (ws := s.mapping.workspace).enabled else None,
            other_object_frames=s.acquisition.other_object_frames if blob_finder is not None else 0,
            **law_args,
        )
        stop_on_converge = o.stop_on_converge if o.stop_on_converge is not None else o.target == "static"
        grace = run_setting(cfg, o.camera_loss_grace_s, "camera_loss_grace_s", DEFAULT_CAMERA_LOSS_GRACE_S)
        self.camera_loss_s = s.safety.stale_frame_s + float(grace)
        self.core = ControlCore(
            self.smoother,
            servo,
            safety=s.safety,
            convergence=s.convergence,
            stop_on_converge=stop_on_converge,
            servo_every=o.servo_every,
            camera_loss_s=self.camera_loss_s,
            latency=s.latency,
        )
        if blob_finder is not None:
            self.core.exclude_blob = self.worker.request_exclusion
        self.agv_watch = (
            None if devices.agv is None else AgvWatch(devices.agv, self.core, o.agv_status_period_s)
        )
        restarts = run_setting(cfg, o.perception_restarts, "perception_restarts", DEFAULT_MAX_RESTARTS)
        self.recovery = PerceptionRecovery(estimator, self.core, int(restarts))
        self.max_time = o.max_time_s if o.max_time_s is not None else cfg.run.max_duration_s
        self.log = self._open_log()
        self._log_warned = False
        self.samples: list[np.ndarray] = []
        self.t0 = 0.0
        self.t_end = 0.0
        self._n_events = 0
        self.timing: dict[str, Any] = {}
        self.notes: list[str] = []
        self._truth_cache: dict[int, np.ndarray] = {}
        #: ``rgbd-servo run --record``: a ``servo_app.record.run_recorder.RunRecorder`` (None: no recording)
        self.recorder: Any = None
        #: ``rgbd-servo run --view``: a ``servo_app.view.live.LiveView`` (None: no live view)
        self.viewer: Any = None

    def _open_log(self) -> RunLog:
        """The run log (in memory only without ``write_log``).

        Raises:
            OSError: the run directory or its files cannot be created (an empty run directory
                made here is removed again).
        """
        o = self.options
        if not o.write_log:
            return RunLog(None)
        made = o.log_dir is None
        run_dir = make_run_dir(self.cfg.run.log_dir, o.name) if o.log_dir is None else Path(o.log_dir)
        try:
            return RunLog(run_dir)
        except OSError:
            if made:
                with contextlib.suppress(OSError):
                    run_dir.rmdir()
            raise

    # -- during the run ------------------------------------------------------------------
    def record_result(self, r: VisionResult, t_applied: float, q: np.ndarray) -> dict[str, Any]:
        """Log one applied vision result (after ``core.apply``)."""
        core = self.core
        true = None
        if self.scene.has_truth and r.index >= 0:
            T_true = self._truth_of(r)
            if T_true is not None:
                true = true_error(self.cfg.servo.T_cdes_object, T_true, self.group)
        row = self.log.iteration(
            t=t_applied - self.t0,
            frame=r.index,
            status=r.status,
            state=core.state,
            e=r.e,
            v_c=core.last_v_c,
            q=q,
            dq=core.last_dq,
            latency=t_applied - r.t_frame,
            processing=r.processing_s,
            reason=r.reason,
            true_error=true,
            raw_error=r.raw_errors,
            v_c_capped=core.last_v_c_capped,
            phase=None if core.acquisition is None else core.phase,
        )
        row["partial_used"] = core.partial_used  # in memory only: the blob stood in for the pose
        self.flush_events()
        if self.progress is not None:
            self.progress(row)
        return row

    def remember_truth(self, index: int, frame) -> None:
        """Keep the truth of a frame (mock scenes only know it at delivery time)."""
        if self.scene.has_truth:
            T = self.scene.truth(frame)
            if T is not None:
                self._truth_cache[index] = np.array(T)
                if len(self._truth_cache) > 64:
                    self._truth_cache.pop(min(self._truth_cache))

    def record_frame(self, frame, q: np.ndarray, t_frame: float, result: VisionResult) -> None:
        """Hand a processed frame, its joints (rad), capture time (s) and result to the recorder, if any.

        Called by the runners' vision step (never the 1 kHz one); the recorder only queues.
        """
        if self.recorder is not None:
            self.recorder.frame(frame, q, t_frame, result, self._truth_cache.get(frame.index))

    def view_frame(self, frame, q: np.ndarray, t_frame: float, result: VisionResult) -> None:
        """Hand a processed frame, its joints (rad), capture time (s) and result to the live view, if any.

        Called by the runners' vision step (never the 1 kHz one); the view only queues.
        """
        if self.viewer is not None:
            self.viewer.frame(frame, q, t_frame, result, self._truth_cache.get(frame.index))

    def _truth_of(self, r: VisionResult) -> np.ndarray | None:
        return self._truth_cache.get(r.index)

    def flush_events(self) -> None:
        """Write the core's new events to the run log (then act on any write error)."""
        evs: list[Event] = self.core.events
        n = len(evs)
        for ev in evs[self._n_events : n]:
            self.log.event(ev.t - self.t0, ev.kind, ev.detail)
        self._n_events = n
        self.check_log()

    def check_log(self) -> None:
        """Turn new run-log write errors into events, one warning line and a jerk-limited stop."""
        errors = self.log.new_errors()
        if not errors:
            return
        for message in errors:
            self.core.post_event(EventKind.LOG_ERROR, message)
        self.core.post_stop(EndReason.LOG_WRITE_ERROR, errors[0])
        if not self._log_warned:
            self._log_warned = True
            self.warn(f"run log: {errors[0]}; stopping the run (the record on disk is kept, whole rows only)")

    def poll_agv(self, t: float) -> None:
        """Read the AGV's status when it is due (``t`` on the run clock, s); outside the 1 kHz thread."""
        if self.agv_watch is not None:
            self.agv_watch.poll(t)

    def deactivate_robot(self) -> None:
        """Jerk-limited stop and no more commands (the runners call it once motion ends); never raises."""
        try:
            self.devices.robot.deactivate()
        except DriverError as exc:
            self.notes.append(f"deactivating the arm failed: {type(exc).__name__}: {exc}")

    # -- end of run ------------------------------------------------------------------------
    def stream(self) -> np.ndarray:
        return np.array(self.samples) if self.samples else np.zeros((0, self.smoother.n))

    def finish(self, clock: str) -> dict[str, Any]:
        """Close the log, write the summary, then the plots; returns the summary.

        The summary is written (atomically) before the plots are drawn and once more,
        naming them, after: an interrupted or failed plot cannot lose the run record.
        """
        self.core.apply_posted(self.t_end)  # requests posted after the last tick
        self.flush_events()
        self.log.close()
        core, cfg, o = self.core, self.cfg, self.options
        rows = self.log.rows
        stream = self.stream()
        violations = (
            check_stream(stream, self.smoother.limits, self.smoother.dt, q0=self.q_start)
            if len(stream)
            else []
        )
        last_fused = next((r for r in reversed(rows) if VisionStatus(r["status"]).fused), None)
        conv_t = None if core.converged_at is None else core.converged_at - self.t0
        conv_it = None
        if conv_t is not None:
            conv_it = next((r["iteration"] for r in rows if r["t"] >= conv_t - 1e-9), None)
        final = None
        if last_fused is not None:
            final = {"t_mm": 1e3 * last_fused["e_t"], "r_deg": math.degrees(last_fused["e_r"])}
        final_true = None
        if last_fused is not None and last_fused.get("true_e_t") is not None:
            final_true = {"t_mm": 1e3 * last_fused["true_e_t"], "r_deg": math.degrees(last_fused["true_e_r"])}
        stops = [
            {"t": round(e.t - self.t0, 4), "kind": e.kind, "reason": e.detail}
            for e in core.events
            if e.kind in (EventKind.STOP, EventKind.TERMINAL, EventKind.ROBOT_ERROR, EventKind.RESUME)
        ]
        s = cfg.servo
        loss = target_loss(
            rows,
            self.t_end - self.t0,
            float(run_setting(cfg, None, "max_lost_fraction", DEFAULT_MAX_LOST_FRACTION)),
            s.safety.lost_frames,
        )
        limits = self.devices.robot.limits
        summary: dict[str, Any] = {
            "config": cfg.source,
            "clock": clock,
            "camera": self.devices.camera.backend_name,
            "robot": self.devices.robot.backend_name,
            "estimator": self.estimator_name,
            "servo_update": o.servo_update,
            "law": s.law,
            "law_params": s.law_params().model_dump(mode="json"),
            "feed_forward": self.feed_forward,
            "target": o.target,
            "setup": self.setup,
            "iterations": len(rows),
            "fused": core.counters.fused,
            "lost": core.counters.lost,
            "time_s": round(self.t_end - self.t0, 4),
            "converged": core.converged_at is not None,
            "time_to_converge_s": None if conv_t is None else round(conv_t, 4),
            "iterations_to_converge": conv_it,
            "final_error": final,
            "final_true_error": final_true,
            "true_error_at_convergence": self._true_error_at_convergence(rows),
            "acquisition": self._acquisition_summary(),
            "terminal": core.terminal,
            "end_reason": core.end,
            "failure": None
            if loss["failed"] is None
            else {"reason": RunFailure.TARGET_LOST, "detail": loss["failed"]},
            "target_loss": loss,
            "stops": stops,
            "resumes": core.counters.resumes,
            "stream": {
                "samples": len(stream),
                "limit_violations": len(violations),
                "first_violation": None if not violations else violations[0].__dict__,
                "max_abs_dq": None if not len(stream) else np.abs(stream).max(axis=0).round(4).tolist(),
            },
            "joint_limits": joint_limit_distance(
                stream, self.q_start, limits.q_min, limits.q_max, self.smoother.dt, s.mapping.joint_margin_rad
            ),
            "q_start": self.q_start.round(6).tolist(),
            "q_final": self.devices.robot.state().q.round(6).tolist(),
            "timing": self.timing,
            "latency": self._latency_summary(),
            "notes": self.notes,
            "log_dir": None if self.log.dir is None else str(self.log.dir),
            "agv_status": None if self.agv_watch is None else self.agv_watch.summary(),
            "perception_process": self.recovery.summary(),
            "plots": [],
        }
        summary["log"] = self._log_record()
        self.log.write_summary(summary)
        self.summary = summary
        plots = self._plots(summary)
        if plots:
            summary["plots"] = [str(p) for p in plots]
            self.log.write_summary(summary)
        summary["log"] = self._log_record()
        late = self.log.new_errors()  # closing the files or writing the summary failed
        if late and not self._log_warned:
            self._log_warned = True
            self.warn(f"run log: {late[0]}; the record on disk is incomplete")
        return summary

    def _true_error_at_convergence(self, rows: list[dict[str, Any]]) -> dict[str, Any] | None:
        """Simulator truth of the frame that declared convergence (mm, deg), or None (not converged,
        or no truth)."""
        index = self.core.converged_frame
        if index is None:
            return None
        row = next((r for r in rows if r["frame"] == index), None)
        if row is None or row.get("true_e_t") is None:
            return None
        tol = self.cfg.servo.convergence
        return {
            "frame": index,
            "t_mm": round(1e3 * row["true_e_t"], 4),
            "r_deg": round(math.degrees(row["true_e_r"]), 4),
            "estimate_t_mm": None if row.get("e_t") is None else round(1e3 * row["e_t"], 4),
            "within_tolerance": bool(tol.met(row["true_e_t"], row["true_e_r"])),
        }

    def _acquisition_summary(self) -> dict[str, Any] | None:
        """The acquisition phases of the run: events (t from the run start, s) and whether it handed over."""
        acq = self.core.acquisition
        if acq is None:
            return None
        kinds = (EventKind.ACQUIRING, EventKind.HANDOVER, EventKind.ACQUIRED)
        events = [
            {"t": round(e.t - self.t0, 4), "kind": str(e.kind), "detail": e.detail}
            for e in self.core.events
            if e.kind in kinds
        ]
        t_handover = next((e["t"] for e in events if e["kind"] == EventKind.HANDOVER), None)
        return {
            "image_phase": any(e["kind"] == EventKind.ACQUIRING for e in events),
            "handed_over": acq.handed_over,
            "t_handover_s": t_handover,
            "phase_at_end": str(acq.phase),
            "partial_frames": self.core.counters.partial,
            "events": events,
        }

    def _latency_summary(self) -> dict[str, Any]:
        """The measured vision latency and what it did to the stale limit and the gain (s)."""
        gov = self.core.latency
        r = gov.report()
        return {
            "adapt": gov.params.adapt,
            "latency_p90_s": round(r.latency_s, 4),
            "interval_p90_s": round(r.interval_s, 4),
            "stale_limit_s": round(r.stale_limit_s, 4),
            "gain_factor": round(r.gain_factor, 3),
            "gain_reduced": gov.reduced_once,
            "message": r.describe() if gov.reduced_once else "",
        }

    def _plots(self, summary: dict[str, Any]) -> list[Path]:
        """Draw the plots (each written atomically); a failure is a note, never an exception."""
        if not (self.options.plots and self.log.dir is not None):
            return []
        title = f"{self.cfg.servo.law} {self.options.servo_update} {self.devices.camera.backend_name}"
        try:
            return self.log.plot(title)
        except Exception as exc:  # plots must never lose the run record
            summary["notes"].append(f"plotting failed: {type(exc).__name__}: {exc}")
            return []

    def _log_record(self) -> dict[str, Any]:
        """What the record on disk holds: rows in the CSV, write errors, whether it is complete."""
        errors = list(self.log.write_errors)
        return {
            "dir": None if self.log.dir is None else str(self.log.dir),
            "rows": len(self.log.rows),
            "csv_rows": self.log.csv_rows if self.log.dir is not None else None,
            "write_errors": errors,
            "complete": not errors,
        }
