"""The outline fit: sub-pixel position of a known convex outline from its pixel-centre-sampled blob."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from servo_app.endpoint.outline import (
    boundary_band,
    camera_centre,
    fit_outline,
    outline,
    polygon_area_centroid,
    project,
    sphere_limb,
)


def _raster(poly: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The pixels whose centre lies inside the convex polygon (a render without anti-aliasing)."""
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    x, y = poly[:, 0], poly[:, 1]
    o = np.sign((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())
    inside = np.ones(shape, bool)
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        inside &= o * ((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])) >= 0
    return inside


def _stadium() -> np.ndarray:
    """An upright cylinder's outline seen from above and in front (px, about its centre): vertical
    sides 30 px apart, elliptic caps."""
    th = np.linspace(0.0, np.pi, 40)
    top = np.column_stack([15 * np.cos(th), -30 - 6 * np.sin(th)])
    bottom = np.column_stack([-15 * np.cos(th), 30 + 6 * np.sin(th)])
    return np.vstack([top, bottom])


def _centroid(mask: np.ndarray) -> np.ndarray:
    m = cv2.moments(mask.astype(np.uint8), True)
    return np.array([m["m10"], m["m01"]]) / m["m00"]


def test_the_area_and_centroid_of_a_polygon_do_not_depend_on_its_orientation() -> None:
    rect = np.array([[1.0, 2.0], [5.0, 2.0], [5.0, 4.0], [1.0, 4.0]])
    for poly in (rect, rect[::-1]):
        area, c = polygon_area_centroid(poly)
        assert area == pytest.approx(8.0)
        np.testing.assert_allclose(c, [3.0, 3.0])


def test_the_fit_finds_the_sub_pixel_position_the_area_centroid_misses() -> None:
    """Vertical sides leave the centroid up to ~0.35 px off in u; the curved caps pin the fit."""
    shape = _stadium()
    err_centroid, err_fit = [], []
    for dx in np.linspace(0.0, 1.0, 10, endpoint=False):
        c = np.array([40.0 + dx, 50.3])
        mask = _raster(shape + c, (100, 80))
        # start where the centroid says (the outline's area centroid is at its centre: symmetric)
        start = _centroid(mask) - polygon_area_centroid(shape)[1]
        uv, inside = boundary_band(mask, 0, 0)
        fit = fit_outline(shape + start, start, uv, inside)
        err_centroid.append(np.abs(_centroid(mask) - c))
        err_fit.append(np.abs(fit.centre_uv - c))
        assert fit.scale == pytest.approx(1.0, abs=0.01)
    assert np.max(err_centroid, axis=0)[0] > 0.25
    assert np.max(err_fit) < 0.08


def test_a_blob_in_a_box_is_fitted_in_full_image_pixels() -> None:
    shape = 12.0 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 64)), np.sin(np.linspace(0, 2 * np.pi, 64))]
    )
    c = np.array([131.37, 92.81])
    mask = _raster(shape + c, (200, 200))
    x0, y0 = 110, 70
    box = mask[y0:120, x0:160]
    uv, inside = boundary_band(box, x0, y0)
    assert inside.sum() > 0 and (1 - inside).sum() > 0
    assert np.array_equal(mask[uv[:, 1].astype(int), uv[:, 0].astype(int)], inside.astype(bool))
    start = c + np.array([0.4, -0.3])
    fit = fit_outline(shape + start, start, uv, inside)
    np.testing.assert_allclose(fit.centre_uv, c, atol=0.05)


def test_pixels_of_an_occluder_in_front_are_not_fitted() -> None:
    """A disc with a bite taken by something in front: without the occluder's pixels the fit is the disc's."""
    shape = 14.0 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 64)), np.sin(np.linspace(0, 2 * np.pi, 64))]
    )
    c = np.array([50.2, 40.6])
    disc = _raster(shape + c, (90, 100))
    occluder = _raster(8.0 * shape / 14.0 + c + np.array([15.0, 0.0]), (90, 100))
    mask = disc & ~occluder
    start = _centroid(mask)
    assert np.linalg.norm(start - c) > 0.5  # the bite moves the centroid
    uv, inside = boundary_band(mask, 0, 0, foreign=occluder)
    start = c + np.array([0.3, 0.2])
    fit = fit_outline(shape + start, start, uv, inside)
    np.testing.assert_allclose(fit.centre_uv, c, atol=0.1)


def test_a_sphere_limb_is_the_circle_of_tangent_rays_and_projects_to_its_outline() -> None:
    centre, r, eye = np.array([0.05, -0.02, 0.8]), 0.018, np.zeros(3)
    limb = sphere_limb(centre, r, eye, 64)
    np.testing.assert_allclose(np.linalg.norm(limb - centre, axis=1), r, atol=1e-12)
    np.testing.assert_allclose(((limb - eye) * (limb - centre)).sum(axis=1), 0.0, atol=1e-12)
    K = np.array([[700.0, 0.0, 319.5], [0.0, 700.0, 239.5], [0.0, 0.0, 1.0]])
    P = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    np.testing.assert_allclose(camera_centre(P), eye, atol=1e-12)
    poly = outline(P, limb)
    assert len(poly) == 64  # every limb point is on the outline
    # the outline of a sphere 0.8 m away is ~15.8 px in radius, about its projected centre
    rad = np.linalg.norm(poly - project(P, centre[None])[0], axis=1)
    assert 15.5 < rad.min() <= rad.max() < 16.1
