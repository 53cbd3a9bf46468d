"""Cold start: the support plane, the target cue and the block-sized regions (metres, camera frame)."""

from __future__ import annotations

import numpy as np

from drivers.types import DEFAULT_TARGET, Intrinsics
from servo_app.perception.cold_regions import BlockAreas, RegionParams, find_regions, frame_cue
from servo_app.perception.colour_model import TargetColour
from servo_app.perception.support_plane import cell_points, fit_support_plane, reuse_plane, support_cells

K = Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
PINK = DEFAULT_TARGET.color_rgb
BLOCK = BlockAreas.of(DEFAULT_TARGET.size)


def _tilted_table(z0: float = 0.45, tilt: float = 0.3) -> np.ndarray:
    """Depth (480, 640) of a plane tilted about the camera x axis, z0 at the image centre."""
    v = (np.arange(480)[:, None] - K.cy) / K.fy
    n = np.array([0.0, np.sin(tilt), -np.cos(tilt)])  # plane n . p + z0 cos(tilt) = 0
    z = z0 * np.cos(tilt) / (np.cos(tilt) - np.sin(tilt) * v)
    return np.broadcast_to(z, (480, 640)).astype(np.float32).copy(), n


def _scene(table_rgb, *, box_px=(200, 280, 290, 350), lift=0.03, rng_seed=0):
    """A tilted table of ``table_rgb`` with a pink box ``lift`` m above it (depth and colour)."""
    rng = np.random.default_rng(rng_seed)
    depth, _ = _tilted_table()
    depth += rng.normal(0, 0.0007, depth.shape).astype(np.float32)
    color = (np.asarray(table_rgb, np.float32) * rng.uniform(0.8, 1.1, (480, 640, 1))).clip(0, 255)
    y0, x0, y1, x1 = box_px
    depth[y0:y1, x0:x1] -= lift
    color[y0:y1, x0:x1] = PINK
    return color.astype(np.uint8), depth


def test_the_support_plane_is_found_and_points_to_the_camera() -> None:
    depth, n = _tilted_table()
    rng = np.random.default_rng(1)
    pts = cell_points(depth[4::8, 4::8], 8, K)  # not cell means, but close: the plane is the same
    pts = pts.reshape(-1, 3)
    clutter = rng.uniform(-0.2, 0.2, (300, 3)) + np.array([0.0, 0.0, 0.4])
    pts = np.concatenate([pts, clutter])
    pts[::17] = np.nan
    plane = fit_support_plane(pts, tol=0.004)
    assert plane is not None
    assert abs(abs(plane.n @ n) - 1) < 1e-3 and plane.n[2] < 0  # towards the camera
    assert plane.height(np.array([0.0, 0.0, 0.40])) > 0.04  # a point nearer the camera is above it


def test_a_plane_smaller_than_the_minimum_area_is_not_support() -> None:
    depth, _ = _tilted_table()
    z = depth[4::8, 4::8][:60, :80]
    assert support_cells(z, 8, K, 0.01)[1] is not None
    z_small = np.full_like(z, np.nan)
    z_small[20:26, 30:38] = z[20:26, 30:38]  # a patch of ~ 0.0015 m^2
    cells, plane = support_cells(z_small, 8, K, 0.01)
    assert plane is None and not cells.any()


def test_a_table_of_nearly_the_target_colour_is_removed_by_geometry() -> None:
    """The wood-table failure: the table passes the colour gate, the block alone is a region."""
    color, depth = _scene((150, 95, 60))
    colour = TargetColour(PINK)
    cue, rgb, z = frame_cue(color, depth, K, colour, BLOCK, RegionParams(), (0.1, 1.5))
    assert cue.plane is not None
    gate, _ = cue.colour.tests(rgb)
    assert gate.mean() > 0.9  # a fixed colour tolerance finds the whole table
    cold = find_regions(cue, rgb, z, K, BLOCK, RegionParams())
    assert len(cold.regions) == 1
    x0, y0, x1, y1 = cold.regions[0].roi
    assert x0 <= 280 and y0 <= 200 and x1 >= 350 and y1 >= 290
    assert (x1 - x0) * (y1 - y0) < 6 * 90 * 70  # bounded by the block, not the table


def test_pixels_without_depth_must_be_distinct_by_colour() -> None:
    color, depth = _scene((150, 95, 60))
    depth[100:140, 100:160] = np.nan  # a hole in the table (IR shadow)
    depth[230:250, 300:320] = np.nan  # a hole in the block
    cue, _, _ = frame_cue(color, depth, K, TargetColour(PINK), BLOCK, RegionParams(), (0.1, 1.5))
    like = cue.likely(color.astype(np.float32), depth)
    assert not like[100:140, 100:160].any()
    assert like[230:250, 300:320].mean() > 0.95
    assert like[205:285, 285:345].mean() > 0.95
    assert like[:150].mean() < 0.01


def test_a_region_larger_than_the_block_is_split_at_its_plane_or_rejected() -> None:
    """A pink cloth (not the support) under a pink block: the cloth is split off, the block stays."""
    color, depth = _scene((120, 120, 120))
    depth[120:400, 150:500] -= 0.01  # a 1 cm mat on the table
    color[120:400, 150:500] = (230, 115, 165)
    depth[200:290, 280:350] -= 0.03  # the block on the mat
    colour = TargetColour(PINK)
    cue, rgb, z = frame_cue(color, depth, K, colour, BLOCK, RegionParams(), (0.1, 1.5))
    cold = find_regions(cue, rgb, z, K, BLOCK, RegionParams())
    assert len(cold.regions) == 1
    x0, y0, x1, y1 = cold.regions[0].roi
    assert x0 <= 280 and x1 >= 350 and (x1 - x0) < 200
    assert y0 <= 200 and y1 >= 290 and (y1 - y0) < 250
    # a big, bumpy pink object (no plane in it larger than a block face) is rejected as too large
    color2, depth2 = _scene((120, 120, 120), box_px=(60, 100, 420, 560), lift=0.0)
    yy, xx = np.mgrid[60:420, 100:560]
    depth2[60:420, 100:560] -= (0.06 + 0.02 * np.sin(xx / 9.0) * np.sin(yy / 9.0)).astype(np.float32)
    cue, rgb, z = frame_cue(color2, depth2, K, colour, BLOCK, RegionParams(), (0.1, 1.5))
    cold = find_regions(cue, rgb, z, K, BLOCK, RegionParams())
    assert not cold.regions and cold.oversized >= 1
    assert cold.reason().startswith("size_mismatch")


def test_block_areas() -> None:
    a = BlockAreas.of((0.1, 0.05, 0.03))
    assert np.isclose(a.min_face, 0.0015) and np.isclose(a.max_face, 0.005)
    assert np.isclose(a.max_silhouette, np.sqrt(0.005**2 + 0.003**2 + 0.0015**2))


def _table_cells(tilt: float = 0.3, z0: float = 0.45) -> tuple[np.ndarray, np.ndarray]:
    """Cell depths (60, 80) of a tilted table with a raised block, and the table's normal."""
    depth, n = _tilted_table(z0, tilt)
    z = depth[4::8, 4::8][:60, :80].copy()
    z[25:35, 30:45] -= 0.04  # a block on it: not the plane
    return z, n


def test_the_previous_plane_is_refit_when_it_still_holds_most_cells() -> None:
    z, n = _table_cells()
    plane = support_cells(z, 8, K, 0.01)[1]
    assert plane is not None
    z2, _ = _table_cells(z0=0.452)  # the camera moved 2 mm along its axis
    prior_fit = reuse_plane(cell_points(z2, 8, K), plane, tol=0.005)
    assert prior_fit is not None
    assert abs(prior_fit.n @ n) > 0.9999 and prior_fit.n[2] < 0
    fresh = fit_support_plane(cell_points(z2, 8, K), tol=0.005)
    assert fresh is not None
    assert abs(prior_fit.d - fresh.d) < 1e-4 and prior_fit.n @ fresh.n > 0.99999
    cells, reused = support_cells(z2, 8, K, 0.01, tol=0.005, prior=plane)
    assert reused is not None and cells[5, 5] and not cells[30, 35]


def test_a_plane_that_no_longer_fits_falls_back_to_ransac() -> None:
    z, _ = _table_cells()
    plane = support_cells(z, 8, K, 0.01)[1]
    assert plane is not None
    z2, n2 = _table_cells(tilt=0.2, z0=0.5)  # the camera moved: the table is elsewhere in its frame
    assert reuse_plane(cell_points(z2, 8, K), plane, tol=0.005) is None
    cells, found = support_cells(z2, 8, K, 0.01, tol=0.005, prior=plane)
    assert found is not None and abs(found.n @ n2) > 0.9999  # RANSAC found the table again
    assert cells[5, 5] and not cells[30, 35]


def test_a_prior_holding_only_a_minority_of_cells_is_not_reused() -> None:
    z, _ = _table_cells()
    plane = support_cells(z, 8, K, 0.01)[1]
    assert plane is not None
    z2 = z.copy()
    z2[:, 30:] -= 0.1  # most of the window is now another surface
    assert reuse_plane(cell_points(z2, 8, K), plane, tol=0.005) is None
