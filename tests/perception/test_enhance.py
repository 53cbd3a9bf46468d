"""Gray restoration and histogram equalisation (eqs. 6-8), boundary extraction, Otsu baseline (Fig. 4a)."""

from __future__ import annotations

import numpy as np

from servo_app.perception.binarize import binarize, otsu_threshold
from servo_app.perception.enhance import (
    boundary_mask,
    boundary_pixels,
    equalization_lut,
    equalize_region,
    gray,
    target_histogram,
)


def test_histogram_of_the_target_region_is_a_density() -> None:
    rng = np.random.default_rng(0)
    g = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    mask = np.zeros_like(g, bool)
    mask[10:30, 5:45] = True
    p = target_histogram(g, mask)
    assert p.shape == (256,) and abs(p.sum() - 1.0) < 1e-12  # eq. 7
    np.testing.assert_allclose(p, np.bincount(g[mask], minlength=256) / mask.sum())  # eq. 6
    assert target_histogram(g, np.zeros_like(mask)).sum() == 0.0
    # views of a larger image (strided, as the pipeline passes ROI windows) give the same density
    big = rng.integers(0, 256, (80, 100), dtype=np.uint8)
    big[::2, ::2] = g
    np.testing.assert_array_equal(target_histogram(big[::2, ::2], mask), p)
    out = equalize_region(big[::2, ::2], mask)
    np.testing.assert_array_equal(out, equalize_region(g, mask))


def test_equalisation_maps_through_the_cumulative_density_eq_8() -> None:
    rng = np.random.default_rng(1)
    g = (rng.beta(8, 2, (60, 60)) * 120 + 60).astype(np.uint8)  # a narrow, skewed histogram
    mask = np.ones_like(g, bool)
    mask[:5] = False
    lut = equalization_lut(target_histogram(g, mask))
    assert np.all(np.diff(lut.astype(int)) >= 0)  # monotone
    out = equalize_region(g, mask)
    assert np.all(out[~mask] == 0)
    cdf = np.cumsum(target_histogram(g, mask))
    np.testing.assert_array_equal(out[mask], np.round(255 * cdf[g[mask]]).astype(np.uint8))
    # the equalised target spans (nearly) the whole grey range and is ~uniform
    v = out[mask].astype(float)
    assert v.max() == 255 and v.min() < 20
    assert abs(np.mean(v) - 127.5) < 10


def test_gray_is_luma_and_passes_grey_through() -> None:
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)
    rgb[1, 1] = (0, 255, 0)
    g = gray(rgb)
    assert g.dtype == np.uint8 and g[0, 0] == 76 and g[1, 1] == 150
    assert gray(g) is g


def test_boundary_is_the_inner_outline() -> None:
    mask = np.zeros((20, 30), bool)
    mask[5:15, 8:20] = True
    b = boundary_mask(mask)
    assert b.sum() == 2 * 10 + 2 * 12 - 4
    assert not b[6:14, 9:19].any() and b[5, 8] and b[14, 19]
    pts = boundary_pixels(mask, offset=(100, 200))
    assert pts.shape == (b.sum(), 2)
    assert pts[:, 0].min() == 108 and pts[:, 1].max() == 214
    v, u = np.nonzero(b)  # raster order, (u, v) + offset
    np.testing.assert_array_equal(pts, np.stack([u + 100, v + 200], axis=1))
    assert boundary_pixels(np.zeros((4, 4), bool)).shape == (0, 2)


def test_otsu_binarisation_separates_the_target_colour_but_not_a_similar_one() -> None:
    rng = np.random.default_rng(2)
    img = np.full((60, 80, 3), (120, 125, 118), np.uint8)
    img[10:30, 10:40] = (235, 110, 170)  # target
    img[35:55, 45:75] = (245, 120, 180)  # similar-colour distractor
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    m = binarize(img, "target", (235, 110, 170))
    assert m[12:28, 12:38].all() and not m[:5].any()
    assert m[37:53, 47:73].mean() > 0.9  # colour alone cannot tell them apart (Fig. 4a)
    g = binarize(img, "gray")
    assert g.shape == m.shape and 0 < otsu_threshold(gray(img)) < 255
