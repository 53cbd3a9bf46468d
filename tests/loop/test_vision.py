"""VisionWorker: frame -> pose -> base frame -> estimate, with the acquisition state machine."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.transforms import invert, make_T, pose_error
from drivers.types import PANDA_Q_READY
from servo_app.control import PandaKinematics, box_symmetry_group
from servo_app.control.target_filter import ConstantVelocityFilter
from servo_app.loop.vision import Acquisition, VisionWorker
from servo_app.perception.types import ObjectPose, PoseQuality

X = make_T(np.eye(3), [0.0, 0.0, 0.05])
T_CDES_O = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
GROUP = box_symmetry_group((0.08, 0.05, 0.04))


class Frame:
    def __init__(self, index):
        self.index = index
        self.t_host = index / 30


class ListEstimator:
    """Returns the scripted T_camera_object (None = not found, an Exception = raise) per frame index."""

    def __init__(self, poses):
        self.poses = poses
        self.resets = 0

    def reset(self):
        self.resets += 1

    def estimate(self, frame):
        p = self.poses[frame.index]
        if isinstance(p, Exception):
            raise p
        if p is None:
            return ObjectPose.not_found("empty_mask: scripted")
        return ObjectPose(p, PoseQuality(found=True), frame.t_host)


def worker(poses, **kw):
    return VisionWorker(
        ListEstimator(poses), PandaKinematics(), X, ConstantVelocityFilter(), T_CDES_O, GROUP, **kw
    )


def test_measurement_becomes_a_base_frame_estimate():
    kin = PandaKinematics()
    T_c_o = make_T(np.diag([1.0, -1.0, -1.0]), [0.01, 0.02, 0.35])
    w = worker([T_c_o])
    r = w.process(Frame(0), PANDA_Q_READY, 0.0)
    assert r.status == "reacquired" and r.fused and w.state is Acquisition.TRACKING
    np.testing.assert_allclose(r.T_base_object, kin.fk(PANDA_Q_READY) @ X @ T_c_o, atol=1e-12)
    # PBVS error of the measurement against the desired pose
    assert r.translation_error == pytest.approx(np.linalg.norm([0.01, -0.02, -0.05]), abs=1e-9)
    assert r.raw_errors[0] == pytest.approx(r.translation_error)


def test_lost_jump_and_reacquisition():
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    far = make_T(np.diag([1.0, -1.0, -1.0]), [0.1, 0.0, 0.35])  # 10 cm jump
    w = worker([T, T, None, T, far, far, far])
    q = PANDA_Q_READY
    st = [w.process(Frame(i), q, i / 30).status for i in range(7)]
    assert st == ["reacquired", "ok", "lost", "ok", "jump", "reacquired", "ok"]
    r = w.process(Frame(6), q, 7 / 30)
    assert pose_error(invert(PandaKinematics().fk(q) @ X) @ r.estimate.T_base_object, far)[0] < 1e-3


def test_one_frame_outlier_goes_back_to_the_estimate():
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    far = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.09, 0.35])
    w = worker([T, T, far, T])
    st = [w.process(Frame(i), PANDA_Q_READY, i / 30).status for i in range(4)]
    assert st == ["reacquired", "ok", "jump", "ok"]


def test_symmetric_flip_is_not_a_jump():
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    flipped = T.copy()
    flipped[:3, :3] = flipped[:3, :3] @ GROUP[1]
    w = worker([T, flipped])
    w.process(Frame(0), PANDA_Q_READY, 0.0)
    r = w.process(Frame(1), PANDA_Q_READY, 1 / 30)
    assert r.status == "ok"
    assert pose_error(r.T_camera_object, T)[1] < 1e-9  # relabelled to the continuous pose


def test_estimator_failures_never_raise():
    bad = np.eye(4)
    bad[0, 0] = 2.0  # not a rotation
    w = worker([RuntimeError("boom"), "garbage", bad])
    w.estimator.poses[1] = None
    r0 = w.process(Frame(0), PANDA_Q_READY, 0.0)
    assert r0.status == "error" and "boom" in r0.reason
    assert w.process(Frame(1), PANDA_Q_READY, 0.1).status == "lost"

    class Garbage:
        def reset(self):
            pass

        def estimate(self, frame):
            return "not a pose"

    w2 = VisionWorker(Garbage(), PandaKinematics(), X, ConstantVelocityFilter(), T_CDES_O, GROUP)
    assert w2.process(Frame(0), PANDA_Q_READY, 0.0).status == "error"


def test_per_frame_mode_computes_the_joint_target():
    from servo_app.control import PBVS, JointMapper, PBVSParams

    kin = PandaKinematics()
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.02, 0.0, 0.33])
    law = PBVS(T_CDES_O, PBVSParams(gain=1.0, smooth_start_s=0.0), GROUP)
    w = VisionWorker(
        ListEstimator([T]),
        kin,
        X,
        ConstantVelocityFilter(),
        T_CDES_O,
        GROUP,
        law=law,
        mapper=JointMapper(kin.clone(), X),
    )
    r = w.process(Frame(0), PANDA_Q_READY, 0.0)
    assert r.dq_target is not None and np.abs(r.dq_target).max() > 0
    np.testing.assert_allclose(r.v_c[:3], [0.02, 0.0, 0.03], atol=1e-9)  # v = -λ Rᵀ c*t_c, toward the block
    with pytest.raises(ValueError):
        VisionWorker(ListEstimator([T]), kin, X, ConstantVelocityFilter(), T_CDES_O, law=law)


def test_filter_outlier_is_reported_and_not_fused():
    from servo_app.control.target_filter import FilterParams

    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    odd = make_T(np.diag([1.0, -1.0, -1.0]), [0.01, 0.0, 0.35])  # 1 cm: inside the jump limit
    f = ConstantVelocityFilter(FilterParams(gate_sigma=4.0))
    w = VisionWorker(ListEstimator([T] * 10 + [odd]), PandaKinematics(), X, f, T_CDES_O, GROUP)
    st = [w.process(Frame(i), PANDA_Q_READY, i / 30).status for i in range(11)]
    assert st[-1] == "outlier" and st[:10] == ["reacquired"] + ["ok"] * 9


def test_the_estimators_quality_travels_with_the_result():
    T_c_o = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
    checked = PoseQuality(found=True, inliers=400, fitness=0.93, rmse=0.001, scale=1.01)

    class Checked(ListEstimator):
        def estimate(self, frame):
            return ObjectPose(self.poses[frame.index], checked, frame.t_host)

    w = VisionWorker(Checked([T_c_o]), PandaKinematics(), X, ConstantVelocityFilter(), T_CDES_O, GROUP)
    r = w.process(Frame(0), PANDA_Q_READY, 0.0)
    assert r.quality is checked and r.pose_checked
    r = worker([T_c_o]).process(Frame(0), PANDA_Q_READY, 0.0)  # found, but no model-check numbers
    assert r.fused and not r.pose_checked
    r = worker([None]).process(Frame(0), PANDA_Q_READY, 0.0)
    assert r.quality is None and not r.pose_checked


def test_a_level_resting_block_has_its_measured_tilt_removed():
    """With target.rests_level a 0.4 deg tilt (a planar camera cannot see it) is removed in the base frame."""
    from drivers.transforms import R_from_thetau

    kin = PandaKinematics()
    T_b_c = kin.fk(PANDA_Q_READY) @ X
    T_b_level = make_T(np.eye(3), [0.5, 0.0, 0.02])  # object z up: resting level
    T_b_tilted = T_b_level.copy()
    T_b_tilted[:3, :3] = R_from_thetau([0.007, 0.0, 0.0])
    T_c_o = invert(T_b_c) @ T_b_tilted
    plain = worker([T_c_o]).process(Frame(0), PANDA_Q_READY, 0.0)
    assert pose_error(plain.T_base_object, T_b_level)[1] > 0.006
    levelled = worker([T_c_o], level_max_tilt_rad=np.radians(5.0)).process(Frame(0), PANDA_Q_READY, 0.0)
    np.testing.assert_allclose(levelled.T_base_object, T_b_level, atol=1e-9)
