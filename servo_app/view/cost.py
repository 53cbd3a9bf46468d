"""What the live view costs per frame (``rgbd-servo bench servo``, section ``view``).

Renders ``frames`` MuJoCo frames at the config's resolution (640x480 for ``config/sim.yaml``),
runs the config's estimator on them (the RGB-D pipeline with ``keep_debug``, so each frame has its
segmentation, as under ``run --view``) through a ``VisionWorker`` of a real session, and logs each
frame with :class:`~servo_app.view.live.FrameLogger` to a ``.rrd`` file sink (no viewer needed;
the file is removed afterwards). Reported (ms per frame):

* ``log_ms`` -- CPU time of :meth:`FrameLogger.log` in the calling thread (median, p90, mean);
  the time series are sent every ``plot_every`` frames, so the mean is the fair per-frame figure;
* ``process_cpu_ms_per_frame`` -- CPU time of the whole process over the logging loop per frame,
  which adds rerun's own threads (batching, encoding, writing the file);
* ``enqueue_us`` -- what the vision step itself pays: :meth:`LiveView.frame` (gathering and queueing);
* ``goal_ms`` (2.0) and ``within_goal`` (``log_ms.median`` at most the goal).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Goal of the logging cost per frame (ms, CPU, median).
GOAL_MS = 2.0


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "median": round(float(np.median(a)), 3),
        "p90": round(float(np.percentile(a, 90)), 3),
        "mean": round(float(a.mean()), 3),
    }


def bench_view(cfg: Any, frames: int = 60) -> dict[str, Any]:
    """Log ``frames`` sim frames processed by the config's estimator; the costs (module docstring)."""
    from servo_app.devices import open_devices
    from servo_app.loop.session import RunOptions, ServoSession
    from servo_app.view import sinks
    from servo_app.view.live import FrameLogger, LiveView, ViewContext

    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        path = Path(tmp) / "view.rrd"
        with open_devices(cfg) as dev:
            session = ServoSession(cfg, dev, RunOptions(write_log=False))
            sink = sinks.file_sink(path)
            view = LiveView(sink, queue_frames=frames + 1)
            view._session = session  # follow the session without starting the view thread
            est = session.estimator
            if hasattr(est, "keep_debug") and hasattr(est, "debug"):
                est.keep_debug = True
                view._estimator, view._last_debug = est, est.debug
            logger = FrameLogger(sink.rec, ViewContext.from_session(session))
            logger.setup()
            q = dev.robot.state().q
            items, enqueue_us = [], []
            for _ in range(frames):
                frame = dev.camera.read(1.0)
                res = session.worker.process(frame, q, frame.t_host)
                c0 = time.perf_counter()
                item = view._item(frame, q, frame.t_host, res, None)
                enqueue_us.append(1e6 * (time.perf_counter() - c0))
                items.append(item)
            size = (int(items[0].color.shape[1]), int(items[0].color.shape[0]))
            masks = sum(it.mask is not None for it in items)
            cpu: list[float] = []
            p0 = time.process_time()
            for item in items:
                c0 = time.thread_time()
                logger.log(item)
                cpu.append(1e3 * (time.thread_time() - c0))
            logger.flush_plots()
            process_ms = 1e3 * (time.process_time() - p0) / len(items)
            sink.close(flush_timeout_s=30.0)
        mb = path.stat().st_size / 1e6 if path.exists() else 0.0
    log_ms = _stats(cpu)
    return {
        "frames": len(items),
        "resolution": list(size),
        "frames_with_mask": masks,
        "sink": "file (.rrd)",
        "plot_every": logger.plot_every,
        "log_ms": log_ms,
        "process_cpu_ms_per_frame": round(process_ms, 3),
        "enqueue_us": _stats(enqueue_us),
        "file_mb_per_frame": round(mb / max(len(items), 1), 3),
        "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "goal_ms": GOAL_MS,
        "within_goal": log_ms["median"] <= GOAL_MS,
    }
