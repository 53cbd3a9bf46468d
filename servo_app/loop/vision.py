"""Vision side of the servo loop: frame -> pose -> checks -> target estimate (-> law -> joints).

``VisionWorker.process(frame, q_frame, t_frame)`` runs once per camera frame,
in whatever thread or process the runner chose, and returns an immutable
:class:`VisionResult` for the 1 kHz side. Its explicit state:

* the perception pipeline (tracking mode: previous pose, ROI);
* the target estimate in the base frame (``target_filter``), fed with
  ``T_base_object = FK(q_frame) · T_flange_camera · T_camera_object``, or, for an end-point
  measurement (``ObjectPose.base_offset``: a fixed camera sees the tool and the goal),
  ``T_base_object = [R_base_goal, p_tool_FK(q_frame) + (p_goal - p_tool)_vision]``;
* the acquisition state machine::

      INIT --found--> TRACKING --jump--> REACQUIRING --2 consistent frames--> TRACKING
                         |  ^                 ^
                  not found  found, consistent with the prediction
                         v  |                 |
                        LOST --found, inconsistent (the target moved meanwhile)

  A measurement farther than (``safety.pose_jump_m``, ``safety.pose_jump_rad``) from the
  estimate's prediction at the frame time (base frame, so the camera's own
  motion does not count, and symmetry-aware) is never fused: it is reported
  as ``JUMP``; the target is re-acquired once two consecutive measurements
  agree with each other, and the estimate restarts from the newest one.

* in ``per_frame`` mode (the classic scheme, kept for comparison), its own law
  and joint mapping: the joint-velocity target is computed from this frame's
  pose and held by the control side until the next frame.

A found pose that puts the block's centre more than ``BELOW_TABLE_M`` below the table top
(``table_z_m``, base frame) is not the block -- another object of its colour that the
estimator fitted at the wrong range (a planar camera takes a smaller pink object for the
block farther away), or a wrong calibration -- and is reported ``LOST`` with a
``below_table`` reason, never fused.

With a blob finder, a blob clear of the image border that the estimator judged another
object (``size_mismatch``, ``inconsistent_scale``, ``below_table``: :data:`OTHER_OBJECT_REASONS`)
on ``other_object_frames`` consecutive frames is excluded
(:meth:`~servo_app.perception.colour_blob.ColourBlobFinder.exclude`), and the finder looks
for the block's blob among the others; the result says so in its ``note``.

The status of a result is a :class:`~servo_app.loop.status.VisionStatus` (its
members document what each means).
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from drivers.transforms import invert, pose_error, validate_T
from drivers.types import Frame
from servo_app.control import JointMapper, PandaKinematics, PoseServoLaw, pose_features
from servo_app.control.acquisition import CameraModel
from servo_app.control.level_support import level_object
from servo_app.control.supervision import SafetyParams, passed_model_check
from servo_app.control.symmetry import align_to_reference, choose_desired
from servo_app.control.target_filter import FilterOutcome, TargetEstimate, TargetFilter
from servo_app.loop.status import VisionStatus
from servo_app.perception.colour_blob import ColourBlobFinder, SeenBlob
from servo_app.perception.registry import PoseEstimator
from servo_app.perception.types import BlobObservation, ObjectPose, PoseQuality

#: A found pose whose block centre is more than this below the table top is not the block (m): a
#: block resting on the table has its centre half its thinnest edge above it.
BELOW_TABLE_M = 0.02
#: Estimator reasons that say the region it judged is another object, not the block (or the
#: calibration is off): the kinds the blob exclusion acts on.
OTHER_OBJECT_REASONS = ("size_mismatch", "inconsistent_scale", "below_table")


def other_object_reason(reason: str) -> bool:
    """Whether an estimator or worker ``reason`` says the region judged is another object."""
    core = reason.removeprefix("partial: colour blob only (")
    return core.startswith(OTHER_OBJECT_REASONS)


class Acquisition(str, Enum):
    INIT = "init"
    TRACKING = "tracking"
    LOST = "lost"
    REACQUIRING = "reacquiring"


@dataclass(frozen=True)
class VisionResult:
    """What one frame produced (all poses 4x4 in metres, times in s on the run clock).

    Attributes:
        index: frame index.
        t_frame: capture time of the frame.
        status: what the frame produced (:class:`VisionStatus`).
        reason: why not ``ok`` (estimator reason, jump size...).
        T_camera_object: the measurement (symmetry-aligned with the estimate), or None.
        T_base_object: the same in the base frame, or None.
        estimate: target estimate after fusing (state at ``t_frame``), or None when not fused.
        e: PBVS error (6,: m, rad) of the target *estimate* at the frame time against the desired
            pose (what the servo drives to zero; convergence is judged on it), or None.
        e_raw: the same for this frame's raw measurement, or None.
        dq_target: per_frame mode only: joint-velocity target (rad/s) for this frame.
        v_c: per_frame mode only: camera twist (camera frame, m/s and rad/s) for this frame, before
            the mapping's caps.
        processing_s: wall time spent in :meth:`VisionWorker.process`.
        timings_ms: the estimator's own stage timings.
        symmetry_note: the per_frame law's symmetry message, if any (the estimator's own note
            is in its ``PoseQuality.symmetry``, not repeated here).
        quality: the estimator's quality record of this frame's measurement (None when the
            estimator gave none: raised or returned garbage).
        v_c_capped: per_frame mode only: ``v_c`` after ``servo.mapping.v_max``/``omega_max``.
        blob: the block's colour blob in this frame (a partial observation), when the worker has a
            blob finder (image-based acquisition) and found one; else None.
        T_base_camera: camera pose at the frame (4x4, m), when the worker has a blob finder.
        camera: the frame's pinhole intrinsics (px), when the worker has a blob finder.
        note: something the run log should show once (a colour blob excluded as another object).
        blob_excluded: this frame excluded a colour blob as another object (``blob`` is then the
            finder's next choice, or None).
        recalled: with ``blob_excluded`` and no other blob in view: the newest other blob the
            finder had seen (where to look for the block), or None.
        other_blobs: blobs besides ``blob`` in view (not excluded) or remembered by the finder.
    """

    index: int
    t_frame: float
    status: VisionStatus
    reason: str = ""
    T_camera_object: np.ndarray | None = None
    T_base_object: np.ndarray | None = None
    estimate: TargetEstimate | None = None
    e: np.ndarray | None = None
    e_raw: np.ndarray | None = None
    dq_target: np.ndarray | None = None
    v_c: np.ndarray | None = None
    processing_s: float = 0.0
    timings_ms: dict[str, float] = field(default_factory=dict)
    symmetry_note: str = ""
    quality: PoseQuality | None = None
    v_c_capped: np.ndarray | None = None
    blob: BlobObservation | None = None
    T_base_camera: np.ndarray | None = None
    camera: CameraModel | None = None
    note: str = ""
    blob_excluded: bool = False
    recalled: SeenBlob | None = None
    other_blobs: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", VisionStatus(self.status))  # "ok" -> VisionStatus.OK

    @property
    def fused(self) -> bool:
        return self.status.fused

    @property
    def pose_checked(self) -> bool:
        """The measurement passed the estimator's model check (only such poses count for convergence)."""
        return passed_model_check(self.quality)

    @property
    def translation_error(self) -> float:
        return float("nan") if self.e is None else float(np.linalg.norm(self.e[:3]))

    @property
    def rotation_error(self) -> float:
        return float("nan") if self.e is None else float(np.linalg.norm(self.e[3:]))

    @property
    def raw_errors(self) -> tuple[float, float] | None:
        """(m, rad) norms of the raw measurement's error, or None."""
        if self.e_raw is None:
            return None
        return float(np.linalg.norm(self.e_raw[:3])), float(np.linalg.norm(self.e_raw[3:]))


@dataclass(frozen=True)
class _PerFrameLaw:
    """The per_frame law's output for one frame: error (6, m/rad), dq (rad/s), twists (camera frame)."""

    e: np.ndarray
    dq: np.ndarray
    v_c: np.ndarray
    v_c_capped: np.ndarray
    symmetry: str


class VisionWorker:
    """Per-frame processing with explicit state (see module docstring).

    Args:
        estimator: perception pipeline (``estimate(frame) -> ObjectPose``, ``reset()``).
        kin: kinematics for ``FK(q_frame)`` (this worker's own instance: pinocchio Data is not shared).
        T_flange_camera: hand-eye transform (4x4, m).
        target_filter: the base-frame target estimate (owned by this worker).
        T_cdes_object: desired object pose in the camera frame, for the logged error.
        symmetry_group: proper rotations of the block.
        safety: ``servo.safety`` (the jump rejection thresholds ``pose_jump_m``, ``pose_jump_rad``).
        law, mapper: given -> per_frame mode (the classic loop): the law runs here on each frame.
        blob_finder: given -> every result carries the frame's colour blob (a partial observation
            for the image-based acquisition), and a frame without a pose but with a blob is
            ``PARTIAL`` instead of ``LOST``.
        level_max_tilt_rad: given -> the block rests level (``target.rests_level``): each
            measured ``T_base_object`` within this tilt of level has its tilt removed
            (``servo_app.control.level_support``) before the filter sees it.
        table_z_m: given -> a pose with the block centre more than ``BELOW_TABLE_M`` below this
            (base frame, m) is ``LOST`` (``below_table``).
        other_object_frames: with a blob finder, exclude a blob judged another object on this many
            consecutive frames (0 = never).
    """

    def __init__(
        self,
        estimator: PoseEstimator,
        kin: PandaKinematics,
        T_flange_camera: np.ndarray,
        target_filter: TargetFilter,
        T_cdes_object: np.ndarray,
        symmetry_group: tuple[np.ndarray, ...] = (np.eye(3),),
        *,
        safety: SafetyParams | None = None,
        law: PoseServoLaw | None = None,
        mapper: JointMapper | None = None,
        blob_finder: ColourBlobFinder | None = None,
        level_max_tilt_rad: float | None = None,
        table_z_m: float | None = None,
        other_object_frames: int = 0,
    ) -> None:
        self.estimator = estimator
        self.table_z_m = table_z_m
        self.other_object_frames = int(other_object_frames)
        self._other_streak = 0
        #: exclusions asked by the control thread, taken by the next frame (thread-safe queue)
        self._exclusion_requests: queue.SimpleQueue[tuple[str, np.ndarray]] = queue.SimpleQueue()
        self.level_max_tilt_rad = level_max_tilt_rad
        self.blob_finder = blob_finder
        self.kin = kin
        self.X = validate_T(T_flange_camera, "T_flange_camera").copy()
        self.filter = target_filter
        self.T_cdes_object = validate_T(T_cdes_object, "T_cdes_object").copy()
        self.group = tuple(symmetry_group)
        self.safety = safety or SafetyParams()
        if (law is None) != (mapper is None):
            raise ValueError("per_frame mode needs both a law and a mapper")
        self.law = law
        self.mapper = mapper
        self.state = Acquisition.INIT
        self._candidate: np.ndarray | None = None
        self._T_cdes_chosen: np.ndarray | None = None  # equivalent desired pose chosen at (re)acquisition
        self._q_frame = np.zeros(kin.nq)
        self.n_frames = 0

    @property
    def per_frame(self) -> bool:
        return self.law is not None

    def reset(self) -> None:
        """Forget the target (next frame is a cold start)."""
        self.estimator.reset()
        if self.blob_finder is not None:
            self.blob_finder.reset()
        self._other_streak = 0
        self.filter.reset()
        if self.law is not None:
            self.law.reset()
        self.state = Acquisition.INIT
        self._candidate = None
        self._T_cdes_chosen = None

    # -- main entry -----------------------------------------------------------------------
    def process(self, frame: Frame, q_frame: np.ndarray, t_frame: float) -> VisionResult:
        """Process one frame captured at ``t_frame`` (s) with the arm at ``q_frame`` (rad). Never raises."""
        r = self._process(frame, q_frame, t_frame)
        if self.blob_finder is None:
            return r
        t0 = time.perf_counter()
        try:
            T_b_c = self.kin.fk(np.asarray(q_frame, dtype=np.float64)) @ self.X
            r, blob, notes, excluded, recalled = self._blob_and_exclusions(frame, r, T_b_c, self.blob_finder)
            cam = CameraModel.from_intrinsics(frame.intrinsics)
        except Exception:  # a partial observation is optional: never let it take the loop down
            return r
        status, reason = r.status, r.reason
        if blob is not None and status is VisionStatus.LOST:
            status, reason = VisionStatus.PARTIAL, f"partial: colour blob only ({reason})"
        return replace(
            r,
            status=status,
            reason=reason,
            blob=blob,
            T_base_camera=T_b_c,
            camera=cam,
            note="; ".join(notes),
            blob_excluded=excluded,
            recalled=recalled,
            other_blobs=self.blob_finder.n_others,
            processing_s=r.processing_s + time.perf_counter() - t0,
        )

    def _blob_and_exclusions(
        self, frame: Frame, r: VisionResult, T_b_c: np.ndarray, finder: ColourBlobFinder
    ) -> tuple[VisionResult, BlobObservation | None, list[str], bool, SeenBlob | None]:
        """The frame's blob after this frame's exclusions (a requested one, or a blob the estimator
        judged another object on ``other_object_frames`` frames), and ``r`` without a pose of an
        excluded object: (result, blob, notes for the log, whether anything was excluded, the other
        blob recalled when none is left in view)."""
        i = frame.intrinsics
        blob = finder.find(frame, T_b_c)
        notes: list[str] = []
        why = ""
        excluded = False
        try:
            request: tuple[str, np.ndarray] | None = self._exclusion_requests.get_nowait()
        except queue.Empty:
            request = None
        if request is not None:
            reason, point = request
            finder.exclude_point(point)
            excluded = True
            self._forget_target()
            r = replace(r, status=VisionStatus.LOST, reason=f"excluded_object: {reason}", estimate=None)
            notes.append(
                f"the object at {np.round(point, 3).tolist()} m excluded: the goal of its pose is unreachable"
            )
            if blob is not None and finder.excludes_blob(blob, i, T_b_c):
                why = "it is that object"
            else:
                notes.append("its blob was not in view")
                blob = finder.find(frame, T_b_c)  # the blob chosen before may be on its line of sight
        elif blob is not None and self._other_object(blob, r):
            why = f"the estimator judged it another object on {self.other_object_frames} frames ({r.reason})"
        recalled = None
        if why:
            assert blob is not None
            finder.exclude(blob, i, T_b_c)
            excluded = True
            notes.append(
                f"colour blob at ({blob.u:.0f}, {blob.v:.0f}) excluded: {why}; looking for the block's blob"
            )
            blob = finder.find(frame, T_b_c)
            if blob is None and (recalled := finder.recall()) is not None:
                b = recalled.blob
                notes.append(f"none in view, heading for the one last seen at ({b.u:.0f}, {b.v:.0f})")
        if r.T_base_object is not None and finder.excludes(r.T_base_object[:3, 3], T_b_c[:3, 3]):
            # a pose of an excluded object (the estimator fits its own region): never fused
            self._forget_target()
            reason = "excluded_object: the pose is of an excluded colour blob"
            r = replace(r, status=VisionStatus.LOST, reason=reason, estimate=None)
        return r, blob, notes, excluded, recalled

    def _forget_target(self) -> None:
        """Drop the target estimate and the estimator's tracking (the pose was of an excluded object)."""
        self.estimator.reset()
        self.filter.reset()
        self.state = Acquisition.INIT
        self._candidate = None
        self._T_cdes_chosen = None

    def request_exclusion(self, reason: str, point: np.ndarray) -> None:
        """Exclude the object whose estimated centre is ``point`` (base frame, m) from the next frame on,
        with the blob that shows it: the control side found the goal of its pose unreachable while
        other blobs were seen. The target estimate is dropped with it. Thread-safe (a queue the vision
        side reads once per frame)."""
        self._exclusion_requests.put((reason, np.asarray(point, dtype=np.float64).copy()))

    def _other_object(self, blob: BlobObservation, r: VisionResult) -> bool:
        """Count frames whose blob, clear of the border, the estimator judged another object; True
        (and the count restarts) when there were ``other_object_frames`` in a row."""
        if self.other_object_frames <= 0:
            return False
        if r.status is not VisionStatus.LOST or blob.touches_border or not other_object_reason(r.reason):
            self._other_streak = 0
            return False
        self._other_streak += 1
        if self._other_streak < self.other_object_frames:
            return False
        self._other_streak = 0
        return True

    def _process(self, frame: Frame, q_frame: np.ndarray, t_frame: float) -> VisionResult:
        t0 = time.perf_counter()
        self.n_frames += 1
        self._q_frame = np.asarray(q_frame, dtype=np.float64)
        index = int(getattr(frame, "index", -1))
        try:
            pose = self.estimator.estimate(frame)
        except Exception as exc:  # a broken estimator must not take the loop down
            return self._lost(
                index, t_frame, f"error: estimator raised {type(exc).__name__}: {exc}", t0, VisionStatus.ERROR
            )
        if not isinstance(pose, ObjectPose):
            return self._lost(
                index, t_frame, f"error: estimator returned {type(pose).__name__}", t0, VisionStatus.ERROR
            )
        timings = dict(pose.quality.timings_ms)
        if not pose.found:
            return self._lost(
                index, t_frame, pose.quality.reason or "not_found", t0, VisionStatus.LOST, timings
            )
        try:
            T_c_o = validate_T(pose.T_camera_object, "T_camera_object")
            T_b_c = self.kin.fk(q_frame) @ self.X
            if pose.base_offset is not None:
                # end-point measurement: the goal relative to the tool, both seen by one fixed camera;
                # the tool ("camera") position comes from FK, so the camera's calibration error cancels
                T_b_o = np.array(validate_T(pose.base_offset, "base_offset"), dtype=np.float64)
                T_b_o[:3, 3] += T_b_c[:3, 3]
                T_c_o = invert(T_b_c) @ T_b_o
        except ValueError as exc:
            return self._lost(index, t_frame, f"error: {exc}", t0, VisionStatus.ERROR, timings)
        if self.table_z_m is not None and pose.base_offset is None:
            z = float((T_b_c @ T_c_o)[2, 3])
            if z < self.table_z_m - BELOW_TABLE_M:
                return self._lost(
                    index,
                    t_frame,
                    f"below_table: the block's centre would be {1e3 * (self.table_z_m - z):.0f} mm below "
                    f"the table top (z {self.table_z_m:g} m): another object of its colour, or a wrong "
                    "calibration",
                    t0,
                    VisionStatus.LOST,
                    timings,
                )
        return self._measured(index, t_frame, T_c_o, T_b_c, t0, timings, pose.quality)

    # -- helpers --------------------------------------------------------------------------
    def _lost(
        self,
        index: int,
        t: float,
        reason: str,
        t0: float,
        status: VisionStatus,
        timings: dict | None = None,
    ) -> VisionResult:
        if self.state is Acquisition.TRACKING:
            self.state = Acquisition.LOST
        return VisionResult(
            index, t, status, reason, processing_s=time.perf_counter() - t0, timings_ms=timings or {}
        )

    def _jump(self, T_a: np.ndarray, T_b: np.ndarray) -> tuple[bool, float, float]:
        dt, dr = pose_error(T_a, T_b)
        return (dt > self.safety.pose_jump_m or dr > self.safety.pose_jump_rad), dt, dr

    def _measured(
        self,
        index: int,
        t: float,
        T_c_o: np.ndarray,
        T_b_c: np.ndarray,
        t0: float,
        timings: dict,
        quality: PoseQuality,
    ) -> VisionResult:
        T_b_o = T_b_c @ T_c_o
        if self.level_max_tilt_rad is not None:
            T_b_o = level_object(T_b_o, self.level_max_tilt_rad)[0]
        status, reason = VisionStatus.OK, ""
        if self.state is Acquisition.INIT:
            self.filter.reset(T_b_o, t)
            status = VisionStatus.REACQUIRED
        elif self.state is Acquisition.REACQUIRING:
            assert self._candidate is not None
            T_pred = self.filter.predict(t).T_base_object
            T_f = self._align(T_b_o, T_pred)
            if not self._jump(T_pred, T_f)[0]:
                # the jump was a one-frame outlier: back on the estimate
                T_b_o = T_f
                self.filter.update(T_b_o, t)
            else:
                T_b_o = self._align(T_b_o, self._candidate)
                jumped, dt, dr = self._jump(self._candidate, T_b_o)
                if jumped:
                    self._candidate = T_b_o
                    return self._reject(index, t, T_c_o, T_b_o, t0, timings, VisionStatus.REACQUIRING, dt, dr)
                self.filter.reset(T_b_o, t)
                status = VisionStatus.REACQUIRED
        else:  # TRACKING or LOST: compare with the estimate's prediction
            T_pred = self.filter.predict(t).T_base_object
            T_b_o = self._align(T_b_o, T_pred)
            jumped, dt, dr = self._jump(T_pred, T_b_o)
            if jumped:
                self._candidate = T_b_o
                self.state = Acquisition.REACQUIRING
                return self._reject(index, t, T_c_o, T_b_o, t0, timings, VisionStatus.JUMP, dt, dr)
            if not self.filter.update(T_b_o, t):
                if self.filter.last_outcome is FilterOutcome.OUTLIER:
                    self.state = Acquisition.TRACKING
                    return VisionResult(
                        index,
                        t,
                        VisionStatus.OUTLIER,
                        "innovation beyond the target filter's gate: not fused",
                        invert(T_b_c) @ T_b_o,
                        T_b_o,
                        processing_s=time.perf_counter() - t0,
                        timings_ms=timings,
                    )
                reason = "out_of_order: measurement older than the estimate"
        self.state = Acquisition.TRACKING
        self._candidate = None
        T_c_o = invert(T_b_c) @ T_b_o  # the symmetry-aligned measurement in the camera frame
        est = self.filter.predict(t)
        T_c_o_est = invert(T_b_c) @ est.T_base_object  # what the servo sees at the frame time
        e_raw, e, law = self._error_and_law(T_c_o, T_c_o_est, t, status is VisionStatus.REACQUIRED)
        dt = time.perf_counter() - t0
        return VisionResult(
            index,
            t,
            status,
            reason,
            T_c_o,
            T_b_o,
            est,
            e if law is None else law.e,
            e_raw,
            None if law is None else law.dq,
            None if law is None else law.v_c,
            dt,
            timings,
            "" if law is None else law.symmetry,
            quality=quality,
            v_c_capped=None if law is None else law.v_c_capped,
        )

    def _align(self, T: np.ndarray, ref: np.ndarray) -> np.ndarray:
        if len(self.group) < 2:
            return T
        return align_to_reference(T, ref, self.group)[0]

    def _reject(
        self,
        index: int,
        t: float,
        T_c_o: np.ndarray,
        T_b_o: np.ndarray,
        t0: float,
        timings: dict,
        status: VisionStatus,
        dt: float,
        dr: float,
    ) -> VisionResult:
        reason = (
            f"pose jump {1e3 * dt:.1f} mm / {np.degrees(dr):.1f} deg "
            f"(limits {1e3 * self.safety.pose_jump_m:.0f} mm / "
            f"{np.degrees(self.safety.pose_jump_rad):.0f} deg)"
        )
        return VisionResult(
            index, t, status, reason, T_c_o, T_b_o, processing_s=time.perf_counter() - t0, timings_ms=timings
        )

    def _error_and_law(
        self, T_c_o: np.ndarray, T_c_o_est: np.ndarray, t: float, restart: bool
    ) -> tuple[np.ndarray, np.ndarray, _PerFrameLaw | None]:
        """(raw error, estimate error, per_frame law output or None); errors 6, m and rad."""
        if restart or self._T_cdes_chosen is None:
            # the equivalent desired pose the law will choose (it logs its own choice)
            self._T_cdes_chosen = choose_desired(self.T_cdes_object, T_c_o, self.group).T_cdes_object
        e_raw = pose_features(self._T_cdes_chosen, T_c_o).e
        e = pose_features(self._T_cdes_chosen, T_c_o_est).e
        if self.law is None or self.mapper is None:
            return e_raw, e, None
        if restart:
            self.law.reset()
        cmd = self.law.compute(T_c_o_est, t)
        joint = self.mapper.map(cmd.v_c, self._q_frame)
        law = _PerFrameLaw(cmd.e, joint.dq, cmd.v_c, cmd.v_c * joint.report.cartesian_scale, cmd.symmetry)
        return e_raw, e, law
