"""The learned target colour: chromaticity, the gate, the likelihood ratio against the scene, learning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_app.perception.colour_model import MIN_SPREAD, ColourParams, TargetColour, chromaticity

PINK = (235, 110, 170)
WOOD = (150, 95, 60)  # a brown table, ~0.08 rg from the pink


def _rg(rgb: tuple[int, int, int]) -> np.ndarray:
    v = np.asarray(rgb, dtype=np.float64)
    return v[:2] / v.sum()


def _patch(rgb: tuple[int, int, int], shape: tuple[int, int], rng: np.random.Generator, noise: float = 3.0):
    img = np.asarray(rgb, np.float32) * rng.uniform(0.6, 1.1, (*shape, 1)) + rng.normal(0, noise, (*shape, 3))
    return img.clip(0, 255).astype(np.uint8)


def test_chromaticity_is_r_g_over_the_sum_for_any_layout() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    rgb[0, :5] = 0
    f = rgb.astype(np.float64)
    s = f.sum(axis=-1)
    want_r = np.where(s > 0, f[..., 0] / np.maximum(s, 1), 1 / 3)
    want_g = np.where(s > 0, f[..., 1] / np.maximum(s, 1), 1 / 3)
    for img in (rgb, rgb[:, ::2], rgb.astype(np.float32)):
        r, g, total = chromaticity(img)
        cols = slice(None, None, 2) if img.shape[1] != rgb.shape[1] else slice(None)
        np.testing.assert_allclose(r, want_r[:, cols], atol=1e-6)
        np.testing.assert_allclose(g, want_g[:, cols], atol=1e-6)
        np.testing.assert_allclose(total, s[:, cols])


def test_the_gate_is_the_mahalanobis_distance_and_the_brightness() -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    params = ColourParams(spread=0.05, max_distance=2.0, min_level=30.0)
    scene = TargetColour(PINK, params).for_scene(rgb)
    r, g, s = chromaticity(rgb)
    d = np.hypot(r - _rg(PINK)[0], g - _rg(PINK)[1]) / 0.05
    want = (d <= 2.0) & (s >= 90.0)
    assert want.any() and not want.all()
    np.testing.assert_array_equal(scene.gate(rgb), want)
    np.testing.assert_allclose(scene.distance(rgb), d, rtol=1e-4, atol=1e-4)


def test_a_background_of_a_near_colour_passes_the_gate_but_is_not_distinct() -> None:
    """Wood 0.08 rg from the pink: inside the gate, but the scene's own statistics tell it apart."""
    rng = np.random.default_rng(2)
    wood = _patch(WOOD, (60, 80), rng)
    block = _patch(PINK, (6, 10), rng)
    cells = wood.copy()
    cells[20:26, 30:40] = block
    scene = TargetColour(PINK).for_scene(cells.astype(np.float32))
    gate, distinct = scene.tests(cells)
    assert gate[:20].mean() > 0.9  # one fixed tolerance would take the table as the target
    assert distinct[:20].mean() < 0.02
    assert distinct[20:26, 30:40].mean() > 0.95


def test_the_support_plane_is_the_background_sample_when_given() -> None:
    """A close-up: the block fills the frame, the support is a thin strip; the block stays distinct."""
    rng = np.random.default_rng(3)
    cells = _patch(PINK, (60, 80), rng)
    cells[50:] = _patch((120, 120, 120), (10, 80), rng)
    support = np.zeros((60, 80), bool)
    support[50:] = True
    colour = TargetColour(PINK)
    whole = colour.for_scene(cells.astype(np.float32))
    on_plane = colour.for_scene(cells.astype(np.float32), support)
    assert whole.tests(cells)[1][:50].mean() < 0.5  # the frame is mostly pink: pink is background
    assert on_plane.tests(cells)[1][:50].mean() > 0.95


def test_learning_moves_towards_the_seen_colour_within_bounds_and_reset_forgets() -> None:
    rng = np.random.default_rng(4)
    params = ColourParams(learn_rate=0.5, max_learned_shift=0.03, spread=0.05)
    colour = TargetColour(PINK, params)
    seen = _patch((225, 120, 150), (30, 30), rng, noise=1.0).reshape(-1, 3)  # warmer light
    target = np.median(np.stack(chromaticity(seen.reshape(-1, 1, 3).astype(np.float32))[:2], -1)[:, 0], 0)
    colour.learn(seen)
    assert colour.n_learned == 1
    first = np.linalg.norm(colour.mean - colour.nominal)
    assert 0 < first <= 0.03 + 1e-12
    assert np.linalg.norm(colour.mean - target) < np.linalg.norm(colour.nominal - target)
    for _ in range(20):
        colour.learn(seen)
    assert np.linalg.norm(colour.mean - colour.nominal) == pytest.approx(
        min(0.03, np.linalg.norm(target - colour.nominal)), abs=1e-6
    )
    w = np.linalg.eigvalsh(colour.cov)
    assert w.min() >= MIN_SPREAD**2 - 1e-12 and w.max() <= 0.05**2 + 1e-12
    assert w.max() < 0.05**2  # narrower than before learning
    colour.reset()
    np.testing.assert_allclose(colour.mean, colour.nominal)
    assert colour.n_learned == 0


def test_learning_is_off_at_rate_zero_and_ignores_too_few_or_dark_pixels() -> None:
    rng = np.random.default_rng(5)
    colour = TargetColour(PINK, ColourParams(learn_rate=0.0))
    colour.learn(_patch((200, 130, 130), (10, 10), rng).reshape(-1, 3))
    assert colour.n_learned == 0
    colour = TargetColour(PINK)
    colour.learn(_patch((200, 130, 130), (3, 3), rng).reshape(-1, 3))  # 9 pixels
    colour.learn(np.full((400, 3), 5, np.uint8))  # black
    assert colour.n_learned == 0
    np.testing.assert_allclose(colour.mean, colour.nominal)


def test_region_offset_splits_paler_from_another_hue() -> None:
    """Towards white is 'along' (> 0 paler); a purple of the same distance is 'across' (another hue)."""
    model = TargetColour((235, 110, 170))
    pink = np.array([235.0, 110.0, 170.0])
    pale = 0.6 * pink + 0.4 * 200.0  # washed out towards grey
    off = model.region_offset(np.tile(pale, (50, 1)))
    assert off.along > 0.03 and off.across < 0.005
    assert off.distance == pytest.approx(np.hypot(off.along, off.across), abs=1e-9)
    purple = np.array([150.0, 90.0, 200.0])
    off = model.region_offset(np.tile(purple, (50, 1)))
    assert off.across > 0.04
    deep = np.array([250.0, 60.0, 160.0])  # more saturated than the target
    assert model.region_offset(np.tile(deep, (50, 1))).along < -0.03
    assert model.region_offset(np.zeros((50, 3))).distance == math.inf  # too dark to judge


def test_learning_from_a_mask_is_learning_from_its_pixels() -> None:
    rng = np.random.default_rng(5)
    for n in (30, 2500, 9000):
        img = rng.integers(30, 256, (150, 150, 3), dtype=np.uint8)
        mask = np.zeros(img.shape[0] * img.shape[1], dtype=bool)
        mask[rng.choice(mask.size, n, replace=False)] = True
        mask = mask.reshape(img.shape[:2])
        a, b = TargetColour((230, 80, 150)), TargetColour((230, 80, 150))
        a.learn(img[mask])
        b.learn_mask(img, mask)
        assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)


def test_the_tests_are_the_gate_and_the_ratio_of_the_scores() -> None:
    rng = np.random.default_rng(6)
    colour = TargetColour((220, 90, 140))
    scene = colour.for_scene(rng.integers(0, 256, (30, 40, 3)).astype(np.float32))
    img = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    img[::2] = (np.array([220, 90, 140]) + rng.normal(0, 20, (45, 120, 3))).clip(0, 255).astype(np.uint8)
    crop = img[5:80, 3:100]  # a window (not contiguous)
    gate, distinct = scene.tests(crop)
    m2, log_ratio, s = scene._scores(crop)
    p = scene.params
    expected = (m2 <= p.max_distance**2) & (s >= 3.0 * p.min_level)
    assert np.array_equal(gate, expected)
    assert np.array_equal(distinct, expected & (log_ratio >= np.log(p.likelihood_ratio)))
    assert 0 < distinct.sum() < gate.sum()
