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
    acq = stage(handover_frames=2, blend_s=0.4)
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
