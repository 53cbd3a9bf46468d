"""Tests of servo_app.config (typed YAML config) and ``rgbd-servo config``.

Schema tests use stub backends registered under the real names (so they do not
depend on other backends' parameters); the shipped ``config/*.yaml`` files are
validated against the real backends when their modules exist.
"""

from __future__ import annotations

import copy
import importlib.util
import ipaddress
import itertools
import math
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import Field

from drivers import PANDA_LIMITS, registry
from drivers.camera import CameraCapabilities
from drivers.device import BackendParams, Device
from drivers.types import DEFAULT_TARGET, DeviceInfo
from servo_app import cli
from servo_app.config import (
    AppConfig,
    ConfigError,
    default_config_path,
    dump_config,
    load_config,
    parse_config,
    rigid_transform_problem,
)
from servo_app.config.values import DEFAULT_T_CDES_OBJECT

REPO = Path(__file__).resolve().parents[2]
CONFIG_FILES = sorted((REPO / "config").glob("*.yaml"))


# -----------------------------------------------------------------------------
# Stub backends (Params only matter here)
# -----------------------------------------------------------------------------
class _StubDevice(Device):
    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def info(self) -> DeviceInfo:
        return DeviceInfo(backend=self.backend_name, model="stub", serial="0")


class StubCamera(_StubDevice):
    """Stands in for every RGB-D camera backend."""

    backend_name = "stub-camera"

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        return CameraCapabilities(has_depth=True)

    class Params(BackendParams):
        serial: str | None = Field(None, description="serial number")
        width: int = Field(640, gt=0, description="image width, px")
        height: int = Field(480, gt=0, description="image height, px")
        fps: int = Field(30, gt=0, le=90, description="frame rate, 1/s")
        intrinsics_file: str | None = Field(None, description="calibration file")


class StubRobot(_StubDevice):
    """Stands in for the simulated and mock arms."""

    backend_name = "stub-robot"
    hardware: ClassVar[bool] = False

    class Params(BackendParams):
        ip: ipaddress.IPv4Address = Field(ipaddress.IPv4Address("172.16.0.2"), description="FCI address")
        timeout_s: float = Field(1.0, gt=0, description="connect timeout, s")


class StubArm(StubRobot):
    """Stands in for the real arms (panda, fr3): the stricter rules apply."""

    hardware: ClassVar[bool] = True


class StubPlanarCamera(StubCamera):
    """Stands in for a colour-only camera (basler)."""

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        return CameraCapabilities(has_depth=False)


class StubAGV(_StubDevice):
    backend_name = "stub-agv"

    class Params(BackendParams):
        port: str = Field("/dev/ttyUSB0", description="serial device")
        baud: Literal[9600, 57600, 115200] = Field(115200, description="baud rate, bit/s")


class StubWorldParams(BackendParams):
    timestep_s: float = Field(0.002, gt=0, description="physics step, s")
    render_width: int = Field(640, gt=0, description="render width, px")


_STUBS = {
    "camera": "tests.config.test_config:StubCamera",
    "robot": "tests.config.test_config:StubRobot",
    "agv": "tests.config.test_config:StubAGV",
}
#: Backends whose stub declares other capabilities (as the real class does).
_STUB_OVERRIDES = {
    ("camera", "basler"): "tests.config.test_config:StubPlanarCamera",
    ("robot", "panda"): "tests.config.test_config:StubArm",
    ("robot", "fr3"): "tests.config.test_config:StubArm",
}


def _use_stubs(monkeypatch: pytest.MonkeyPatch) -> None:
    for kind, target in _STUBS.items():
        for name in list(registry.BACKENDS[kind]):
            monkeypatch.setitem(registry.BACKENDS[kind], name, _STUB_OVERRIDES.get((kind, name), target))


@pytest.fixture
def stubs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every registered backend name resolves to a stub; sim params to StubWorldParams."""
    _use_stubs(monkeypatch)
    monkeypatch.setattr(
        "servo_app.config.loader.SIM_PARAMS_TARGETS", ("tests.config.test_config:StubWorldParams",)
    )


def _base() -> dict[str, Any]:
    """A valid real-hardware-like config (mock-like camera, Panda, serial AGV)."""
    return {
        "camera": {"backend": "sr300", "params": {"serial": "617205001234", "width": 640}},
        "robot": {"backend": "panda", "params": {"ip": "172.16.0.2"}},
        "agv": {"backend": "agv-serial", "params": {"port": "/dev/ttyUSB0", "baud": 115200}},
        "hand_eye": {"T_flange_camera": np.eye(4).tolist()},
        "servo": {"pbvs": {"gain": {"lambda_0": 4.0, "lambda_inf": 0.4}}},
        "run": {"clock": "realtime"},
    }


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[last] = value


def _delete(data: dict[str, Any], dotted: str) -> None:
    *parents, last = dotted.split(".")
    node = data
    for key in parents:
        node = node[key]
    del node[last]


def _load_error(path: str | Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value


def _error(data: Any, **kw: Any) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_config(data, "test.yaml", **kw)
    return info.value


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
    data = _base()
    _set(data, key, value)
    err = _error(data)
    assert err.paths == [path], str(err)
    text = str(err)
    assert "test.yaml" in text
    assert f"{path}:" in text or f"{path} (line" in text
    assert fragment in text


@pytest.mark.usefixtures("stubs")
@pytest.mark.parametrize(("missing", "path"), [("camera", "camera"), ("robot.backend", "robot.backend")])
def test_missing_required_key(missing: str, path: str) -> None:
    data = _base()
    _delete(data, missing)
    err = _error(data)
    assert err.paths == [path]
    assert "required key is missing" in str(err)


@pytest.mark.usefixtures("stubs")
def test_cross_rules() -> None:
    data = _base()
    del data["hand_eye"]
    err = _error(data)
    assert err.paths == ["hand_eye"] and "real robot backend 'panda'" in str(err)
    data = _base()
    data["camera"] = {"backend": "basler"}  # its class declares: no depth
    err = _error(data)
    assert err.paths == ["perception.estimator"] and "colour only" in str(err) and "hsv, planar" in str(err)
    data["perception"] = {"estimator": "planar"}
    assert parse_config(data).camera.backend == "basler"


@pytest.mark.usefixtures("stubs")
def test_several_problems_reported_together() -> None:
    data = _base()
    _set(data, "robot.params.ip", "nope")
    _set(data, "servo.mapping.v_max", -1.0)
    _set(data, "perception.estimator", "deep")
    err = _error(data)
    assert sorted(err.paths) == ["perception.estimator", "robot.params.ip", "servo.mapping.v_max"]
    assert "3 problems" in str(err)
    assert isinstance(err, ValueError)


@pytest.mark.parametrize(
    ("document", "fragment"),
    [(None, "empty document"), ([1, 2], "got a list"), ("hello", "got a str")],
)
def test_top_level_must_be_mapping(document: Any, fragment: str) -> None:
    err = _error(document)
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
    _set(data, key, value)
    try:
        cfg = parse_config(data, "fuzz.yaml")
    except ConfigError as exc:
        assert exc.problems and all(isinstance(p.path, str) and p.message for p in exc.problems)
        assert str(exc).startswith("invalid config fuzz.yaml")
    else:
        assert isinstance(cfg, AppConfig)
        assert parse_config(dump_config(cfg)) == cfg


# -----------------------------------------------------------------------------
# Files: line numbers, YAML errors, duplicates, hand-eye files
# -----------------------------------------------------------------------------
def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


MINIMAL = """\
camera:
  backend: mock
robot:
  backend: mock
"""


@pytest.mark.usefixtures("stubs")
def test_file_error_names_file_and_line(tmp_path: Path) -> None:
    f = _write(tmp_path / "c.yaml", MINIMAL + "servo:\n  pbvs:\n    gain:\n      lambda_0: -2.0\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    text = str(info.value)
    assert str(f) in text
    assert "servo.pbvs.gain.lambda_0 (line 8): got -2.0; expected greater than 0" in text
    assert "1/s" in text  # the field's unit from its description


def test_yaml_syntax_error_has_line(tmp_path: Path) -> None:
    f = _write(tmp_path / "bad.yaml", "camera:\n  backend: mock\nrobot: [mock\nrun:\n  seed: 1\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    err = info.value
    assert "not valid YAML at line" in str(err) and str(f) in str(err)
    assert err.problems[0].line is not None and 3 <= err.problems[0].line <= 5


def test_yaml_tab_indent_error_line(tmp_path: Path) -> None:
    f = _write(tmp_path / "tab.yaml", "camera:\n  backend: mock\n\tparams: {}\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert info.value.problems[0].line == 3


def test_duplicate_key_detected(tmp_path: Path) -> None:
    f = _write(tmp_path / "dup.yaml", MINIMAL + "run:\n  seed: 1\n  clock: lockstep\n  seed: 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    err = info.value
    assert err.paths == ["run.seed"]
    assert "duplicate key 'seed' (first defined at line 6)" in str(err)
    assert err.problems[0].line == 8


def _alias_bomb(levels: int = 6, fan: int = 10) -> str:
    """YAML whose aliases expand to fan**levels nodes (a few hundred bytes of text)."""
    names = "abcdefghij"[: levels + 1]
    text = f"a: &a [{', '.join(['x'] * fan)}]\n"
    for prev, name in itertools.pairwise(names):
        text += f"{name}: &{name} [{', '.join([f'*{prev}'] * fan)}]\n"
    return text


@pytest.mark.parametrize(
    ("text", "path", "fragment"),
    [
        (
            "camera: &x\n  backend: mock\n  params: *x\nrobot: {backend: mock}\n",
            "camera.params",
            "recursive alias",
        ),
        ("camera: &x [*x]\n", "camera[0]", "recursive alias"),
        (_alias_bomb(), "", "more than 100000 nodes"),
    ],
    ids=["recursive-mapping", "recursive-list", "alias-bomb"],
)
def test_hostile_yaml(tmp_path: Path, text: str, path: str, fragment: str) -> None:
    err = _load_error(_write(tmp_path / "h.yaml", text))
    assert err.paths == [path] and fragment in str(err)


@settings(max_examples=100, deadline=None)
@given(text=st.text(alphabet=st.sampled_from(list("ab:-[]{},&*!#'\"\n 1.")), max_size=40))
def test_fuzzed_yaml_text_gives_config_error_or_config(text: str) -> None:
    from servo_app.config.yaml_source import parse_yaml_text

    try:
        data, _ = parse_yaml_text(text, "t.yaml")
        parse_config(data, "t.yaml")
    except ConfigError as exc:
        assert exc.problems


def test_missing_file() -> None:
    err = _load_error("/nonexistent/x.yaml")
    assert "file not found: /nonexistent/x.yaml" in str(err)


def _hand_eye_text(T: np.ndarray) -> str:
    return yaml.safe_dump({"T_flange_camera": np.asarray(T).tolist(), "method": "park", "rms_mm": 0.4})


@pytest.mark.usefixtures("stubs")
def test_hand_eye_file_relative_to_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    T = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [0.03, -0.02, 0.06]
    _write(tmp_path / "cal" / "he.yaml", _hand_eye_text(T))
    f = _write(tmp_path / "conf" / "c.yaml", MINIMAL + "hand_eye:\n  file: ../cal/he.yaml\n")
    monkeypatch.chdir("/")  # resolution must not depend on the working directory
    cfg = load_config(f)
    assert cfg.hand_eye is not None
    assert cfg.hand_eye.file == (tmp_path / "cal" / "he.yaml").resolve()
    np.testing.assert_allclose(cfg.hand_eye.T, T)
    assert cfg.hand_eye.metadata == {"method": "park", "rms_mm": 0.4}
    # the dump holds an absolute path, so it reloads from anywhere
    again = parse_config(dump_config(cfg), "dump")
    np.testing.assert_allclose(again.hand_eye.T, T)


@pytest.mark.usefixtures("stubs")
def test_device_param_paths_relative_to_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    text = "camera:\n  backend: basler\n  params:\n    intrinsics_file: cal/k.yaml\nrobot:\n  backend: mock\n"
    f = _write(tmp_path / "conf" / "c.yaml", text + "perception:\n  estimator: planar\n")
    monkeypatch.chdir("/")
    cfg = load_config(f)
    assert cfg.camera.validated.intrinsics_file == str(tmp_path / "conf" / "cal" / "k.yaml")
    absolute = parse_config(
        {
            "camera": {"backend": "mock", "params": {"intrinsics_file": "/x/k.yaml"}},
            "robot": {"backend": "mock"},
        }
    )
    assert absolute.camera.validated.intrinsics_file == "/x/k.yaml"


@pytest.mark.usefixtures("stubs")
def test_hand_eye_file_missing(tmp_path: Path) -> None:
    f = _write(tmp_path / "c.yaml", MINIMAL + "hand_eye:\n  file: calib/none.yaml\n")
    err = _load_error(f)
    assert err.paths == ["hand_eye.file"]
    assert f"file not found: {tmp_path / 'calib' / 'none.yaml'}" in str(err)
    assert "(line 6)" in str(err)


@pytest.mark.usefixtures("stubs")
@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (_hand_eye_text(np.diag([1.0, -1.0, 1.0, 1.0])), "a reflection"),
        ("method: park\n", "required key T_flange_camera is missing"),
        ("T_flange_camera: [[1, 0], [0, 1]]\n", "4x4"),
        ("T_flange_camera: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_hand_eye_file_bad_content(tmp_path: Path, content: str, fragment: str) -> None:
    he = _write(tmp_path / "he.yaml", content)
    f = _write(tmp_path / "c.yaml", MINIMAL + "hand_eye:\n  file: he.yaml\n")
    err = _load_error(f)
    assert err.paths == ["hand_eye.file"]
    assert str(he) in str(err) and fragment in str(err)


_HS_MODEL = '{"classes": [{"name": "block", "h": 166.0, "s": 135.0, "radius": 12.0, "n_samples": 100}]}'


@pytest.mark.usefixtures("stubs")
def test_hsv_model_file_relative_to_config_dir_and_reloads_from_a_dump(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from servo_app.config import apply_overrides

    _write(tmp_path / "models" / "hs.json", _HS_MODEL)
    f = _write(
        tmp_path / "conf" / "c.yaml",
        MINIMAL + "perception:\n  hsv:\n    model_file: ../models/hs.json\n    class_name: block\n",
    )
    monkeypatch.chdir("/")
    cfg = load_config(f)
    hsv = cfg.perception.hsv
    assert hsv.model_file == (tmp_path / "models" / "hs.json").resolve()
    data = hsv.classifier.to_dict()
    assert [c["name"] for c in data["classes"]] == ["block"] and data["classes"][0]["radius"] == 12.0
    assert data["min_value"] == 25  # normalised: HSClassifier.from_dict(...).to_dict()
    again = parse_config(dump_config(cfg), "dump")  # absolute path: reloads from anywhere
    assert again.perception.hsv.classifier.to_dict() == data
    with pytest.raises(ConfigError, match=r"perception\.hsv\.class_name"):
        apply_overrides(cfg, {"perception.hsv.class_name": "ball"})
    assert parse_config(MINIMAL_DATA, "m").perception.hsv.classifier is None


MINIMAL_DATA = {"camera": {"backend": "mock"}, "robot": {"backend": "mock"}}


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
    assert cfg.servo.pid.kp == (0.5,) * 6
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
    data = _base()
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
    err = _error(data)
    assert err.paths == ["hand_eye.T_flange_camera"] and "xyz: [x, y, z] (m)" in str(err)


def test_real_mock_backend_params() -> None:
    """Params errors come from the real backend's model, with the config's key path."""
    if importlib.util.find_spec("drivers.mock.camera") is None:
        pytest.skip("drivers.mock.camera not written yet")
    data = {"camera": {"backend": "mock", "params": {"fx": -5.0}}, "robot": {"backend": "mock"}}
    err = _error(data)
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
    data = _base()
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
    err = _error({**base, "sim": {"timestep": 0.5}})
    assert err.paths == ["sim.timestep"] and "less than or equal to 0.005" in str(err)
    err = _error({**base, "sim": {"clock": "realtime"}})
    assert err.paths == ["sim.clock"] and "same clock as run.clock ('lockstep')" in str(err)


def test_config_is_frozen() -> None:
    cfg = AppConfig.model_construct()
    with pytest.raises(ValueError):
        cfg.run = None  # type: ignore[misc]


def test_default_config_path() -> None:
    assert default_config_path("mock") == REPO / "config" / "mock.yaml"
    with pytest.raises(FileNotFoundError, match=r"known: .*mock"):
        default_config_path("nope")


# -----------------------------------------------------------------------------
# Shipped config files, against the real backends
# -----------------------------------------------------------------------------
def _missing_modules(path: Path) -> list[str]:
    data = yaml.safe_load(path.read_text())
    out = []
    for kind in ("camera", "robot", "agv"):
        section = data.get(kind)
        if not isinstance(section, dict) or section.get("backend") not in registry.BACKENDS[kind]:
            continue
        module = registry.BACKENDS[kind][section["backend"]].partition(":")[0]
        if importlib.util.find_spec(module) is None:
            out.append(module)
    sim_modules = ("drivers.mujoco.params", "drivers.mujoco.world")
    if "sim" in data and all(importlib.util.find_spec(m) is None for m in sim_modules):
        out.append("drivers.mujoco.world")
    return out


@pytest.mark.parametrize("path", CONFIG_FILES, ids=[p.name for p in CONFIG_FILES])
def test_shipped_config_is_valid(path: Path) -> None:
    missing = _missing_modules(path)
    if missing:
        pytest.skip(f"backend modules not written yet: {', '.join(missing)}")
    cfg = load_config(path)
    assert cfg.source == str(path)
    for section in cfg.devices().values():
        assert isinstance(section.validated, section.backend_class().Params)
    assert parse_config(dump_config(cfg), "dump") == cfg


def test_shipped_configs_exist() -> None:
    names = {p.stem for p in CONFIG_FILES}
    assert {"mock", "lab"} <= names


def test_lab_config_schema_and_hand_eye(monkeypatch: pytest.MonkeyPatch) -> None:
    """lab.yaml's non-device parts are valid and its hand-eye file loads (stub devices)."""
    _use_stubs(monkeypatch)
    data = yaml.safe_load((REPO / "config" / "lab.yaml").read_text())
    for kind in ("camera", "robot", "agv"):
        data[kind]["params"] = {}
    cfg = parse_config(data, "lab.yaml", base_dir=REPO / "config")
    assert cfg.real_robot and cfg.run.clock == "realtime"
    assert rigid_transform_problem(cfg.hand_eye.T, 0.5) is None
    assert cfg.hand_eye.metadata.get("calibrated") is False


def test_lab_validation_imports_no_vendor_library() -> None:
    lab = REPO / "config" / "lab.yaml"
    if _missing_modules(lab):
        pytest.skip("lab backends not written yet")
    code = (
        "import sys; from servo_app.config import load_config; load_config(sys.argv[1]);"
        "bad = [m for m in ('pyrealsense2', 'pypylon', 'panda_py', 'pylibfranka') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(lab)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# -----------------------------------------------------------------------------
# CLI
# -----------------------------------------------------------------------------
@pytest.mark.usefixtures("stubs")
def test_cli_check_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _write(tmp_path / "ok.yaml", MINIMAL + "perception:\n  estimator: hsv\n")
    assert cli.main(["config", "check", str(f)]) == 0
    out = capsys.readouterr().out
    assert f"OK: {f}" in out
    assert "camera=mock, robot=mock" in out and "perception: hsv" in out and "pbvs (adaptive" in out


@pytest.mark.usefixtures("stubs")
def test_cli_check_invalid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = _write(tmp_path / "ok.yaml", MINIMAL)
    bad = _write(tmp_path / "bad.yaml", MINIMAL + "servo:\n  smoother:\n    safety_factor: 2\n")
    assert cli.main(["config", "check", str(good), str(bad)]) == 2
    captured = capsys.readouterr()
    assert f"OK: {good}" in captured.out and "OK: " + str(bad) not in captured.out
    assert str(bad) in captured.err and "servo.smoother.safety_factor (line 7): got 2" in captured.err


@pytest.mark.usefixtures("stubs")
def test_cli_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _write(tmp_path / "ok.yaml", MINIMAL)
    assert cli.main(["config", "show", str(f)]) == 0
    text = capsys.readouterr().out
    shown = yaml.safe_load(text)
    assert shown["servo"]["mapping"]["v_max"] == 0.25 and shown["camera"]["params"]["width"] == 640
    assert parse_config(shown) == load_config(f)


@pytest.mark.usefixtures("stubs")
def test_apply_overrides(tmp_path: Path) -> None:
    from servo_app.config import apply_overrides, parse_override

    cfg = load_config(_write(tmp_path / "ok.yaml", MINIMAL))
    new = apply_overrides(cfg, dict([parse_override("servo.pbvs.gain=0.8"), parse_override("run.seed=7")]))
    assert new.servo.pbvs.gain(0.3) == 0.8 and new.run.seed == 7 and cfg.run.seed == 0
    assert new.camera.validated == cfg.camera.validated
    with pytest.raises(ConfigError) as info:
        apply_overrides(cfg, {"servo.mapping.v_max": 5.0})
    assert info.value.paths == ["servo.mapping.v_max"]
    assert "with overrides servo.mapping.v_max=5.0" in str(info.value)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_override("servo.mapping.v_max")


def test_cli_check_by_name_and_set(capsys: pytest.CaptureFixture[str]) -> None:
    if _missing_modules(REPO / "config" / "mock.yaml"):
        pytest.skip("mock backends not written yet")
    assert cli.main(["config", "check", "mock", "--set", "servo.law=pid"]) == 0
    out = capsys.readouterr().out
    assert f"OK: {REPO / 'config' / 'mock.yaml'}" in out and "servo:      pid" in out
    assert cli.main(["config", "check", "mock", "--set", "servo.law=fuzzy"]) == 2
    assert "servo.law: got 'fuzzy'" in capsys.readouterr().err
    assert cli.main(["config", "check", "mock", "--set", "servo.v_max=0.1"]) == 2
    assert "servo.v_max: renamed: use servo.mapping.v_max" in capsys.readouterr().err
