"""Target estimate: constant-velocity Kalman filter on T_base_object, feedback-only hold, feed-forward."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.transforms import R_from_thetau, exp6, invert, make_T, pose_error
from servo_app.control import box_symmetry_group
from servo_app.control.target_filter import (
    ConstantVelocityFilter,
    FilterParams,
    LastMeasurement,
    camera_twist_following,
)

T0 = make_T(R_from_thetau([0.1, -0.2, 0.3]), [0.45, 0.05, 0.1])


def noisy(T, rng, sig_t=3e-4, sig_r=2e-3):
    return T @ make_T(R_from_thetau(rng.normal(0, sig_r, 3)), rng.normal(0, sig_t, 3))  # object frame


def test_static_target_is_averaged_below_the_measurement_noise():
    rng = np.random.default_rng(0)
    f = ConstantVelocityFilter()
    errs, raw = [], []
    for k in range(90):
        z = noisy(T0, rng)
        f.update(z, k / 30)
        if k > 30:
            errs.append(pose_error(f.predict(k / 30).T_base_object, T0))
            raw.append(pose_error(z, T0))
    e, r = np.array(errs).mean(axis=0), np.array(raw).mean(axis=0)
    assert e[0] < 0.8 * r[0] and e[1] < 0.5 * r[1], (e, r)
    est = f.predict(3.0)
    assert np.linalg.norm(est.v) < 1e-2 and np.linalg.norm(est.omega) < 2e-2  # ~zero velocity


def test_constant_velocity_is_estimated_and_extrapolated():
    rng = np.random.default_rng(1)
    v = np.array([0.0, 0.05, 0.0])
    f = ConstantVelocityFilter()
    for k in range(120):
        T = T0.copy()
        T[:3, 3] += v * k / 30
        f.update(noisy(T, rng), k / 30)
    est = f.predict(4.0 + 0.03)
    np.testing.assert_allclose(est.v, v, atol=5e-3)
    truth = T0.copy()
    truth[:3, 3] += v * (4.0 + 0.03)
    assert pose_error(est.T_base_object, truth)[0] < 1.5e-3
    assert pose_error(est.at(4.2), est.T_base_object)[0] == pytest.approx(0.05 * (4.2 - 4.03), rel=0.1)


def test_rotation_rate_is_estimated():
    w = np.array([0.0, 0.0, 0.3])
    f = ConstantVelocityFilter(FilterParams(alpha_psd=0.1))
    for k in range(90):
        T = T0.copy()
        T[:3, :3] = R_from_thetau(w * k / 30) @ T0[:3, :3]
        f.update(T, k / 30)
    np.testing.assert_allclose(f.predict(3.0).omega, w, atol=1e-2)


def test_symmetric_flip_of_the_measurement_is_relabelled():
    group = box_symmetry_group((0.08, 0.05, 0.04))
    f = ConstantVelocityFilter(symmetry_group=group)
    f.update(T0, 0.0)
    flipped = T0.copy()
    flipped[:3, :3] = flipped[:3, :3] @ group[1]  # 180 deg about an object axis: same observation
    f.update(flipped, 1 / 30)
    assert pose_error(f.predict(1 / 30).T_base_object, T0)[1] < 1e-6


def test_out_of_order_measurement_is_ignored():
    f = ConstantVelocityFilter()
    f.update(T0, 1.0)
    assert f.update(T0, 0.5) is False
    assert f.n_updates == 1


def test_predict_before_any_measurement_raises():
    with pytest.raises(RuntimeError):
        ConstantVelocityFilter().predict(0.0)
    with pytest.raises(RuntimeError):
        LastMeasurement().predict(0.0)


def test_feedback_only_holds_the_last_measurement():
    f = LastMeasurement()
    T1 = T0.copy()
    T1[0, 3] += 0.01
    f.update(T0, 0.0)
    f.update(T1, 0.1)
    est = f.predict(5.0)
    np.testing.assert_array_equal(est.T_base_object, T1)
    assert not est.v.any() and not est.omega.any() and est.age == pytest.approx(4.9)


def test_invalid_measurement_is_rejected():
    f = ConstantVelocityFilter()
    bad = T0.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        f.update(bad, 0.0)


def test_feed_forward_twist_keeps_the_relative_pose_constant():
    T_b_c = make_T(R_from_thetau([2.9, 0.1, 0.2]), [0.4, 0.0, 0.45])
    v, w = np.array([0.02, 0.05, 0.0]), np.array([0.0, 0.1, 0.3])
    tw = camera_twist_following(T_b_c, T0, v, w)
    dt = 1e-4
    T_b_o_next = T0.copy()
    T_b_o_next[:3, :3] = R_from_thetau(w * dt) @ T0[:3, :3]
    T_b_o_next[:3, 3] += v * dt
    T_b_c_next = T_b_c @ exp6(tw * dt)  # twist in the camera frame
    np.testing.assert_allclose(invert(T_b_c_next) @ T_b_o_next, invert(T_b_c) @ T0, atol=1e-7)


def test_outlier_gate_rejects_one_outlier_then_gives_in():
    rng = np.random.default_rng(2)
    f = ConstantVelocityFilter(FilterParams(gate_sigma=5.0, max_rejections=1))
    for k in range(30):
        f.update(noisy(T0, rng), k / 30)
    bad = T0 @ make_T(R_from_thetau([0.0, 0.0, 0.04]), [0.0, 0.0, 0.0])  # 2.3 deg: far outside the spread
    before = f.predict(1.0).T_base_object
    assert f.update(bad, 1.0) is False and f.last_outcome == "outlier" and f.n_rejected == 1
    np.testing.assert_array_equal(f.predict(1.0).T_base_object, before)  # state untouched
    assert f.update(bad, 1.0 + 1 / 30) is True and f.last_outcome == "fused"  # a second one is taken
    assert f.update(noisy(T0, rng), 1.1) in (True, False)
    off = ConstantVelocityFilter()  # gate off by default
    off.update(T0, 0.0)
    assert off.update(bad, 0.1) is True
