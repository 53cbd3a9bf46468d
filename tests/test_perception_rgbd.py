"""The RGB-D pipeline: accuracy, tracking, distractors, bad input (never raises, never a NaN pose)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.mock.render import SceneBox
from drivers.transforms import compose, make_T
from drivers.types import DEFAULT_TARGET, Frame
from servo_app.bench.perception import symmetric_error
from servo_app.perception.rgbd_pipeline import RGBDParams, RGBDPipeline
from servo_app.perception.types import ObjectPose
from tests.perception_synth import K, box_pose, distractor_beside, render_frame, table_under

SIZE = DEFAULT_TARGET.size


@pytest.fixture(scope="module")
def pipe() -> RGBDPipeline:
    p = RGBDPipeline(DEFAULT_TARGET)
    f, _ = render_frame(box_pose(0.4), seed=99)
    p.estimate(f)  # first-call imports/allocations
    return p


def _err(pose: ObjectPose, T) -> tuple[float, float]:
    assert pose.found, pose.quality.reason
    t, r = symmetric_error(pose.T_camera_object, T, SIZE)
    return t * 1e3, np.degrees(r)


@pytest.mark.parametrize(
    ("z", "yaw", "tilt"), [(0.3, 0.4, (0.0, 0.0)), (0.45, 2.0, (0.35, -0.2)), (0.58, -1.0, (-0.3, 0.45))]
)
def test_cold_start_then_tracking_is_accurate(pipe: RGBDPipeline, z, yaw, tilt) -> None:
    T = box_pose(z, (0.02, -0.01), yaw, tilt)
    frame, _ = render_frame(T, seed=1)
    pipe.reset()
    assert not pipe.tracking
    pose = pipe.estimate(frame)
    et, er = _err(pose, T)
    assert et < 1.0 and er < 0.8
    q = pose.quality
    assert q.fitness > 0.9 and q.rmse < 0.002 and q.mask_area > 1000 and q.symmetry
    assert {"ncut", "refine", "enhance", "cloud", "icp", "total"} <= set(q.timings_ms)
    assert "prior" in q.timings_ms  # cold start looked for target-coloured regions
    # next frame: the camera moved 5 mm and 1 degree; tracking uses the previous pose
    step = make_T(np.eye(3), [0.004, -0.003, 0.002])
    T2 = compose(step, T)
    frame2, _ = render_frame(T2, seed=2)
    assert pipe.tracking
    pose2 = pipe.estimate(frame2)
    et2, er2 = _err(pose2, T2)
    assert et2 < 1.0 and er2 < 0.8
    assert "prior" not in pose2.quality.timings_ms  # the ROI from the previous pose was enough
    assert "nearest previous" in pose2.quality.symmetry
    assert np.allclose(pipe.previous, pose2.T_camera_object)


def test_similar_colour_objects_at_other_depths_and_sizes_are_not_the_target(pipe: RGBDPipeline) -> None:
    T = box_pose(0.42, (0.0, 0.0), 0.5, (0.15, -0.1))
    cube = distractor_beside(T, (0.05, 0.05, 0.05), (245, 120, 180), (0.13, 0.02))
    plate = distractor_beside(T, (0.08, 0.06, 0.012), (240, 120, 175), (-0.12, 0.03), lift=0.07)
    frame, _ = render_frame(T, distractors=(cube, plate), seed=3)
    pipe.reset()
    et, er = _err(pipe.estimate(frame), T)
    assert et < 1.0 and er < 1.0


def test_reference_pose_resolves_the_symmetry_on_a_cold_start() -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.3, (0.1, 0.0))
    frame, _ = render_frame(T, seed=4)
    flipped_ref = T @ make_T(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))  # 180 deg about object z
    pose = RGBDPipeline(DEFAULT_TARGET, reference_T=flipped_ref).estimate(frame)
    assert pose.found and "nearest reference" in pose.quality.symmetry
    assert np.allclose(pose.T_camera_object[:3, :3], flipped_ref[:3, :3], atol=0.03)


def test_estimate_with_a_given_mask(pipe: RGBDPipeline) -> None:
    T = box_pose(0.4, (0.01, 0.0), 1.1, (0.2, 0.2))
    frame, mask = render_frame(T, seed=5)
    pipe.reset()
    et, er = _err(pipe.estimate_with_mask(frame, mask), T)
    assert et < 1.0 and er < 1.0
    empty = pipe.estimate_with_mask(frame, np.zeros_like(mask))
    assert not empty.found and empty.quality.reason.startswith("empty_mask")


# -- bad input ----------------------------------------------------------------------
def _bad(pipe: RGBDPipeline, frame: Frame, prefix: str) -> ObjectPose:
    pipe.reset()
    c0 = time.thread_time()
    pose = pipe.estimate(frame)
    cpu = time.thread_time() - c0
    assert not pose.found and pose.T_camera_object is None
    assert pose.quality.reason.startswith(prefix), pose.quality.reason
    assert cpu < 0.5, f"{prefix} took {cpu:.2f} s of CPU"
    return pose


def test_no_target_in_view_is_an_empty_mask(pipe: RGBDPipeline) -> None:
    T = box_pose(0.4)
    grey = SceneBox((0.08, 0.05, 0.04), (60, 90, 200), T)  # a blue box, not the target
    frame, _ = render_frame(make_T(np.eye(3), [5.0, 0.0, 1.0]), distractors=(grey,), table=False, seed=6)
    _bad(pipe, frame, "empty_mask")


def test_all_nan_depth(pipe: RGBDPipeline) -> None:
    frame, _ = render_frame(box_pose(0.4), seed=7)
    nan = Frame(frame.color, np.full(frame.depth.shape, np.nan, np.float32), frame.intrinsics, 0, 0.0)
    _bad(pipe, nan, "no_valid_depth")


def test_a_frame_of_zeros(pipe: RGBDPipeline) -> None:
    zeros = Frame(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.float32), K, 0, 0.0)
    _bad(pipe, zeros, "no_valid_depth")
    zeros_colour = Frame(np.zeros((480, 640, 3), np.uint8), render_frame(box_pose(0.4))[0].depth, K, 0, 0.0)
    _bad(pipe, zeros_colour, "empty_mask")


def test_target_leaving_the_image(pipe: RGBDPipeline) -> None:
    T = box_pose(0.35, (0.2, 0.0), 0.3)  # centre near the right border: part of the block is outside
    frame, mask = render_frame(T, seed=8)
    assert mask[:, -1].any()
    _bad(pipe, frame, "target_leaving_image")


def test_partially_hidden_target(pipe: RGBDPipeline) -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.0)
    full = render_frame(T, seed=9)[1].sum()

    def occluded(offset: float):
        plank = make_T(np.eye(3), [offset, 0.0, 0.08])  # a green plank 4 cm above the block's top
        occluder = SceneBox((0.05, 0.12, 0.01), (90, 140, 90), compose(table_under(T, SIZE), plank))
        return render_frame(T, distractors=(occluder,), seed=9)

    frame, mask = occluded(0.02)  # more than half hidden: the visible part fits other poses too
    assert mask.sum() / full < 0.5
    pose = _bad(pipe, frame, "")
    assert pose.quality.reason.split(":")[0] in ("partial_mask", "poor_fit", "size_mismatch")
    frame, mask = occluded(0.05)  # a corner hidden: still a good pose
    assert 0.75 < mask.sum() / full < 0.95
    pipe.reset()
    et, er = _err(pipe.estimate(frame), T)
    assert et < 1.5 and er < 1.0


def test_two_identical_blocks_are_ambiguous_on_a_cold_start(pipe: RGBDPipeline) -> None:
    T = box_pose(0.42, (-0.05, 0.0), 0.3)
    twin = distractor_beside(T, SIZE, DEFAULT_TARGET.color_rgb, (0.12, 0.0))
    frame, _ = render_frame(T, distractors=(twin,), seed=10)
    _bad(pipe, frame, "ambiguous_target")
    # ...but when tracking, the block seen in the previous frame is kept
    single, _ = render_frame(T, seed=11)
    pipe.reset()
    assert pipe.estimate(single).found
    et, er = _err(pipe.estimate(frame), T)
    assert et < 1.0 and er < 1.0


def test_missing_depth_and_mono_frames(pipe: RGBDPipeline) -> None:
    frame, _ = render_frame(box_pose(0.4), seed=12)
    _bad(pipe, Frame(frame.color, None, frame.intrinsics, 0, 0.0), "no_depth")
    _bad(pipe, Frame(frame.color[:, :, 0].copy(), frame.depth, frame.intrinsics, 0, 0.0), "needs_color")


def test_random_garbage_never_raises(pipe: RGBDPipeline) -> None:
    rng = np.random.default_rng(13)
    for _ in range(3):
        col = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        dep = rng.uniform(-1.0, 3.0, (480, 640)).astype(np.float32)
        dep[rng.random(dep.shape) < 0.3] = np.nan
        pose = pipe.estimate(Frame(col, dep, K, 0, 0.0))
        assert pose.T_camera_object is None or np.all(np.isfinite(pose.T_camera_object))


def test_params_are_validated() -> None:
    with pytest.raises(ValueError):
        RGBDParams(voxel_m=-1.0)
    with pytest.raises(ValueError):
        RGBDParams(bogus=1)  # type: ignore[call-arg]
