"""MuJoCo world fidelity: kinematics vs pinocchio, depth, camera geometry, params.

Camera-geometry checks use the segmentation render of the block and the true
pose from ``world.truth``: the silhouette of a box is the convex hull of its
projected corners, so each hull edge, fitted through the mask boundary
(pixel-centre crossings), must lie on the projected edge, and the hull's
vertices where two long edges meet must land on the projected corners.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.device import BackendContext
from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.world import SimWorld, WorldParams, shared_world
from drivers.transforms import T_from_xyz_rpy, compose, invert
from drivers.types import PANDA_LIMITS, PANDA_Q_READY, BoxTarget


@pytest.fixture(scope="module")
def world():
    w = SimWorld(WorldParams(noise=False, distractors={"enabled": False}))
    yield w
    w.close()


# -- kinematics -----------------------------------------------------------------------------
def test_flange_fk_matches_pinocchio(world):
    pin = pytest.importorskip("pinocchio")
    from drivers.panda_model import FINGER_JOINTS, FLANGE_LINK, package_dirs, panda_urdf_path

    full = pin.buildModelsFromUrdf(str(panda_urdf_path()), package_dirs=package_dirs())[0]
    lock = [full.getJointId(n) for n in FINGER_JOINTS]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    data = model.createData()
    fid = model.getFrameId(FLANGE_LINK)
    rng = np.random.default_rng(42)
    worst_t, worst_r = 0.0, 0.0
    for _ in range(20):
        q = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
        world.set_arm_q(q)
        T_mj = world.truth.T_base_flange()
        pin.framesForwardKinematics(model, data, q)
        T_pin = data.oMf[fid].homogeneous
        worst_t = max(worst_t, float(np.linalg.norm(T_mj[:3, 3] - T_pin[:3, 3])))
        R = T_mj[:3, :3].T @ T_pin[:3, :3]
        worst_r = max(worst_r, float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))
        assert np.allclose(world.truth.q(), q)
    assert worst_t < 1e-4, f"flange position differs by {worst_t * 1e3:.4f} mm"
    assert worst_r < 0.01, f"flange orientation differs by {worst_r:.5f} deg"
    world.set_arm_q(PANDA_Q_READY)


def test_camera_is_rigidly_mounted_at_T_flange_camera(world):
    for q in (PANDA_Q_READY, PANDA_Q_READY + 0.3):
        world.set_arm_q(q)
        for cam in ("sr300", "basler"):
            T = compose(invert(world.truth.T_base_flange()), world.truth.T_base_camera(cam))
            assert np.allclose(T, world.params.T_flange_camera_array(), atol=1e-9)
    world.set_arm_q(PANDA_Q_READY)


# -- camera geometry ---------------------------------------------------------------------------
def _place_block_in_view(
    world: SimWorld, camera: str, depth: float, rpy=(0.35, -0.25, 0.6), offset=(0.01, -0.02)
):
    """Put the block ``depth`` m in front of ``camera``, tilted so its silhouette is a hexagon."""
    T_bc = world.truth.T_base_camera(camera)
    T_co = T_from_xyz_rpy([offset[0], offset[1], depth], rpy)
    world.set_target_pose(T_bc @ T_co)


def _edge_and_corner_errors(mask: np.ndarray, uv: np.ndarray) -> tuple[list[float], list[float]]:
    """(|mean offset| px per long hull edge, corner error px where two long edges meet)."""
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    horiz = np.nonzero(mask[:, :-1] != mask[:, 1:])
    vert = np.nonzero(mask[:-1, :] != mask[1:, :])
    pts = np.concatenate(
        [np.stack([horiz[1] + 0.5, horiz[0]], 1), np.stack([vert[1], vert[0] + 0.5], 1)]
    ).astype(np.float64)
    k = len(hull)
    lines, long_edge, offsets = [], [], []
    for i in range(k):
        a, b = hull[i], hull[(i + 1) % k]
        L = float(np.linalg.norm(b - a))
        t = (b - a) / L
        n = np.array([-t[1], t[0]])
        rel = pts - a
        s, d = rel @ t, rel @ n
        sel = (s > 3) & (s < L - 3) & (np.abs(d) < 2)
        long_edge.append(L >= 40 and sel.sum() >= 30)
        if sel.sum() < 10:
            lines.append(None)
            continue
        q = pts[sel]
        c = q.mean(0)
        direction = np.linalg.svd(q - c)[2][0]
        nn = np.array([-direction[1], direction[0]])
        lines.append((nn, float(nn @ c)))
        if long_edge[-1]:
            offsets.append(abs(float(d[sel].mean())))
    corners = []
    for i in range(k):
        if long_edge[i - 1] and long_edge[i] and lines[i - 1] and lines[i]:
            (n1, c1), (n2, c2) = lines[i - 1], lines[i]
            x = np.linalg.solve(np.array([n1, n2]), np.array([c1, c2]))
            corners.append(float(np.linalg.norm(x - hull[i])))
    return offsets, corners


@pytest.mark.parametrize(
    ("camera", "size", "depth"),
    [("sr300", None, 0.42), ("sr300", (320, 240), 0.3), ("basler", None, 0.45), ("stereo_left", None, 0.8)],
)
def test_true_corners_project_onto_rendered_silhouette(world, camera, size, depth):
    world.set_arm_q(PANDA_Q_READY)
    _place_block_in_view(world, camera, depth)
    from drivers.mujoco.scene import camera_intrinsics

    intr = camera_intrinsics(world.params, camera)
    if size is not None:
        intr = intr.scaled(*size)
    mask = world.truth.target_mask(camera, intr.width, intr.height)
    assert mask.sum() > 500
    T_co = world.truth.T_camera_object(camera)
    corners = BoxTarget(world.params.target.size).corners()
    uv = intr.project(corners @ T_co[:3, :3].T + T_co[:3, 3])
    offsets, corner_err = _edge_and_corner_errors(mask, uv)
    assert len(offsets) >= 4 and len(corner_err) >= 2
    assert max(offsets) < 0.25, f"silhouette edges off the projected edges by {offsets} px"
    assert max(corner_err) < 0.5, f"rendered corners off the projected ones by {corner_err} px"


def test_a_half_pixel_convention_error_would_be_caught(world):
    """The check above is sensitive: shifting the intrinsics by 0.5 px makes it fail."""
    world.set_arm_q(PANDA_Q_READY)
    _place_block_in_view(world, "sr300", 0.42)
    intr = world.truth.intrinsics("sr300")
    mask = world.truth.target_mask("sr300")
    T_co = world.truth.T_camera_object("sr300")
    pts = BoxTarget(world.params.target.size).corners() @ T_co[:3, :3].T + T_co[:3, 3]
    uv = intr.project(pts) + 0.5
    offsets, _ = _edge_and_corner_errors(mask, uv)
    assert max(offsets) > 0.25


def test_noise_free_depth_equals_true_distance_on_the_visible_face():
    ctx = BackendContext(**{"mujoco.world_params": WorldParams(noise=False, distractors={"enabled": False})})
    with MujocoCamera(None, ctx) as cam:
        world = shared_world(ctx)
        # block straight under the camera, rotated about its vertical axis, resting pose
        T_bc = world.truth.T_base_camera("sr300")
        T = np.eye(4)
        T[:3, :3] = T_from_xyz_rpy([0, 0, 0], [0, 0, 0.4])[:3, :3]
        T[:3, 3] = [T_bc[0, 3] + 0.02, T_bc[1, 3] - 0.01, 0.12]
        world.set_target_pose(T)
        frame = cam.read()
        intr = cam.intrinsics
        T_co = world.truth.frame("sr300", frame.index).T_camera_object
    assert frame.depth is not None and frame.depth.dtype == np.float32
    n = T_co[:3, 2]  # top face normal (object +z) in the camera frame
    hz = world.params.target.size[2] / 2
    c = n @ (T_co[:3, 3] + hz * n)
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
    z_true = c / (rays @ n)
    p_obj = (rays * z_true[..., None] - T_co[:3, 3]) @ T_co[:3, :3]
    hx, hy = (s / 2 - 0.002 for s in world.params.target.size[:2])
    face = (np.abs(p_obj[..., 0]) < hx) & (np.abs(p_obj[..., 1]) < hy)
    assert face.sum() > 5000
    err = np.abs(frame.depth[face] - z_true[face])
    assert np.isfinite(err).all()
    assert err.max() < 1e-3, f"depth error up to {err.max() * 1e3:.3f} mm"
    assert np.median(err) < 1e-4


def test_depth_noise_is_on_by_default_and_range_limited():
    ctx = BackendContext()
    with MujocoCamera(None, ctx) as cam:
        frame = cam.read()
        world = shared_world(ctx)
        exact = world.render_now("sr300")[1]
    d = frame.depth
    valid = np.isfinite(d)
    assert 0.5 < valid.mean() < 1.0
    assert np.nanmin(d) >= 0.2 and np.nanmax(d) <= 1.5
    both = valid & np.isfinite(exact) & (exact < 1.5)
    diff = d[both] - exact[both]
    assert 1e-4 < np.std(diff) < 5e-3  # ~1.1 mm at 0.5 m


# -- parameters --------------------------------------------------------------------------------------
def test_world_params_mount_forms_and_json_round_trip():
    p = WorldParams(T_flange_camera={"xyz": [0.05, 0.0, 0.04], "rpy": [0.0, 0.0, 0.5]})
    T = p.T_flange_camera_array()
    assert np.allclose(T, T_from_xyz_rpy([0.05, 0.0, 0.04], [0.0, 0.0, 0.5]))
    again = WorldParams.model_validate(p.model_dump(mode="json"))
    assert np.allclose(again.T_flange_camera_array(), T)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        WorldParams(T_flange_camera=bad.tolist())
    with pytest.raises(ValueError):
        WorldParams(bogus=1)
    with pytest.raises(ValueError, match="outside"):
        WorldParams(arm={"q0": [0, 0, 0, 0, 0, 0, 0]})  # joint 4 upper limit is -0.0698


# -- lighting, shadows, GL failure ------------------------------------------------------------------
def test_light_level_and_shadows_change_the_image():
    w = SimWorld(WorldParams(noise=False, lighting={"shadows": True}))
    try:
        bright = w.render_now("sr300", 320, 240)[0].astype(float).mean()
        w.set_light_level(0.5)
        dim = w.render_now("sr300", 320, 240)[0].astype(float).mean()
    finally:
        w.close()
    assert dim < 0.8 * bright
    plain = SimWorld(WorldParams(noise=False))
    try:
        no_shadow = plain.render_now("sr300", 320, 240)[0]
    finally:
        plain.close()
    w2 = SimWorld(WorldParams(noise=False, lighting={"shadows": True}))
    try:
        shadow = w2.render_now("sr300", 320, 240)[0]
    finally:
        w2.close()
    assert np.abs(shadow.astype(int) - no_shadow.astype(int)).max() > 20  # the block casts a shadow


def test_gl_failure_surfaces_as_backend_unavailable(monkeypatch):
    from drivers.errors import BackendUnavailable
    from drivers.mujoco import renderer

    def broken(width, height):
        raise BackendUnavailable("no headless OpenGL for MuJoCo rendering: ... Install libosmesa6")

    monkeypatch.setattr(renderer.gl, "create_context", broken)
    ctx = BackendContext()
    cam = MujocoCamera(None, ctx)
    with pytest.raises(BackendUnavailable, match="libosmesa6"):
        cam.open()
    assert not cam.is_open


def test_step_indices_select_what_the_model_indices_select(world):
    """The physics step's slices (``_StepIds``) address the same qpos / dof / actuator entries as ``ids``."""
    from drivers.mujoco.world import _as_slice

    assert _as_slice(np.array([3, 4, 5])) == slice(3, 6)
    assert isinstance(_as_slice(np.array([3, 5, 6])), np.ndarray)
    assert isinstance(_as_slice(np.zeros(0, int)), np.ndarray)
    ids, step = world.ids, world._step_ids
    d = world.data
    for name, vec in (
        ("arm_qpos", d.qpos),
        ("arm_dof", d.qvel),
        ("arm_vel_act", d.ctrl),
        ("arm_ff_act", d.ctrl),
    ):
        np.testing.assert_array_equal(vec[getattr(step, name)], vec[getattr(ids, name)], err_msg=name)
    np.testing.assert_array_equal(np.arange(d.ctrl.size)[step.agv_act], ids.agv_act)
    assert step.agv_theta_qpos == ids.agv_qpos[2]


def _basler_block_shares(world: SimWorld, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Basler's view of the block turned ``yaw`` (rad, top face only): (HxW share of the block's
    colour in each pixel's mix of the block's and the table's, 0..1; the silhouette's edge pixels;
    a window two pixels around the silhouette)."""
    world.set_arm_q(PANDA_Q_READY)
    _place_block_in_view(world, "basler", 0.45, rpy=(0.0, 0.0, yaw))
    rgb, _ = world.render_now("basler")
    assert rgb is not None
    mask = world.truth.target_mask("basler").astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    inner = cv2.erode(mask, kernel, iterations=3).astype(bool)
    ring = cv2.dilate(mask, kernel, iterations=3).astype(bool) & ~cv2.dilate(mask, kernel).astype(bool)
    edge = (cv2.dilate(mask, kernel) - cv2.erode(mask, kernel)).astype(bool)
    c = rgb.astype(np.float64)
    c_in, c_out = np.median(c[inner], axis=0), np.median(c[ring], axis=0)
    d = c_in - c_out
    share = np.clip((c - c_out) @ d / (d @ d), 0.0, 1.0)
    return share, edge, cv2.dilate(mask, kernel, iterations=2).astype(bool)


def _mixed_edge_share(world: SimWorld) -> float:
    """Share of the Basler's silhouette pixels whose colour is a mix of the block's and the table's."""
    share, edge, _ = _basler_block_shares(world, 0.3)  # turned 17 deg
    return float(np.mean((share[edge] > 0.15) & (share[edge] < 0.85)))


def test_basler_pixels_integrate_over_their_area_and_point_samples_do_not():
    """Multisampling (``sim.basler.pixel_samples``) mixes the colours of a pixel cut by an edge, as a
    CCD pixel does; one sample at the centre gives every pixel one side's colour."""
    area = SimWorld(WorldParams(noise=False, distractors={"enabled": False}))
    point = SimWorld(
        WorldParams(
            noise=False, distractors={"enabled": False}, basler={"pixel_samples": 0, "supersampling": 1}
        )
    )
    try:
        assert area.params.basler.pixel_samples == 4  # the default
        mixed_area, mixed_point = _mixed_edge_share(area), _mixed_edge_share(point)
    finally:
        area.close()
        point.close()
    assert mixed_area > 0.15 and mixed_point < 0.02, (mixed_area, mixed_point)


def _edge_shares(world: SimWorld) -> tuple[np.ndarray, tuple[float, float]]:
    """(the block-colour share of the Basler's mixed silhouette pixels, the share-weighted centroid
    of the block in px) with the block's sides nearly parallel to the pixel rows (turned 0.6 deg)."""
    share, edge, window = _basler_block_shares(world, 0.01)
    vs, us = np.nonzero(window)
    w = share[window]
    s = share[edge]
    return s[(s > 0.03) & (s < 0.97)], (float(us @ w / w.sum()), float(vs @ w / w.sum()))


def test_basler_supersampling_keeps_the_geometry_and_takes_edges_off_the_quarter_pixel_grid():
    """4 samples alone put a near-axis-aligned edge on quarter-pixel steps along its whole length;
    ``sim.basler.supersampling`` 2 renders 2x2 sub-pixels of 4 samples each, the same image geometry."""
    worlds = {
        k: SimWorld(WorldParams(noise=False, distractors={"enabled": False}, basler={"supersampling": k}))
        for k in (1, 2)
    }
    try:
        assert worlds[2].params.basler.supersampling == 2 == WorldParams().basler.supersampling  # the default
        (mixed1, c1), (mixed2, c2) = _edge_shares(worlds[1]), _edge_shares(worlds[2])
    finally:
        for w in worlds.values():
            w.close()
    assert np.hypot(c1[0] - c2[0], c1[1] - c2[1]) < 0.02, (c1, c2)

    def on_quarters(s: np.ndarray) -> float:
        return float(np.mean(np.abs(4 * s - np.round(4 * s)) < 0.12))

    assert mixed1.size > 100 and mixed2.size > 100
    assert on_quarters(mixed1) > 0.95 and on_quarters(mixed2) < 0.6, (
        on_quarters(mixed1),
        on_quarters(mixed2),
    )


def test_supersampling_renders_colour_only():
    from drivers.mujoco.renderer import SceneRenderer

    with pytest.raises(ValueError, match="colour only"):
        SceneRenderer.render(None, None, 0, 4, 4, depth=True, supersample=2)  # type: ignore[arg-type]
