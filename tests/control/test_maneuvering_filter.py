"""The IMM target filter (servo_app.control.target_filter.ManeuveringTargetFilter): it tracks a
reversal of the target with a bounded lag where the constant-velocity filter lags, keeps the CV
filter's behaviour on a static or cruising target, and its estimate extrapolates the acceleration
only over a bounded horizon. Synthetic measurements, times on a simulated clock (no wall clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.transforms import R_from_thetau, make_T, pose_error
from servo_app.control import box_symmetry_group
from servo_app.control.target_filter import (
    ConstantVelocityFilter,
    FilterParams,
    ManeuveringTargetFilter,
    TargetEstimate,
    make_filter,
)

T0 = make_T(R_from_thetau([0.1, -0.2, 0.3]), [0.45, 0.05, 0.1])
RATE = 30.0  # measurements per second
SIGMA_T, SIGMA_R = 2.5e-4, 1.5e-3  # measurement noise (m, rad), about the RGB-D estimator's


def noisy(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``T`` with Gaussian noise in the object frame (SIGMA_T m, SIGMA_R rad per axis)."""
    return T @ make_T(R_from_thetau(rng.normal(0, SIGMA_R, 3)), rng.normal(0, SIGMA_T, 3))


def shuttle(t: float, speed: float = 0.1, accel: float = 0.25, cruise_s: float = 2.0) -> tuple[float, ...]:
    """(position m, velocity m/s, acceleration m/s²) along a line: cruise at ``+speed`` for
    ``cruise_s``, then a reversal -- a raised-cosine stop and start of peak ``accel`` (each ramp
    ``speed·π/(2·accel)`` s, like the simulated AGV's turnarounds) -- then cruise at ``-speed``."""
    ramp = speed * math.pi / (2.0 * accel)
    if t < cruise_s:
        return speed * t, speed, 0.0
    x0 = speed * cruise_s
    tau = t - cruise_s
    if tau < ramp:  # stopping: v = speed (1 + cos(π τ / ramp)) / 2
        w = math.pi / ramp
        v = 0.5 * speed * (1.0 + math.cos(w * tau))
        x = x0 + 0.5 * speed * (tau + math.sin(w * tau) / w)
        return x, v, -0.5 * speed * w * math.sin(w * tau)
    x1 = x0 + 0.5 * speed * ramp
    tau -= ramp
    if tau < ramp:  # starting the other way: v = -speed (1 - cos(π τ / ramp)) / 2
        w = math.pi / ramp
        v = -0.5 * speed * (1.0 - math.cos(w * tau))
        x = x1 - 0.5 * speed * (tau - math.sin(w * tau) / w)
        return x, v, -0.5 * speed * w * math.sin(w * tau)
    tau -= ramp
    return x1 - 0.5 * speed * ramp - speed * tau, -speed, 0.0


#: Latency of the estimate the servo uses: it extrapolates the newest estimate by 30-63 ms (s).
AHEAD = 0.05
#: The reversal (two ramps of 0.63 s from t = 2 s) and 0.5 s after it (s).
TURN = (2.0, 2.0 + 2 * 0.63 + 0.5)


def track(f, duration: float = 6.0, seed: int = 0) -> dict[str, np.ndarray]:
    """Feed ``f`` noisy measurements of the shuttling target (along base y) at RATE; per frame the
    error of the estimate extrapolated AHEAD s, as the servo uses it: position (m) and velocity
    (m/s, along the motion), and the velocity estimate at the frame itself."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[float]] = {"t": [], "p_err": [], "v_err": [], "v_est": []}
    for k in range(int(duration * RATE)):
        t = k / RATE
        x, _, _ = shuttle(t)
        T = T0.copy()
        T[1, 3] += x
        f.update(noisy(T, rng), t)
        est = f.predict(t)
        x_ahead, v_ahead, _ = shuttle(t + AHEAD)
        out["t"].append(t)
        out["p_err"].append(abs(float(est.at(t + AHEAD)[1, 3]) - (T0[1, 3] + x_ahead)))
        out["v_err"].append(abs(float(est.twist_at(t + AHEAD)[0][1]) - v_ahead))
        out["v_est"].append(float(est.v[1]))
    return {k: np.asarray(v) for k, v in out.items()}


def test_a_reversal_is_tracked_with_a_bounded_lag_where_the_cv_filter_lags() -> None:
    p_imm, p_cv, v_imm, v_cv, v_max, p_max = [], [], [], [], [], []
    for seed in range(3):
        imm, cv = track(ManeuveringTargetFilter(), seed=seed), track(ConstantVelocityFilter(), seed=seed)
        turn = (imm["t"] >= TURN[0]) & (imm["t"] <= TURN[1])
        p_imm.append(imm["p_err"][turn].mean())
        p_cv.append(cv["p_err"][turn].mean())
        v_imm.append(imm["v_err"][turn].mean())
        v_cv.append(cv["v_err"][turn].mean())
        v_max.append(imm["v_err"][turn].max())
        p_max.append(imm["p_err"][turn].max())
        # once it cruises the other way the estimate has turned: the lag is bounded in time
        np.testing.assert_allclose(imm["v_est"][imm["t"] > TURN[1]], -0.1, atol=0.01)
    # what the servo follows through the reversal (the CV filter: ~ 0.75 mm and 13 mm/s on average)
    assert np.mean(p_imm) < 0.75 * np.mean(p_cv), (p_imm, p_cv)
    assert np.mean(v_imm) < 0.75 * np.mean(v_cv), (v_imm, v_cv)
    assert max(v_max) < 0.035 and max(p_max) < 2.5e-3, (v_max, p_max)


def test_the_acceleration_model_takes_over_in_the_manoeuvre_only() -> None:
    f = ManeuveringTargetFilter()
    rng = np.random.default_rng(3)
    p_cruise, p_turn = [], []
    for k in range(int(6.0 * RATE)):
        t = k / RATE
        x, _, a = shuttle(t)
        T = T0.copy()
        T[1, 3] += x
        f.update(noisy(T, rng), t)
        (p_cruise if abs(a) < 1e-9 and t > 1.0 else p_turn if abs(a) > 0.2 else []).append(
            f.maneuver_probability[0]
        )
    assert np.mean(p_cruise) < 0.15 and np.mean(p_turn) > 0.4, (np.mean(p_cruise), np.mean(p_turn))


def test_a_static_target_is_averaged_below_the_measurement_noise_with_no_acceleration() -> None:
    rng = np.random.default_rng(0)
    f = ManeuveringTargetFilter()
    errs, raw = [], []
    for k in range(90):
        z = noisy(T0, rng)
        f.update(z, k / RATE)
        if k > 30:
            errs.append(pose_error(f.predict(k / RATE).T_base_object, T0))
            raw.append(pose_error(z, T0))
    e, r = np.array(errs).mean(axis=0), np.array(raw).mean(axis=0)
    assert e[0] < 0.8 * r[0] and e[1] < 0.5 * r[1], (e, r)
    est = f.predict(3.0)
    assert np.linalg.norm(est.v) < 5e-3 and np.linalg.norm(est.omega) < 2e-2
    assert np.linalg.norm(est.a) < 0.05


def test_constant_velocity_and_rotation_rate_are_estimated_and_extrapolated() -> None:
    rng = np.random.default_rng(1)
    v, w = np.array([0.0, 0.05, 0.0]), np.array([0.0, 0.0, 0.3])
    f = ManeuveringTargetFilter()
    for k in range(120):
        T = T0.copy()
        T[:3, :3] = R_from_thetau(w * k / RATE) @ T0[:3, :3]
        T[:3, 3] += v * k / RATE
        f.update(noisy(T, rng), k / RATE)
    est = f.predict(4.0 + 0.03)
    np.testing.assert_allclose(est.v, v, atol=5e-3)
    np.testing.assert_allclose(est.omega, w, atol=2e-2)
    truth = T0.copy()
    truth[:3, :3] = R_from_thetau(w * 4.03) @ T0[:3, :3]
    truth[:3, 3] += v * 4.03
    dt, dr = pose_error(est.T_base_object, truth)
    assert dt < 1e-3 and dr < 5e-3, (dt, dr)


def test_the_acceleration_is_extrapolated_only_over_its_horizon() -> None:
    est = TargetEstimate(
        np.eye(4),
        np.array([0.1, 0.0, 0.0]),
        np.zeros(3),
        1.0,
        1.0,
        a=np.array([-0.2, 0.0, 0.0]),
        alpha=np.array([0.0, 0.0, 1.0]),
        accel_horizon_s=0.1,
    )
    assert est.at(1.05)[0, 3] == pytest.approx(0.1 * 0.05 - 0.1 * 0.05**2)
    # beyond the horizon the velocity reached at it is held: v(0.1) = 0.08 m/s
    assert est.at(1.3)[0, 3] == pytest.approx(0.1 * 0.3 - 0.2 * (0.1**2 / 2 + 0.1 * 0.2))
    v, w = est.twist_at(1.3)
    np.testing.assert_allclose(v, [0.08, 0.0, 0.0])
    np.testing.assert_allclose(w, [0.0, 0.0, 0.1])
    assert est.twist_at(0.5)[0][0] == pytest.approx(0.1)  # before the estimate: its own twist
    cv = TargetEstimate(np.eye(4), np.array([0.1, 0.0, 0.0]), np.zeros(3), 0.0, 0.0)  # no acceleration
    assert cv.at(1.0)[0, 3] == pytest.approx(0.1) and cv.twist_at(1.0)[0][0] == pytest.approx(0.1)


def test_symmetric_flip_old_measurement_and_outlier_gate() -> None:
    group = box_symmetry_group((0.08, 0.05, 0.04))
    f = ManeuveringTargetFilter(symmetry_group=group)
    f.update(T0, 0.0)
    flipped = T0.copy()
    flipped[:3, :3] = flipped[:3, :3] @ group[1]  # 180 deg about an object axis: same observation
    f.update(flipped, 1 / RATE)
    assert pose_error(f.predict(1 / RATE).T_base_object, T0)[1] < 1e-6
    assert f.update(T0, 0.0) is False and f.last_outcome == "old" and f.n_updates == 2

    rng = np.random.default_rng(2)
    g = ManeuveringTargetFilter(FilterParams(gate_sigma=5.0, max_rejections=1))
    for k in range(30):
        g.update(noisy(T0, rng), k / RATE)
    bad = T0 @ make_T(R_from_thetau([0.0, 0.0, 0.04]), [0.0, 0.0, 0.0])  # 2.3 deg: far outside the spread
    before = g.predict(1.0).T_base_object
    assert g.update(bad, 1.0) is False and g.last_outcome == "outlier" and g.n_rejected == 1
    np.testing.assert_array_equal(g.predict(1.0).T_base_object, before)  # state untouched
    assert g.update(bad, 1.0 + 1 / RATE) is True and g.last_outcome == "fused"  # the next is taken


def test_reset_predict_before_a_measurement_and_the_model_choice() -> None:
    f = ManeuveringTargetFilter()
    with pytest.raises(RuntimeError):
        f.predict(0.0)
    f.reset(T0, 2.0)
    est = f.predict(2.5)
    np.testing.assert_allclose(est.T_base_object, T0, atol=1e-12)  # starts at rest
    assert not est.v.any() and not est.a.any() and est.t_measurement == 2.0
    f.reset()
    assert not f.initialized
    assert isinstance(make_filter(), ManeuveringTargetFilter)
    assert isinstance(make_filter(FilterParams(model="cv")), ConstantVelocityFilter)
    with pytest.raises(ValidationError):
        FilterParams(model="ca")
    with pytest.raises(ValidationError):
        FilterParams(jerk_psd=0.0)


def test_the_orientation_is_constant_velocity_unless_asked_to_manoeuvre() -> None:
    # noise bursts in the orientation (the RGB-D pose while the camera moves fast) are no angular
    # manoeuvre: by default the orientation never enters the acceleration model
    rng = np.random.default_rng(5)
    plain, manoeuvring = (
        ManeuveringTargetFilter(),
        ManeuveringTargetFilter(FilterParams(maneuvering_orientation=True)),
    )
    for k in range(60):
        burst = 8.0 if 20 <= k < 30 else 1.0
        z = T0 @ make_T(R_from_thetau(rng.normal(0, burst * SIGMA_R, 3)), rng.normal(0, SIGMA_T, 3))
        plain.update(z, k / RATE)
        manoeuvring.update(z, k / RATE)
        assert plain.maneuver_probability[1] < 1e-6
        assert np.linalg.norm(plain.predict(k / RATE).alpha) < 1e-6
    assert np.isfinite(plain.predict(2.0).T_base_object).all()
