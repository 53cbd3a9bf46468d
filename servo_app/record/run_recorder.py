"""``RunRecorder``: what a servo run saw and did, into one MCAP file (``rgbd-servo run --record``).

Per processed frame (the frames perception ran on; the camera's others are
skipped as in the loop): the frame, the joint positions it was processed
with (rad), the estimate (the loop's measurement: found, reason, quality and
``/pose/estimate/T_camera_object``, camera optical frame, m, symmetry-aligned
with the loop's target estimate) and, in a simulation, the true
``/pose/true/T_camera_object`` at the frame's capture (m). Besides: the joint
velocities as sent to the arm (``/robot/joint_commands``, rad/s, batches of the
1 kHz stream, sample *k* at run start + *k* control periods) and the run's
events (``/events``: stops, symmetry choices, recoveries...).

Nothing is written from the 1 kHz thread and nothing the loop does waits for
the file: :meth:`RunRecorder.frame` (called by the vision step) only queues the
frame; one writer thread encodes and writes it and, with it, every command
sample and event logged since (read from the session's own lists). A full
queue drops the frame (counted, and one ``record_dropped`` event at the end).
:meth:`RunRecorder.close` writes the rest and the file's summary.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.types import Frame
from servo_app.record import format as fmt
from servo_app.record.writer import RecordingWriter


@dataclass(frozen=True)
class _Item:
    frame: Frame
    q: np.ndarray
    t_frame: float
    result: Any
    T_true: np.ndarray | None


class RunRecorder:
    """Records a servo run (see module doc) through ``writer``; thread-safe ``frame``, one ``close``.

    Args:
        writer: the open recording (closed by :meth:`close`).
        joint_names: the arm's joint names (for ``/robot/joint_states``).
        estimator: the estimator's name (recorded with each estimate).
        control_period_s: the 1 kHz stream's period (s): sample *k* is at ``t_start`` + *k* periods.
        queue_frames: frames waiting to be written before new ones are dropped.
    """

    def __init__(
        self,
        writer: RecordingWriter,
        joint_names: Sequence[str],
        estimator: str,
        control_period_s: float,
        *,
        queue_frames: int = 8,
    ) -> None:
        self.writer = writer
        self.joint_names = tuple(joint_names)
        self.estimator = estimator
        self.period = float(control_period_s)
        self.dropped = 0
        self.error: str | None = None
        self._session: Any = None
        self._t_start: float | None = None
        self._n_samples = 0
        self._n_events = 0
        self._queue: queue.Queue[_Item | None] = queue.Queue(maxsize=queue_frames)
        self._thread = threading.Thread(target=self._write_loop, name="run-recorder", daemon=True)
        self._closed = False
        self._thread.start()

    def attach(self, session: Any) -> None:
        """Follow ``session`` (a ``ServoSession``): its command log ``samples``, ``core.events`` and ``t0``.

        The loop only appends to both lists; the writer thread reads what is new. ``t0``
        (the run start, s) is read at the first write: the runner sets it when it starts.
        """
        self._session = session

    def _start(self) -> float | None:
        """The run start (s), fixed at the first write (the file's ``log_time`` origin)."""
        if self._t_start is None and self._session is not None:
            self._t_start = float(self._session.t0)
            self.writer.log_time_ns(self._t_start)
        return self._t_start

    def frame(self, frame: Frame, q: np.ndarray, t_frame: float, result: Any, T_true: Any = None) -> None:
        """Queue a processed frame with its joints (rad), capture time (s), ``VisionResult`` and truth.

        Never blocks and never raises: a full queue (or a closed recorder) drops the frame.
        """
        if self._closed:
            return
        item = _Item(frame, np.array(q, dtype=np.float64), float(t_frame), result, T_true)
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def close(self, t_end: float | None = None) -> None:
        """Write what is queued, the remaining commands and events, then the file's summary (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        try:
            self._flush_log()
            if self.dropped:
                t = t_end if t_end is not None else (self._start() or 0.0)
                self.writer.write_event(t, "record_dropped", frames=self.dropped)
        except Exception as exc:  # a failing disk must not hide the run's own result
            self.error = self.error or f"{type(exc).__name__}: {exc}"
        finally:
            self.writer.close()

    # -- the writer thread ----------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error is not None:
                continue  # the file failed: keep draining so the loop never waits
            try:
                self._write(item)
                self._flush_log()
            except Exception as exc:
                self.error = f"{type(exc).__name__}: {exc}"

    def _write(self, item: _Item) -> None:
        self._start()
        w, frame, r, t = self.writer, item.frame, item.result, item.t_frame
        log_ns = w.log_time_ns(t)  # every message of the frame at its capture time on the run clock
        w.write_frame(frame, t_log=t)
        w.write_joint_positions(t, self.joint_names, item.q)
        quality = getattr(r, "quality", None)
        found = bool(quality is not None and quality.found and r.T_camera_object is not None)
        reason = "" if found else str(getattr(r, "reason", "") or getattr(quality, "reason", ""))
        w.write_estimate_fields(
            frame,
            self.estimator,
            found=found,
            reason=reason,
            quality=quality,
            T_camera_object=r.T_camera_object if found else None,
            extra={"status": str(getattr(getattr(r, "status", None), "value", getattr(r, "status", "")))},
            log_ns=log_ns,
        )
        if item.T_true is not None:
            w.write_pose(
                fmt.POSE_TRUE_CAMERA_OBJECT,
                np.asarray(item.T_true),
                t,
                fmt.CAMERA_FRAME_ID,
                "object",
                frame.index,
                log_ns=log_ns,
            )

    def _flush_log(self) -> None:
        """Write the command samples and events the loop has logged since the last call."""
        t_start = self._start()
        if t_start is None:
            return
        samples: list[np.ndarray] = self._session.samples
        n = len(samples)
        if n > self._n_samples:
            k = np.arange(self._n_samples, n)
            self.writer.write_joint_commands(
                t_start + k * self.period, np.array(samples[self._n_samples : n])
            )
            self._n_samples = n
        events = self._session.core.events
        n = len(events)
        if n > self._n_events:
            for ev in events[self._n_events : n]:
                kind = getattr(ev.kind, "value", ev.kind)
                self.writer.write_event(ev.t, str(kind), detail=ev.detail)
            self._n_events = n
