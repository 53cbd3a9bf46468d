"""MockCamera: interface, exact rendering, depth pipeline, timing model, faults."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.camera import Camera
from drivers.device import BackendContext
from drivers.errors import DeviceDisconnected, DeviceNotOpen, FrameTimeout
from drivers.mock.camera import MockCamera, MockCameraParams, raw_depth_to_metres
from drivers.mock.robot import MockRobot
from drivers.transforms import T_from_xyz_rpy, make_T
from drivers.types import DEFAULT_TARGET, Frame

PINK = DEFAULT_TARGET.color_rgb
HALF = np.asarray(DEFAULT_TARGET.size) / 2
TOP_DOWN = {"xyz": [0.01, -0.02, 0.5], "rpy": [math.pi, 0.0, 0.0]}


def cam(**kw) -> MockCamera:
    return MockCamera(MockCameraParams(**kw))


def shade(color, n, light=(-0.3, -0.5, -1.0), ambient=0.35) -> np.ndarray:
    """Independent re-statement of the documented shading law."""
    lam = max(0.0, float(np.dot(n, light)) / (np.linalg.norm(n) * np.linalg.norm(light)))
    return np.clip(np.rint(np.asarray(color, float) * (ambient + (1 - ambient) * lam)), 0, 255).astype(
        np.uint8
    )


def front_faces(T: np.ndarray):
    """(normal_camera, centre_camera, axis, sign) of the faces that face the camera."""
    out = []
    for a in range(3):
        for s in (-1.0, 1.0):
            n = T[:3, a] * s
            c = T[:3, 3] + n * HALF[a]
            if n @ c < 0:  # normal points towards the camera origin
                out.append((n, c, a, s))
    return out


POSES = [
    T_from_xyz_rpy([0.0, 0.0, 0.45], [2.8, 0.0, 0.4]),
    T_from_xyz_rpy([0.05, -0.03, 0.6], [2.5, 0.4, -0.9]),
    T_from_xyz_rpy([-0.04, 0.02, 0.35], [3.4, -0.5, 2.0]),
]


# -- interface ---------------------------------------------------------------------
def test_registry_and_class_attributes() -> None:
    assert registry.resolve("camera", "mock") is MockCamera
    assert issubclass(MockCamera, Camera) and MockCamera.backend_name == "mock" and MockCamera.has_depth
    (info,) = MockCamera.find()
    assert info.backend == "mock" and info.serial == "mock-camera-0"


def test_read_frames_and_lifecycle() -> None:
    c = cam(serial="abc")
    with pytest.raises(DeviceNotOpen):
        c.read()
    with c:
        assert c.is_open and c.info().serial == "abc" and c.info().backend == "mock"
        k = c.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height, k.model) == (
            617.0,
            617.0,
            319.5,
            239.5,
            640,
            480,
            "none",
        )
        frames = [c.read() for _ in range(3)]
        with pytest.raises(ValueError, match="timeout"):
            c.read(timeout=0)
    assert not c.is_open
    f = frames[0]
    assert isinstance(f, Frame) and f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
    assert f.depth is not None and f.depth.dtype == np.float32 and f.depth.shape == (480, 640)
    assert [x.index for x in frames] == [0, 1, 2]
    assert [x.t_device for x in frames] == pytest.approx([0.0, 1 / 30, 2 / 30])
    assert c.clock.now() == pytest.approx(2 / 30, abs=1e-9), "read() waits (in sim time) for each capture"
    assert frames[0].t_host <= frames[2].t_host <= time.monotonic()


def test_default_scene_shows_the_box() -> None:
    with cam() as c:
        f = c.read()
    m = c.last_render.mask()
    assert 3000 < m.sum() < 30000
    assert np.all(np.isfinite(f.depth[m])) and np.all(np.isnan(f.depth[~m]))


# -- rendering correctness -------------------------------------------------------------
def test_depth_at_centre_of_top_face_top_down() -> None:
    with cam(T_camera_box=TOP_DOWN, depth_unit=0.0) as c:
        f = c.read()
    T = c.T_camera_box
    centre = T[:3, 3] + T[:3, 2] * HALF[2]  # object +z face points at the camera
    assert centre[2] == pytest.approx(0.48)
    u, v = np.rint(f.intrinsics.project(centre)[0]).astype(int)
    assert abs(f.depth[v, u] - 0.48) < 1e-4
    with cam(T_camera_box=TOP_DOWN) as c:  # default SR300 quantisation (1/8 mm) stays within 1e-4
        assert abs(c.read().depth[v, u] - 0.48) < 1e-4


@pytest.mark.parametrize("T", POSES)
def test_every_box_pixel_lies_on_a_front_face(T: np.ndarray) -> None:
    """Rendered depth = ray/face-plane intersection (independent face-by-face ray cast)."""
    with cam(T_camera_box=T, depth_unit=0.0) as c:
        f = c.read()
    k = f.intrinsics
    m = c.last_render.mask()
    v, u = np.nonzero(m)
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], axis=1)
    best = np.full(len(u), np.inf)
    for n, ctr, a, _ in front_faces(T):
        t = (n @ ctr) / (d @ n)
        p_box = (t[:, None] * d - T[:3, 3]) @ T[:3, :3]
        inside = np.all(np.abs(np.delete(p_box, a, axis=1)) <= np.delete(HALF, a) + 1e-6, axis=1)
        best = np.where(inside & (t > 0), np.minimum(best, t), best)
    assert np.all(np.isfinite(best)), "a rendered box pixel hits no face"
    assert np.max(np.abs(f.depth[v, u] - best)) < 1e-4


@pytest.mark.parametrize("T", POSES)
def test_projected_corners_bound_the_silhouette(T: np.ndarray) -> None:
    with cam(T_camera_box=T) as c:
        f = c.read()
    mask = c.last_render.mask()
    corners = DEFAULT_TARGET.corners() @ T[:3, :3].T + T[:3, 3]
    uv = f.intrinsics.project(corners).astype(np.float32)
    hull = cv2.convexHull(uv)
    h, w = mask.shape
    vv, uu = np.mgrid[0:h, 0:w]
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float32)
    sel = (pts[:, 0] > uv[:, 0].min() - 5) & (pts[:, 0] < uv[:, 0].max() + 5)
    sel &= (pts[:, 1] > uv[:, 1].min() - 5) & (pts[:, 1] < uv[:, 1].max() + 5)
    dist = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), True) for x, y in pts[sel]])
    inside_poly = dist > 0
    rendered = mask.ravel()[sel]
    wrong = inside_poly != rendered
    assert np.all(np.abs(dist[wrong]) <= 1.0), "silhouette differs from the projected hull by > 1 px"
    assert mask.sum() == rendered.sum(), "no box pixels far outside the projected corners"
    # every silhouette corner is within 1 px of the rendered boundary (midpoints of
    # horizontally / vertically adjacent pixel pairs with one pixel in and one out)
    dv, du = np.nonzero(mask[1:, :] != mask[:-1, :])
    hv, hu = np.nonzero(mask[:, 1:] != mask[:, :-1])
    bu = np.concatenate([du, hu + 0.5])
    bv = np.concatenate([dv + 0.5, hv])
    for x, y in hull[:, 0, :]:
        assert np.min(np.hypot(bu - x, bv - y)) <= 1.0


@pytest.mark.parametrize("T", POSES)
def test_face_colours_follow_the_shading_law(T: np.ndarray) -> None:
    with cam(T_camera_box=T) as c:
        f = c.read()
    seen = []
    for n, ctr, _, _ in front_faces(T):
        u, v = np.rint(f.intrinsics.project(ctr)[0]).astype(int)
        assert np.array_equal(f.color[v, u], shade(PINK, n)), f"face colour at {(u, v)}"
        seen.append(tuple(f.color[v, u]))
    assert len(set(seen)) == len(seen) >= 2, "visible faces must be distinguishable"


def test_nothing_hit_is_nan_and_background() -> None:
    with cam(background=(1, 2, 3)) as c:
        f = c.read()
    none = c.last_render.labels == -1
    assert none[0, 0] and none.sum() > 0.9 * none.size
    assert np.all(np.isnan(f.depth[none])) and np.all(f.color[none] == (1, 2, 3))


def test_table_under_box_and_explicit_table() -> None:
    with cam(T_camera_box=TOP_DOWN, table={"color": (100, 150, 200)}, depth_unit=0.0) as c:
        f = c.read()
        lab = c.last_render.labels
    assert np.all(np.isfinite(f.depth)), "an infinite table under a top-down view fills the image"
    assert abs(f.depth[5, 5] - 0.52) < 1e-5, "table plane = bottom face plane of the box (0.5 + 0.02 m)"
    assert np.array_equal(f.color[5, 5], shade((100, 150, 200), (0, 0, -1.0)))
    assert lab[5, 5] == 0 and (lab == 1).sum() > 0
    # tilted table given explicitly, finite extent
    T_tab = T_from_xyz_rpy([0, 0.05, 0.8], [math.pi + 0.3, 0, 0])
    with cam(table={"T_camera_plane": T_tab.tolist(), "extent": (0.3, 0.3)}, depth_unit=0.0) as c:
        f = c.read()
        lab = c.last_render.labels
    k = f.intrinsics
    v, u = np.nonzero(lab == 0)
    d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], axis=1)
    n, p0 = T_tab[:3, 2], T_tab[:3, 3]
    t = (n @ p0) / (d @ n)
    assert np.max(np.abs(f.depth[v, u] - t)) < 1e-5
    local = (t[:, None] * d - p0) @ T_tab[:3, :3]
    assert np.all(np.abs(local[:, :2]) <= 0.15 + 1e-6) and np.isnan(f.depth[0, 0])


def test_distractor_occludes_target() -> None:
    T_front = T_from_xyz_rpy([0.0, 0.0, 0.3], [math.pi, 0, 0])
    with cam(
        T_camera_box=TOP_DOWN,
        distractors=[{"size": (0.03, 0.03, 0.03), "color": (0, 200, 0), "T_camera_box": T_front.tolist()}],
        depth_unit=0.0,
    ) as c:
        f = c.read()
        r = c.last_render
    m1 = r.mask(1)
    assert m1.sum() > 100 and r.mask(0).sum() > 100
    assert not (m1 & r.mask(0)).any()
    assert f.depth[240, 320] == pytest.approx(0.285, abs=1e-5)
    assert f.color[240, 320, 1] > f.color[240, 320, 0], "distractor colour (green) in front"
    with c:
        c.set_distractor_pose(0, make_T(np.eye(3), [0, 0, -1.0]))  # behind the camera: invisible
        c.read()
        assert c.last_render.mask(1).sum() == 0
        with pytest.raises(IndexError):
            c.set_distractor_pose(1, np.eye(4))


def test_set_box_pose_animates_and_validates() -> None:
    with cam() as c:
        c.read()
        u0 = np.nonzero(c.last_render.mask())[1].mean()
        T = c.T_camera_box
        T[0, 3] += 0.05
        c.set_box_pose(T)
        c.read()
        u1 = np.nonzero(c.last_render.mask())[1].mean()
        with pytest.raises(ValueError):
            c.set_box_pose(np.ones((4, 4)))
    assert u1 - u0 == pytest.approx(617 * 0.05 / 0.45, rel=0.1)


def test_box_outside_view_or_behind_camera() -> None:
    with cam(T_camera_box={"xyz": [0, 0, -0.5]}) as c:
        f = c.read()
    assert np.isnan(f.depth).all()
    T = T_from_xyz_rpy([0.0, 0.03, 0.03], [0.0, 0.6, 0.0])
    corners_z = (DEFAULT_TARGET.corners() @ T[:3, :3].T + T[:3, 3])[:, 2]
    assert corners_z.min() < 0 < corners_z.max()
    with cam(T_camera_box=T, depth_unit=0.0) as c:
        f = c.read()  # straddles the camera plane: full-image ray cast
    assert np.isfinite(f.depth).sum() > 1000 and np.nanmin(f.depth) > 0


# -- depth pipeline ---------------------------------------------------------------------------
def facing_plane(z: float) -> dict:
    return {"T_camera_plane": T_from_xyz_rpy([0, 0, z], [math.pi, 0, 0]).tolist()}


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_depth_noise_grows_with_z_squared(z: float) -> None:
    with cam(
        T_camera_box={"xyz": [0, 0, -1]}, table=facing_plane(z), depth_noise_at_1m=0.002, depth_unit=0.0
    ) as c:
        d = c.read().depth
    assert np.nanmean(d) == pytest.approx(z, abs=1e-4)
    assert np.nanstd(d) == pytest.approx(0.002 * z * z, rel=0.05)


def test_depth_quantisation_and_range_gating() -> None:
    with cam(depth_unit=0.001) as c:
        d = c.read().depth
    q = d[np.isfinite(d)] / 0.001
    assert np.max(np.abs(q - np.rint(q))) < 1e-3 and len(np.unique(np.rint(q))) > 3
    with cam(max_range=0.3) as c:
        assert np.isnan(c.read().depth).all()
    with cam(min_range=0.5) as c:
        assert np.isnan(c.read().depth).all()


def test_raw_depth_to_metres_maps_zero_to_nan() -> None:
    raw = np.array([[0, 8000], [1, 65535]], dtype=np.uint16)
    out = raw_depth_to_metres(raw, 0.000125)
    assert out.dtype == np.float32 and np.isnan(out[0, 0])
    assert out[0, 1] == pytest.approx(1.0) and out[1, 1] == pytest.approx(65535 * 0.000125)


def test_determinism_same_seed_same_frames() -> None:
    kw = {"depth_noise_at_1m": 0.003, "color_noise_std": 4.0, "table": {}}
    with cam(seed=5, **kw) as a, cam(seed=5, **kw) as b, cam(seed=6, **kw) as other:
        fa = [a.read() for _ in range(3)]
        fb = [b.read() for _ in range(3)]
        fo = other.read()
    for x, y in zip(fa, fb, strict=True):
        assert np.array_equal(x.color, y.color) and np.array_equal(x.depth, y.depth, equal_nan=True)
        assert (x.index, x.t_device) == (y.index, y.t_device)
    assert not np.array_equal(fa[0].color, fa[1].color), "noise differs between frames"
    assert not np.array_equal(fa[0].color, fo.color), "another seed gives other noise"


def test_mono_and_planar() -> None:
    with cam(mono=True, depth=False) as c:
        f = c.read()
        assert not c.has_depth and "planar" in c.info().model
    assert f.color.shape == (480, 640) and f.depth is None and f.is_mono
    with cam() as c:
        rgb = c.read().color
    luma = np.rint(rgb.astype(float) @ [0.299, 0.587, 0.114])
    assert np.max(np.abs(f.color.astype(float) - luma)) <= 1


def test_other_intrinsics() -> None:
    with cam(width=320, height=240, fx=300.0, fy=310.0, cx=150.0, cy=125.0, T_camera_box=TOP_DOWN) as c:
        f = c.read()
    assert f.color.shape == (240, 320, 3)
    u, v = np.rint(f.intrinsics.project(c.T_camera_box[:3, 3])[0]).astype(int)
    assert c.last_render.mask()[v, u]


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"T_camera_box": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}, "orthonormal"),
        ({"T_camera_box": {"xyz": [0, 0, 1], "rot": [0, 0, 0]}}, "xyz"),
        ({"T_camera_box": {"xyz": [0, 1]}}, "3 numbers"),
        ({"min_range": 2.0, "max_range": 1.0}, "min_range"),
        ({"depth_unit": 0.00001}, "16-bit"),
        ({"box_color": (300, 0, 0)}, "255"),
        ({"fx": 0}, "greater than 0"),
        ({"colour": (1, 2, 3)}, "Extra inputs"),
        ({"table": {"extent": (0.0, 1.0)}}, "greater than 0"),
    ],
)
def test_invalid_params(kw: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        MockCameraParams(**kw)


# -- timing model ---------------------------------------------------------------------------
def test_latest_follows_the_clock() -> None:
    with cam() as c:
        assert c.latest().index == 0
        assert c.latest() is None, "no new frame until the clock moves"
        c.clock.sleep(0.1)  # frames 1..3 captured meanwhile
        f = c.latest()
        assert f.index == 3 and f.t_device == pytest.approx(0.1)
        assert c.latest() is None
        assert c.read().index == 4


def test_read_after_clock_jump_returns_newest_frame() -> None:
    with cam() as c:
        c.read()
        c.clock.sleep(0.25)
        assert c.read().index == 7


def test_read_times_out_when_next_frame_is_later_than_timeout() -> None:
    with cam() as c:
        c.read()
        t0 = c.clock.now()
        with pytest.raises(FrameTimeout):
            c.read(timeout=0.01)
        assert c.clock.now() == pytest.approx(t0 + 0.01)
        assert c.read(timeout=0.1).index == 1


def test_shared_clock_with_robot() -> None:
    ctx = BackendContext()
    with MockCamera(context=ctx) as c, MockRobot(context=ctx) as r:
        r.activate()
        assert c.latest().index == 0
        for _ in range(33):
            r.command_velocity(np.zeros(7))
        assert c.latest() is None, "33 ms < one frame period"
        r.command_velocity(np.zeros(7))
        assert c.latest().index == 1


def test_host_timestamps_from_clock() -> None:
    with cam(host_timestamps="clock") as c:
        c.read()
        f = c.read()
    assert f.t_host == pytest.approx(1 / 30)


def test_wall_clock_paces_frames() -> None:
    with cam(clock="wall", fps=100.0, width=64, height=48, fx=60, fy=60, cx=32, cy=24) as c:
        t0 = time.monotonic()
        frames = [c.read() for _ in range(4)]
        elapsed = time.monotonic() - t0
    idx = [f.index for f in frames]
    assert idx == sorted(set(idx)) and elapsed >= 0.02, "frames come at the real frame rate"


def test_an_invalidated_render_cache_renders_the_same_image() -> None:
    """The render cache only saves work: a full uncached 640x480 render gives the cached image.

    (Its speed is measured by ``rgbd-servo bench``, not asserted here: the machine is shared.)
    """
    with cam(table={}) as c:  # noise-free by default
        first = c.read()
        c.set_box_pose(c.T_camera_box)  # invalidate the render cache
        again = c.read()
    assert first.color.shape == (480, 640, 3)
    assert np.array_equal(first.color, again.color)
    assert np.array_equal(np.nan_to_num(first.depth), np.nan_to_num(again.depth))


# -- faults ---------------------------------------------------------------------------------
def test_fault_timeout_frame_arrives_late() -> None:
    with cam(faults={"timeout_frames": [1]}) as c:
        assert c.read().index == 0
        with pytest.raises(FrameTimeout, match="fault injection"):
            c.read(timeout=0.05)
        assert c.read(timeout=0.05).index == 1, "a short timeout: the late frame comes next"
        c.faults.timeout_at(2)
        with pytest.raises(FrameTimeout):
            c.read(timeout=1.0)
        assert c.read().index > 2, "a long timeout: the late frame was superseded"


def test_fault_timeout_in_latest_returns_none_once() -> None:
    with cam(faults={"timeout_frames": [0]}) as c:
        assert c.latest() is None
        assert c.latest().index == 0


def test_fault_dropped_frames_make_index_gaps() -> None:
    with cam(faults={"drop_frames": [1, 2]}) as c:
        idx = [c.read().index for _ in range(3)]
        c.faults.drop_at(5)
        c.clock.sleep_until(5 / 30 + 1e-6)
        assert c.latest() is None, "frame 5 was captured but dropped"
        c.clock.sleep_until(6 / 30 + 1e-6)
        assert c.latest().index == 6
    assert idx == [0, 3, 4]
    assert [e.at for e in c.faults.fired("drop")][:2] == [1, 2]


def test_fault_drop_probability_is_deterministic() -> None:
    def run(seed: int) -> list[int]:
        with cam(
            width=32, height=24, fx=30, fy=30, cx=16, cy=12, faults={"drop_prob": 0.3, "seed": seed}
        ) as c:
            return [c.read().index for _ in range(30)]

    a = run(1)
    assert a == run(1) and a != run(2)
    assert a[-1] > 30, "some frames were dropped"


def test_fault_all_frames_time_out() -> None:
    with cam(faults={"timeout_prob": 1.0}) as c:
        for _ in range(3):
            with pytest.raises(FrameTimeout):
                c.read(timeout=0.5)


def test_fault_nan_and_zero_depth() -> None:
    with cam(table={}, faults={"nan_depth_frames": [1], "zero_depth_frames": [2]}) as c:
        good = c.read().depth
        nan_frame = c.read()
        zero_frame = c.read()
        c.faults.depth_fault_at("zero", 3)
        partial = c.read()
    assert np.isfinite(good).mean() > 0.5
    assert np.isnan(nan_frame.depth).all() and np.isnan(zero_frame.depth).all()
    assert not np.any(zero_frame.depth == 0), "raw zero must reach the Frame as NaN"
    assert np.isnan(partial.depth).all()
    assert np.array_equal(nan_frame.color, zero_frame.color), "depth faults leave colour alone"
    assert [e.at for e in c.faults.fired("zero_depth")] == [2, 3]


def test_fault_partial_depth_holes() -> None:
    with cam(table={}, faults={"zero_depth_frames": [0], "depth_fault_fraction": 0.1}) as c:
        d = c.read().depth
    assert 0.07 < np.isnan(d).mean() < 0.13 and not np.any(d == 0)


def test_fault_disconnect_after_n_frames() -> None:
    with cam(faults={"disconnect_after": 2}) as c:
        c.read()
        c.read()
        with pytest.raises(DeviceDisconnected):
            c.read()
        with pytest.raises(DeviceDisconnected):
            c.latest()
        c.faults.reconnect()
        assert c.read().index >= 2
        c.faults.disconnect()
        with pytest.raises(DeviceDisconnected):
            c.read()


def test_sim_clock_is_exact_and_rejects_negative_sleep() -> None:
    from drivers.frame_clock import FrameSchedule, SimClock

    c = SimClock()
    for _ in range(100_000):
        c.sleep(1e-3)
    assert c.now() == 100.0, "integer-ns clock: no drift"
    with pytest.raises(ValueError):
        c.sleep(-1e-3)
    c.sleep_until(50.0)
    assert c.now() == 100.0, "sleep_until never goes back"
    s = FrameSchedule(30.0, t_start=1.0)
    assert s.newest_captured(0.5) == -1 and s.newest_captured(1.0) == 0
    for i in (1, 29, 30, 1000):
        c2 = SimClock()
        c2.sleep_until(s.capture_time(i))
        assert s.newest_captured(c2.now()) == i
    with pytest.raises(ValueError):
        FrameSchedule(0.0)


def test_reopen_restarts_frame_indices() -> None:
    c = cam()
    with c:
        c.read()
        c.read()
    with c:
        f = c.read()
    assert f.index == 0 and f.t_device == 0.0
