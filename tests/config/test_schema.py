"""Config schema (servo_app.config): invalid values with their key paths, cross rules, valid configs.

Schema tests use the stub backends of ``tests/fakes/config_stubs.py`` (the
``stubs`` fixture), registered under the real names, so they do not depend on
other backends' parameters.
"""

from __future__ import annotations

import copy
import importlib.util
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import PANDA_LIMITS
from drivers.types import DEFAULT_TARGET
from servo_app.config import (
    AppConfig,
    ConfigError,
    dump_config,
    load_config,
    parse_config,
    rigid_transform_problem,
)
from servo_app.config.values import DEFAULT_T_CDES_OBJECT
from tests.fakes.config_stubs import StubCamera, StubRobot, StubWorldParams, base_config, parse_error
from tests.fakes.configs import delete_key, set_key

# -----------------------------------------------------------------------------
# Invalid configs: exact key path + expectation fragment
# -----------------------------------------------------------------------------
_DET_MINUS = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()
_MM = np.eye(4)
_MM[:3, 3] = [0.0, 0.0, 50.0]
_SKEW = np.eye(4)
_SKEW[0, 1] = 0.1

INVALID: list[tuple[str, Any, str, str]] = [
    # (key to set, value, expected path, fragment of the expectation)
    ("robot.params.ip", "172.16.0.300", "robot.params.ip", "IPv4"),
    ("robot.params.timeout_s", -1, "robot.params.timeout_s", "greater than 0"),
    ("agv.params.baudrate", 9600, "agv.params.baudrate", "did you mean 'baud'"),
    ("agv.params.baud", 12345, "agv.params.baud", "9600, 57600 or 115200"),
    ("camera.params.fps", 120, "camera.params.fps", "less than or equal to 90"),
    ("camera.backend", "sr3000", "camera.backend", "did you mean 'sr300'"),
    ("robot.backend", "ur5", "robot.backend", "mock, mujoco, panda"),
    ("robot.params", "172.16.0.2", "robot.params", "valid dictionary"),
    ("servo.pbvs.gain.lambda_0", -1.0, "servo.pbvs.gain.lambda_0", "greater than 0"),
    ("servo.pbvs.gain.lambda_inf", 5.0, "servo.pbvs.gain", "lambda_0 >= lambda_inf"),
    ("servo.pbvs.gain", "fast", "servo.pbvs.gain", "valid dictionary"),
    ("servo.smoother.safety_factor", 1.5, "servo.smoother.safety_factor", "less than or equal to 1"),
    ("servo.mapping.v_max", 2.0, "servo.mapping.v_max", "less than or equal to 1.7"),
    ("servo.mapping.omega_max", 0, "servo.mapping.omega_max", "greater than 0"),
    (
        "servo.convergence.rotation_tol_rad",
        float("nan"),
        "servo.convergence.rotation_tol_rad",
        "finite number",
    ),
    ("servo.safety.stale_frame_s", float("inf"), "servo.safety.stale_frame_s", "finite number"),
    ("camera.params.width", float("nan"), "camera.params.width", "finite number"),
    ("servo.smoother.control_rate_hz", "fast", "servo.smoother.control_rate_hz", "valid number"),
    ("servo.smoother.control_rate_hz", 500.0, "servo.smoother.control_rate_hz", "1000 Hz"),
    ("servo.feed_forward", "yes", "servo.feed_forward", "valid boolean"),
    ("servo.pid.kp", [1.0, 2.0, 3.0], "servo.pid.kp", "expected exactly 6 items"),
    ("servo.pid.ki", -0.1, "servo.pid.ki", "expected a value >= 0"),
    ("servo.pid.kd", [0, 0, 0, 0, -1, 0], "servo.pid.kd[4]", "greater than or equal to 0"),
    ("servo.mappings", {"v_max": 1}, "servo.mappings", "did you mean 'mapping'"),
    ("servoo", {}, "servoo", "did you mean 'servo'"),
    ("perception.estimator", "deep", "perception.estimator", "'hsv', 'planar', 'rgbd' or 'traditional'"),
    (
        "perception.rgbd.registration.icp_iterations",
        2.5,
        "perception.rgbd.registration.icp_iterations",
        "valid integer",
    ),
    (
        "perception.rgbd.registration.huber_k",
        0.002,
        "perception.rgbd.registration.huber_k",
        "did you mean 'huber_k_m'",
    ),
    ("perception.rgbd.depth_max_m", 0.05, "perception.rgbd", "depth_max_m > depth_min_m"),
    ("perception.hsv.min_area_px", 0, "perception.hsv.min_area_px", "greater than or equal to 1"),
    ("target.size_m", [0.08, -0.05, 0.04], "target.size_m[1]", "greater than 0"),
    ("target.size_m", [0.08, 0.05], "target.size_m", "got [0.08, 0.05]; expected exactly 3 items"),
    ("target.color_rgb", [300, 0, 0], "target.color_rgb[0]", "less than or equal to 255"),
    ("target.symmetry", "random", "target.symmetry", "'nearest_previous'"),
    ("hand_eye.T_flange_camera", _DET_MINUS, "hand_eye.T_flange_camera", "det(R) = -1.000"),
    ("hand_eye.T_flange_camera", _MM.tolist(), "hand_eye.T_flange_camera", "not millimetres"),
    ("hand_eye.T_flange_camera", _SKEW.tolist(), "hand_eye.T_flange_camera", "not orthonormal"),
    ("hand_eye.T_flange_camera", np.eye(4)[:3].tolist(), "hand_eye.T_flange_camera", "4x4"),
    (
        "hand_eye.file",
        "he.yaml",
        "hand_eye",
        "got both of 'file' and 'T_flange_camera'; expected exactly one",
    ),
    ("run.clock", "lockstep", "run.clock", "expected 'realtime'"),
    ("run.seed", -3, "run.seed", "greater than or equal to 0"),
    ("run.max_duration_s", True, "run.max_duration_s", "valid number"),
    (
        "servo.T_cdes_object",
        np.diag([1.0, -1.0, -1.0, 1.0]).tolist(),
        "servo.T_cdes_object",
        "in front of the camera",
    ),
    ("sim.timestep_s", 0.0, "sim.timestep_s", "greater than 0"),
    ("sim.gravity", 9.81, "sim.gravity", "unknown key 'gravity'"),
]


@pytest.mark.usefixtures("stubs")
@pytest.mark.parametrize(
    ("key", "value", "path", "fragment"), INVALID, ids=[f"{c[0]}={c[1]!r}"[:60] for c in INVALID]
)
def test_invalid_config_names_key_value_and_expectation(
    key: str, value: Any, path: str, fragment: str
) -> None:
    data = base_config()
    set_key(data, key, value)
    err = parse_error(data)
    assert err.paths == [path], str(err)
    text = str(err)
    assert "test.yaml" in text
    assert f"{path}:" in text or f"{path} (line" in text
    assert fragment in text


@pytest.mark.usefixtures("stubs")
@pytest.mark.parametrize(("missing", "path"), [("camera", "camera"), ("robot.backend", "robot.backend")])
def test_missing_required_key(missing: str, path: str) -> None:
    data = base_config()
    delete_key(data, missing)
    err = parse_error(data)
    assert err.paths == [path]
    assert "required key is missing" in str(err)


@pytest.mark.usefixtures("stubs")
def test_cross_rules() -> None:
    data = base_config()
    del data["hand_eye"]
    err = parse_error(data)
    assert err.paths == ["hand_eye"] and "real robot backend 'panda'" in str(err)
    data = base_config()
    data["camera"] = {"backend": "basler"}  # its class declares: no depth
    err = parse_error(data)
    assert err.paths == ["perception.estimator"] and "colour only" in str(err) and "hsv, planar" in str(err)
    data["perception"] = {"estimator": "planar"}
    assert parse_config(data).camera.backend == "basler"


@pytest.mark.usefixtures("stubs")
def test_several_problems_reported_together() -> None:
    data = base_config()
    set_key(data, "robot.params.ip", "nope")
    set_key(data, "servo.mapping.v_max", -1.0)
    set_key(data, "perception.estimator", "deep")
    err = parse_error(data)
    assert sorted(err.paths) == ["perception.estimator", "robot.params.ip", "servo.mapping.v_max"]
    assert "3 problems" in str(err)
    assert isinstance(err, ValueError)


@pytest.mark.parametrize(
    ("document", "fragment"),
    [(None, "empty document"), ([1, 2], "got a list"), ("hello", "got a str")],
)
def test_top_level_must_be_mapping(document: Any, fragment: str) -> None:
    err = parse_error(document)
    assert err.paths == [""] and fragment in str(err) and "mapping" in str(err)


_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)
_KEYS = [
    "camera",
    "camera.params",
    "camera.params.fx",
    "robot.params",
    "robot.params.q0",
    "agv",
    "agv.params.v_max",
    "target",
    "target.size_m",
    "hand_eye",
    "hand_eye.T_flange_camera",
    "perception",
    "perception.rgbd",
    "perception.rgbd.registration",
    "perception.hsv.class_name",
    "servo",
    "servo.pbvs.gain",
    "servo.pid.kp",
    "servo.T_cdes_object",
    "run",
    "sim",
    "unknown",
]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(_KEYS), value=_VALUES)
def test_fuzzed_values_give_config_error_or_config(key: str, value: Any) -> None:
    """Whatever a file holds, validation returns a config or raises ConfigError (never anything else)."""
    data: dict[str, Any] = {
        "camera": {"backend": "mock", "params": {}},
        "robot": {"backend": "mock", "params": {}},
        "agv": {"backend": "mock", "params": {}},
    }
    set_key(data, key, value)
    try:
        cfg = parse_config(data, "fuzz.yaml")
    except ConfigError as exc:
        assert exc.problems and all(isinstance(p.path, str) and p.message for p in exc.problems)
        assert str(exc).startswith("invalid config fuzz.yaml")
    else:
        assert isinstance(cfg, AppConfig)
        assert parse_config(dump_config(cfg)) == cfg


# -----------------------------------------------------------------------------
# Valid configs, defaults, round trip, helpers
# -----------------------------------------------------------------------------
@pytest.mark.usefixtures("stubs")
def test_defaults_and_typed_values() -> None:
    cfg = parse_config({"camera": {"backend": "mock"}, "robot": {"backend": "mock"}})
    assert cfg.agv is None and cfg.sim is None and cfg.hand_eye is None
    assert cfg.target.box() == DEFAULT_TARGET
    assert cfg.servo.convergence.translation_tol_m == 0.0005
    assert cfg.servo.convergence.rotation_tol_rad == pytest.approx(math.radians(0.5))
    assert cfg.servo.pid.kp == (3.0,) * 6
    # params are the backend's validated parameters with defaults filled in
    assert cfg.camera.params == {
        "serial": None,
        "width": 640,
        "height": 480,
        "fps": 30,
        "intrinsics_file": None,
    }
    assert isinstance(cfg.camera.validated, StubCamera.Params)
    robot = cfg.robot.create()
    assert isinstance(robot, StubRobot) and str(robot.params.ip) == "172.16.0.2" and not robot.is_open
    lim = cfg.servo.smoother.limits(PANDA_LIMITS)
    np.testing.assert_allclose(lim.dq_max, PANDA_LIMITS.dq_max * 0.5)
    np.testing.assert_allclose(lim.q_max, PANDA_LIMITS.q_max)


def test_default_desired_pose_faces_block() -> None:
    T = np.asarray(DEFAULT_T_CDES_OBJECT)
    assert rigid_transform_problem(T, 2.0) is None
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 0.3])
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0])  # block +z (top) points back at the camera


@pytest.mark.usefixtures("stubs")
def test_pose_as_xyz_rpy() -> None:
    data = base_config()
    data["hand_eye"] = {"T_flange_camera": {"xyz": [0.03, 0.0, 0.06], "rpy": [0.0, 0.0, math.pi / 2]}}
    data["servo"]["T_cdes_object"] = {"xyz": [0.0, 0.0, 0.25], "rpy": [math.pi, 0.0, 0.0]}
    cfg = parse_config(data)
    T = cfg.hand_eye.T
    np.testing.assert_allclose(T[:3, 3], [0.03, 0.0, 0.06])
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(np.asarray(cfg.servo.T_cdes_object)[:3, 2], [0, 0, -1], atol=1e-12)
    # stored (and dumped) as a plain 4x4 matrix
    assert np.shape(dump_config(cfg)["servo"]["T_cdes_object"]) == (4, 4)
    data["hand_eye"] = {"T_flange_camera": {"xyz": [0.0, 0.0], "rpy": [0, 0, 0]}}
    err = parse_error(data)
    assert err.paths == ["hand_eye.T_flange_camera"] and "xyz: [x, y, z] (m)" in str(err)


def test_real_mock_backend_params() -> None:
    """Params errors come from the real backend's model, with the config's key path."""
    if importlib.util.find_spec("drivers.mock.camera") is None:
        pytest.skip("drivers.mock.camera not written yet")
    data = {"camera": {"backend": "mock", "params": {"fx": -5.0}}, "robot": {"backend": "mock"}}
    err = parse_error(data)
    assert err.paths == ["camera.params.fx"] and "got -5.0; expected greater than 0" in str(err)
    cfg = parse_config({"camera": {"backend": "mock"}, "robot": {"backend": "mock"}})
    assert isinstance(cfg.camera.validated, cfg.camera.backend_class().Params)
    assert cfg.camera.params["width"] == cfg.camera.validated.width


def test_adaptive_gain_formula() -> None:
    from servo_app.control.gain import Gain

    g = Gain(lambda_0=4.0, lambda_inf=0.4, slope_0=30.0)
    assert g(0.0) == pytest.approx(4.0)
    assert g(1e3) == pytest.approx(0.4)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, rel=1e-4)
    assert 0.4 < g(0.05) < 4.0
    assert Gain.model_validate(0.7)(0.3) == 0.7


@pytest.mark.usefixtures("stubs")
def test_round_trip(tmp_path: Path) -> None:
    data = base_config()
    data["sim"] = {"timestep_s": 0.001}
    data["servo"]["pid"] = {"kp": [1, 1, 1, 2, 2, 2]}
    cfg = parse_config(data, "base")
    dumped = dump_config(cfg)
    assert dumped["sim"] == {"timestep_s": 0.001, "render_width": 640}
    assert dumped["servo"]["pbvs"]["gain"] == {"lambda_0": 4.0, "lambda_inf": 0.4, "slope_0": 30.0}
    again = parse_config(copy.deepcopy(dumped), "dumped")
    assert again == cfg
    assert dump_config(again) == dumped
    # through a YAML file too
    f = tmp_path / "rt.yaml"
    f.write_text(yaml.safe_dump(dumped))
    assert load_config(f) == cfg
    assert cfg.sim_params == StubWorldParams(timestep_s=0.001)


def test_real_sim_section() -> None:
    """The sim section is validated by the MuJoCo world's own model (when it exists)."""
    try:
        from drivers.mujoco.params import WorldParams
    except ImportError:
        pytest.skip("drivers.mujoco.params not written yet")
    base = {"camera": {"backend": "mock"}, "robot": {"backend": "mock"}}
    cfg = parse_config({**base, "sim": {"seed": 3}})
    assert isinstance(cfg.sim_params, WorldParams) and cfg.sim["seed"] == 3
    # no hand_eye section: the simulator's ground-truth mount is used
    np.testing.assert_allclose(cfg.hand_eye_T(), cfg.sim_params.T_flange_camera_array())
    err = parse_error({**base, "sim": {"timestep": 0.5}})
    assert err.paths == ["sim.timestep"] and "less than or equal to 0.005" in str(err)
    err = parse_error({**base, "sim": {"clock": "realtime"}})
    assert err.paths == ["sim.clock"] and "same clock as run.clock ('lockstep')" in str(err)


def test_config_is_frozen() -> None:
    cfg = AppConfig.model_construct()
    with pytest.raises(ValueError):
        cfg.run = None  # type: ignore[misc]
