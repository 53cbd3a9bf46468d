"""Config -> control stage adapters (the key names differ between the two)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS
from servo_app.config import parse_config
from servo_app.control import PBVS, PID, PandaKinematics
from servo_app.loop.stages import (
    PlanarEstimator,
    estimator_from_config,
    filter_from_config,
    hand_eye_from_config,
    law_from_config,
    mapper_from_config,
    smoother_from_config,
    symmetry_group_from_config,
)
from servo_app.loop.target_filter import ConstantVelocityFilter, LastMeasurement
from servo_app.loop.testing import MOCK_HAND_EYE, mock_config_data, with_updates


def cfg_with(**updates):
    return parse_config(with_updates(mock_config_data(), updates), "<test>")


def test_adaptive_pbvs_gain_keys_are_translated():
    cfg = cfg_with(
        **{
            "servo.gain": {"mode": "adaptive", "lambda0": 5.0, "lambda_inf": 0.7, "slope": 12.0},
            "servo.smooth_start_s": 0.25,
            "servo.translation_tol_m": 0.001,
            "servo.rotation_tol_rad": 0.02,
        }
    )
    law = law_from_config(cfg)
    assert isinstance(law, PBVS)
    a = law.params.adaptive
    assert (a.lambda_0, a.lambda_inf, a.slope_0) == (5.0, 0.7, 12.0)
    p = law.params
    assert (p.smooth_start_tau, p.converged_translation, p.converged_rotation) == (0.25, 0.001, 0.02)
    assert p.gain_at(0.0) == pytest.approx(5.0) and p.gain_at(10.0) == pytest.approx(0.7)
    np.testing.assert_array_equal(law.T_cdes_object_nominal, cfg.servo.T_desired)


def test_constant_gain_and_pid():
    law = law_from_config(cfg_with(**{"servo.gain": {"mode": "constant", "lambda": 2.5}}))
    assert law.params.adaptive is None and law.params.gain == 2.5
    pid = law_from_config(
        cfg_with(
            **{"servo.law": "pid", "servo.pid": {"kp": 1.5, "ki": 0.2, "kd": 0.01, "derivative_tau_s": 0.1}}
        )
    )
    assert isinstance(pid, PID)
    assert pid.params.kp == (1.5,) * 6 and pid.params.ki == (0.2,) * 6 and pid.params.derivative_tau == 0.1


def test_symmetry_group_follows_the_target_setting():
    assert len(symmetry_group_from_config(cfg_with())) == 4  # 80 x 50 x 40 mm: D2
    assert len(symmetry_group_from_config(cfg_with(**{"target.symmetry": "none"}))) == 1


def test_mapper_uses_caps_margins_and_the_safety_factor():
    cfg = cfg_with(
        **{
            "servo.v_max": 0.1,
            "servo.omega_max": 0.2,
            "servo.joint_margin_rad": 0.08,
            "servo.limit_horizon_s": 0.3,
            "servo.dls_damping": 0.05,
            "servo.safety_factor": 0.4,
        }
    )
    m = mapper_from_config(cfg, PandaKinematics())
    p = m.params
    assert (p.v_max, p.omega_max, p.limit_margin, p.limit_horizon, p.damping_max) == (
        0.1,
        0.2,
        0.08,
        0.3,
        0.05,
    )
    np.testing.assert_allclose(m.dq_max, PANDA_LIMITS.dq_max * 0.4)
    np.testing.assert_allclose(m.T_flange_camera, np.array(MOCK_HAND_EYE))
    cmd = m.map(
        np.array([1.0, 0, 0, 0, 0, 0]), np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
    )
    assert cmd.report.cartesian_scale == pytest.approx(0.1)


def test_smoother_rate_and_limits():
    cfg = cfg_with(**{"servo.safety_factor": 0.3, "servo.control_rate_hz": 500.0})
    sm = smoother_from_config(cfg)
    assert sm.dt == pytest.approx(0.002)
    np.testing.assert_allclose(sm.limits.ddq_max, PANDA_LIMITS.ddq_max * 0.3)


def test_filter_choice():
    assert isinstance(filter_from_config(cfg_with()), ConstantVelocityFilter)
    assert isinstance(filter_from_config(cfg_with(**{"servo.feed_forward": False})), LastMeasurement)
    assert isinstance(filter_from_config(cfg_with(), feed_forward=False), LastMeasurement)


def test_estimators():
    from servo_app.perception.rgbd_pipeline import RGBDPipeline

    cfg = cfg_with(**{"perception.depth_min_m": 0.15, "perception.segmentation.depth_weight": 2.0})
    est = estimator_from_config(cfg)
    assert isinstance(est, RGBDPipeline)
    assert est.params.z_min_m == 0.15 and est.params.lam == 2.0
    np.testing.assert_array_equal(est.reference_T, cfg.servo.T_desired)
    assert isinstance(estimator_from_config(cfg, "planar"), PlanarEstimator)
    with pytest.raises(ValueError, match="not supported"):
        estimator_from_config(cfg_with(**{"perception.pipeline": "hsv"}))


def test_hand_eye_missing_is_a_clear_error():
    data = mock_config_data()
    del data["hand_eye"]
    with pytest.raises(ValueError, match="hand-eye"):
        hand_eye_from_config(parse_config(data, "<test>"))


def test_rotation_tolerance_is_radians():
    law = law_from_config(cfg_with())
    assert law.params.converged_rotation == pytest.approx(math.radians(0.5))
