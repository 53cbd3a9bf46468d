"""Rerun perception on a recording and compare, frame by frame, with what the file recorded.

:func:`rerun_recording` reads a recording (``servo_app.record.reader.iter_bundles``),
runs one estimator over its frames in order -- the estimator ``rgbd-servo run``
and ``rgbd-servo perceive`` build, ``servo_app.loop.wiring.build_estimator``,
kept across frames so tracking works as in a run -- and compares each result
with the file's:

* the recorded estimate (``/perception/estimate`` and
  ``/pose/estimate/T_camera_object``, from ``rgbd-servo run --record`` or an
  earlier ``rgbd-servo replay --out``): found / lost changes and the pose
  difference (mm, deg) to the nearest symmetry-equivalent recorded pose (a run
  records its measurement aligned with its target estimate, which may be
  another equivalent pose of the block than the estimator's own);
* the recorded ground truth (``/pose/true/T_base_camera`` and
  ``/pose/true/T_base_object`` of a simulated recording): the error of the new
  estimate (mm, deg) to the nearest symmetry-equivalent true pose of the block.

With ``laws`` (:class:`LawReplay`), the config's servo law is also rerun: one
instance fed the new estimates, one the recorded ones, each at its frame's
time, and the difference of the camera twists they command is reported
(mm/s, deg/s, camera frame). This is the law at the frame rate on the
measurements themselves, not the loop's 1 kHz virtual measurements through the
target filter: it shows what a perception change does to the command.

All poses are ``T_camera_object`` in the camera optical frame (m). With an
output writer, the file is copied message by message (images are not
re-encoded) with the recorded estimates replaced by the new ones.

:func:`rerun_camera` does the same over the frames of a ``Camera`` that plays a
file to its end -- a librealsense ``.bag`` through the SR300 backend's playback
(``drivers.realsense.SR300Camera`` with ``playback_file``). A bag holds no
estimates and no ground truth, so every frame is ``?`` (nothing to compare
with) and its line gives the new pose instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers import errors
from drivers.transforms import invert, pose_error, thetau_from_R
from drivers.types import Frame
from servo_app.record import format as fmt
from servo_app.record.reader import FrameBundle, ReadState, T_of, iter_bundles

if TYPE_CHECKING:
    from drivers.camera import Camera
    from servo_app.control.law import PoseServoLaw
    from servo_app.perception.registry import PoseEstimator
    from servo_app.perception.types import ObjectPose
    from servo_app.record.writer import RecordingWriter

#: Topics an output file takes from the rerun, not from the input (the estimates).
REPLACED_TOPICS = frozenset({fmt.TOPIC_ESTIMATE, fmt.POSE_PREFIX + fmt.POSE_ESTIMATE})

#: Change marks of :attr:`FrameComparison.change`.
UNCHANGED, MOVED, FOUND, LOST, NEW = "=", "~", "+", "-", "?"


@dataclass(frozen=True)
class Tolerance:
    """Largest pose difference to a recorded estimate that counts as unchanged (mm, deg)."""

    mm: float = 0.01
    deg: float = 0.01


@dataclass
class FrameComparison:
    """One frame's new estimate against the file.

    Attributes:
        index: the frame's index; ``t``: its ``t_host`` (s, the recording's run clock).
        found: the new estimate found the block; ``reason``: why not (empty when found).
        recorded_found: the recorded estimate found it (None: the file has no estimate for it).
        diff_mm, diff_deg: new vs recorded pose (both found), mm and deg.
        truth_mm, truth_deg: new pose vs the nearest equivalent true pose (mm, deg), when both exist.
        change: ``=`` as recorded (within tolerance), ``~`` pose moved beyond it, ``+`` found where
            the recording had lost it, ``-`` lost where it was found, ``?`` nothing recorded to compare.
        t_mm, thetau_deg: the new pose ``T_camera_object`` when found: its translation (x, y, z; mm)
            and rotation θu (x, y, z; deg), in the camera optical frame. The line shows it when there
            is nothing to compare it with (no recorded estimate, no truth).
        twist_diff_mm_s, twist_diff_deg_s: with a :class:`LawReplay`, the norm of the difference
            between the camera twists the law commands on the new and on the recorded estimate
            (translation mm/s, rotation deg/s; camera frame), when both are found.
    """

    index: int
    t: float
    found: bool
    reason: str
    recorded_found: bool | None = None
    diff_mm: float | None = None
    diff_deg: float | None = None
    truth_mm: float | None = None
    truth_deg: float | None = None
    change: str = NEW
    t_mm: tuple[float, float, float] | None = None
    thetau_deg: tuple[float, float, float] | None = None
    twist_diff_mm_s: float | None = None
    twist_diff_deg_s: float | None = None

    def line(self) -> str:
        """One human-readable line (the ``replay`` command prints it per frame)."""
        state = "found" if self.found else f"lost ({self.reason or 'not found'})"
        parts = [f"{self.change} frame {self.index:5d} t={self.t:8.3f} s  {state}"]
        if self.recorded_found is not None:
            parts.append(f"recorded {'found' if self.recorded_found else 'lost'}")
        if self.diff_mm is not None and self.diff_deg is not None:
            parts.append(f"vs recorded {self.diff_mm:.3f} mm {self.diff_deg:.3f} deg")
        if self.twist_diff_mm_s is not None and self.twist_diff_deg_s is not None:
            dv, dw = self.twist_diff_mm_s, self.twist_diff_deg_s
            parts.append(f"twist vs recorded {dv:.3f} mm/s {dw:.3f} deg/s")
        if self.truth_mm is not None and self.truth_deg is not None:
            parts.append(f"vs truth {self.truth_mm:.3f} mm {self.truth_deg:.3f} deg")
        elif self.recorded_found is None and self.t_mm is not None and self.thetau_deg is not None:
            t, r = self.t_mm, self.thetau_deg
            parts.append(
                f"pose t=({t[0]:+.2f}, {t[1]:+.2f}, {t[2]:+.2f}) mm "
                f"thetau=({r[0]:+.3f}, {r[1]:+.3f}, {r[2]:+.3f}) deg"
            )
        return "; ".join(parts)


def _set_pose(c: FrameComparison, T_camera_object: np.ndarray | None) -> None:
    """Fill ``c.t_mm`` and ``c.thetau_deg`` from a pose (4x4, m; None: not found)."""
    if T_camera_object is None:
        return
    T = np.asarray(T_camera_object, dtype=np.float64)
    t = T[:3, 3] * 1e3
    r = np.degrees(thetau_from_R(T[:3, :3]))
    c.t_mm = (float(t[0]), float(t[1]), float(t[2]))
    c.thetau_deg = (float(r[0]), float(r[1]), float(r[2]))


def _stats(values: Sequence[float]) -> dict[str, float | int] | None:
    """``{n, median, max}`` of ``values`` (rounded; None when empty)."""
    if not values:
        return None
    a = np.asarray(values, dtype=np.float64)
    return {"n": int(a.size), "median": round(float(np.median(a)), 4), "max": round(float(a.max()), 4)}


@dataclass
class RerunSummary:
    """What a rerun found over the whole file (the ``replay`` command prints it as JSON).

    Attributes:
        frames: frames rerun; ``found``: frames the new estimate found the block in.
        recorded: frames the file had an estimate for; ``recorded_found``: of those, found.
        unchanged, moved, found_to_lost, lost_to_found: frames by change (see :class:`FrameComparison`).
        vs_recorded_mm, vs_recorded_deg, vs_truth_mm, vs_truth_deg: ``{n, median, max}`` (mm, deg).
        twist_vs_recorded_mm_s, twist_vs_recorded_deg_s: ``{n, median, max}`` of the law's twist
            difference (mm/s, deg/s), with a :class:`LawReplay`.
        damaged: the damage warning of a cut or damaged file (frames after it are not rerun).
        complete: the file was closed properly.
    """

    frames: int = 0
    found: int = 0
    recorded: int = 0
    recorded_found: int = 0
    unchanged: int = 0
    moved: int = 0
    found_to_lost: int = 0
    lost_to_found: int = 0
    vs_recorded_mm: dict[str, float | int] | None = None
    vs_recorded_deg: dict[str, float | int] | None = None
    vs_truth_mm: dict[str, float | int] | None = None
    vs_truth_deg: dict[str, float | int] | None = None
    twist_vs_recorded_mm_s: dict[str, float | int] | None = None
    twist_vs_recorded_deg_s: dict[str, float | int] | None = None
    damaged: str | None = None
    complete: bool = False
    per_frame: list[FrameComparison] = field(default_factory=list, repr=False)

    @property
    def identical(self) -> bool:
        """Every frame had a recorded estimate and none changed."""
        return self.frames > 0 and self.recorded == self.frames and self.unchanged == self.frames

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (without the per-frame list)."""
        out = {k: v for k, v in asdict(self).items() if k != "per_frame"}
        out["identical"] = self.identical
        return out


def _symmetric_error(
    T_est: np.ndarray, T_true: np.ndarray, group: Sequence[np.ndarray]
) -> tuple[float, float]:
    """(m, rad) from ``T_est`` to the nearest of ``T_true`` turned by each rotation of ``group``."""
    best = (np.inf, np.inf)
    for S in group:
        Ts = np.array(T_true, dtype=np.float64)
        Ts[:3, :3] = Ts[:3, :3] @ S
        e = pose_error(T_est, Ts)
        if e[1] < best[1] or (e[1] == best[1] and e[0] < best[0]):
            best = e
    return best


def _true_pose(bundle: FrameBundle) -> np.ndarray | None:
    """The true ``T_camera_object`` (m) recorded with the frame, if any."""
    direct = bundle.at_frame(fmt.POSE_PREFIX + fmt.POSE_TRUE_CAMERA_OBJECT)
    if direct is not None:
        return T_of(direct.body)
    cam = bundle.at_frame(fmt.POSE_PREFIX + fmt.POSE_TRUE_CAMERA)
    obj = bundle.at_frame(fmt.POSE_PREFIX + fmt.POSE_TRUE_OBJECT)
    if cam is None or obj is None:
        return None
    return invert(T_of(cam.body)) @ T_of(obj.body)


class LawReplay:
    """The servo law rerun twice, on the new and on the recorded estimates (see the module doc).

    ``make_law`` builds a fresh law of the config (``servo_app.loop.wiring.build_law``); each
    instance keeps its own state (integrator, rate filter, smooth start) across the frames it is
    fed, as in a run. A frame whose estimate is lost is not fed to that instance.
    """

    def __init__(self, make_law: Callable[[], PoseServoLaw]) -> None:
        self._new = make_law()
        self._recorded = make_law()

    @staticmethod
    def _twist(law: PoseServoLaw, T: np.ndarray | None, t: float) -> np.ndarray | None:
        """The camera twist (m/s, rad/s; camera frame) ``law`` commands for ``T`` at ``t`` (s)."""
        if T is None:
            return None
        try:
            return np.asarray(law.compute(T, t).v_c, dtype=np.float64)
        except ValueError:  # a non-rigid pose, or a frame time that goes backwards: no twist
            return None

    def difference(
        self, t: float, T_new: np.ndarray | None, T_recorded: np.ndarray | None
    ) -> tuple[float, float] | None:
        """(mm/s, deg/s): the norms of the twist difference new - recorded at ``t`` (s), or None."""
        v_new = self._twist(self._new, T_new, t)
        v_rec = self._twist(self._recorded, T_recorded, t)
        if v_new is None or v_rec is None:
            return None
        d = v_new - v_rec
        return float(np.linalg.norm(d[:3]) * 1e3), float(np.degrees(np.linalg.norm(d[3:])))


def compare_frame(
    frame: Frame,
    pose: ObjectPose,
    bundle: FrameBundle,
    group: Sequence[np.ndarray],
    tol: Tolerance = Tolerance(),
    laws: LawReplay | None = None,
) -> FrameComparison:
    """``pose`` (the new estimate on ``frame``) against the estimate and the truth recorded with it
    (and, with ``laws``, the twist the law commands on each)."""
    c = FrameComparison(
        index=frame.index, t=frame.t_host, found=bool(pose.found), reason=str(pose.quality.reason or "")
    )
    T_new = pose.T_camera_object if pose.found else None
    _set_pose(c, T_new)
    rec = bundle.at_frame(fmt.TOPIC_ESTIMATE)
    rec_pose = bundle.at_frame(fmt.POSE_PREFIX + fmt.POSE_ESTIMATE)
    if rec is not None:
        c.recorded_found = bool(rec.body.get("found", False))
    elif rec_pose is not None:
        c.recorded_found = True
    T_rec = T_of(rec_pose.body) if c.recorded_found and rec_pose is not None else None
    if T_new is not None and T_rec is not None:
        dt, dr = _symmetric_error(T_new, T_rec, group)
        c.diff_mm, c.diff_deg = dt * 1e3, float(np.degrees(dr))
    if laws is not None and c.recorded_found is not None:
        diff = laws.difference(frame.t_host, T_new, T_rec)
        if diff is not None:
            c.twist_diff_mm_s, c.twist_diff_deg_s = diff
    T_true = _true_pose(bundle)
    if T_new is not None and T_true is not None:
        dt, dr = _symmetric_error(T_new, T_true, group)
        c.truth_mm, c.truth_deg = dt * 1e3, float(np.degrees(dr))
    if c.recorded_found is None:
        c.change = NEW
    elif c.found and not c.recorded_found:
        c.change = FOUND
    elif not c.found and c.recorded_found:
        c.change = LOST
    elif c.found and (c.diff_mm is None or c.diff_deg is None or c.diff_mm > tol.mm or c.diff_deg > tol.deg):
        c.change = MOVED
    else:
        c.change = UNCHANGED
    return c


def summarise(comparisons: Sequence[FrameComparison], state: ReadState) -> RerunSummary:
    """The :class:`RerunSummary` of per-frame comparisons and the file's read state."""
    s = RerunSummary(damaged=state.damaged, complete=state.complete, per_frame=list(comparisons))
    s.frames = len(comparisons)
    s.found = sum(c.found for c in comparisons)
    s.recorded = sum(c.recorded_found is not None for c in comparisons)
    s.recorded_found = sum(bool(c.recorded_found) for c in comparisons)
    s.unchanged = sum(c.change == UNCHANGED for c in comparisons)
    s.moved = sum(c.change == MOVED for c in comparisons)
    s.found_to_lost = sum(c.change == LOST for c in comparisons)
    s.lost_to_found = sum(c.change == FOUND for c in comparisons)
    s.vs_recorded_mm = _stats([c.diff_mm for c in comparisons if c.diff_mm is not None])
    s.vs_recorded_deg = _stats([c.diff_deg for c in comparisons if c.diff_deg is not None])
    s.vs_truth_mm = _stats([c.truth_mm for c in comparisons if c.truth_mm is not None])
    s.vs_truth_deg = _stats([c.truth_deg for c in comparisons if c.truth_deg is not None])
    s.twist_vs_recorded_mm_s = _stats(
        [c.twist_diff_mm_s for c in comparisons if c.twist_diff_mm_s is not None]
    )
    s.twist_vs_recorded_deg_s = _stats(
        [c.twist_diff_deg_s for c in comparisons if c.twist_diff_deg_s is not None]
    )
    return s


def rerun_recording(
    path: str | Path,
    estimator: PoseEstimator,
    estimator_name: str,
    group: Sequence[np.ndarray],
    *,
    writer: RecordingWriter | None = None,
    tol: Tolerance = Tolerance(),
    max_frames: int | None = None,
    on_frame: Callable[[FrameComparison], None] | None = None,
    laws: LawReplay | None = None,
) -> RerunSummary:
    """Run ``estimator`` over the frames of ``path`` in order and compare with the file.

    Args:
        path: the recording (a damaged one is rerun up to the damage, one warning).
        estimator: built once (``build_estimator``) and fed every frame, as in a run.
        estimator_name: its ``perception.estimator`` name (recorded with each new estimate).
        group: the block's symmetry rotations (``servo_app.loop.wiring.symmetry_group``) for the
            error to the truth.
        writer: when given, every message of the input is copied to it (except the recorded
            estimates) and the new estimates are written at their frame's ``log_time``.
        tol: what counts as an unchanged pose.
        max_frames: stop after this many frames.
        on_frame: called with each frame's comparison as soon as it is known.
        laws: rerun the servo law on the new and the recorded estimates (twist difference).

    Raises:
        FileNotFoundError, servo_app.record.reader.NotARecording: the file is missing or not MCAP.
    """
    state = ReadState()
    comparisons: list[FrameComparison] = []
    bundles = iter_bundles(path, state, warn=True)
    try:
        for bundle in bundles:
            if max_frames is not None and len(comparisons) >= max_frames:
                break
            if writer is not None:
                for m in bundle.messages:
                    if m.topic not in REPLACED_TOPICS:
                        writer.copy_message(m)
            frame = bundle.frame
            if frame is None:
                continue
            pose = estimator.estimate(frame)
            c = compare_frame(frame, pose, bundle, group, tol, laws)
            comparisons.append(c)
            if writer is not None:
                writer.write_estimate(frame, estimator_name, pose, log_ns=bundle.log_time)
            if on_frame is not None:
                on_frame(c)
    finally:
        bundles.close()
    return summarise(comparisons, state)


def camera_frame_comparison(frame: Frame, pose: ObjectPose, t: float) -> FrameComparison:
    """``pose`` (the new estimate on ``frame``, at ``t`` s into the file) with nothing to compare to."""
    c = FrameComparison(index=frame.index, t=t, found=bool(pose.found), reason=str(pose.quality.reason or ""))
    _set_pose(c, pose.T_camera_object if pose.found else None)
    return c


def rerun_camera(
    camera: Camera,
    estimator: PoseEstimator,
    estimator_name: str,
    *,
    writer: RecordingWriter | None = None,
    max_frames: int | None = None,
    on_frame: Callable[[FrameComparison], None] | None = None,
    read_timeout_s: float = 5.0,
) -> RerunSummary:
    """Run ``estimator`` over every frame ``camera`` gives, in order, until the end of its file.

    For a camera that plays a file without pacing (``SR300Camera`` with ``playback_file``): its
    ``read`` raises ``drivers.realsense.EndOfStream`` after the last frame. Each frame's time is
    its device timestamp from the first frame's (s; the host clock when the device gives none).

    Args:
        camera: open; read from this thread only.
        estimator: built once (``build_estimator``) and fed every frame, as in a run.
        estimator_name: its ``perception.estimator`` name (recorded with each new estimate).
        writer: when given, every frame (at its time from the first) and its new estimate are
            written to it: an MCAP recording of the file, with estimates to compare later reruns to.
        max_frames: stop after this many frames.
        on_frame: called with each frame's comparison as soon as it is known.
        read_timeout_s: longest wait for one frame (s).

    Returns:
        The summary: ``complete`` when the file was read to its end; ``damaged`` says why reading
        stopped before (a frame that did not come, the device stopping), after one warning.
    """
    import warnings
    from dataclasses import replace

    from drivers.realsense import EndOfStream
    from servo_app.record.reader import RecordingDamaged

    state = ReadState()
    comparisons: list[FrameComparison] = []
    t0: tuple[float, float] | None = None
    while max_frames is None or len(comparisons) < max_frames:
        try:
            frame = camera.read(timeout=read_timeout_s)
        except EndOfStream:
            state.complete = True
            break
        except errors.DriverError as exc:  # FrameTimeout, DeviceDisconnected: stop here, keep what was read
            state.damaged = f"reading stopped after {len(comparisons)} frames: {exc}"
            warnings.warn(state.damaged, RecordingDamaged, stacklevel=2)
            break
        if t0 is None:
            t0 = (frame.t_device, frame.t_host)
        t = frame.t_device - t0[0] if frame.t_device or t0[0] else frame.t_host - t0[1]
        pose = estimator.estimate(frame)
        c = camera_frame_comparison(frame, pose, t)
        comparisons.append(c)
        if writer is not None:
            kept = replace(frame, t_host=t)  # the recording's clock: time from the file's first frame
            writer.write_frame(kept, t_log=t)
            writer.write_estimate(kept, estimator_name, pose, log_ns=writer.log_time_ns(t))
        if on_frame is not None:
            on_frame(c)
    return summarise(comparisons, state)
