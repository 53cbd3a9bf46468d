"""Block model, symmetry, model-aware initialisation, Huber ICP, depth + silhouette refinement, validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.transforms import R_from_thetau, compose, make_T, pose_error
from drivers.types import DEFAULT_TARGET, BoxTarget
from servo_app.perception import register
from servo_app.perception.block_model import BlockModel, box_symmetries
from servo_app.perception.cloud import backproject, open3d, voxel_down
from servo_app.perception.rgbd_params import RegistrationParams
from tests.fakes.perception_synth import box_pose, render_frame

MODEL = BlockModel(DEFAULT_TARGET)


def _sym_err(T, T_true):
    return min((pose_error(T, T_true @ make_T(S, np.zeros(3))) for S in MODEL.symmetries), key=lambda e: e[1])


def _cloud(frame, mask, voxel=0.003):
    return voxel_down(backproject(frame.depth, frame.intrinsics, mask), voxel)


def test_symmetry_group_sizes() -> None:
    assert len(box_symmetries((0.08, 0.05, 0.04))) == 4
    assert len(box_symmetries((0.05, 0.05, 0.08))) == 8
    assert len(box_symmetries((0.05, 0.05, 0.05))) == 24
    for S in box_symmetries((0.08, 0.05, 0.04)):
        assert np.allclose(S @ S.T, np.eye(3)) and np.isclose(np.linalg.det(S), 1.0)
    assert np.allclose(box_symmetries((0.08, 0.05, 0.04))[0], np.eye(3))


def test_block_model_samples_its_faces_with_outward_normals() -> None:
    h = MODEL.half
    assert np.all(np.abs(MODEL.points) <= h + 1e-12)
    on_face = np.isclose(
        np.abs(MODEL.points @ np.abs(MODEL.normals).T).diagonal(), (np.abs(MODEL.normals) @ h)
    )
    assert on_face.all()
    assert np.allclose(np.linalg.norm(MODEL.normals, axis=1), 1.0)
    T = box_pose(0.4, tilt=(0.0, 0.0))  # looking straight down at the top face
    vis = MODEL.visible_faces(T)
    assert vis[4] and not vis[5]  # +z toward the camera, -z hidden


def test_cached_face_statistics_match_the_samples() -> None:
    rng = np.random.default_rng(8)
    for _ in range(10):
        T = make_T(R_from_thetau(rng.normal(0.0, 1.5, 3)), [0.0, 0.0, 0.4])
        vis, _ = MODEL.visible_points(T)
        np.testing.assert_allclose(MODEL.visible_centroid(T), vis.mean(axis=0), atol=1e-12)
    inset = 0.004
    keep = MODEL.interior(inset)
    assert keep is MODEL.interior(inset)  # cached
    tangential = np.abs(MODEL.points) * (np.abs(MODEL.normals) < 0.5)  # coordinates within the face
    far = np.all(tangential <= MODEL.half - inset + 1e-12, axis=1)
    np.testing.assert_array_equal(keep, far)
    assert 0.3 < keep.mean() < 1.0


def test_box_sdf_is_the_euclidean_distance_to_the_surface() -> None:
    h = np.array([0.04, 0.025, 0.02])
    p = np.array([[0.0, 0.0, 0.03], [0.05, 0.0, 0.0], [0.05, 0.035, 0.0], [0.0, 0.0, 0.0], [0.03, 0.0, 0.0]])
    sd, g = register.box_sdf(p, h)
    np.testing.assert_allclose(sd, [0.01, 0.01, np.hypot(0.01, 0.01), -0.02, -0.01], atol=1e-12)
    np.testing.assert_allclose(g[0], [0, 0, 1])
    np.testing.assert_allclose(g[4], [1, 0, 0])


def test_symmetry_resolution_picks_the_pose_nearest_the_reference() -> None:
    T = box_pose(0.4, yaw=0.2)
    flipped = T @ make_T(MODEL.symmetries[2], np.zeros(3))
    chosen, label = register.resolve_symmetry(flipped, MODEL, T, "previous")
    assert np.allclose(chosen, T, atol=1e-9) and "nearest previous" in label
    canon, label = register.resolve_symmetry(flipped, MODEL, None)
    assert canon[2, 2] < 0 and "canonical" in label  # object +z toward the camera (-z_camera)


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.4, -0.3)])
def test_face_hypotheses_then_huber_icp_then_refinement_recover_the_pose(tilt) -> None:
    T = box_pose(0.42, (0.01, -0.02), 0.7, tilt)
    frame, mask = render_frame(T, seed=4)
    pts = _cloud(frame, mask)
    hyps = register.face_hypotheses(pts, MODEL)
    assert len(hyps) == 6
    best = min(
        _sym_err(register.icp(pts, MODEL, H, RegistrationParams()).T_camera_object, T) for H in hyps[:4]
    )
    assert best[0] < 0.004 and best[1] < np.radians(3)
    fit = min(
        (register.icp(pts, MODEL, H, RegistrationParams()) for H in hyps[:4]),
        key=lambda f: _sym_err(f.T_camera_object, T),
    )
    assert fit.fitness > 0.9 and fit.rmse < 0.003
    T_r = register.refine_pose(
        pts, MODEL, fit.T_camera_object, frame.intrinsics, register.outer_contour(mask)
    )
    et, er = _sym_err(T_r, T)
    assert et < 0.001 and er < np.radians(0.7)


def test_open3d_is_limited_to_one_thread() -> None:
    # open3d's parallel (oneTBB) sums depend on how the threads shared the work: one thread, one order
    assert open3d().utility.get_max_threads() == 1


def test_huber_icp_on_the_same_inputs_gives_the_same_pose_to_the_last_bit() -> None:
    # with several threads the normal equations' partial sums are added in a load-dependent order:
    # of 50 runs on two cores a few differ in the last bits (1e-16), which later steps can amplify
    T = box_pose(0.42, (0.01, -0.02), 0.7, (0.4, -0.3))
    frame, mask = render_frame(T, seed=4)
    pts = _cloud(frame, mask, voxel=0.002)
    T0 = register.face_hypotheses(pts, MODEL)[0]
    poses = [register.icp(pts, MODEL, T0, RegistrationParams()).T_camera_object for _ in range(50)]
    assert {P.tobytes() for P in poses} == {poses[0].tobytes()}


def test_refinement_fixes_the_in_plane_offset_that_depth_alone_cannot() -> None:
    """Top face only in view: a 3 mm in-plane shift is invisible to point-to-plane residuals."""
    T = box_pose(0.35, (0.0, 0.0), 0.4, (0.0, 0.0))
    frame, mask = render_frame(T, seed=5)
    pts = _cloud(frame, mask)
    shifted = compose(T, make_T(R_from_thetau([0.0, 0.0, 0.03]), [0.003, -0.002, 0.0]))
    T_r = register.refine_pose(pts, MODEL, shifted, frame.intrinsics, register.outer_contour(mask))
    assert _sym_err(T_r, T)[0] < 0.0007 and _sym_err(T_r, T)[1] < np.radians(0.5)
    assert register.silhouette_iou(MODEL, T_r, frame.intrinsics, mask) > 0.95
    assert register.silhouette_iou(MODEL, shifted, frame.intrinsics, mask) < register.silhouette_iou(
        MODEL, T_r, frame.intrinsics, mask
    )


def test_recentre_predicts_a_translation() -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.3, (0.2, 0.1))
    frame, mask = render_frame(T, seed=6)
    pts = _cloud(frame, mask)
    prev = compose(make_T(np.eye(3), [0.012, -0.008, 0.01]), T)
    before = np.linalg.norm(prev[:3, 3] - T[:3, 3])
    assert np.linalg.norm(register.recentre(prev, pts, MODEL)[:3, 3] - T[:3, 3]) < 0.5 * before


def test_depth_support_rejects_a_block_fitted_to_a_smaller_object() -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.3, (0.1, 0.1))
    frame, _ = render_frame(T, seed=7)
    s_true, n = register.depth_support(MODEL, T, frame.intrinsics, frame.depth)
    assert s_true > 0.95 and n > 100
    cube = BoxTarget((0.05, 0.05, 0.05), DEFAULT_TARGET.color_rgb)
    T_cube = box_pose(0.4, (0.0, 0.0), 0.3, (0.1, 0.1), size=cube.size)
    frame_c, _ = render_frame(T_cube, target=cube, seed=7)
    s_cube, _ = register.depth_support(MODEL, T_cube, frame_c.intrinsics, frame_c.depth)
    assert s_cube < 0.85


@pytest.mark.parametrize("shift", [(2, 0), (-2, 2)])
def test_depth_support_holds_with_the_depth_image_two_pixels_off_the_colour(shift: tuple[int, int]) -> None:
    """An SR300's colour-to-depth misregistration of 1-2 px, with a fit 2 mm off (the silhouette and
    the depth disagree by that much), does not make the block "another object"."""
    T = box_pose(0.45, (0.0, 0.0), 0.3, (0.15, 0.05))
    T_fit = compose(make_T(np.eye(3), [0.0015, -0.0015, 0.0]), T)
    frame, _ = render_frame(T, seed=9)
    du, dv = shift
    depth = np.full_like(frame.depth, np.nan)
    h, w = depth.shape
    depth[max(0, dv) : h + min(0, dv), max(0, du) : w + min(0, du)] = frame.depth[
        max(0, -dv) : h + min(0, -dv), max(0, -du) : w + min(0, -du)
    ]
    support, n = register.depth_support(MODEL, T_fit, frame.intrinsics, depth)
    assert n > 100 and support > 0.9
    cube = BoxTarget((0.05, 0.05, 0.05), DEFAULT_TARGET.color_rgb)  # while a smaller object still fails
    T_cube = box_pose(0.45, (0.0, 0.0), 0.3, (0.15, 0.05), size=cube.size)
    frame_c, _ = render_frame(T_cube, target=cube, seed=9)
    assert register.depth_support(MODEL, T_cube, frame_c.intrinsics, frame_c.depth)[0] < 0.85


def _table_support(T: np.ndarray) -> register.Support:
    """The table under the block of ``T`` (``box_pose``) as a support plane (n towards the camera, d)."""
    n = T[:3, 2] if T[2, 2] < 0 else -T[:3, 2]  # object +z is the table normal; the camera is at the origin
    bottom = T[:3, 3] - T[:3, 2] * DEFAULT_TARGET.size[2] / 2
    return n, float(-n @ bottom)


def test_resting_prior_holds_the_block_flat_on_its_support_plane() -> None:
    """A depth ramp across the block (a tilted artefact) tilts the fit; the resting prior resists it."""
    T = box_pose(0.45, (0.02, -0.01), 0.5, (0.25, 0.1))
    frame, mask = render_frame(T, seed=8, depth_noise=False)
    u = np.arange(frame.depth.shape[1], dtype=np.float32)
    ramp = (u - u.mean()) * np.float32(2e-5)  # 2 mm over 100 px: about 1.5 deg across the block
    pts = _cloud(dataclasses.replace(frame, depth=frame.depth + ramp[None, :]), mask)
    contour = register.outer_contour(mask)
    support = _table_support(T)
    plain = register.refine_pose(pts, MODEL, T, frame.intrinsics, contour)
    prior = register.RefineParams(resting_sigma=0.0001)
    held = register.refine_pose(pts, MODEL, T, frame.intrinsics, contour, prior, support)
    n = support[0]
    tilt_plain = np.degrees(np.arccos(np.max(np.abs(plain[:3, :3].T @ n))))
    tilt_held = np.degrees(np.arccos(np.max(np.abs(held[:3, :3].T @ n))))
    assert tilt_plain > 0.8  # the artefact really tilts the unconstrained fit
    assert tilt_held < tilt_plain / 3  # 4 corner residuals against hundreds of biased depth points


def test_resting_prior_is_off_when_the_block_is_not_on_the_plane() -> None:
    """Lifted 2 cm above the plane, or tilted 20 deg to it, the block is not resting: no prior, same fit."""
    T = box_pose(0.45, (0.0, 0.0), 0.3, (0.0, 0.0))
    n, d = _table_support(T)
    half = MODEL.half
    assert register.resting_face(T, half, (n, d), 10.0, 0.004) == 2
    assert register.resting_face(T, half, (n, d - 0.02), 10.0, 0.004) is None  # plane 2 cm lower
    tilted = compose(T, make_T(R_from_thetau([np.radians(20.0), 0.0, 0.0]), np.zeros(3)))
    assert register.resting_face(tilted, half, (n, d), 10.0, 0.004) is None
    frame, mask = render_frame(T, seed=9)
    pts, contour = _cloud(frame, mask), register.outer_contour(mask)
    prior = register.RefineParams(resting_sigma=0.0001)
    away = (n, d - 0.02)
    np.testing.assert_allclose(
        register.refine_pose(pts, MODEL, T, frame.intrinsics, contour, prior, away),
        register.refine_pose(pts, MODEL, T, frame.intrinsics, contour),
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_silhouette_jacobian_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    K = render_frame(box_pose(0.4), seed=0)[0].intrinsics
    T = box_pose(rng.uniform(0.3, 0.5), tuple(rng.uniform(-0.03, 0.03, 2)), rng.uniform(-3, 3), (0.3, -0.2))
    corners = np.asarray(DEFAULT_TARGET.corners()) * 1.02
    uv = K.project(corners @ T[:3, :3].T + T[:3, 3])
    lo, hi = uv.min(axis=0) - 10, uv.max(axis=0) + 10
    b = rng.uniform(lo, hi, (200, 2))  # pixels inside and outside the outline
    f, J = register.silhouette_residuals(T, corners, K, b, True)
    hull = uv[register._hull_order(uv)]
    assert np.allclose(f, register.polygon_signed_distance(hull, b))
    eps = 1e-6
    for i in range(7):
        if i < 6:
            d = np.zeros(6)
            d[i] = eps
            fp = register.silhouette_residuals(T @ register._delta_matrix(d), corners, K, b, True)[0]
            fm = register.silhouette_residuals(T @ register._delta_matrix(-d), corners, K, b, True)[0]
        else:
            fp = register.silhouette_residuals(T, corners * np.exp(eps), K, b, True)[0]
            fm = register.silhouette_residuals(T, corners * np.exp(-eps), K, b, True)[0]
        assert np.allclose(J[:, i], (fp - fm) / (2 * eps), rtol=1e-5, atol=1e-4), i
    assert register.silhouette_residuals(T, corners, K, b, False)[1].shape == (200, 6)


def _cross_rows_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.cross(a, b)


def test_box_jacobian_matches_box_sdf_and_its_derivatives() -> None:
    rng = np.random.default_rng(3)
    half = np.array([0.03, 0.02, 0.015])
    p = rng.normal(scale=0.03, size=(400, 3))
    p[:50] = rng.uniform(-1.0, 1.0, size=(50, 3)) * half  # inside the box too
    sd, g = register.box_sdf(p, half)
    sd_t, J = register._box_jacobian(np.ascontiguousarray(p.T), half, with_scale=True)
    np.testing.assert_allclose(sd_t, sd, rtol=0, atol=1e-15)
    # the columns the refinement used: -g, g x p, -sum |g| h
    np.testing.assert_allclose(J[:3], -g.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(J[3:6], _cross_rows_reference(g, p).T, atol=1e-15)
    np.testing.assert_allclose(J[6], -(np.abs(g) * half).sum(axis=1), atol=1e-15)
    assert register._box_jacobian(np.ascontiguousarray(p.T), half, with_scale=False)[1].shape == (6, 400)


def test_resting_residuals_jacobian_is_the_derivative_of_the_corner_heights() -> None:
    T = make_T(R_from_thetau(np.array([0.05, -0.03, 0.4])), np.array([0.01, 0.02, 0.5]))
    n = np.array([0.0, -0.6, -0.8])
    support = (n, 0.42)
    half = MODEL.half
    J, r = register._resting_residuals(T, half, support, 1.0, with_scale=True)
    eps = 1e-7
    for i in range(7):
        delta = np.zeros(7)
        delta[i] = eps
        T_d = T @ register._delta_matrix(delta[:6])
        _, r_d = register._resting_residuals(T_d, half * np.exp(delta[6]), support, 1.0, with_scale=True)
        np.testing.assert_allclose((r_d - r) / eps, J[:, i], atol=1e-5)
