"""The depth-scale memory: inverse-variance fusion of confirmed measurements, forgetting, off, reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_app.perception.depth_scale import DepthScaleMemory


def test_an_empty_memory_passes_the_frame_through_and_nan_means_none() -> None:
    m = DepthScaleMemory(30)
    assert m.empty and all(math.isnan(v) for v in m.combined(math.nan, math.nan))
    assert m.combined(1.01, 0.002) == pytest.approx((1.01, 0.002))


def test_confirmed_measurements_fuse_by_inverse_variance() -> None:
    m = DepthScaleMemory(10**6)  # practically no forgetting
    m.commit(1.010, 0.002)
    m.commit(1.004, 0.001)
    k, sigma = m.combined(math.nan, math.nan)  # a frame that measured nothing uses the memory
    assert k == pytest.approx((1.010 / 4e-6 + 1.004 / 1e-6) / (1 / 4e-6 + 1 / 1e-6), rel=1e-6)
    assert sigma == pytest.approx(1 / math.sqrt(1 / 4e-6 + 1 / 1e-6), rel=1e-3)
    k2, s2 = m.combined(1.0, 0.001)  # the current frame joins without being stored
    assert k2 < k and s2 < sigma
    assert m.combined(math.nan, math.nan) == pytest.approx((k, sigma))


def test_noisy_frames_average_towards_the_true_scale() -> None:
    rng = np.random.default_rng(3)
    m = DepthScaleMemory(30)
    errors = []
    for _ in range(40):
        k = 1.006 + rng.normal(0.0, 0.0015)
        errors.append(abs(m.combined(k, 0.0015)[0] - 1.006))
        m.commit(k, 0.0015)
    assert np.median(errors[20:]) < 0.5 * 0.0015 * 0.6745  # well below one frame's median error


def test_forgetting_follows_a_drift_and_zero_frames_is_off() -> None:
    m = DepthScaleMemory(5)
    for _ in range(30):
        m.commit(1.00, 0.001)
    for _ in range(30):
        m.commit(1.01, 0.001)
    assert m.combined(math.nan, math.nan)[0] == pytest.approx(1.01, abs=1e-4)
    off = DepthScaleMemory(0)
    off.commit(1.02, 0.001)
    assert off.empty and off.combined(1.0, 0.001) == pytest.approx((1.0, 0.001))
    m.reset()
    assert m.empty
