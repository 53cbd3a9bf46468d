"""Eqs. 1-5 of paper 000 (per-pixel colour + depth feature) and the cell grid."""

from __future__ import annotations

import numpy as np
import pytest

from servo_app.perception.features import cell_grid, feature_scales, pixel_features


def _scene(rng: np.random.Generator, h: int = 48, w: int = 64) -> tuple[np.ndarray, np.ndarray]:
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 0.6, (h, w)).astype(np.float32)
    return color, depth


def test_scales_are_the_standard_deviations_of_eqs_3_and_4() -> None:
    rng = np.random.default_rng(0)
    color, depth = _scene(rng)
    s = feature_scales(color, depth, lam=1.0, step=1)
    c = color.reshape(-1, 3).astype(float)
    np.testing.assert_allclose(s.sigma_rgb, c.std(axis=0), rtol=1e-4)
    assert s.sigma_z == pytest.approx(float(depth.std()), rel=1e-4)
    assert s.color_scale == pytest.approx(3.0 / c.std(axis=0).sum(), rel=1e-4)  # eq. 4
    assert s.depth_scale == pytest.approx(1.0 / depth.std(), rel=1e-4)  # eq. 3, lambda = 1


def test_feature_is_eq_5_and_lambda_weights_depth() -> None:
    rng = np.random.default_rng(1)
    color, depth = _scene(rng)
    s1 = feature_scales(color, depth, lam=1.0, step=1)
    s2 = feature_scales(color, depth, lam=2.5, step=1)
    f1, f2 = pixel_features(color, depth, s1), pixel_features(color, depth, s2)
    np.testing.assert_allclose(f1[..., :3], color * s1.color_scale, rtol=1e-5)
    np.testing.assert_allclose(f1[..., 3], depth * s1.depth_scale, rtol=1e-5)
    np.testing.assert_allclose(f2[..., 3], 2.5 * f1[..., 3], rtol=1e-5)
    np.testing.assert_allclose(f2[..., :3], f1[..., :3], rtol=1e-6)


def test_feature_does_not_depend_on_the_depth_unit() -> None:
    """Eq. 3's normalisation: depth in mm or m gives the same (centred) feature."""
    rng = np.random.default_rng(2)
    color, depth = _scene(rng)
    f_m = pixel_features(color, depth, feature_scales(color, depth, step=1))[..., 3]
    depth_mm = depth * 1000.0
    f_mm = pixel_features(color, depth_mm, feature_scales(color, depth_mm, step=1))[..., 3]
    np.testing.assert_allclose(f_m - f_m.mean(), f_mm - f_mm.mean(), atol=1e-3)


def test_invalid_depth_is_ignored_by_the_scales_and_nan_in_the_feature() -> None:
    rng = np.random.default_rng(3)
    color, depth = _scene(rng)
    depth[:10] = np.nan
    s = feature_scales(color, depth, step=1)
    assert s.sigma_z == pytest.approx(float(np.nanstd(depth)), rel=1e-4)
    f = pixel_features(color, depth, s)
    assert np.all(np.isnan(f[:10, :, 3])) and np.all(np.isfinite(f[10:]))
    empty = feature_scales(color, np.full_like(depth, np.nan))
    assert np.isfinite(empty.depth_scale) and np.isfinite(empty.color_scale)


def test_cell_grid_means_are_nan_aware() -> None:
    color = np.zeros((16, 16, 3), np.uint8)
    color[:, 8:] = 200
    depth = np.full((16, 16), 0.5, np.float32)
    depth[:8, :8] = np.nan  # top-left cell has no depth
    depth[8:, 8:] = 0.4
    depth[8, 8] = np.nan  # one invalid pixel in the bottom-right cell
    g = cell_grid(color, depth, feature_scales(color, depth, step=1), cell=8, origin=(100, 50))
    assert g.shape == (2, 2) and g.origin == (100, 50)
    assert np.isnan(g.z[0, 0]) and g.valid_frac[0, 0] == 0
    assert g.z[1, 1] == pytest.approx(0.4, abs=1e-6)
    assert g.valid_frac[1, 1] == pytest.approx(63 / 64)
    np.testing.assert_allclose(g.rgb[:, 1], 200.0)
    with pytest.raises(ValueError, match="smaller than one"):
        cell_grid(color[:4, :4], depth[:4, :4], feature_scales(color, depth), cell=8)
