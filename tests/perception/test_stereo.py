"""Stereo triangulation of blob centroids (paper 001) and the vertex/box-fit mode."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import DEFAULT_TARGET, Frame
from servo_app.bench.perception_planar import StereoSample, synthetic_stereo_samples, train_classifier
from servo_app.perception.components import centroid
from servo_app.perception.stereo import (
    StereoCentroidLocator,
    epipolar_distance,
    fit_box_to_corners,
    fundamental_from_projections,
    projection_matrices,
    triangulate_points,
)
from servo_app.perception.wireframe import box_corners, symmetric_pose_error

K = np.array([[700.0, 0, 319.5], [0, 700.0, 239.5], [0, 0, 1]])


def _general_pair():
    """A non-rectified pair: right camera 6.35 cm to the side, rotated 5 deg (verged)."""
    from scipy.spatial.transform import Rotation

    T_right_left = np.eye(4)
    T_right_left[:3, :3] = Rotation.from_euler("y", -5, degrees=True).as_matrix()
    T_right_left[:3, 3] = [-0.0635, 0.002, 0.001]
    return T_right_left, *projection_matrices(K, K, T_right_left)


def _project(P, X):
    x = (P @ np.hstack([X, np.ones((len(X), 1))]).T).T
    return x[:, :2] / x[:, 2:]


def test_triangulation_is_exact_for_noise_free_matches():
    _, P1, P2 = _general_pair()
    X = np.random.default_rng(0).uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (20, 3))
    Y = triangulate_points(P1, P2, _project(P1, X), _project(P2, X))
    assert np.allclose(Y, X, atol=1e-9)
    with pytest.raises(ValueError):
        triangulate_points(P1, P2, np.zeros((3, 2)), np.zeros((2, 2)))


def test_fundamental_matrix_from_projections():
    _, P1, P2 = _general_pair()
    F = fundamental_from_projections(P1, P2)
    X = np.random.default_rng(1).uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (10, 3))
    u1, u2 = _project(P1, X), _project(P2, X)
    assert np.allclose(epipolar_distance(F, u1, u2), 0.0, atol=1e-6)
    assert np.all(epipolar_distance(F, u1, u2 + np.array([0.0, 5.0])) > 1.0)


def test_box_fit_recovers_the_pose_from_six_outline_corners():
    from servo_app.perception.synthetic import look_at_box_pose
    from servo_app.perception.wireframe import project, transform_points

    T = look_at_box_pose(0.4, np.random.default_rng(3))
    Xc = transform_points(T, box_corners(DEFAULT_TARGET.size))
    import cv2

    hull = cv2.convexHull(project(K, Xc).astype(np.float32).reshape(-1, 1, 2), returnPoints=False).reshape(-1)
    assert len(hull) == 6
    T_fit, rms = fit_box_to_corners(Xc[hull], DEFAULT_TARGET.size)
    et, er = symmetric_pose_error(T_fit, T, DEFAULT_TARGET.size)
    assert rms < 1e-9 and et < 1e-9 and er < 1e-7
    assert fit_box_to_corners(Xc[:3], DEFAULT_TARGET.size)[1] == float("inf")


@pytest.fixture(scope="module")
def pairs() -> list[StereoSample]:
    return synthetic_stereo_samples(6, seed=2)


@pytest.fixture(scope="module")
def classifier(pairs):
    return train_classifier(pairs)[0]


def _locator(sample: StereoSample, clf, **kw) -> StereoCentroidLocator:
    P1, P2 = projection_matrices(sample.left.intrinsics.K, sample.right.intrinsics.K, sample.T_right_left)
    return StereoCentroidLocator(clf, P1, P2, "target", **kw)


def test_centroid_locator_matches_the_truth_silhouettes(pairs, classifier):
    for s in pairs:
        loc = _locator(s, classifier)
        obs = loc.locate(s.left, s.right)
        assert obs.found, obs.reason
        truth = triangulate_points(
            loc.P_left,
            loc.P_right,
            np.array([centroid(s.masks_left["target"])]),
            np.array([centroid(s.masks_right["target"])]),
        )[0]
        assert np.linalg.norm(obs.p_left - truth) < 0.002
        assert obs.epipolar_px < 3.0 and obs.area_left > 1000  # view-dependent silhouettes: ~1.5 px
        # not the block centre in general: it is within the block's half-depth of it
        assert np.linalg.norm(obs.p_left - s.T_left_object[:3, 3]) < 0.03
        assert obs.timings_ms["total"] > 0


def test_vertices_mode_finds_the_block_centre(pairs, classifier):
    errors = []
    for s in pairs:
        obs = _locator(s, classifier, mode="vertices").locate(s.left, s.right)
        assert obs.found
        errors.append(np.linalg.norm(obs.p_left - s.T_left_object[:3, 3]))
        if obs.T_left_object is not None:
            _, er = symmetric_pose_error(obs.T_left_object, s.T_left_object, DEFAULT_TARGET.size)
            assert np.degrees(er) < 5.0
    assert np.median(errors) < 0.002


def test_bad_stereo_input_is_not_found_with_a_reason(pairs, classifier):
    s = pairs[0]
    loc = _locator(s, classifier)
    intr = s.left.intrinsics
    mono = Frame(np.zeros((intr.height, intr.width), np.uint8), None, intr, 0, 0.0)
    zeros = Frame(np.zeros((intr.height, intr.width, 3), np.uint8), None, intr, 0, 0.0)
    assert loc.locate(mono, s.right).reason.startswith("mono_frame")
    assert loc.locate(s.left, zeros).reason.startswith("empty_mask_right")
    assert loc.locate(zeros, zeros).reason.startswith("empty_mask_left")
    # the right image shows the block 40 rows lower: not the same blob (rectified pair)
    shifted = np.roll(s.right.color, 40, axis=0)
    obs = loc.locate(s.left, Frame(shifted, None, intr, 0, 0.0))
    assert not obs.found and obs.reason.startswith("epipolar_mismatch") and obs.p_left is None
    with pytest.raises(ValueError):
        StereoCentroidLocator(classifier, np.eye(3), np.eye(3))


def test_bench_hsv_stereo_reports_all_sections(pairs):
    from servo_app.bench.perception_planar import bench_hsv_stereo

    out = bench_hsv_stereo(pairs[:3])
    assert out["hsv"]["precision_min"] > 0.95 and out["hsv"]["recall_min"] > 0.9
    assert out["stereo_centroid"]["success_rate"] == 1.0
    assert out["stereo_centroid"]["error_mm"]["median"] < 3.0
    assert out["stereo_vertices"]["latency_per_pair_cpu_ms"]["n"] == 3
