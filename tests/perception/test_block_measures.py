"""What the block check measures: mask outline, depth scale, size verdicts, occlusion, depth groups."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.types import DEFAULT_TARGET
from servo_app.perception.block_model import BlockModel
from servo_app.perception.cloud import backproject
from servo_app.perception.cold_regions import depth_groups
from servo_app.perception.depth_scale import depth_scale_from_height
from servo_app.perception.mask_edges import settle_boundary
from servo_app.perception.model_check import check_block
from servo_app.perception.register import Fit, silhouette_mask
from servo_app.perception.rgbd_params import ValidationParams
from servo_app.perception.segment import occluded_contour
from servo_app.perception.support_plane import Plane, refit_plane
from tests.fakes.perception_synth import K, box_pose, render_frame, table_under

SIZE = DEFAULT_TARGET.size


def _blurred_square(sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A pink 60x60 square on a brown background, blurred; its true mask (pixel centres inside)."""
    img = np.zeros((120, 120, 3), np.float32)
    img[:] = (120, 70, 45)
    truth = np.zeros((120, 120), bool)
    truth[30:90, 30:90] = True
    img[truth] = (230, 110, 165)
    img = cv2.GaussianBlur(img, (0, 0), sigma)
    return img.clip(0, 255).astype(np.uint8), truth


def test_a_grown_mask_is_pulled_back_to_the_half_way_colour() -> None:
    img, truth = _blurred_square(1.0)
    grown = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # a colour test's 1-px bleed
    shrunk = cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    for start in (grown, shrunk):
        settled = settle_boundary(start, img, band=1)
        assert np.count_nonzero(settled ^ truth) <= 8  # the corners may differ by a pixel
    assert np.array_equal(settle_boundary(grown, img, band=0), grown)


def test_outline_pixels_without_colour_contrast_keep_their_label() -> None:
    img = np.full((60, 60, 3), 128, np.uint8)
    mask = np.zeros((60, 60), bool)
    mask[20:40, 20:40] = True
    assert np.array_equal(settle_boundary(mask, img), mask)


def _block_cloud(depth_scale: float, lift: float = 0.0):
    T = box_pose(0.45, (0.01, 0.0), 0.4, (0.25, -0.1))
    frame, mask = render_frame(T, seed=21, depth_noise=False)
    depth = frame.depth * np.float32(depth_scale)
    T_table = table_under(T, SIZE)
    n = -T_table[:3, 2] if T_table[:3, 2] @ T_table[:3, 3] > 0 else T_table[:3, 2]
    plane = Plane(n, -float(n @ T_table[:3, 3]) * depth_scale - lift, 0)
    pts = backproject(depth, K, mask)
    T_meas = T.copy()
    T_meas[:3, 3] *= depth_scale
    return pts, plane, T_meas


@pytest.mark.parametrize("k", [0.97, 1.0, 1.015])
def test_the_depth_scale_is_the_blocks_height_over_its_known_edge(k: float) -> None:
    pts, plane, T_meas = _block_cloud(k)
    est, sigma = depth_scale_from_height(pts, plane, T_meas, SIZE)
    assert abs(est - k) < 0.002 and 0 < sigma < 0.005


def test_no_depth_scale_when_the_block_does_not_rest_on_the_plane() -> None:
    pts, plane, T_meas = _block_cloud(1.0, lift=0.03)  # the plane 3 cm under the block's bottom
    assert np.isnan(depth_scale_from_height(pts, plane, T_meas, SIZE)[0])
    assert np.isnan(depth_scale_from_height(pts, None, T_meas, SIZE)[0])


def test_refit_plane_recovers_a_tilted_plane_from_nearby_points() -> None:
    rng = np.random.default_rng(3)
    n = np.array([0.0, 0.2, -1.0]) / np.linalg.norm([0.0, 0.2, -1.0])
    true = Plane(n, -float(n @ [0.0, 0.0, 0.5]), 0)
    xy = rng.uniform(-0.1, 0.1, (2000, 2))
    z = (-true.d - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2] + rng.normal(0, 0.001, len(xy))
    pts = np.column_stack([xy, z])
    tilted = np.array([0.0, 0.19, -1.0]) / np.linalg.norm([0.0, 0.19, -1.0])  # half a degree off
    fit = refit_plane(pts, Plane(tilted, true.d, 0), tol=0.01)
    assert abs(fit.n @ n) > 0.99999 and abs(fit.d - true.d) < 2e-4
    assert fit.n @ tilted > 0  # still towards the camera


def _good_fit():
    T = box_pose(0.42, (0.0, 0.0), 0.3, (0.2, 0.1))
    frame, truth = render_frame(T, seed=31)
    model = BlockModel(DEFAULT_TARGET)
    mask = silhouette_mask(model, T, K, truth.shape)
    return model, Fit(T, 0.98, 0.001, 500, "test"), frame, mask


@pytest.mark.parametrize(
    ("scale", "depth_scale", "verdict"),
    [
        (1.0, 1.0, ""),
        (float("nan"), float("nan"), ""),
        (1.06, 1.0, "inconsistent_scale"),
        (1.0, 0.94, "inconsistent_scale"),
        (0.75, 1.0, "size_mismatch"),
    ],
)
def test_size_verdicts(scale: float, depth_scale: float, verdict: str) -> None:
    model, fit, frame, mask = _good_fit()
    v = check_block(
        model, fit, K, mask, (0, 0), frame.depth, ValidationParams(), 0.0, scale, 0.002, depth_scale, 0.002
    )
    assert v.ok == (verdict == "") and v.kind == verdict, v.reason


def test_a_poor_fit_is_reported_before_the_size() -> None:
    model, fit, frame, mask = _good_fit()
    shifted = np.roll(mask, 25, axis=1)
    v = check_block(model, fit, K, shifted, (0, 0), frame.depth, ValidationParams(), 0.0, 1.2, 0.002)
    assert not v.ok and v.fit_failed and v.kind in ("partial_mask", "poor_fit")


def test_occlusion_is_robust_to_flying_pixels_and_misregistration() -> None:
    mask = np.zeros((100, 100), bool)
    mask[30:70, 30:70] = True
    depth = np.full((100, 100), 0.50, np.float32)
    depth[mask] = 0.47
    depth[28:30, 30:70] = 0.47  # the depth image shifted 2 px up against the colour mask
    depth[30:70:7, 31] = 0.50  # flying pixels at table depth inside the mask
    contour = np.argwhere(mask & ~(cv2.erode(mask.astype(np.uint8), np.ones((3, 3))) > 0))[:, ::-1]
    assert not occluded_contour(contour.astype(float), mask, depth, 0.02).any()
    depth[10:30, 20:80] = 0.30  # an occluder just above the top edge
    occ = occluded_contour(contour.astype(float), mask, depth, 0.02)
    top = contour[:, 1] == 30
    assert occ[top].mean() > 0.9 and not occ[contour[:, 1] == 69].any()


def test_depth_groups_split_touching_objects_at_depth_steps_and_bridge_gaps() -> None:
    cells = np.zeros((30, 40), bool)
    cells[5:15, 5:15] = True  # the block
    cells[5:15, 15:25] = True  # a same-coloured object touching it in the image, 8 cm nearer
    cells[5:15, 27:33] = True  # the block's far end, after a one-cell gap (a dark edge)
    z = np.full((30, 40), 0.5)
    z[5:15, 15:25] = 0.42
    z[5:15, 27:33] = 0.5
    z[5:15, 14] = np.nan  # no depth at the boundary: joins one side, never both
    n, lab = depth_groups(cells, z, 0.02)
    assert n == 4  # background label 0 + three groups
    assert len(np.unique(lab[5:15, 5:14])) == 1 and len(np.unique(lab[5:15, 15:25])) == 1
    assert lab[7, 7] != lab[7, 20] and lab[7, 30] != lab[7, 20]


def test_a_depth_unit_is_the_depth_divided_by_it() -> None:
    model, fit, frame, mask = _good_fit()
    k = 1.013
    scaled = frame.depth * np.float32(k)
    a = check_block(model, fit, K, mask, (0, 0), scaled / np.float32(k), ValidationParams())
    b = check_block(model, fit, K, mask, (0, 0), scaled, ValidationParams(), depth_unit=k)
    assert a == b and a.ok


def test_settle_boundary_same_on_uint8_and_float_colour() -> None:
    rng = np.random.default_rng(5)
    img = np.full((60, 70, 3), (90, 95, 100), np.uint8)
    img[15:45, 20:52] = (220, 110, 150)
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    grown = np.zeros((60, 70), bool)
    grown[13:47, 18:54] = True
    settled = settle_boundary(grown, img, band=1)
    assert np.array_equal(settled, settle_boundary(grown, img.astype(np.float32), band=1))
    assert np.count_nonzero(settled) < np.count_nonzero(grown)
