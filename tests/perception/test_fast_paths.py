"""The per-frame fast paths of the RGB-D pipeline return what the plain numpy forms return.

``fast_arrays`` replaces a few numpy routines, and several stages compute their
result without the intermediate full-window arrays (counted instead of
rasterised, one sort instead of two, ...). Each is checked here against the
straightforward form on random data, exactly (bit for bit) where the arithmetic
is the same, else to rounding.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.types import BoxTarget, Intrinsics
from servo_app.perception import fast_arrays
from servo_app.perception.block_model import BlockModel
from servo_app.perception.colour_model import TargetColour, chromaticity
from servo_app.perception.register import (
    _delta_matrix,
    depth_support,
    mask_iou,
    polygon_signed_distance,
    silhouette_mask,
    silhouette_scores,
)
from servo_app.perception.segment import _nan_quantile, occluded_contour, spatial_extent

K = Intrinsics(width=640, height=480, fx=617.2, fy=617.2, cx=318.4, cy=241.6)
MODEL = BlockModel(BoxTarget((0.08, 0.05, 0.04)))


def _pose(rng: np.random.Generator) -> np.ndarray:
    """A random block pose 0.35-0.5 m in front of the camera, seen from above-ish."""
    a, b, c = rng.uniform(-0.6, 0.6, 3)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.35, 0.5)]
    return T


def test_median_is_numpys() -> None:
    rng = np.random.default_rng(0)
    for i in range(300):
        n = int(rng.integers(1, 2000))
        dtype = np.float32 if i % 2 else np.float64
        x = (rng.integers(0, 200, n) / 997.0 if i % 3 else rng.normal(size=n)).astype(dtype)
        assert fast_arrays.median(x) == float(np.median(x))
    assert np.isnan(fast_arrays.median(np.zeros(0)))


def test_rows_mean_nonzero_pixels_and_project_match_numpy() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(1000, 3))
    assert np.allclose(fast_arrays.rows_mean(p), p.mean(axis=0), rtol=0, atol=1e-15)
    assert np.isnan(fast_arrays.rows_mean(np.zeros((0, 3)))).all()
    mask = rng.random((37, 53)) < 0.4
    for m in (mask, mask[3:30, 5:40], mask.astype(np.uint8)):
        ys, xs = fast_arrays.nonzero_yx(m)
        ys0, xs0 = np.nonzero(m)
        assert np.array_equal(ys, ys0) and np.array_equal(xs, xs0)
    image = rng.integers(0, 256, (40, 60, 3)).astype(np.uint8)
    window = image[2:39, 4:57]
    assert np.array_equal(fast_arrays.masked_pixels(window, mask), window[mask])
    q = rng.uniform(-0.2, 0.2, (50, 3)) + np.array([0.0, 0.0, 0.5])
    assert np.array_equal(fast_arrays.project(K, q), K.project(q))


def test_delta_matrix_is_rodrigues() -> None:
    rng = np.random.default_rng(2)
    for scale in (1e-12, 1e-4, 0.3):
        d = rng.normal(size=6) * scale
        w = d[3:]
        th = np.linalg.norm(w)
        Kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        R = np.eye(3) + Kx
        if th >= 1e-9:
            R = np.eye(3) + np.sin(th) / th * Kx + (1 - np.cos(th)) / th**2 * Kx @ Kx
        D = _delta_matrix(d)
        assert np.allclose(D[:3, :3], R, rtol=0, atol=1e-15) and np.array_equal(D[:3, 3], d[:3])
        assert np.array_equal(D[3], [0, 0, 0, 1])


def test_single_polygon_distance_matches_the_batched_form() -> None:
    rng = np.random.default_rng(3)
    uv = rng.uniform(0, 100, (8, 2))
    hull = uv[cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()][::-1]  # CCW in (u, v)
    pts = rng.uniform(-10, 110, (300, 2))
    assert np.array_equal(polygon_signed_distance(hull, pts), polygon_signed_distance(hull[None], pts)[:, 0])


def test_silhouette_scores_count_what_the_rasterised_masks_give() -> None:
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.3, 0.6, (K.height, K.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    for _ in range(40):
        T = _pose(rng)
        uv = K.project(MODEL.silhouette_corners(T))
        x0, y0 = (int(v) - int(rng.integers(0, 40)) for v in uv.min(axis=0))
        x0, y0 = max(x0, 0), max(y0, 0)
        w, h = 220, 200
        mask = silhouette_mask(MODEL, T, K, (h, w), (x0, y0))
        mask &= rng.random(mask.shape) < 0.97
        for du in (1.0, 1.02):
            iou, visible = silhouette_scores(MODEL, T, K, mask, (x0, y0), depth, depth_unit=du)
            # the plain form: both masks on the frame (this window lies inside it)
            sil = silhouette_mask(MODEL, T, K, depth.shape)
            m = np.zeros(depth.shape, dtype=bool)
            m[y0 : y0 + h, x0 : x0 + w] = mask[: K.height - y0, : K.width - x0]
            with np.errstate(invalid="ignore"):
                near = depth / np.float32(du) < MODEL.silhouette_corners(T)[:, 2].min() - 0.01
            occluded = sil & ~m & near
            assert iou == mask_iou(sil & ~occluded, m)
            assert visible == np.count_nonzero(sil & m) / max(np.count_nonzero(sil), 1)


def test_occluded_contour_one_sort_matches_two_quantiles() -> None:
    rng = np.random.default_rng(5)
    for i in range(200):
        h, w = (int(v) for v in rng.integers(8, 70, 2))
        depth = rng.uniform(0.3, 0.8, (h, w)).astype(np.float32)
        depth[rng.random((h, w)) < rng.random() * 0.6] = np.nan
        if i % 4 == 0:
            depth = np.round(depth * 40) / 40  # ties
        mask = rng.random((h, w)) < rng.random()
        contour = rng.uniform(-2, max(h, w) + 2, (int(rng.integers(1, 150)), 2))
        # the plain form: the 7 x 7 squares with clipped coordinates, two sorted quantiles
        u = np.clip(np.round(contour[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.round(contour[:, 1]).astype(int), 0, h - 1)
        offs = np.arange(-3, 4)
        uu = np.clip(u[:, None, None] + offs[None, None, :], 0, w - 1)
        vv = np.clip(v[:, None, None] + offs[None, :, None], 0, h - 1)
        z = depth[vv, uu].reshape(len(u), -1)
        inside = mask[vv, uu].reshape(len(u), -1)
        with np.errstate(invalid="ignore"):
            want = (
                _nan_quantile(np.where(~inside, z, np.nan), 0.25)
                < _nan_quantile(np.where(inside, z, np.nan), 0.5) - 0.02
            )
        assert np.array_equal(occluded_contour(contour, mask, depth, 0.02), want)


def test_spatial_extent_is_the_trimmed_percentile_spread() -> None:
    rng = np.random.default_rng(6)
    p = rng.normal(size=(500, 3)) * np.array([0.04, 0.02, 0.005]) + np.array([0.0, 0.0, 0.4])
    p[:3] = np.nan
    q = p[np.isfinite(p).all(axis=1)]
    q = q - q.mean(axis=0)
    _, vecs = np.linalg.eigh(q.T @ q)
    proj = q @ vecs
    want = float(np.max(np.percentile(proj, 95, axis=0) - np.percentile(proj, 5, axis=0)))
    assert spatial_extent(p) == pytest.approx(want, rel=1e-12)


def test_depth_support_keeps_its_answer_near_the_image_border() -> None:
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.3, 0.6, (K.height, K.width)).astype(np.float32)
    for shift in (0.0, 0.2, -0.2):
        T = _pose(rng)
        T[0, 3] += shift  # the block partly off the image: the neighbourhoods are clipped
        frac, n = depth_support(MODEL, T, K, depth)
        assert 0.0 <= frac <= 1.0 and n >= 0


def test_colour_from_shared_chromaticity_is_the_same_as_from_pixels() -> None:
    rng = np.random.default_rng(8)
    rgb = rng.integers(0, 256, (60, 80, 3)).astype(np.uint8)
    rgb[:5, :5] = 0  # black pixels
    mask = rng.random((60, 80)) < 0.6
    chroma = chromaticity(rgb)
    a, b = TargetColour((220, 90, 140)), TargetColour((220, 90, 140))
    assert a.region_offset(rgb[mask]) == a.chroma_offset(chroma, mask)
    a.learn_mask(rgb, mask)
    b.learn_mask(rgb, mask, chroma)
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)
