"""Contract test: every device backend CI can open honours ``drivers/{device,camera,robot,agv}.py``.

Registry entry, params, lifecycle (open / close, unopened use) and a failed
``open()`` where a backend has a way to fail without hardware (the mocks have
none): a camera name already open in the same MuJoCo world, an invalid
``sim:`` section, a missing ``.bag`` or ``.mcap`` (or a file that is not MCAP),
an unknown emulator serial, a refused libfranka connection, a serial port
that does not exist. The kinds' own contracts: ``test_contract_cameras.py``,
``test_contract_robots.py``, ``test_contract_agvs.py``.

Rigs (how each backend case is built and driven without hardware): ``tests/fakes/contract_rigs.py``.
"""

from __future__ import annotations

from typing import Any

import pydantic
import pytest

from drivers import registry
from drivers.agv_serial import SerialAGV
from drivers.basler import BaslerCamera
from drivers.device import BackendContext, Device
from drivers.errors import DeviceNotFound, DeviceNotOpen, DriverError
from drivers.franka import FR3Robot, PandaRobot
from drivers.mujoco.agv import MujocoAGV
from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.robot import MujocoRobot
from drivers.realsense import SR300Camera
from drivers.replay import ReplayCamera
from drivers.robot import Robot
from drivers.ssc32 import SSC32Robot
from drivers.types import DeviceInfo
from tests.fakes.agv_link import serial_agv_params
from tests.fakes.contract_rigs import CASES, HARDWARE, KIND_BASE, Rig, params_of, rig_fixture
from tests.fakes.libfranka import PANDA_FAKE_PARAMS
from tests.fakes.mujoco_context import mujoco_context
from tests.fakes.ssc32_link import ssc32_params

vendor = pytest.mark.vendor

any_rig = pytest.fixture(params=params_of())(rig_fixture)


# -- every backend: registry, params, lifecycle ---------------------------------------------------


@pytest.mark.parametrize("kind", ["camera", "robot", "agv"])
def test_every_registered_backend_has_a_case(kind):
    assert {name for k, _, name, _ in CASES if k == kind} == set(registry.names(kind))


def test_registered_under_its_name_with_valid_params(any_rig):
    rig = any_rig
    cls = rig.cls
    assert rig.name in registry.names(rig.kind)
    assert registry.resolve(rig.kind, rig.name) is cls
    assert cls.backend_name == rig.name
    assert issubclass(cls, KIND_BASE[rig.kind])
    assert type(rig.make()) is cls
    # the params used here validate, round-trip, and unknown keys are errors
    assert isinstance(rig.params, cls.Params)
    assert cls.Params.model_validate(rig.params.model_dump()) == rig.params
    with pytest.raises(pydantic.ValidationError, match="no_such_key"):
        cls.Params.model_validate(rig.params.model_dump() | {"no_such_key": 1})
    # the defaults validate, except keys a user must give (an address, a port)
    try:
        cls.Params()
    except pydantic.ValidationError as exc:
        assert {e["type"] for e in exc.errors()} == {"missing"}, exc
    if rig.kind in ("camera", "robot"):
        assert cls.hardware is ((rig.kind, rig.name) in HARDWARE)


def _check_refuses_use(rig: Rig, dev: Device) -> None:
    """``info()`` and every call of ``rig.uses`` raise ``DeviceNotOpen`` (``dev`` is not open)."""
    with pytest.raises(DeviceNotOpen):
        dev.info()
    for call in rig.uses(dev):
        with pytest.raises(DeviceNotOpen):
            call()


def test_unopened_device_refuses_use_and_closes_quietly(any_rig):
    dev = any_rig.make()
    assert not dev.is_open
    _check_refuses_use(any_rig, dev)
    if isinstance(dev, Robot):
        dev.deactivate()  # documented: a no-op when not open
        assert not dev.is_active
    dev.close()
    dev.close()
    assert not dev.is_open


def test_open_twice_is_harmless_and_close_is_idempotent(any_rig):
    rig = any_rig
    dev = rig.make_open()
    dev.open()
    assert dev.is_open
    rig.exercise(dev)
    info = dev.info()
    assert isinstance(info, DeviceInfo) and info.backend == rig.name
    dev.close()
    assert not dev.is_open
    dev.close()
    assert not dev.is_open
    _check_refuses_use(rig, dev)


def _already_open_mujoco_camera(request: pytest.FixtureRequest) -> Device:
    ctx = mujoco_context()
    first = MujocoCamera(None, ctx)
    first.open()
    request.addfinalizer(first.close)
    return MujocoCamera(None, ctx)  # the same camera of the same world: open() refuses


def _bad_world(**bad: Any) -> BackendContext:
    return BackendContext(**{"mujoco.world_params": bad})  # validated when the world is built


def _refused_panda(request: pytest.FixtureRequest) -> Device:
    fake = request.getfixturevalue("fake_libfranka")
    fake.connect_error = RuntimeError("libfranka: Connection timeout")
    return PandaRobot(PandaRobot.Params(**PANDA_FAKE_PARAMS))


def _unknown_basler(request: pytest.FixtureRequest) -> Device:
    request.getfixturevalue("monkeypatch").delenv("PYLON_CAMEMU", raising=False)
    return BaslerCamera(BaslerCamera.Params(emulated=1, serial="NOPE"))


def _not_mcap(request: pytest.FixtureRequest) -> Device:
    path = request.getfixturevalue("tmp_path") / "notes.mcap"
    path.write_text("not a recording\n")
    return ReplayCamera(ReplayCamera.Params(file=path))


FAILED_OPENS: list[Any] = [
    pytest.param(_already_open_mujoco_camera, DriverError, id="camera-mujoco"),
    pytest.param(
        lambda r: SR300Camera(SR300Camera.Params(playback_file=r.getfixturevalue("tmp_path") / "none.bag")),
        DeviceNotFound,
        id="camera-sr300",
        marks=vendor,
    ),
    pytest.param(_unknown_basler, DeviceNotFound, id="camera-basler", marks=vendor),
    pytest.param(
        lambda r: ReplayCamera(ReplayCamera.Params(file=r.getfixturevalue("tmp_path") / "none.mcap")),
        DeviceNotFound,
        id="camera-replay",
    ),
    pytest.param(_not_mcap, DeviceNotFound, id="camera-replay-not-mcap"),
    pytest.param(
        lambda r: MujocoRobot(None, _bad_world(timestep=1.0)), pydantic.ValidationError, id="robot-mujoco"
    ),
    pytest.param(_refused_panda, DeviceNotFound, id="robot-panda"),
    pytest.param(  # nothing listens there: the real pylibfranka fails to connect
        lambda r: FR3Robot(FR3Robot.Params(ip="127.0.213.7", realtime_config="ignore")),
        DeviceNotFound,
        id="robot-fr3",
        marks=vendor,
    ),
    pytest.param(
        lambda r: SSC32Robot(ssc32_params("/dev/ttyDOES_NOT_EXIST")),
        DeviceNotFound,
        id="robot-ssc32",
        marks=vendor,
    ),
    pytest.param(
        lambda r: MujocoAGV(None, _bad_world(timestep=1.0)), pydantic.ValidationError, id="agv-mujoco"
    ),
    pytest.param(
        lambda r: SerialAGV(serial_agv_params("/dev/ttyDOES_NOT_EXIST")),
        DeviceNotFound,
        id="agv-agv-serial",
        marks=vendor,
    ),
]


@pytest.mark.parametrize(("failing", "error"), FAILED_OPENS)
def test_close_after_a_failed_open(request, failing, error):
    dev = failing(request)
    with pytest.raises(error):
        dev.open()
    assert not dev.is_open
    dev.close()
    dev.close()
    with pytest.raises(DeviceNotOpen):
        dev.info()
