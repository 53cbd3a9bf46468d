"""The traditional baseline: the RGB-D estimator's colour prior and block check around Open3D registration."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import DEFAULT_TARGET, BoxTarget
from servo_app.bench.perception import symmetric_error
from servo_app.perception.traditional import TraditionalParams, TraditionalPipeline
from tests.fakes.perception_synth import box_pose, distractor_beside, render_frame

PINK = DEFAULT_TARGET.color_rgb


@pytest.fixture(scope="module")
def baseline() -> TraditionalPipeline:
    return TraditionalPipeline(DEFAULT_TARGET, seed=1)


def test_the_block_is_registered_and_passes_the_check(baseline: TraditionalPipeline) -> None:
    T = box_pose(0.42, (0.01, -0.01), 0.6, (0.25, -0.15))
    frame, _ = render_frame(T, seed=5)
    pose = baseline.estimate(frame)
    assert pose.found, pose.quality.reason
    t, r = symmetric_error(pose.T_camera_object, T, DEFAULT_TARGET.size)
    assert t < 0.005 and np.degrees(r) < 3.0
    assert abs(pose.quality.scale - 1.0) < 0.02
    assert {"prior", "cloud", "global", "icp", "validate", "total"} <= set(pose.quality.timings_ms)


def test_no_phantom_block_from_objects_of_its_colour_and_other_sizes(baseline: TraditionalPipeline) -> None:
    """No block in view: a pink cube and a thin pink plate; the block check rejects both."""
    T = box_pose(0.42, (-0.06, 0.0), 0.3)
    blue = BoxTarget(DEFAULT_TARGET.size, (60, 90, 200))  # box 0 of the render is not the target
    cube = distractor_beside(T, (0.05, 0.05, 0.05), PINK, (0.12, 0.0))
    plate = distractor_beside(T, (0.09, 0.06, 0.008), PINK, (0.0, 0.1))
    frame, _ = render_frame(T, blue, distractors=(cube, plate), seed=7)
    pose = baseline.estimate(frame)
    assert not pose.found and pose.T_camera_object is None
    assert pose.quality.reason.split(":")[0] in ("size_mismatch", "partial_mask", "poor_fit")


def test_only_target_coloured_pixels_are_registered(baseline: TraditionalPipeline) -> None:
    T = box_pose(0.42)
    frame, _ = render_frame(T, BoxTarget(DEFAULT_TARGET.size, (60, 90, 200)), seed=8)
    pose = baseline.estimate(frame)
    assert not pose.found and pose.quality.reason.startswith("empty_mask")


def test_depth_range_and_missing_depth() -> None:
    frame, _ = render_frame(box_pose(0.42), seed=9)
    near = TraditionalPipeline(params=TraditionalParams(depth_max_m=0.2)).estimate(frame)
    assert not near.found and near.quality.reason.startswith("no_valid_depth")
