"""PBVS law: exponential decay at rate λ, L_e, adaptive gain, smooth start, symmetry, θu near π."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.transforms import R_from_thetau, compose, exp6, invert, log6, make_T, thetau_from_R
from servo_app.control.features import interaction_matrix, pose_features
from servo_app.control.gain import Gain
from servo_app.control.pbvs import PBVS, PBVSParams
from servo_app.control.supervision import ConvergenceParams
from servo_app.control.symmetry import box_symmetry_group, choose_desired
from tests.fakes.control_sim import T_CDES_OBJECT, T_OBJECT_CDES, offset_pose, run_law


def _rand_pose(rng: np.random.Generator, t_scale=0.2, max_angle=2.5) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return make_T(R_from_thetau(axis * rng.uniform(0, max_angle)), rng.normal(size=3) * t_scale)


def test_error_decays_exponentially_at_rate_lambda_and_camera_moves_straight():
    lam = 0.8
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=lam, smooth_start_s=0.0))
    t0 = np.array([0.12, -0.08, 0.05])
    T0 = offset_pose(t0, np.radians([15.0, -10.0, 20.0]))
    dt = 1e-3
    ts, et, er, dirs = [], [], [], []
    for t, cmd in run_law(law, T0, 3.0, dt):
        ts.append(t)
        et.append(cmd.translation_error)
        er.append(cmd.rotation_error)
        dirs.append(cmd.features.t / max(cmd.translation_error, 1e-15))
    ts, et, er = np.array(ts), np.array(et), np.array(er)
    for err in (et, er):
        rate = -np.polyfit(ts, np.log(err), 1)[0]
        assert rate == pytest.approx(lam, rel=2e-3)
        np.testing.assert_allclose(err, err[0] * np.exp(-lam * ts), rtol=5e-3)
    # Variant s = (c*t_c, θu): the camera origin moves on a straight line in the desired frame.
    assert np.min(np.array(dirs) @ (t0 / np.linalg.norm(t0))) > 1 - 1e-6


def test_control_law_is_minus_lambda_pinv_L_times_e():
    rng = np.random.default_rng(3)
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=0.7, smooth_start_s=0.0))
    for _ in range(20):
        law.reset()
        T_c_o = invert(compose(T_OBJECT_CDES, _rand_pose(rng)))
        cmd = law.compute(T_c_o, 0.0)
        L = interaction_matrix(cmd.features)
        np.testing.assert_allclose(cmd.v_c, -0.7 * np.linalg.pinv(L) @ cmd.e, atol=1e-9)


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(20):
        T_o_c = compose(T_OBJECT_CDES, _rand_pose(rng, max_angle=3.0))
        V = rng.normal(size=6)
        f0 = pose_features(T_CDES_OBJECT, invert(T_o_c))
        f1 = pose_features(T_CDES_OBJECT, invert(compose(T_o_c, exp6(V * h))))
        f_1 = pose_features(T_CDES_OBJECT, invert(compose(T_o_c, exp6(-V * h))))
        de = (f1.e - f_1.e) / (2 * h)
        np.testing.assert_allclose(de, interaction_matrix(f0) @ V, atol=1e-5)


def test_adaptive_gain_values():
    g = Gain(lambda_0=4.0, lambda_inf=0.4, slope_0=30.0)
    assert g(0.0) == pytest.approx(4.0)
    assert g(1e3) == pytest.approx(0.4)
    # by hand: 3.6·exp(-30·0.1/3.6) + 0.4 = 3.6·0.434598 + 0.4
    assert g(0.1) == pytest.approx(1.964553, abs=1e-5)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, rel=1e-4)
    xs = np.linspace(0, 2, 50)
    assert np.all(np.diff([g(x) for x in xs]) < 0)
    assert Gain(lambda_0=1.0, lambda_inf=1.0, slope_0=5.0)(0.3) == 1.0
    with pytest.raises(ValueError):
        Gain(lambda_0=0.2, lambda_inf=0.4, slope_0=1.0)


def test_adaptive_gain_used_by_law_and_converges_faster_than_its_lambda_inf():
    ad = Gain(lambda_0=2.0, lambda_inf=0.5, slope_0=10.0)
    T0 = offset_pose(np.array([0.1, 0.1, 0.05]), np.radians([10.0, 10.0, 20.0]))
    n_conv = {}
    for name, params in {
        "adaptive": PBVSParams(gain=ad, smooth_start_s=0.0),
        "constant": PBVSParams(gain=0.5, smooth_start_s=0.0),
    }.items():
        law = PBVS(T_CDES_OBJECT, params)
        for k, (_, cmd) in enumerate(run_law(law, T0, 30.0, 1 / 30)):
            if k == 0 and name == "adaptive":
                assert cmd.gain == pytest.approx(ad(float(np.linalg.norm(cmd.e))))
            if ConvergenceParams().met(cmd.translation_error, cmd.rotation_error):
                n_conv[name] = k
                break
    assert n_conv["adaptive"] < 0.7 * n_conv["constant"]


def test_smooth_start_first_command_is_zero_and_ramps():
    tau = 0.2
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=1.0, smooth_start_s=tau))
    raw = PBVS(T_CDES_OBJECT, PBVSParams(gain=1.0, smooth_start_s=0.0))
    T_c_o = invert(offset_pose(np.array([0.1, 0.0, 0.05]), np.radians([0.0, 10.0, 0.0])))
    t_start = 12.5  # arbitrary clock origin
    first = law.compute(T_c_o, t_start)
    assert np.linalg.norm(first.v_c) == 0.0 and first.smooth_factor == 0.0
    ref = raw.compute(T_c_o, t_start).v_c
    assert np.linalg.norm(ref) > 0.05
    factors = [law.compute(T_c_o, t_start + dt).smooth_factor for dt in (0.033, 0.1, tau)]
    assert factors[0] < 0.2
    cmd = law.compute(T_c_o, t_start + 2 * tau)
    np.testing.assert_allclose(cmd.v_c, (1 - math.exp(-2)) * ref, rtol=1e-9)
    factors += [cmd.smooth_factor, law.compute(T_c_o, t_start + 5.0).smooth_factor]
    assert np.all(np.diff(factors) > 0) and factors[-1] == pytest.approx(1.0, abs=1e-9)


def test_convergence_thresholds_default_and_configurable():
    law = PBVS(T_CDES_OBJECT)
    near = invert(offset_pose(np.array([0.0004, 0.0, 0.0]), np.radians([0.0, 0.0, 0.4])))
    far_t = invert(offset_pose(np.array([0.0006, 0.0, 0.0]), np.radians([0.0, 0.0, 0.4])))
    far_r = invert(offset_pose(np.array([0.0004, 0.0, 0.0]), np.radians([0.0, 0.0, 0.6])))
    strict = ConvergenceParams()
    errors = [law.compute(T, t) for T, t in ((near, 0.0), (far_t, 0.1), (far_r, 0.2))]
    assert [strict.met(c.translation_error, c.rotation_error) for c in errors] == [True, False, False]
    loose = ConvergenceParams(translation_tol_m=1e-3, rotation_tol_rad=math.radians(1))
    assert loose.met(errors[2].translation_error, errors[2].rotation_error)


def test_gain_is_one_type_constant_as_the_degenerate_case():
    assert Gain.model_validate(0.7) == Gain(lambda_0=0.7, lambda_inf=0.7, slope_0=0.0)
    assert Gain.constant(0.7).is_constant and Gain.constant(0.7)(123.0) == 0.7
    g = Gain()
    assert not g.is_constant and g(0.0) == pytest.approx(4.0) and g(1e3) == pytest.approx(0.4)
    # evaluated on |e|_2: the law's gain for an error e is g(|e|)
    law = PBVS(T_CDES_OBJECT, PBVSParams(smooth_start_s=0.0))
    cmd = law.compute(invert(offset_pose(np.array([0.03, -0.04, 0.0]), np.radians([5.0, 0.0, 0.0]))), 0.0)
    assert cmd.gain == pytest.approx(g(float(np.linalg.norm(cmd.e))))
    with pytest.raises(ValueError, match="lambda_0 >= lambda_inf"):
        Gain(lambda_0=0.2, lambda_inf=0.4)
    with pytest.raises(ValueError):
        Gain.model_validate("0.5")  # strict: a string is not a gain


def test_box_symmetry_groups():
    for size, n in (((0.08, 0.05, 0.04), 4), ((0.05, 0.05, 0.04), 8), ((0.05, 0.05, 0.05), 24)):
        G = box_symmetry_group(size)
        assert len(G) == n
        np.testing.assert_allclose(G[0], np.eye(3))
        half = np.asarray(size) / 2
        for S in G:
            assert np.linalg.det(S) == pytest.approx(1.0)
            np.testing.assert_allclose(np.abs(S) @ half, half)  # maps the box onto itself
            for S2 in G:  # closed under composition
                assert any(np.allclose(S @ S2, S3) for S3 in G)
    with pytest.raises(ValueError):
        box_symmetry_group((0.1, -0.1, 0.1))


@pytest.mark.parametrize(
    ("size", "yaw_deg", "expected_deg"),
    [((0.08, 0.05, 0.04), 170.0, 180.0), ((0.08, 0.05, 0.04), 30.0, 0.0), ((0.05, 0.05, 0.04), 100.0, 90.0)],
)
def test_symmetry_choice_picks_nearest_equivalent(size, yaw_deg, expected_deg):
    G = box_symmetry_group(size)
    # The camera is yawed (about the optical axis = -object z) relative to the nominal desired pose.
    T_c_o = invert(offset_pose(np.array([0.02, -0.01, 0.03]), np.array([0.0, 0.0, math.radians(yaw_deg)])))
    choice = choose_desired(T_CDES_OBJECT, T_c_o, G)
    S = choice.R_sym
    assert math.degrees(np.linalg.norm(thetau_from_R(S))) == pytest.approx(expected_deg, abs=1e-6)
    # the choice is the minimiser over the whole group of the rotation error
    errs = [pose_features(T_CDES_OBJECT @ make_T(S2.T, np.zeros(3)), T_c_o).rotation_error for S2 in G]
    assert pose_features(choice.T_cdes_object, T_c_o).rotation_error == pytest.approx(min(errs))
    if expected_deg == 0.0:
        assert choice.index == 0 and "nominal" in choice.message
    else:
        assert choice.index != 0 and f"{expected_deg:.0f}° about object" in choice.message


def test_pbvs_with_symmetric_block_avoids_the_flip_and_logs_it():
    G = box_symmetry_group((0.08, 0.05, 0.04))
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=1.0, smooth_start_s=0.0), symmetry_group=G)
    T0 = offset_pose(np.array([0.05, 0.02, 0.0]), np.array([0.0, 0.0, math.radians(160.0)]))
    notes, rot = [], []
    for _, cmd in run_law(law, T0, 8.0, 1 / 30):
        rot.append(cmd.rotation_error)
        if cmd.symmetry:
            notes.append(cmd.symmetry)
    assert math.degrees(rot[0]) == pytest.approx(20.0, abs=1e-6)  # 160° turn avoided: only 20° to go
    assert math.degrees(rot[-1]) < 0.5
    assert len(notes) == 1 and "180° about object +z" in notes[0]


def test_measurement_flip_mid_run_is_relabelled():
    G = box_symmetry_group((0.08, 0.05, 0.04))
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=1.0, smooth_start_s=0.0), symmetry_group=G)
    T_c_o = invert(offset_pose(np.array([0.05, 0.0, 0.0]), np.radians([0.0, 5.0, 10.0])))
    a = law.compute(T_c_o, 0.0)
    flipped = T_c_o @ make_T(G[1], np.zeros(3))  # estimator reports an equivalent labelling
    b = law.compute(flipped, 0.033)
    np.testing.assert_allclose(b.e, a.e, atol=1e-12)
    assert "relabelled" in b.symmetry
    no_track = PBVS(T_CDES_OBJECT, PBVSParams(track_symmetry=False), symmetry_group=G)
    no_track.compute(T_c_o, 0.0)
    assert no_track.compute(flipped, 0.033).rotation_error > math.radians(170)


@pytest.mark.parametrize("angle_deg", [179.9, 180.0])
def test_thetau_near_pi_is_finite_and_converges(angle_deg):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    T0 = offset_pose(np.array([0.03, 0.0, 0.02]), axis * math.radians(angle_deg))
    f = pose_features(T_CDES_OBJECT, invert(T0))
    assert f.rotation_error == pytest.approx(math.radians(angle_deg), abs=1e-9)
    np.testing.assert_allclose(R_from_thetau(f.thetau), f.T_cdes_c[:3, :3], atol=1e-9)
    law = PBVS(T_CDES_OBJECT, PBVSParams(gain=1.0, smooth_start_s=0.0))
    rot = []
    for _, cmd in run_law(law, T0, 8.0, 1 / 30):
        assert np.all(np.isfinite(cmd.v_c))
        rot.append(cmd.rotation_error)
    assert np.all(np.diff(rot) < 0)
    assert math.degrees(rot[-1]) < 0.1


def test_bad_inputs_raise_clear_errors():
    law = PBVS(T_CDES_OBJECT)
    T = invert(T_OBJECT_CDES)
    bad = T.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        law.compute(bad, 0.0)
    law.compute(T, 1.0)
    with pytest.raises(ValueError, match="backwards"):
        law.compute(T, 0.5)
    with pytest.raises(ValueError):
        PBVS(np.eye(3))
    # the chain log6(T_cdes_c) is zero at the goal
    assert np.allclose(log6(law.compute(T, 2.0).features.T_cdes_c), 0.0)
