"""Planar-camera estimators: wireframe/hidden lines, eq. 10-11 distances, PnP, MHD + annealing, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame, Intrinsics
from servo_app.perception.hausdorff import (
    DistanceField,
    directed_point_to_segments,
    modified_hausdorff,
    modified_hausdorff_points,
    point_segment_distances,
)
from servo_app.perception.planar import PlanarParams, estimate_planar_pnp, outline_corners
from servo_app.perception.planar_mhd import MHDObjective, boundary_points, estimate_planar_mhd
from servo_app.perception.synthetic import look_at_box_pose, target_scene
from servo_app.perception.wireframe import (
    box_corners,
    box_symmetries,
    nearest_symmetric,
    project,
    raycast_box,
    symmetric_pose_error,
    transform_points,
    visible_faces,
    visible_wireframe,
)

K640 = Intrinsics(800.0, 800.0, 319.5, 239.5, 640, 480)
FACE_ON = np.array(
    [[1.0, 0, 0, 0.0], [0, -1.0, 0, 0.0], [0, 0, -1.0, 0.4], [0, 0, 0, 1.0]]
)  # +z towards camera


def _scene(seed: int, distance: float = 0.4):
    rng = np.random.default_rng(seed)
    T = look_at_box_pose(distance, rng, max_offset=0.02)
    return T, target_scene(K640, T, DEFAULT_TARGET, seed=seed)


def _perturbed(T: np.ndarray, dt: float, deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, -0.8, 0.0])).as_matrix() @ T[:3, :3]
    out[:3, 3] += dt * np.array([0.0, 0.6, 0.8])
    return out


# --- geometry -----------------------------------------------------------------------------------
def test_face_on_block_shows_only_its_top_face():
    faces = visible_faces(FACE_ON, DEFAULT_TARGET.size)
    assert faces.tolist() == [False, False, False, False, True, False]  # only +z
    wf = visible_wireframe(FACE_ON, DEFAULT_TARGET.size, K640.K)
    assert len(wf.a) == 4 and wf.silhouette.all()
    # the top face is at z = 0.4 - 0.02: its projected width is f * 0.08 / 0.38
    width = np.ptp(np.concatenate([wf.a, wf.b])[:, 0])
    assert width == pytest.approx(800 * 0.08 / 0.38, rel=1e-9)


def test_tilted_block_has_three_faces_nine_edges_three_inner():
    T = look_at_box_pose(0.4, np.random.default_rng(3), max_tilt_deg=45)
    wf = visible_wireframe(T, DEFAULT_TARGET.size, K640.K)
    assert wf.faces.sum() == 3
    assert len(wf.a) == 9 and (~wf.silhouette).sum() == 3
    # hidden-line removal: no visible edge touches the corner farthest from the camera
    far = int(np.argmax(np.linalg.norm(transform_points(T, box_corners(DEFAULT_TARGET.size)), axis=1)))
    from servo_app.perception.wireframe import EDGES

    assert not np.any(EDGES[wf.edge_ids] == far)


def test_wireframe_behind_camera_is_invalid():
    T = FACE_ON.copy()
    T[2, 3] = 0.01  # corners at z < 0
    assert not visible_wireframe(T, DEFAULT_TARGET.size, K640.K).valid


def test_raycast_depth_matches_the_face_plane():
    depth, face = raycast_box(FACE_ON, DEFAULT_TARGET.size, K640)
    assert depth[240, 320] == pytest.approx(0.38, abs=1e-6)
    assert face[240, 320] == 4
    assert np.isnan(depth[0, 0]) and face[0, 0] == -1
    # area of the hit region ~ projected top face area (80x50 mm at 0.38 m)
    expected = (800 * 0.08 / 0.38) * (800 * 0.05 / 0.38)
    assert np.isfinite(depth).sum() == pytest.approx(expected, rel=0.02)


def test_symmetry_groups_and_nearest_equivalent():
    assert len(box_symmetries((0.08, 0.05, 0.04))) == 4
    assert len(box_symmetries((0.05, 0.05, 0.04))) == 8
    assert len(box_symmetries((0.05, 0.05, 0.05))) == 24
    S = box_symmetries(DEFAULT_TARGET.size)[2]
    T = _perturbed(FACE_ON, 0.0, 1.0)
    T_eq, _, ang = nearest_symmetric(T @ S, FACE_ON, DEFAULT_TARGET.size)
    assert np.degrees(ang) == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(T_eq, T)
    et, er = symmetric_pose_error(T @ S, T, DEFAULT_TARGET.size)
    assert et == pytest.approx(0.0) and er == pytest.approx(0.0, abs=1e-7)


# --- eq. 10 / 11 --------------------------------------------------------------------------------
def test_point_segment_distance_cases_of_eq11():
    a, b = np.array([[0.0, 0.0]]), np.array([[10.0, 0.0]])
    pts = np.array([[5.0, 3.0], [-4.0, 3.0], [13.0, -4.0], [10.0, 0.0]])
    d = point_segment_distances(pts, a, b)[:, 0]
    assert d == pytest.approx([3.0, 5.0, 5.0, 0.0])  # perpendicular, before a, beyond b, on b


def test_point_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    pts, a, b = rng.uniform(-20, 20, (50, 2)), rng.uniform(-20, 20, (7, 2)), rng.uniform(-20, 20, (7, 2))
    s = np.linspace(0, 1, 20001)
    dense = np.stack(
        [
            np.linalg.norm(pts[:, None] - (a[j] + s[:, None] * (b[j] - a[j]))[None], axis=2).min(1)
            for j in range(7)
        ],
        axis=1,
    )
    assert np.allclose(point_segment_distances(pts, a, b), dense, atol=2e-3)


def test_modified_hausdorff_properties():
    rng = np.random.default_rng(1)
    A = rng.uniform(0, 50, (40, 2))
    assert modified_hausdorff_points(A, A) == 0.0
    B = A + np.array([3.0, 4.0])
    assert modified_hausdorff_points(A, B) == pytest.approx(modified_hausdorff_points(B, A))
    assert 0 < modified_hausdorff_points(A, B) <= 5.0
    # segments vs points on them: both directed distances ~ 0
    a, b = np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[10.0, 0.0], [10.0, 10.0]])
    on = np.concatenate(
        [
            np.stack([np.linspace(0, 10, 11), np.zeros(11)], 1),
            np.stack([np.full(11, 10.0), np.linspace(0, 10, 11)], 1),
        ]
    )
    assert modified_hausdorff(on, a, b, step_px=1.0) == pytest.approx(0.0, abs=1e-12)
    assert directed_point_to_segments(on + np.array([0.0, 2.0]), a, b) > 0.9
    assert directed_point_to_segments(np.zeros((0, 2)), a, b) == float("inf")


def test_distance_field_puts_a_rendered_outline_at_subpixel_accuracy():
    mask = np.zeros((60, 80), bool)
    mask[20:40, 10:50] = True  # pixel centres 10..49 inside: true edge at u = 9.5 and u = 49.5
    field = DistanceField(np.zeros_like(mask), outside=20.0, silhouette=mask)
    v = np.full(5, 30.0)
    on_edge = field.lookup(np.stack([np.full(5, 49.5), v], 1))
    off = field.lookup(np.stack([np.full(5, 51.0), v], 1))
    assert np.allclose(on_edge, 0.0, atol=1e-6)
    assert np.allclose(off, 1.5, atol=1e-6)
    assert field.lookup(np.array([[-5.0, 3.0]]))[0] == 20.0  # outside the image


# --- PnP ----------------------------------------------------------------------------------------
def test_outline_corners_are_subpixel_silhouette_corners():
    T, sc = _scene(4)
    corners = outline_corners(sc.masks[0])
    px = project(K640.K, transform_points(T, box_corners(DEFAULT_TARGET.size)))
    import cv2

    hull = px[cv2.convexHull(px.astype(np.float32).reshape(-1, 1, 2), returnPoints=False).reshape(-1)]
    assert len(corners) in (5, 6)
    d = np.linalg.norm(corners[:, None] - hull[None], axis=2).min(1)
    assert np.median(d) < 0.5 and d.max() < 1.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pnp_cold_start_accuracy(seed):
    T, sc = _scene(seed)
    pose = estimate_planar_pnp(sc.frame, DEFAULT_TARGET)
    assert pose.found, pose.quality.reason
    et, er = symmetric_pose_error(pose.T_camera_object, T, DEFAULT_TARGET.size)
    assert et < 0.005 and np.degrees(er) < 1.5  # seed 1 is a two-face view with 5 corners: 3.7 mm
    assert pose.quality.rmse < 1.5 and pose.quality.fitness > 0.95
    assert set(pose.quality.timings_ms) >= {"segment", "outline", "pnp", "total"}


def test_pnp_tracking_picks_the_symmetric_pose_nearest_prev():
    T, sc = _scene(5)
    S = box_symmetries(DEFAULT_TARGET.size)[3]
    prev = _perturbed(T @ S, 0.002, 2.0)
    pose = estimate_planar_pnp(sc.frame, DEFAULT_TARGET, prev_T=prev)
    assert pose.found
    assert (
        "previous pose" in pose.quality.symmetry and "matched to the previous pose" in pose.quality.symmetry
    )
    # the estimate is the equivalent nearest prev, i.e. close to T @ S itself
    _, _, ang = nearest_symmetric(pose.T_camera_object, prev, DEFAULT_TARGET.size)
    from servo_app.perception.wireframe import rotation_angle

    assert rotation_angle(pose.T_camera_object[:3, :3], prev[:3, :3]) == pytest.approx(ang)
    assert np.linalg.norm(pose.T_camera_object[:3, 3] - T[:3, 3]) < 0.003


def test_pnp_on_a_mono_frame_with_a_mask():
    T, sc = _scene(6)
    import cv2

    mono = Frame(cv2.cvtColor(sc.frame.color, cv2.COLOR_RGB2GRAY), None, K640, 0, 0.0)
    pose = estimate_planar_pnp(mono, DEFAULT_TARGET, mask=sc.masks[0])
    assert pose.found
    assert symmetric_pose_error(pose.T_camera_object, T, DEFAULT_TARGET.size)[0] < 0.003


# --- MHD + annealing ----------------------------------------------------------------------------
def test_mhd_objective_is_lowest_near_the_truth():
    T, sc = _scene(7)
    params = PlanarParams()
    edges, pts = boundary_points(sc.frame, sc.masks[0], params)
    field = DistanceField(edges, params.truncate_px, silhouette=sc.masks[0])
    obj = MHDObjective(pts, field, T, DEFAULT_TARGET.size, K640.K, params)
    at_truth = obj(np.zeros(6))
    assert at_truth < 1.0
    for dx in ([0.003, 0, 0, 0, 0, 0], [0, 0, 0.01, 0, 0, 0], [0, 0, 0, 0.05, 0, 0]):
        assert obj(np.array(dx)) > at_truth + 0.3


def test_mhd_refines_a_perturbed_previous_pose():
    T, sc = _scene(8)
    init = _perturbed(T, 0.006, 4.0)
    pose = estimate_planar_mhd(sc.frame, DEFAULT_TARGET, init_T=init)
    assert pose.found, pose.quality.reason
    et, er = symmetric_pose_error(pose.T_camera_object, T, DEFAULT_TARGET.size)
    assert et < 0.003 and np.degrees(er) < 1.5
    assert pose.quality.rmse < 1.5  # eq. 10 MHD in px
    assert "started from init_T" in pose.quality.symmetry
    assert {"boundary", "anneal", "polish", "total"} <= set(pose.quality.timings_ms)


def test_mhd_cold_start_uses_pnp():
    T, sc = _scene(9)
    pose = estimate_planar_mhd(sc.frame, DEFAULT_TARGET)
    assert pose.found and "started from pnp" in pose.quality.symmetry
    et, er = symmetric_pose_error(pose.T_camera_object, T, DEFAULT_TARGET.size)
    assert et < 0.003 and np.degrees(er) < 1.5


# --- bad input ----------------------------------------------------------------------------------
def _blank(value: int = 0, mono: bool = False) -> Frame:
    shape = (480, 640) if mono else (480, 640, 3)
    return Frame(np.full(shape, value, np.uint8), None, K640, 0, 0.0)


@pytest.mark.parametrize("estimator", [estimate_planar_pnp, estimate_planar_mhd])
def test_bad_input_gives_not_found_with_a_reason(estimator):
    cases = {
        "empty_mask": _blank(0),  # a frame of zeros
        "mono_frame": _blank(120, mono=True),
    }
    for reason, frame in cases.items():
        pose = estimator(frame, DEFAULT_TARGET)
        assert not pose.found and pose.T_camera_object is None
        assert pose.quality.reason.startswith(reason), pose.quality.reason
    # background only (textured table, no block)
    far = np.eye(4)
    far[2, 3] = -1.0  # block behind the camera: not rendered
    sc = target_scene(K640, far, DEFAULT_TARGET)
    assert estimator(sc.frame, DEFAULT_TARGET).quality.reason.startswith("empty_mask")
    # an empty given mask
    pose = estimator(sc.frame, DEFAULT_TARGET, mask=np.zeros((480, 640), bool))
    assert pose.quality.reason.startswith("empty_mask")


@pytest.mark.parametrize("estimator", [estimate_planar_pnp, estimate_planar_mhd])
def test_target_leaving_the_image(estimator):
    T = FACE_ON.copy()
    T[0, 3] = 0.17  # centre at u ~ 660 px: half the block is outside
    sc = target_scene(K640, T, DEFAULT_TARGET)
    pose = estimator(sc.frame, DEFAULT_TARGET)
    assert not pose.found and pose.quality.reason.startswith("target_leaving_image")


def test_mhd_bad_init_and_bad_mask_shape():
    _, sc = _scene(10)
    bad = np.full((4, 4), np.nan)
    pose = estimate_planar_mhd(sc.frame, DEFAULT_TARGET, init_T=bad)
    assert not pose.found and pose.quality.reason.startswith("bad_init")
    pose = estimate_planar_pnp(sc.frame, DEFAULT_TARGET, mask=np.ones((10, 10), bool))
    assert not pose.found and pose.quality.reason.startswith("bad_mask")


def test_other_block_size_changes_the_scale():
    T, sc = _scene(11)
    small = BoxTarget(size=tuple(s * 0.9 for s in DEFAULT_TARGET.size), color_rgb=DEFAULT_TARGET.color_rgb)
    pose = estimate_planar_pnp(sc.frame, small)
    assert pose.found
    # a block 10 % smaller must be 10 % closer to look the same
    assert pose.T_camera_object[2, 3] == pytest.approx(0.9 * T[2, 3], rel=0.02)


def test_bench_planar_reports_both_methods():
    from servo_app.bench.perception_planar import bench_planar, synthetic_planar_frames

    out = bench_planar(synthetic_planar_frames(1, seed=3))
    for key in ("pnp_cold", "pnp_tracking", "mhd_cold", "mhd_tracking"):
        assert out[key]["success_rate"] == 1.0
        assert out[key]["translation_mm"]["median"] < 5.0
        assert out[key]["latency_ms"]["median"] > 0


def test_pnp_face_on_view_has_the_right_scale():
    # one visible face: 4 corners, which a two-face reading at another distance also fits
    T = _perturbed(FACE_ON, 0.0, 3.0)
    sc = target_scene(K640, T, DEFAULT_TARGET, seed=12)
    pose = estimate_planar_pnp(sc.frame, DEFAULT_TARGET)
    assert pose.found and pose.quality.inliers == 4
    et, er = symmetric_pose_error(pose.T_camera_object, T, DEFAULT_TARGET.size)
    assert et < 0.004 and np.degrees(er) < 4.0  # a near face-on quad constrains the tilt weakly
    assert pose.quality.fitness > 0.95  # the projected box covers the outline
