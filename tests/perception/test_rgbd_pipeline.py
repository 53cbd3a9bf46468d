"""The RGB-D pipeline: accuracy, tracking, distractors, bad input (never raises, never a NaN pose)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.mock.render import SceneBox
from drivers.transforms import compose, make_T
from drivers.types import DEFAULT_TARGET, Frame
from servo_app.bench.perception import symmetric_error
from servo_app.perception.rgbd_pipeline import RGBDParams, RGBDPipeline
from servo_app.perception.types import ObjectPose
from tests.fakes.perception_synth import K, box_pose, distractor_beside, render_frame, table_under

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
    assert et < 1.0 and er < 1.0
    q = pose.quality
    assert q.fitness > 0.9 and q.rmse < 0.002 and q.mask_area > 1000 and q.symmetry
    assert abs(q.depth_scale - 1.0) < 0.005 and abs(q.scale - 1.0) < 0.01
    assert {"cue", "ncut", "refine", "edges", "cloud", "icp", "refine_pose", "validate", "total"} <= set(
        q.timings_ms
    )
    assert "enhance" not in q.timings_ms  # eqs. 6-8 feed the debug images only
    assert "prior" in q.timings_ms  # cold start looked for target-coloured regions
    # next frame: the camera moved 5 mm and 1 degree; tracking uses the previous pose
    step = make_T(np.eye(3), [0.004, -0.003, 0.002])
    T2 = compose(step, T)
    frame2, _ = render_frame(T2, seed=2)
    assert pipe.tracking
    pose2 = pipe.estimate(frame2)
    et2, er2 = _err(pose2, T2)
    assert et2 < 1.0 and er2 < 1.0
    assert "prior" not in pose2.quality.timings_ms  # the ROI from the previous pose was enough
    # tracking predicts the mask from the previous pose (no normalized cut), then the cloud,
    # Huber refinement and the block check run as on a cold start
    assert {"cue", "predict", "edges", "cloud", "refine_pose", "validate"} <= set(pose2.quality.timings_ms)
    assert "ncut" not in pose2.quality.timings_ms
    assert "nearest previous" in pose2.quality.symmetry
    assert np.allclose(pipe.previous, pose2.T_camera_object)


def test_debug_keeps_the_equalised_target_and_its_boundary() -> None:
    """keep_debug: eqs. 6-8 run and their outputs are kept with the mask (full-frame coordinates)."""
    T = box_pose(0.4, (0.0, 0.0), 0.6, (0.1, 0.0))
    frame, truth = render_frame(T, seed=41)
    pipe = RGBDPipeline(DEFAULT_TARGET, keep_debug=True)
    pose = pipe.estimate(frame)
    assert pose.found and "enhance" in pose.quality.timings_ms
    dbg = pipe.debug
    assert dbg.mask is not None and dbg.equalized is not None and dbg.boundary is not None
    assert np.count_nonzero(dbg.mask & truth) / np.count_nonzero(dbg.mask | truth) > 0.95
    u, v = dbg.boundary.astype(int).T
    assert dbg.mask[v, u].all() and dbg.equalized[dbg.mask].max() == 255


@pytest.mark.parametrize("predicted", [True, False])
def test_tracking_covers_only_the_focus_and_a_jump_beyond_it_falls_back_to_a_cold_start(
    predicted: bool,
) -> None:
    """Tracking segments the grown previous silhouette (predicted mask, or the normalized cut on it);
    a jump far beyond it still finds the block."""
    T = box_pose(0.4, (0.0, 0.0), 0.6, (0.1, 0.0))
    frame, _ = render_frame(T, seed=40)
    params = RGBDParams.model_validate({"tracking": {"predicted_mask": predicted}})
    pipe = RGBDPipeline(DEFAULT_TARGET, params=params, keep_debug=True)
    assert pipe.estimate(frame).found
    x0, y0, x1, y1 = pipe._roi_from_pose(pipe.previous, K)  # the tracking ROI of the next frame
    focus = pipe._focus(pipe.previous, K, (x0, y0, x1, y1))
    assert 0.3 < focus.mean() < 1.0  # the corners of the ROI are outside the focus
    step = make_T(np.eye(3), [0.003, 0.002, 0.0])
    frame2, mask2 = render_frame(compose(step, T), seed=41)
    pose2 = pipe.estimate(frame2)
    assert pose2.found and "prior" not in pose2.quality.timings_ms
    assert ("ncut" in pose2.quality.timings_ms) is not predicted
    assert ("predict" in pose2.quality.timings_ms) is predicted
    assert pipe.debug.mode == "tracking"
    m = pipe.debug.mask
    assert np.count_nonzero(m & mask2) / np.count_nonzero(m | mask2) > 0.9
    # the block jumps far beyond the focus margin: tracking fails, the cold start finds it
    T3 = compose(make_T(np.eye(3), [0.06, 0.03, 0.0]), T)
    frame3, _ = render_frame(T3, seed=42)
    pose3 = pipe.estimate(frame3)
    et, er = _err(pose3, T3)
    assert et < 1.0 and er < 1.0
    assert "prior" in pose3.quality.timings_ms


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
    pose = RGBDPipeline(DEFAULT_TARGET, T_cdes_object=flipped_ref).estimate(frame)
    assert pose.found and "nearest desired" in pose.quality.symmetry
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
    pose = pipe.estimate(frame)
    assert not pose.found and pose.T_camera_object is None
    assert pose.quality.reason.startswith(prefix), pose.quality.reason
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


def _miscalibrated(frame: Frame, depth_scale: float, focal_scale: float) -> Frame:
    K2 = dataclasses.replace(
        frame.intrinsics, fx=frame.intrinsics.fx * focal_scale, fy=frame.intrinsics.fy * focal_scale
    )
    return Frame(frame.color, frame.depth * np.float32(depth_scale), K2, frame.index, frame.t_host)


@pytest.mark.parametrize(("depth_scale", "focal_scale"), [(1.1, 1.0), (0.9, 1.0), (1.0, 1.1), (1.0, 0.9)])
def test_a_miscalibrated_camera_gives_inconsistent_scale_not_a_pose(
    pipe: RGBDPipeline, depth_scale: float, focal_scale: float
) -> None:
    """Depth 10 % off, or fx and fy 10 % off: the block's known size disagrees with the data."""
    T = box_pose(0.42, (0.01, 0.0), 0.5, (0.25, -0.15))
    frame, _ = render_frame(T, seed=12)
    pipe.reset()
    assert pipe.estimate(frame).found
    pose = _bad(pipe, _miscalibrated(frame, depth_scale, focal_scale), "inconsistent_scale")
    assert ("check the depth scale" if depth_scale != 1.0 else "check the intrinsics") in pose.quality.reason


def test_a_small_depth_scale_error_is_measured_and_corrected(pipe: RGBDPipeline) -> None:
    """1.5 % too much depth (an SR300 warming up): measured on the block's height, and the pose corrected."""
    T = box_pose(0.45, (0.0, 0.01), -0.7, (0.2, 0.3))
    frame, _ = render_frame(T, seed=13)
    pipe.reset()
    pose = pipe.estimate(_miscalibrated(frame, 1.015, 1.0))
    et, er = _err(pose, T)
    assert abs(pose.quality.depth_scale - 1.015) < 0.003
    assert abs(pose.quality.scale - 1.0) < 0.01  # in true units the block has its size
    assert et < 1.5 and er < 1.0
    fixed = RGBDParams.model_validate({"registration": {"correct_depth_scale": False}})
    uncorrected = RGBDPipeline(DEFAULT_TARGET, fixed).estimate(_miscalibrated(frame, 1.015, 1.0))
    assert np.isnan(uncorrected.quality.depth_scale)
    assert _err(uncorrected, T)[0] > 4.0  # 1.5 % of 0.45 m


def test_bad_frames_while_tracking_are_not_found_and_end_tracking() -> None:
    """Each bad frame arriving in tracking mode: not found with its reason, then a cold start."""
    T = box_pose(0.4, (0.0, 0.0), 0.4)
    good, _ = render_frame(T, seed=50)
    depth_of_good = good.depth
    bad = {
        "no_valid_depth": Frame(good.color, np.full_like(depth_of_good, np.nan), K, 1, 1.0),
        "empty_mask": Frame(np.zeros_like(good.color), depth_of_good, K, 2, 2.0),
        "target_leaving_image": render_frame(box_pose(0.35, (0.2, 0.0), 0.3), seed=51)[0],
    }
    pipe = RGBDPipeline(DEFAULT_TARGET)
    for prefix, frame in bad.items():
        pipe.reset()
        assert pipe.estimate(good).found and pipe.tracking
        pose = pipe.estimate(frame)
        assert not pose.found and pose.T_camera_object is None
        assert pose.quality.reason.startswith(prefix), (prefix, pose.quality.reason)
        assert not pipe.tracking
    # a frame of zeros, and a partial mask (most of the block hidden) while tracking
    pipe.reset()
    assert pipe.estimate(good).found
    zeros = Frame(np.zeros_like(good.color), np.zeros_like(depth_of_good), K, 3, 3.0)
    assert pipe.estimate(zeros).quality.reason.startswith("no_valid_depth")
    pipe.reset()
    assert pipe.estimate(good).found
    plank = make_T(np.eye(3), [0.02, 0.0, 0.08])
    occluder = SceneBox((0.05, 0.12, 0.01), (90, 140, 90), compose(table_under(T, SIZE), plank))
    hidden, _ = render_frame(T, distractors=(occluder,), seed=52)
    pose = pipe.estimate(hidden)
    assert not pose.found
    assert pose.quality.reason.split(":")[0] in ("partial_mask", "poor_fit", "size_mismatch")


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


def test_the_registration_budget_bounds_the_work_and_never_hides_a_second_block(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``validation.max_fits`` caps registrations per frame; a candidate left unchecked is never ignored."""
    import servo_app.perception.rgbd_pipeline as rgbd_pipeline

    T = box_pose(0.42, (-0.05, 0.0), 0.3)
    twin = distractor_beside(T, SIZE, DEFAULT_TARGET.color_rgb, (0.12, 0.0))
    frame, _ = render_frame(T, distractors=(twin,), seed=10)
    calls: list[int] = []
    hypotheses = rgbd_pipeline.face_hypotheses

    def counting(*args, **kwargs):
        calls.append(1)
        return hypotheses(*args, **kwargs)

    monkeypatch.setattr(rgbd_pipeline, "face_hypotheses", counting)
    one = RGBDPipeline(DEFAULT_TARGET, RGBDParams.model_validate({"validation": {"max_fits": 1}}))
    pose = one.estimate(frame)
    assert len(calls) == 1
    assert not pose.found
    assert pose.quality.reason.startswith("ambiguous_target") and "max_fits" in pose.quality.reason
    # with the default budget both blocks are registered, and both are found
    calls.clear()
    pose = RGBDPipeline(DEFAULT_TARGET).estimate(frame)
    assert len(calls) == 2
    assert pose.quality.reason.startswith("ambiguous_target: 2 blocks")


def test_a_block_sized_box_of_another_hue_is_not_the_block(pipe: RGBDPipeline) -> None:
    """Purple, 0.05-0.07 rg from the pink (inside the distance gate): another hue, not a paler block."""
    T = box_pose(0.42, (0.0, 0.0), 0.4, (0.1, 0.05))
    purple = dataclasses.replace(DEFAULT_TARGET, color_rgb=(190, 100, 205))
    frame, _ = render_frame(T, target=purple, seed=21)
    pipe.reset()
    pose = _bad(pipe, frame, "colour_mismatch")
    assert "hue" in pose.quality.reason
    washed = dataclasses.replace(DEFAULT_TARGET, color_rgb=(238, 150, 192))  # the pink, paler
    frame, _ = render_frame(T, target=washed, seed=21)
    pipe.reset()
    et, er = _err(pipe.estimate(frame), T)
    assert et < 2.0 and er < 1.0


def test_a_mask_that_holds_a_touching_box_of_the_block_colour_is_split_and_the_block_found() -> None:
    """The block and a taller box touching it, in one mask that no depth step splits.

    ``depth_step_m`` is set so large that the depth split cannot separate them (as
    with two objects on a table, touching at nearly the same height); the footprint
    split's own cases are in ``test_footprint_split``.
    """
    params = RGBDParams.model_validate({"segmentation": {"depth_step_m": 0.5}})
    pipe = RGBDPipeline(DEFAULT_TARGET, params)
    T = box_pose(0.45, (0.0, 0.0), 0.2, (0.15, 0.05))
    tall = distractor_beside(T, (0.05, 0.05, 0.052), DEFAULT_TARGET.color_rgb, (0.0755, 0.0))
    frame, block = render_frame(T, distractors=(tall,), seed=6)
    rg = frame.color[..., :2] / np.maximum(frame.color.astype(np.float32).sum(axis=2, keepdims=True), 1.0)
    pink = np.asarray(DEFAULT_TARGET.color_rgb, np.float32)
    union = np.linalg.norm(rg - pink[:2] / pink.sum(), axis=2) < 0.04  # both objects, not the table
    assert np.count_nonzero(union & ~block) > 0.3 * np.count_nonzero(block)
    et, er = _err(pipe.estimate_with_mask(frame, union), T)
    assert et < 2.0 and er < 1.0


def test_tracking_reuses_the_previous_support_plane_and_reset_forgets_it() -> None:
    T = box_pose(0.42, (0.01, 0.0), 0.7, (0.1, -0.1))
    T2 = compose(make_T(np.eye(3), [0.003, -0.002, 0.002]), T)
    frame, _ = render_frame(T, seed=3)
    frame2, _ = render_frame(T2, seed=4)
    poses = []
    for reuse in (True, False):
        params = RGBDParams()
        params = params.model_copy(
            update={"tracking": params.tracking.model_copy(update={"reuse_plane": reuse})}
        )
        p = RGBDPipeline(DEFAULT_TARGET, params)
        assert p.estimate(frame).found
        assert p._prev_plane is not None  # the support of the detection, for the next frame
        poses.append(p.estimate(frame2))
        p.reset()
        assert p._prev_plane is None and not p.tracking
    et, er = _err(poses[0], T2)
    assert et < 1.0 and er < 1.0
    dt, _ = symmetric_error(poses[0].T_camera_object, poses[1].T_camera_object, SIZE)
    assert dt < 2e-4  # a refit of the previous plane and RANSAC agree


def test_the_depth_scale_is_remembered_over_a_track_and_forgotten_on_reset() -> None:
    """1 % too much depth: a tracked sequence keeps its estimate and the pose stays corrected."""
    pipe = RGBDPipeline(DEFAULT_TARGET)
    T = box_pose(0.45, (0.0, 0.01), -0.7, (0.2, 0.3))
    sigmas = []
    for seed in range(4):
        frame, _ = render_frame(T, seed=40 + seed)
        pose = pipe.estimate(_miscalibrated(frame, 1.01, 1.0))
        assert _err(pose, T)[0] < 1.5
        assert abs(pose.quality.depth_scale - 1.01) < 0.003
        sigmas.append(pipe.depth_scale.combined(float("nan"), float("nan"))[1])
    assert sigmas[-1] < 0.6 * sigmas[0]  # four confirmed measurements: about half the spread of one
    pipe.reset()
    assert pipe.depth_scale.empty
