"""Ground-truth pose "estimators" for tests and benchmarks (never the default of ``run``).

* :class:`TruthEstimator` returns the simulator's (or mock scene's) true
  ``T_camera_object`` of each frame, optionally with Gaussian noise (translation
  std in m, rotation std in rad, seeded per frame index), random misses, and a
  wall-clock processing delay (for real-time tests).
* :class:`ScriptedEstimator` wraps any estimator and injects faults on given
  frame indices: lost frames, pose jumps (a fixed offset applied in the
  object frame), and exceptions.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping

import numpy as np

from drivers.transforms import R_from_thetau, make_T
from drivers.types import Frame
from servo_app.perception.registry import PoseEstimator
from servo_app.perception.types import ObjectPose, PoseQuality

TruthFn = Callable[[Frame], "np.ndarray | None"]


class TruthEstimator:
    """``estimate(frame)`` = the true pose of that frame (+ optional noise / misses / delay).

    Args:
        truth: frame -> true ``T_camera_object`` (4x4, m) or None when unknown (-> not found).
        translation_noise: std of the added translation noise (m, per axis).
        rotation_noise: std of the added rotation noise (rad, per axis of a rotation vector).
        miss_prob: probability that a frame is "not found".
        delay_s: wall-clock time each call sleeps (simulated processing time).
        seed: noise seed; frame ``i`` always gets the same noise.
    """

    def __init__(
        self,
        truth: TruthFn,
        *,
        translation_noise: float = 0.0,
        rotation_noise: float = 0.0,
        miss_prob: float = 0.0,
        delay_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.truth = truth
        self.translation_noise = float(translation_noise)
        self.rotation_noise = float(rotation_noise)
        self.miss_prob = float(miss_prob)
        self.delay_s = float(delay_s)
        self.seed = int(seed)
        self.calls = 0

    def reset(self) -> None:
        pass

    def estimate(self, frame: Frame) -> ObjectPose:
        t0 = time.perf_counter()
        self.calls += 1
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        index = int(getattr(frame, "index", 0))
        rng = np.random.default_rng([self.seed, max(index, 0)])
        T = self.truth(frame)
        t_frame = float(getattr(frame, "t_host", 0.0))
        if T is None:
            return ObjectPose.not_found("no_truth: no ground truth for this frame", t_frame)
        if self.miss_prob > 0 and rng.random() < self.miss_prob:
            return ObjectPose.not_found("empty_mask: simulated miss", t_frame)
        T = np.array(T, dtype=np.float64)
        if self.translation_noise > 0 or self.rotation_noise > 0:
            dT = make_T(
                R_from_thetau(rng.normal(0.0, self.rotation_noise, 3)),
                rng.normal(0.0, self.translation_noise, 3),
            )
            T = dT @ T
        ms = (time.perf_counter() - t0) * 1e3
        return ObjectPose(
            T, PoseQuality(found=True, inliers=1, fitness=1.0, timings_ms={"total": ms}), t_frame
        )


class ScriptedEstimator:
    """Fault injection around an estimator, by frame index (see module docstring).

    Args:
        inner: the estimator to wrap.
        lost: frame indices reported "not found".
        jumps: frame index -> 4x4 offset applied as ``T @ offset`` (object frame) from that frame on
            when ``persistent`` (the target really moved) or only on that frame otherwise.
        raise_at: frame indices on which ``estimate`` raises ``RuntimeError``.
        persistent: see ``jumps``.
    """

    def __init__(
        self,
        inner: PoseEstimator,
        *,
        lost: Iterable[int] = (),
        jumps: Mapping[int, np.ndarray] | None = None,
        raise_at: Iterable[int] = (),
        persistent: bool = False,
    ) -> None:
        self.inner = inner
        self.lost = set(lost)
        self.jumps = dict(jumps or {})
        self.raise_at = set(raise_at)
        self.persistent = persistent
        self._offset = np.eye(4)

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, frame: Frame) -> ObjectPose:
        i = int(getattr(frame, "index", -1))
        if i in self.raise_at:
            raise RuntimeError(f"scripted estimator failure on frame {i}")
        pose = self.inner.estimate(frame)
        if i in self.lost:
            return ObjectPose.not_found("empty_mask: scripted loss", pose.t_frame)
        offset = self._offset
        if i in self.jumps:
            offset = offset @ np.asarray(self.jumps[i], dtype=float)
            if self.persistent:
                self._offset = offset
        if pose.found and not np.allclose(offset, np.eye(4)):
            return ObjectPose(pose.T_camera_object @ offset, pose.quality, pose.t_frame)
        return pose
