"""Config -> stages: each stage receives its own config section, unchanged, and every key reaches it."""

from __future__ import annotations

import typing
from typing import Any, Literal

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from drivers.types import PANDA_LIMITS
from servo_app.config import ConfigError, parse_config
from servo_app.control import LAWS, PBVS, PID, Gain, PandaKinematics
from servo_app.control.target_filter import (
    ConstantVelocityFilter,
    FilterParams,
    LastMeasurement,
    ManeuveringTargetFilter,
)
from servo_app.loop import wiring
from servo_app.perception.registry import ESTIMATORS
from tests.fakes.configs import MOCK_HAND_EYE, mock_config_data, with_updates


def cfg_with(**updates: Any):
    return parse_config(with_updates(mock_config_data(), updates), "<test>")


# -- a non-default value for every leaf key of a stage model ------------------------------------------
def _candidates(default: Any) -> list[Any]:
    if isinstance(default, bool):
        return [not default]
    if isinstance(default, int):
        return [default + 1, default * 2, default - 1, 1]
    if isinstance(default, float):
        return [default * 1.5, default * 0.5, default + 0.5, 0.5, 1.0]
    return []


def _leaf_changes(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """(key path, valid non-default value) for every scalar / literal leaf of ``model``."""
    out = []
    base = model()
    for name, info in model.model_fields.items():
        default = getattr(base, name)
        sub = info.annotation
        if isinstance(default, BaseModel):
            out += _leaf_changes(type(default), (*prefix, name))
            continue
        if typing.get_origin(sub) is Literal:
            options = [v for v in typing.get_args(sub) if v != default]
        else:
            options = _candidates(default)
        for value in options:
            try:
                model.model_validate({**base.model_dump(), name: value})
            except (ValidationError, ValueError):
                continue
            out.append(((*prefix, name), value))
            break
    return out


def _get(obj: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        obj = getattr(obj, key)
    return obj


@pytest.mark.parametrize("name", ESTIMATORS.names())
def test_every_key_of_an_estimator_section_reaches_the_estimator(name: str) -> None:
    cls = ESTIMATORS.resolve(name)
    changes = _leaf_changes(cls.Params)
    assert len(changes) >= 3, f"{name}: no keys found to change"
    for path, value in changes:
        cfg = cfg_with(**{f"perception.{name}.{'.'.join(path)}": value})
        est = wiring.build_estimator(cfg, name)
        key = f"perception.{name}.{'.'.join(path)}"
        if name == "hsv":  # its own keys are attributes; its pose stage runs with perception.rgbd
            assert est.rgbd.params is cfg.perception.rgbd
            arrived = {
                "min_area_px": est.min_area,
                "candidates": est.candidates,
                # hsv-train's defaults, read by that command from this section
                "samples_per_class": cfg.perception.hsv.samples_per_class,
                "coverage": cfg.perception.hsv.coverage,
            }
            assert path[0] in arrived, f"{key}: no check of where it goes"
            assert arrived[path[0]] == value, f"{key} did not arrive"
            continue
        assert _get(est.params, path) == value, f"{key} did not arrive"


def test_the_rgbd_estimator_holds_the_config_section_itself() -> None:
    cfg = cfg_with(**{"perception.rgbd.segmentation.depth_weight": 2.0, "perception.rgbd.depth_min_m": 0.15})
    est = wiring.build_estimator(cfg)
    assert est.params is cfg.perception.rgbd  # no second parameter tree, no translation
    assert est.params.segmentation.depth_weight == 2.0 and est.params.depth_min_m == 0.15
    np.testing.assert_array_equal(est.T_cdes_object, cfg.servo.T_cdes_object)


@pytest.mark.parametrize("law", LAWS.names())
def test_every_key_of_a_law_section_reaches_the_law(law: str) -> None:
    data = mock_config_data()
    del data["servo"]["pbvs"]  # the test configs set a constant gain; start from the law's defaults
    for path, value in _leaf_changes(LAWS.resolve(law).Params):
        cfg = parse_config(
            with_updates(data, {"servo.law": law, f"servo.{law}.{'.'.join(path)}": value}), "<t>"
        )
        built = wiring.build_law(cfg)
        assert built.params is cfg.servo.law_params() and _get(built.params, path) == value


def test_every_mapping_and_smoother_key_reaches_its_stage() -> None:
    kin = PandaKinematics()
    for path, value in _leaf_changes(type(cfg_with().servo.mapping)):
        cfg = cfg_with(**{f"servo.mapping.{'.'.join(path)}": value})
        assert _get(wiring.build_mapper(cfg, kin).params, path) == value
    cfg = cfg_with(**{"servo.smoother.safety_factor": 0.3, "servo.smoother.control_rate_hz": 500.0})
    sm = wiring.build_smoother(cfg)
    assert sm.dt == pytest.approx(0.002)
    np.testing.assert_allclose(sm.limits.ddq_max, PANDA_LIMITS.ddq_max * 0.3)


def test_the_gain_is_one_type_and_a_number_means_constant() -> None:
    law = wiring.build_law(cfg_with(**{"servo.pbvs.gain": 2.5}))
    assert isinstance(law, PBVS) and law.params.gain == Gain.constant(2.5)
    adaptive = wiring.build_law(
        cfg_with(**{"servo.pbvs.gain": {"lambda_0": 5.0, "lambda_inf": 0.7, "slope_0": 12.0}})
    )
    g = adaptive.params.gain
    assert g(0.0) == pytest.approx(5.0) and g(10.0) == pytest.approx(0.7)
    np.testing.assert_array_equal(adaptive.T_cdes_object_nominal, np.asarray(cfg_with().servo.T_cdes_object))
    pid = wiring.build_law(
        cfg_with(
            **{"servo.law": "pid", "servo.pid": {"kp": 1.5, "ki": 0.2, "kd": 0.01, "derivative_tau_s": 0.1}}
        )
    )
    assert isinstance(pid, PID) and pid.params.kp == (1.5,) * 6 and pid.params.derivative_tau_s == 0.1


@pytest.mark.parametrize(
    "key, value, replacement",
    [
        ("servo.gain", {"mode": "constant", "lambda": 2.0}, "servo.pbvs.gain"),
        ("servo.v_max", 0.1, "servo.mapping.v_max"),
        ("servo.T_cameraDesired_object", {"xyz": [0, 0, 0.3]}, "servo.T_cdes_object"),
        ("perception.pipeline", "rgbd", "perception.estimator"),
        ("perception.segmentation", {"depth_weight": 1.0}, "perception.rgbd.segmentation"),
        ("perception.icp", {"max_iterations": 30}, "icp_iterations"),
    ],
)
def test_a_renamed_key_is_one_clear_error_naming_its_replacement(
    key: str, value: Any, replacement: str
) -> None:
    with pytest.raises(ConfigError) as exc:
        cfg_with(**{key: value})
    assert exc.value.paths == [key] and replacement in str(exc.value) and "renamed" in str(exc.value)


def test_symmetry_group_follows_the_target_setting() -> None:
    assert len(wiring.symmetry_group(cfg_with())) == 4  # 80 x 50 x 40 mm: D2
    assert len(wiring.symmetry_group(cfg_with(**{"target.symmetry": "none"}))) == 1


def test_mapper_caps_and_the_smoothers_scaled_velocity_limits() -> None:
    cfg = cfg_with(**{"servo.mapping.v_max": 0.1, "servo.smoother.safety_factor": 0.4})
    m = wiring.build_mapper(cfg, PandaKinematics())
    np.testing.assert_allclose(m.dq_max, PANDA_LIMITS.dq_max * 0.4)  # the same bound the smoother enforces
    np.testing.assert_allclose(m.T_flange_camera, np.array(MOCK_HAND_EYE))
    q = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
    assert m.map(np.array([1.0, 0, 0, 0, 0, 0]), q).report.cartesian_scale == pytest.approx(0.1)


def test_filter_choice() -> None:
    assert isinstance(wiring.build_filter(cfg_with()), ManeuveringTargetFilter)
    cv = wiring.build_filter(cfg_with(), FilterParams(model="cv"))
    assert isinstance(cv, ConstantVelocityFilter)
    assert isinstance(wiring.build_filter(cfg_with(**{"servo.feed_forward": False})), LastMeasurement)
    assert isinstance(wiring.build_filter(cfg_with(), feed_forward=False), LastMeasurement)


def test_filter_noise_model_follows_the_camera_and_the_estimators_use_of_depth() -> None:
    planar = wiring.default_filter_params("planar")
    assert wiring.default_filter_params("hsv", has_depth=False) == planar
    assert wiring.default_filter_params("rgbd", has_depth=False) == planar
    # hsv with depth: the RGB-D noise model, but its noisier orientation keeps the constant-velocity model
    hsv = wiring.default_filter_params("hsv", has_depth=True)
    rgbd = wiring.default_filter_params("rgbd")
    assert hsv.model == "cv" and hsv == rgbd.model_copy(update={"model": "cv"})
    assert wiring.default_filter_params("traditional").model == "cv"
    assert wiring.default_filter_params("rgbd").position_sigma < planar.position_sigma
    # PnP's flips between two solutions are no manoeuvres: the planar filter has no acceleration model
    assert planar.model == "cv" and wiring.default_filter_params("rgbd").model == "imm"


def test_an_unknown_estimator_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"perception\.estimator.*'rgbd'"):
        cfg_with(**{"perception.estimator": "stereo"})
    with pytest.raises(KeyError, match=r"unknown estimator .stereo.*known estimators: endpoint, hsv, planar"):
        wiring.build_estimator(cfg_with(), "stereo")


def test_an_estimator_that_needs_depth_is_refused_on_a_colour_only_camera() -> None:
    with pytest.raises(ConfigError) as exc:
        cfg_with(**{"camera.params.depth": False, "perception.estimator": "rgbd"})
    assert exc.value.paths == ["perception.estimator"] and "hsv, planar" in str(exc.value)
    assert cfg_with(**{"camera.params.depth": False, "perception.estimator": "planar"})


def test_hand_eye_missing_is_a_clear_error() -> None:
    data = mock_config_data()
    del data["hand_eye"]
    with pytest.raises(ValueError, match="hand-eye"):
        wiring.hand_eye(parse_config(data, "<test>"))
