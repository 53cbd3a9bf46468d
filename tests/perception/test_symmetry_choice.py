"""``target.symmetry``: every estimator reports the equivalent pose the mode asks for."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.transforms import make_T
from drivers.types import DEFAULT_TARGET
from servo_app.config import load_config
from servo_app.config.loader import apply_overrides, default_config_path
from servo_app.loop.wiring import build_estimator
from servo_app.perception.block_model import box_symmetries
from servo_app.perception.registry import ESTIMATORS, EstimatorContext
from servo_app.perception.symmetry_choice import choose_equivalent, equivalent_near, symmetry_reference
from servo_app.perception.types import ObjectPose, PoseQuality
from tests.fakes.perception_synth import box_pose, render_frame

FLIP = make_T(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))  # half a turn about object z
UNDER = make_T(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # half a turn about object x: +z away


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_the_reference_of_each_mode() -> None:
    prev, des = np.eye(4), 2 * np.eye(4)
    assert symmetry_reference("nearest_previous", prev, des)[1] == "previous"
    assert symmetry_reference("nearest_previous", None, des)[1] == "desired"
    assert symmetry_reference("nearest_desired", prev, des)[1] == "desired"
    assert symmetry_reference("none", prev, des)[1] == "previous"
    ref, name = symmetry_reference("none", None, des)
    assert ref is None and name == "canonical"
    with pytest.raises(ValueError, match="symmetry mode"):
        symmetry_reference("bogus", None, None)  # type: ignore[arg-type]


def test_canonical_is_the_top_face_toward_the_camera() -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.3)
    syms = box_symmetries(DEFAULT_TARGET.size)
    for S in syms:  # whichever equivalent the registration returned
        T_c, _ = equivalent_near(T @ make_T(S, np.zeros(3)), syms, None)
        assert T_c[2, 2] < 0  # object +z toward the camera (-z_camera)
        assert min(_angle(T_c[:3, :3], T[:3, :3]), _angle(T_c[:3, :3], (T @ FLIP)[:3, :3])) < 1e-3
        assert T_c[0, 0] >= 0  # then object +x nearest camera +x


def test_choose_equivalent_keeps_a_not_found_pose() -> None:
    miss = ObjectPose.not_found("empty_mask")
    assert choose_equivalent(miss, DEFAULT_TARGET.size, "none", None, np.eye(4)) is miss
    T = box_pose(0.4)
    found = ObjectPose(T, PoseQuality(found=True), 1.0)
    out = choose_equivalent(found, DEFAULT_TARGET.size, "nearest_desired", None, T @ FLIP)
    assert np.allclose(out.T_camera_object, T @ FLIP) and "nearest desired" in out.quality.symmetry
    assert out.t_frame == 1.0 and np.allclose(out.T_camera_object[:3, 3], T[:3, 3])


@pytest.mark.parametrize("name", ["rgbd", "hsv", "traditional", "planar"])
def test_every_estimator_honours_none_and_nearest_desired(name: str) -> None:
    """A desired pose reached only through a symmetry (camera under the block) is not used by ``none``."""
    T = box_pose(0.4, (0.01, 0.0), 0.3, (0.1, 0.0))
    frame, _ = render_frame(T, seed=5)
    desired = T @ UNDER  # the same block seen from below: equivalent only under the symmetry
    poses = {}
    for mode in ("none", "nearest_desired"):
        ctx = EstimatorContext(DEFAULT_TARGET, desired, 0, mode)  # type: ignore[arg-type]
        est = ESTIMATORS.resolve(name).from_config(ctx.section(name), ctx)
        pose = est.estimate(frame)
        assert pose.found, pose.quality.reason
        poses[mode] = pose.T_camera_object
    R_none, R_des = poses["none"][:3, :3], poses["nearest_desired"][:3, :3]
    assert R_none[2, 2] < 0, "none reports the top face toward the camera, as seen"
    assert _angle(R_des, desired[:3, :3]) < 10.0  # nearest the desired pose
    assert _angle(R_none, desired[:3, :3]) > 150.0  # never bent towards it


def test_target_symmetry_reaches_every_estimator() -> None:
    cfg = load_config(default_config_path("sim"))
    cfg = apply_overrides(cfg, {"target.symmetry": "none"})
    for name in ("rgbd", "hsv", "traditional", "planar"):
        assert build_estimator(cfg, name).symmetry == "none"  # type: ignore[attr-defined]
