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


class ReasonEstimator(ListEstimator):
    """Like ListEstimator; a string is a not-found reason."""

    def estimate(self, frame):
        p = self.poses[min(frame.index, len(self.poses) - 1)]
        if isinstance(p, str):
            return ObjectPose.not_found(p)
        return super().estimate(frame)


def test_a_pose_below_the_table_is_not_the_block():
    kin = PandaKinematics()
    T_c_o = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    z = (kin.fk(PANDA_Q_READY) @ X @ T_c_o)[2, 3]
    low = worker([T_c_o], table_z_m=z + 0.021).process(Frame(0), PANDA_Q_READY, 0.0)
    assert low.status == "lost" and low.reason.startswith("below_table:") and low.estimate is None
    # within BELOW_TABLE_M of the table top (a block resting on it): a pose
    ok = worker([T_c_o], table_z_m=z + 0.019).process(Frame(0), PANDA_Q_READY, 0.0)
    assert ok.status == "reacquired"


def _pink_frame(index: int, squares):
    from drivers.types import Frame as RealFrame
    from drivers.types import Intrinsics

    color = np.full((480, 640, 3), 120, np.uint8)
    for u0, v0, u1, v1 in squares:
        color[v0:v1, u0:u1] = (255, 140, 210)
    intr = Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
    return RealFrame(color, np.full((480, 640), 0.3, np.float32), intr, index, index / 30)


def _blob_worker(estimator, **kw):
    from servo_app.perception.colour_blob import BlobSettings, ColourBlobFinder

    finder = ColourBlobFinder((255, 140, 210), BlobSettings())
    return VisionWorker(
        estimator,
        PandaKinematics(),
        X,
        ConstantVelocityFilter(),
        T_CDES_O,
        GROUP,
        blob_finder=finder,
        **kw,
    )


BIG, SMALL = (100, 200, 200, 280), (420, 200, 500, 260)


def test_a_blob_the_estimator_keeps_calling_another_object_is_excluded():
    w = _blob_worker(
        ReasonEstimator(["size_mismatch: an object 1.16 x the block's size"]), other_object_frames=3
    )
    results = [w.process(_pink_frame(i, [BIG, SMALL]), PANDA_Q_READY, i / 30) for i in range(4)]
    assert [r.blob.area_px for r in results] == [8000, 8000, 4800, 4800]
    assert [r.blob_excluded for r in results] == [False, False, True, False]
    assert "excluded: the estimator judged it another object on 3 frames" in results[2].note
    # a reason that does not say "another object" never excludes
    w = _blob_worker(ReasonEstimator(["partial_mask: silhouette IoU 0.8"]), other_object_frames=3)
    results = [w.process(_pink_frame(i, [BIG, SMALL]), PANDA_Q_READY, i / 30) for i in range(5)]
    assert {r.blob.area_px for r in results} == {8000} and not any(r.blob_excluded for r in results)


def test_an_excluded_blob_with_none_left_in_view_recalls_the_other_one_seen():
    w = _blob_worker(
        ReasonEstimator(["size_mismatch: an object 1.16 x the block's size"]), other_object_frames=2
    )
    first = w.process(_pink_frame(0, [BIG, SMALL]), PANDA_Q_READY, 0.0)
    assert first.other_blobs == 1
    r = w.process(_pink_frame(1, [BIG]), PANDA_Q_READY, 1 / 30)  # SMALL left the view
    assert r.blob_excluded and r.blob is None
    assert r.recalled is not None and r.recalled.blob.area_px == 4800
    assert "none in view, heading for the one last seen" in r.note


def test_a_requested_exclusion_drops_the_estimate_and_the_blob_on_that_line_of_sight():
    kin = PandaKinematics()
    T_c_o = make_T(np.diag([1.0, -1.0, -1.0]), [-0.11, -0.0, 0.5])
    w = _blob_worker(ListEstimator([T_c_o] * 4))
    r0 = w.process(_pink_frame(0, [BIG, SMALL]), PANDA_Q_READY, 0.0)
    assert r0.fused and r0.blob.area_px == 8000
    # the control side found the goal of the estimate unreachable: the estimate's centre is on BIG's
    # line of sight (u = 149.5 px at 0.5 m), farther than BIG's depth says
    T_b_c = kin.fk(PANDA_Q_READY) @ X
    p = (T_b_c @ np.array([(149.5 - 319.5) / 600 * 0.5, (239.5 - 239.5) / 600 * 0.5, 0.5, 1.0]))[:3]
    w.request_exclusion("outside_workspace: scripted", p)
    r1 = w.process(_pink_frame(1, [BIG, SMALL]), PANDA_Q_READY, 1 / 30)
    assert r1.blob_excluded and r1.blob.area_px == 4800
    assert r1.status == "partial" and "excluded_object" in r1.reason and "excluded" in r1.note
    assert w.state is Acquisition.INIT
    # later poses of that object (the estimator fits it again) are not fused
    r2 = w.process(_pink_frame(2, [BIG, SMALL]), PANDA_Q_READY, 2 / 30)
    assert not r2.fused and "excluded_object" in r2.reason
