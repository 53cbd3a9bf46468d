"""The image-based acquisition stage (servo_app.control.acquisition) and the convergence hysteresis
(servo_app.control.supervision.ConvergenceMonitor): state machines and twists, no devices."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from servo_app.control.acquisition import (
    AcquisitionParams,
    AcquisitionPhase,
    CameraModel,
    ImageAcquisition,
    smoothstep,
)
from servo_app.control.supervision import ConvergenceMonitor, ConvergenceParams
from servo_app.perception.types import BlobObservation

CAM = CameraModel(600.0, 600.0, 320.0, 240.0)
SIZE = (0.08, 0.05, 0.04)
Z_DES = 0.3


def blob(u=320.0, v=240.0, area=8000, border=False, depth=float("nan")) -> BlobObservation:
    return BlobObservation(u, v, area, (0, 0, 10, 10), border, depth, 640, 480)


def stage(**params) -> ImageAcquisition:
    return ImageAcquisition(AcquisitionParams(**params), SIZE, Z_DES)


def test_point_from_blob_uses_depth_behind_the_face_else_the_area():
    acq = stage()
    p, z = acq.point_from_blob(blob(depth=0.28), CAM, np.eye(4))
    assert z == pytest.approx(0.28 + 0.02) and np.allclose(p, [0, 0, 0.30])
    # without depth: the range at which the largest face (0.08 x 0.05 m) covers the blob's area
    area = 600.0 * 600.0 * 0.004 / 0.3**2
    p, z = acq.point_from_blob(blob(u=380.0, area=int(area)), CAM, np.eye(4))
    assert z == pytest.approx(0.3, rel=1e-3) and p[0] == pytest.approx(0.3 * 60 / 600, rel=1e-3)
    # in the base frame: the camera pose carries the point
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.5]
    p, _ = acq.point_from_blob(blob(depth=0.28), CAM, T)
    assert np.allclose(p, [0.1, 0.2, 0.8])


def test_twist_centres_the_block_sets_its_range_and_respects_the_caps():
    acq = stage(smooth_start_s=0.0, v_max=0.15, omega_max=0.5)
    acq.observe(0.0, blob(depth=Z_DES - 0.02), CAM, np.eye(4), pose_ok=False)
    assert acq.phase is AcquisitionPhase.IMAGE
    assert np.allclose(acq.twist(np.eye(4), 0.1), 0.0)  # already at the desired view
    # block to the right (+x) and too close: move right, back off, turn towards +x (ω_y > 0)
    acq.observe(0.1, blob(u=500.0, depth=0.12), CAM, np.eye(4), pose_ok=False)
    v = acq.twist(np.eye(4), 0.2)
    assert v[0] > 0 and v[2] < 0 and v[4] > 0 and abs(v[3]) < 1e-12
    assert np.linalg.norm(v[:3]) <= 0.15 + 1e-12 and np.linalg.norm(v[3:]) <= 0.5 + 1e-12
    # the point stays put in the base frame: once the camera has moved there, nothing left to do
    T = np.eye(4)
    T[:3, 3] = acq.p_base - np.array([0.0, 0.0, Z_DES])
    assert np.allclose(acq.twist(T, 0.3), 0.0, atol=1e-12)


def test_smooth_start_makes_the_first_twist_zero():
    acq = stage(smooth_start_s=0.1)
    acq.observe(0.0, blob(u=500.0, depth=0.2), CAM, np.eye(4), pose_ok=False)
    assert np.allclose(acq.twist(np.eye(4), 1.0), 0.0)
    assert np.linalg.norm(acq.twist(np.eye(4), 1.05)) > 0


def test_phases_image_then_handover_only_in_view_centred_at_range_then_law():
    acq = stage(handover_frames=2, blend_s=0.4, blob_gate_m=0.0)  # these blobs jump about the image
    kinds = [k for k, _ in acq.observe(0.0, blob(u=630, border=True, depth=0.15), CAM, np.eye(4), False)]
    assert kinds == ["acquiring"] and acq.phase is AcquisitionPhase.IMAGE
    # a pose while the block is still cut by the border, off-centre or at the wrong range: no hand-over
    for k, b in enumerate([blob(border=True, depth=0.28), blob(u=600, depth=0.28), blob(depth=0.12)] * 2):
        assert acq.observe(0.1 + 0.03 * k, b, CAM, np.eye(4), True) == []
    assert acq.phase is AcquisitionPhase.IMAGE and acq.law_weight(1.0) == 0.0
    assert acq.observe(1.0, blob(depth=0.28), CAM, np.eye(4), True) == []  # 1 of 2 frames
    kinds = [k for k, _ in acq.observe(1.03, blob(depth=0.28), CAM, np.eye(4), True)]
    assert kinds == ["handover"] and acq.phase is AcquisitionPhase.HANDOVER and acq.handed_over
    # the law's share rises smoothly from 0 to 1 over blend_s, then the law alone drives
    ts = np.linspace(1.03, 1.43, 401)
    w = np.array([acq.law_weight(t) for t in ts])
    assert w[0] == 0.0 and w[-1] == pytest.approx(1.0) and np.all(np.diff(w) >= 0)
    assert np.max(np.diff(w)) < 0.01  # no step: at most 1.5/400 per step of blend_s/400
    assert acq.advance(1.2) == []
    assert [k for k, _ in acq.advance(1.44)] == ["acquired"] and acq.phase is AcquisitionPhase.LAW


def test_whole_block_in_view_on_the_first_frame_goes_straight_to_the_law():
    acq = stage(handover_frames=1)
    kinds = [k for k, _ in acq.observe(0.0, blob(depth=0.28), CAM, np.eye(4), True)]
    assert kinds == ["acquired"] and acq.phase is AcquisitionPhase.LAW and not acq.handed_over


def test_after_the_handover_a_lost_pose_goes_back_only_when_asked():
    acq = stage(handover_frames=1, blend_s=0.0)
    acq.observe(0.0, blob(border=True, depth=0.2), CAM, np.eye(4), False)
    acq.observe(0.1, blob(depth=0.28), CAM, np.eye(4), True)
    acq.advance(0.1)
    assert acq.phase is AcquisitionPhase.LAW
    for k in range(10):
        acq.observe(0.2 + k * 0.03, blob(border=True), CAM, np.eye(4), False)
    assert acq.phase is AcquisitionPhase.LAW  # reacquire_frames = 0: the loop's lost hold decides
    acq = stage(handover_frames=1, blend_s=0.0, reacquire_frames=3)
    acq.observe(0.0, blob(depth=0.28), CAM, np.eye(4), True)
    notes = [acq.observe(0.1 + k * 0.03, blob(border=True), CAM, np.eye(4), False) for k in range(3)]
    assert notes[:2] == [[], []] and notes[2][0][0] == "acquiring" and acq.phase is AcquisitionPhase.IMAGE


def test_smoothstep_and_params_validation():
    assert smoothstep(-1) == 0 and smoothstep(0.5) == 0.5 and smoothstep(2) == 1
    with pytest.raises(ValidationError):
        AcquisitionParams(gain=-1.0)
    with pytest.raises(ValueError, match="in front"):
        ImageAcquisition(AcquisitionParams(), SIZE, 0.0)


# -- convergence hysteresis -------------------------------------------------------------------------
def err(t_m: float, r_rad: float = 0.0) -> np.ndarray:
    return np.array([t_m, 0, 0, r_rad, 0, 0])


def test_convergence_enters_below_the_tighter_threshold_on_the_filtered_error():
    p = ConvergenceParams(translation_tol_m=1e-3, settle_frames=3, window_frames=4, enter_fraction=0.5)
    m = ConvergenceMonitor(p)
    # below the tolerance but above enter_fraction x tolerance: never converged
    assert [m.update(err(0.8e-3), k * 0.03) for k in range(20)] == [""] * 20 and not m.converged
    m.reset()
    # the window must fill, then settle_frames frames within 0.5 mm: converged on the 6th frame
    out = [m.update(err(0.4e-3), k * 0.03) for k in range(6)]
    assert out == ["", "", "", "", "", "entered"] and m.converged and m.since == pytest.approx(0.09)


def test_convergence_averages_noise_and_leaves_only_beyond_the_exit_threshold():
    p = ConvergenceParams(
        translation_tol_m=1e-3, settle_frames=2, window_frames=4, enter_fraction=0.5, exit_fraction=1.0
    )
    m = ConvergenceMonitor(p)
    # alternating +-0.9 mm averages to 0 over the window: the filter, not a single frame, decides
    for k in range(6):
        m.update(err(0.9e-3 if k % 2 else -0.9e-3), k * 0.03)
    assert m.converged and m.filtered[0] < 1e-12
    m = ConvergenceMonitor(p)
    for k in range(6):
        m.update(err(0.2e-3), k * 0.03)
    assert m.converged
    assert m.update(err(1.5e-3), 1.0) == ""  # mean (0.2*3 + 1.5)/4 = 0.525 mm: inside the exit band
    assert m.converged
    assert m.update(err(3e-3), 1.03) == "left" and not m.converged  # mean 1.23 mm > 1 mm
    # a bad frame (NaN) resets everything
    m.update(err(math.nan), 1.06)
    assert not m.converged and math.isnan(m.filtered[0])


def test_convergence_params_hysteresis_must_not_be_inverted():
    with pytest.raises(ValidationError, match="exit_fraction"):
        ConvergenceParams(enter_fraction=0.8, exit_fraction=0.5)


def test_a_blob_confirms_the_estimate_only_after_the_handover_near_its_projection_and_when_asked():
    T_obj = np.eye(4)
    T_obj[:3, 3] = [0.0, 0.0, 0.3]  # the estimate: the block centre 0.3 m ahead of the camera
    off = stage().confirms(blob(depth=0.28), CAM, np.eye(4), T_obj)
    assert not off  # confirm_px = 0 (default): a lost pose holds as without acquisition
    acq = stage(confirm_px=30.0, confirm_frames=2, handover_frames=1, blend_s=0.0)
    assert not acq.confirms(blob(depth=0.28), CAM, np.eye(4), T_obj)  # not handed over yet
    acq.observe(0.0, blob(depth=0.28), CAM, np.eye(4), True)
    assert acq.phase is AcquisitionPhase.LAW
    assert acq.confirms(blob(u=340.0, depth=0.28), CAM, np.eye(4), T_obj)  # 20 px from the projection
    assert not acq.confirms(blob(u=360.0, depth=0.28), CAM, np.eye(4), T_obj)  # 40 px
    assert not acq.confirms(blob(depth=0.15), CAM, np.eye(4), T_obj)  # the range disagrees
    for k in range(3):  # at most confirm_frames frames without a pose
        acq.observe(0.1 + 0.03 * k, blob(depth=0.28), CAM, np.eye(4), False)
    assert not acq.confirms(blob(depth=0.28), CAM, np.eye(4), T_obj)


# -- the view axis: the image phase ends at the desired view, not wherever it first saw the block ----------
def _down(tilt_deg: float = 0.0) -> np.ndarray:
    """A camera pose (4x4, base frame) looking straight down (optical axis -z), tilted by ``tilt_deg``
    about its own x axis, 0.3 m above the origin."""
    from drivers.transforms import R_from_thetau

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ R_from_thetau([math.radians(tilt_deg), 0.0, 0.0])
    T[:3, 3] = [0.0, 0.0, Z_DES]
    return T


def _drive(acq: ImageAcquisition, T: np.ndarray, seconds: float, dt: float = 0.01) -> np.ndarray:
    """Move a free-flying camera with the image phase's twist (camera frame) for ``seconds``."""
    from drivers.transforms import exp6

    for k in range(int(seconds / dt)):
        T = T @ exp6(acq.twist(T, k * dt) * dt)
    return T


def test_the_image_phase_turns_the_optical_axis_towards_the_view_axis_around_the_block():
    # the block centred at the desired range, but seen 30 deg off the vertical: without the view axis
    # nothing moves (the old equilibrium: an oblique view); with it the camera circles the block to
    # look straight down at it, the block staying centred at Z*
    T_tilted = _down(30.0)
    for view_axis in (None, (0.0, 0.0, -1.0)):
        acq = stage(smooth_start_s=0.0, view_axis=view_axis, view_ramp_s=0.5)
        acq.observe(0.0, blob(depth=Z_DES - 0.02), CAM, T_tilted, pose_ok=False)
        p_block = acq.p_base
        assert acq.view_clear
        assert np.allclose(acq.twist(T_tilted, 0.0), 0.0, atol=1e-12)  # the view term fades in from 0
        w1 = acq.twist(T_tilted, 1.0)
        if view_axis is None:
            assert np.allclose(w1, 0.0, atol=1e-12)
            continue
        assert abs(w1[3]) > 0.3 and np.allclose(w1[:3], 0.0, atol=1e-12)  # turns about the camera x axis
        assert acq.view_weight == 1.0
        T = _drive(acq, T_tilted, 8.0)
        assert math.degrees(math.acos(min(1.0, -T[2, 2]))) < 0.5  # the optical axis is the view axis
        p_cam = np.linalg.solve(T, np.append(p_block, 1.0))[:3]
        np.testing.assert_allclose(p_cam, [0.0, 0.0, Z_DES], atol=2e-3)  # and the block centred at Z*
        assert np.linalg.norm(acq.twist(T, 9.0)) < 1e-2


def test_the_view_term_waits_for_the_whole_block_at_a_safe_range_and_ramps_continuously():
    T = _down(30.0)
    acq = stage(smooth_start_s=0.0, view_ramp_s=0.5, min_range_m=0.22)
    acq.observe(0.0, blob(depth=0.15, border=True), CAM, T, pose_ok=False)  # cut by the border, too near
    assert not acq.view_clear
    acq.twist(T, 0.0)
    acq.twist(T, 1.0)
    assert acq.view_weight == 0.0  # only the centring and backing-off terms act
    acq.observe(1.0, blob(depth=0.15), CAM, T, pose_ok=False)  # in view, still too near
    assert not acq.view_clear
    acq.twist(T, 1.1)
    assert acq.view_weight == 0.0
    acq.observe(1.1, blob(depth=Z_DES - 0.02), CAM, T, pose_ok=False)
    weights = []
    for k in range(11):
        acq.twist(T, 1.1 + 0.05 * k)
        weights.append(acq.view_weight)
    np.testing.assert_allclose(weights, np.linspace(0.0, 1.0, 11), atol=1e-9)  # 0 -> 1 over 0.5 s
    acq.observe(1.7, blob(depth=Z_DES - 0.02, border=True), CAM, T, pose_ok=False)  # out of view again
    acq.twist(T, 1.8)
    assert acq.view_weight == pytest.approx(0.6)  # 0.2 s since the last step: fades out at the same rate


def test_view_axis_is_normalised_and_must_be_a_direction():
    assert AcquisitionParams(view_axis=(0.0, 0.0, -2.0)).view_axis == (0.0, 0.0, -1.0)
    assert AcquisitionParams(view_axis=None).view_axis is None
    with pytest.raises(ValidationError, match="non-zero"):
        AcquisitionParams(view_axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValidationError):
        AcquisitionParams(view_gain=-1.0)


def test_a_pose_before_the_handover_is_trusted_to_end_the_run_only_from_near_the_desired_range():
    acq = stage(range_tol_m=0.06)
    assert acq.trusts_range(0.2) and acq.trusts_range(Z_DES + 0.06)
    assert not acq.trusts_range(Z_DES + 0.07) and not acq.trusts_range(0.97) and not acq.trusts_range(-0.1)


def test_a_blob_cut_by_the_border_without_depth_is_never_approached():
    # the area of a cut blob is only part of the face: its area range is too far, so moving in on it
    # could drive the camera into a block that is in fact near; it is centred, never approached
    far_cut = blob(u=630.0, area=500, border=True)  # area range sqrt(600*600*0.004/500) = 1.7 m
    acq = stage(smooth_start_s=0.0, view_axis=None)
    acq.observe(0.0, far_cut, CAM, np.eye(4), pose_ok=False)
    assert acq.range_overestimated
    v = acq.twist(np.eye(4), 0.1)
    assert v[2] == 0.0 and v[0] > 0  # no approach along the optical axis; centring goes on
    acq.observe(0.1, blob(u=630.0, area=500, border=True, depth=1.7), CAM, np.eye(4), pose_ok=False)
    assert not acq.range_overestimated and acq.twist(np.eye(4), 0.2)[2] > 0  # a measured range is
    acq.observe(0.2, blob(area=500), CAM, np.eye(4), pose_ok=False)  # the whole blob: its area is
    assert not acq.range_overestimated and acq.twist(np.eye(4), 0.3)[2] > 0
    near_cut = blob(u=630.0, area=60000, border=True)  # area range 0.19 m < Z*: backing off is allowed
    acq.observe(0.3, near_cut, CAM, np.eye(4), pose_ok=False)
    assert acq.twist(np.eye(4), 0.4)[2] < 0


def test_a_blob_of_another_object_of_the_blocks_colour_is_ignored_for_a_while():
    acq = stage(smooth_start_s=0.0, blob_gate_m=0.1, blob_gate_frames=3)
    acq.observe(0.0, blob(depth=0.28), CAM, np.eye(4), pose_ok=False)  # the block, 0.3 m ahead
    p_block = acq.p_base.copy()
    other = blob(u=620.0, depth=0.28)  # a pink cube 0.15 m to the side came into view
    kinds = [[k for k, _ in acq.observe(0.03 * (k + 1), other, CAM, np.eye(4), False)] for k in range(3)]
    assert kinds == [["note"], [], []] and acq.n_ignored == 3
    assert np.allclose(acq.p_base, p_block) and not acq.in_view  # the image phase keeps the block's point
    kinds = [k for k, _ in acq.observe(0.12, other, CAM, np.eye(4), False)]
    assert kinds == ["note"] and not np.allclose(acq.p_base, p_block)  # then the blob is taken
    # a blob near the block's ray (the block a little off, a cut blob's centroid) is the block
    acq = stage(blob_gate_m=0.1)
    acq.observe(0.0, blob(depth=0.28), CAM, np.eye(4), pose_ok=False)
    acq.observe(0.03, blob(u=400.0, depth=0.28), CAM, np.eye(4), pose_ok=False)  # 40 mm off
    assert acq.n_ignored == 0 and acq.p_base[0] > 0.03
    off = stage(blob_gate_m=0.0)  # the gate off
    off.observe(0.0, blob(depth=0.28), CAM, np.eye(4), pose_ok=False)
    off.observe(0.03, other, CAM, np.eye(4), pose_ok=False)
    assert off.n_ignored == 0


def test_after_an_exclusion_the_image_phase_heads_for_the_recalled_blob_for_recall_frames():
    acq = stage(recall_frames=3, smooth_start_s=0.0, view_axis=None)
    acq.observe(0.0, blob(u=600.0, depth=0.28), CAM, np.eye(4), pose_ok=False)  # another object, right
    assert acq.phase is AcquisitionPhase.IMAGE
    # it was excluded; the block was last seen on the left, cut by the border, without depth
    seen = blob(u=20.0, area=2000, border=True)
    acq.forget_point(seen, CAM, np.eye(4))
    assert acq.recalling and acq.range_overestimated
    p_expected, _ = acq.point_from_blob(seen, CAM, np.eye(4))
    np.testing.assert_allclose(acq.p_base, p_expected)
    v = acq.twist(np.eye(4), 1.0)
    assert v[0] < 0 and v[2] <= 0.0  # towards the left, never closer on an area's upper-bound range
    for k in range(3):  # frames without a blob use up the recall
        assert acq.recalling
        acq.observe(0.1 + k / 30, None, CAM, np.eye(4), pose_ok=False)
    assert not acq.recalling
    # without a recalled blob the point is dropped: no twist until a blob is seen
    acq.forget_point()
    assert acq.p_base is None and not acq.recalling
    np.testing.assert_array_equal(acq.twist(np.eye(4), 2.0), np.zeros(6))
