"""Device ``Params`` are strict like the run configuration: no "30" for 30, no 1 for True.

Every backend of every registry is covered by walking its ``Params`` fields,
so a backend added later is checked without editing this file.
"""

from __future__ import annotations

import types
import typing
from pathlib import Path

import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.device import BackendParams
from drivers.franka import PandaRobot
from drivers.mock.robot import MockRobotParams
from drivers.mujoco.params import WorldParams
from drivers.mujoco.robot import MujocoRobotParams

#: The required keys of the backends that have some (any valid value).
_REQUIRED = {
    ("robot", "panda"): {"ip": "x"},
    ("robot", "fr3"): {"ip": "x"},
    ("agv", "agv-serial"): {"port": "x"},
    ("robot", "ssc32"): {"port": "x"},
    ("camera", "replay"): {"file": "x.mcap"},
}

#: Values of the wrong type a lax model would convert, per scalar type.
_WRONG = {
    int: ["30", 30.0, True],
    float: ["0.5", "30", True],
    bool: ["true", "yes", 1, 0],
}

BACKENDS = [(kind, name) for kind, reg in registry.BACKENDS.items() for name in reg.names()]


def _scalar(annotation: object) -> type | None:
    """``int``, ``float`` or ``bool`` for a field of that type (or that type or None), else None."""
    if annotation in _WRONG:
        return typing.cast(type, annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1 and args[0] in _WRONG:
            return typing.cast(type, args[0])
    return None


@pytest.mark.parametrize(("kind", "name"), BACKENDS, ids=[f"{k}-{n}" for k, n in BACKENDS])
def test_every_number_and_flag_of_every_backend_is_strict(kind: str, name: str) -> None:
    params_cls = registry.resolve(kind, name).Params  # type: ignore[arg-type]
    assert issubclass(params_cls, BackendParams)
    base = _REQUIRED.get((kind, name), {})
    params_cls.model_validate(base)  # the defaults are valid
    fields = {f: t for f, info in params_cls.model_fields.items() if (t := _scalar(info.annotation))}
    assert fields or not params_cls.model_fields, f"{kind} {name}: no number or flag found to check"
    for field, tp in fields.items():
        for wrong in _WRONG[tp]:
            with pytest.raises(ValidationError) as info:
                params_cls.model_validate(base | {field: wrong})
            locs = [e["loc"] for e in info.value.errors()]
            assert locs and all(loc[0] == field for loc in locs), (field, wrong, locs)


def test_strict_scalars_reach_nested_models_and_containers() -> None:
    with pytest.raises(ValidationError) as info:
        MockRobotParams(faults={"errors": [{"name": "joint_reflex", "at_command": "5"}]})
    assert info.value.errors()[0]["loc"] == ("faults", "errors", 0, "at_command")
    with pytest.raises(ValidationError) as info:
        MockRobotParams(q0=["0.0", -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
    assert info.value.errors()[0]["loc"] == ("q0", 0)
    with pytest.raises(ValidationError) as info:
        WorldParams(arm={"kv": ["100"] * 7})
    assert info.value.errors()[0]["loc"] == ("arm", "kv", 0)
    thresholds = {
        "lower_torque_nm": ["20"] * 7,
        "upper_torque_nm": [40] * 7,
        "lower_force": [10] * 6,
        "upper_force": [30] * 6,
    }
    with pytest.raises(ValidationError, match="lower_torque_nm"):
        PandaRobot.Params(ip="x", collision=thresholds)


def test_containers_and_ints_still_convert() -> None:
    """Only the scalars are strict: YAML lists fill tuples, strings fill paths, ints are floats."""
    p = MockRobotParams(q0=[0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398], control_period=1)
    assert p.q0[0] == 0.0 and isinstance(p.q0, tuple) and p.control_period == 1.0
    rs = registry.resolve("camera", "sr300").Params(playback_file="scene.bag")  # type: ignore[call-arg]
    assert rs.playback_file == Path("scene.bag")
    assert PandaRobot.Params(ip="x", stop_timeout_s=2).stop_timeout_s == 2.0


def test_mujoco_robot_has_no_limit_keys_to_raise() -> None:
    """The simulated arm always has the Panda's limits; a limit key is refused by name."""
    for key in ("dq_max", "ddq_max", "dddq_max"):
        with pytest.raises(ValidationError) as info:
            MujocoRobotParams(**{key: [1e9] * 7})
        assert info.value.errors()[0]["loc"] == (key,)
    with pytest.raises(ValidationError, match="limit_tolerance"):
        MujocoRobotParams(limit_tolerance=1.0)  # a slack that would disable the limit checks


def test_a_config_file_with_a_quoted_number_names_the_key_and_line(tmp_path: Path) -> None:
    from servo_app.config import ConfigError, load_config

    text = Path(__file__).parents[2].joinpath("config", "mock.yaml").read_text()
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.strip().startswith("control_period:"))
    bad = text.replace("control_period: 0.001", 'control_period: "0.001"', 1)
    assert bad != text
    (tmp_path / "mock.yaml").write_text(bad)
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "mock.yaml")
    assert info.value.paths == ["robot.params.control_period"]
    message = str(info.value)
    assert f"robot.params.control_period (line {line})" in message and "'0.001'" in message
    assert "\n" not in message
