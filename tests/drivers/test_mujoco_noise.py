"""Depth/colour noise model of the simulated cameras (pure numpy; no GL)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.mujoco.depth_noise import (
    ColorNoiseParams,
    DepthNoiseParams,
    NormalBank,
    apply_color_noise,
    apply_depth_noise,
    edge_mask,
)


def _flat(z: float, shape=(120, 160)) -> np.ndarray:
    return np.full(shape, z, dtype=np.float32)


def test_depth_std_grows_with_distance_squared_and_is_quantised():
    p = DepthNoiseParams(dropout=0.0)
    rng = np.random.default_rng(1)
    bank = NormalBank(rng)
    for z in (0.3, 0.7, 1.2):
        out = apply_depth_noise(_flat(z), p, rng, bank)
        assert out.dtype == np.float32 and np.isfinite(out).all()
        expected = p.sigma_0 + p.sigma_k * z**2
        assert np.std(out - z) == pytest.approx(expected, rel=0.1)
        steps = out / p.unit
        assert np.allclose(steps, np.round(steps), atol=2e-3 * z / p.unit)


def test_out_of_range_and_edges_are_nan_noise_off_is_exact():
    z = _flat(0.5)
    z[:, 80:] = 0.9  # a 0.4 m depth step at column 80
    z[:10, :10] = 0.1  # too near
    z[-10:, -10:] = 3.0  # too far
    exact = apply_depth_noise(z, DepthNoiseParams(enabled=False), np.random.default_rng(0))
    assert np.isnan(exact[:10, :10]).all() and np.isnan(exact[-10:, -10:]).all()
    assert np.array_equal(exact[20:100, 20:70], z[20:100, 20:70])
    noisy = apply_depth_noise(z, DepthNoiseParams(dropout=0.0, edge_dilate_px=1), np.random.default_rng(0))
    assert np.isnan(noisy[20:100, 78:82]).all()  # step +- (1 + dilation) px
    assert np.isfinite(noisy[20:100, 20:76]).all()
    mask = edge_mask(z, 0.02, 0)
    assert mask[50, 79] and mask[50, 80] and not mask[50, 78]


def test_dropout_fraction():
    p = DepthNoiseParams(dropout=0.05)
    out = apply_depth_noise(
        _flat(0.5, (240, 320)), p, np.random.default_rng(3), NormalBank(np.random.default_rng(4))
    )
    assert np.isnan(out).mean() == pytest.approx(0.05, abs=0.01)


def test_color_noise_statistics_and_determinism():
    img = np.full((100, 120, 3), 128, dtype=np.uint8)
    p = ColorNoiseParams(read_noise=3.0, exposure_std=0.0)
    a = apply_color_noise(img, p, np.random.default_rng(7), NormalBank(np.random.default_rng(7)))
    b = apply_color_noise(img, p, np.random.default_rng(7), NormalBank(np.random.default_rng(7)))
    assert a.dtype == np.uint8 and np.array_equal(a, b)
    assert np.std(a.astype(float)) == pytest.approx(3.0, rel=0.1)
    assert abs(a.astype(float).mean() - 128) < 0.2
    off = apply_color_noise(img, ColorNoiseParams(enabled=False), np.random.default_rng(0))
    assert off is img
    gains = [
        apply_color_noise(
            img, ColorNoiseParams(read_noise=0, exposure_std=0.1), np.random.default_rng(s)
        ).mean()
        for s in range(20)
    ]
    assert np.std(gains) > 3.0  # exposure varies frame to frame (~0.1 x 128)
