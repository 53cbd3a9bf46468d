"""Contract test: every device backend CI can open honours ``drivers/{device,camera,robot,agv}.py``.

Each backend is brought up without hardware, the way its own tests do it (the
fixtures live in ``conftest.py``):

========== ============= ===============================================================
kind       case          runtime
========== ============= ===============================================================
camera     mock          ray-cast RGB-D mock (deterministic mock clock)
camera     mock-mono     the same, ``mono: true, depth: false`` (H x W luma)
camera     mujoco        MuJoCo SR300-like RGB-D camera of a lockstep ``SimWorld``
camera     mujoco-basler MuJoCo planar (Basler-like) camera of the same kind of world
camera     sr300         librealsense 2.54 playback of a ``.bag`` written through an
                         ``rs.software_device`` (``sr300_scene``)                    [vendor]
camera     basler        pylon's camera emulator serving PNGs (``basler_rgb_dir``),
                         ``PYLON_CAMEMU`` restored after each test                   [vendor]
robot      mock          joint-velocity mock arm (Panda limits, mock clock)
robot      mujoco        simulated Panda of a lockstep ``SimWorld``
robot      panda         ``PandaRobot`` over the fake ``panda_py`` (``fake_libfranka``;
                         libfranka 0.9 cannot run here), stepped in lockstep
robot      fr3           ``FR3Robot`` (pylibfranka) against franky-sim (``franky_sim``),
                         paced by the robot's own 1 kHz cycle                  [vendor, slow]
agv        mock          unicycle mock AGV (mock clock)
agv        mujoco        simulated AGV of a lockstep ``SimWorld``
agv        agv-serial    ``SerialAGV`` over a real pty to ``drivers.agv_firmware_sim``
                         (``agv_firmware``; every host byte is recorded)              [vendor]
========== ============= ===============================================================

A failed ``open()`` is provoked where a backend has a way to fail without
hardware (the mocks have none): a camera name already open in the same MuJoCo
world, an invalid ``sim:`` section, a missing ``.bag``, an unknown emulator
serial, a refused libfranka connection, a serial port that does not exist.

Time: simulated backends are advanced explicitly (mock clock / ``world.step``),
real-time ones are polled until an event or a count shows up; nothing asserts a
wall-clock rate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pydantic
import pytest

from drivers import agv_protocol as proto
from drivers import registry
from drivers.agv import AGV
from drivers.agv_serial import SerialAGV
from drivers.basler import BaslerCamera
from drivers.camera import Camera
from drivers.device import BackendContext, BackendParams, Device
from drivers.errors import DeviceNotFound, DeviceNotOpen, DriverError, LimitViolation, NotActive
from drivers.franka import FR3Robot, PandaRobot
from drivers.mock.agv import MockAGV
from drivers.mock.camera import MockCamera
from drivers.mock.robot import MockRobot
from drivers.mujoco.agv import MujocoAGV
from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.robot import MujocoRobot
from drivers.mujoco.world import shared_world
from drivers.realsense import SR300Camera
from drivers.robot import Robot
from drivers.types import AGVOdometry, AGVStatus, DeviceInfo, Frame, RobotState
from tests.fakes.agv_link import serial_agv_params
from tests.fakes.libfranka import PANDA_FAKE_PARAMS
from tests.fakes.mujoco_context import mujoco_context
from tests.fakes.realsense_scene import INVALID_PX as SR300_INVALID_PX

KIND_BASE = {"camera": Camera, "robot": Robot, "agv": AGV}
HARDWARE = {("camera", "sr300"), ("camera", "basler"), ("robot", "panda"), ("robot", "fr3")}

vendor = pytest.mark.vendor

#: (kind, case, registry name, marks) of every case below.
CASES: list[tuple[str, str, str, tuple[pytest.MarkDecorator, ...]]] = [
    ("camera", "mock", "mock", ()),
    ("camera", "mock-mono", "mock", ()),
    ("camera", "mujoco", "mujoco", ()),
    ("camera", "mujoco-basler", "mujoco", ()),
    ("camera", "sr300", "sr300", (vendor,)),
    ("camera", "basler", "basler", (vendor,)),
    ("robot", "mock", "mock", ()),
    ("robot", "mujoco", "mujoco", ()),
    ("robot", "panda", "panda", ()),
    ("robot", "fr3", "fr3", (vendor, pytest.mark.slow)),
    ("agv", "mock", "mock", ()),
    ("agv", "mujoco", "mujoco", ()),
    ("agv", "agv-serial", "agv-serial", (vendor,)),
]


def _params_of(kind: str | None = None) -> list[Any]:
    return [
        pytest.param((k, case), id=f"{k}-{case}", marks=marks)
        for k, case, _, marks in CASES
        if kind is None or k == kind
    ]


def wait_until(pred: Callable[[], bool], advance: Callable[[], None], polls: int = 500) -> bool:
    """Poll ``pred``, letting time pass with ``advance`` between polls (sim step or a short sleep)."""
    for _ in range(polls):
        if pred():
            return True
        advance()
    return pred()


def _nothing(*_: Any) -> None:
    pass


def _sleep(*_: Any) -> None:
    time.sleep(0.01)


def _unset(*_: Any) -> Any:
    raise NotImplementedError("this rig must say how to observe what reached the device")


def _stream_as_called(robot: Robot, samples: np.ndarray) -> None:
    for dq in samples:
        robot.command_velocity(dq)


# -- rigs: how to build and drive each backend ----------------------------------------------------


@dataclass
class Rig:
    """One backend case: its registry entry, the params used here and a builder of unopened devices."""

    kind: str
    case: str
    name: str
    params: BackendParams
    build: Callable[[BackendParams], Device]
    created: list[Device] = field(default_factory=list)

    @property
    def cls(self) -> type[Device]:
        return registry.resolve(self.kind, self.name)  # type: ignore[arg-type]

    def make(self, params: BackendParams | None = None) -> Any:
        """A new, unopened device (fresh context / world) with ``params`` (default: the rig's)."""
        dev = self.build(self.params if params is None else params)
        self.created.append(dev)
        return dev

    def uses(self, dev: Any) -> list[Callable[[], object]]:
        """Calls that need an open device (each must raise ``DeviceNotOpen`` otherwise)."""
        if self.kind == "camera":
            return [lambda: dev.read(1.0), dev.latest]
        if self.kind == "robot":
            return [dev.state, lambda: dev.command_velocity(np.zeros(dev.n_joints)), dev.activate, dev.stop]
        return [lambda: dev.command(0.0, 0.0), dev.stop, dev.odometry, dev.status]

    def exercise(self, dev: Any) -> None:
        """One ordinary read on an open device."""
        if self.kind == "camera":
            assert isinstance(dev.read(5.0), Frame)
        elif self.kind == "robot":
            assert isinstance(dev.state(), RobotState)
        else:
            assert isinstance(dev.odometry(), AGVOdometry)

    def teardown(self) -> None:
        for dev in reversed(self.created):
            dev.close()


@dataclass
class CameraRig(Rig):
    mono: bool = False
    #: (row, col) pixels that are invalid in every frame of this scene (depth must be NaN there).
    known_invalid: tuple[tuple[int, int], ...] = ()
    #: the simulated clock a camera runs on (None: real time); latest() must never advance it.
    sim_time: Callable[[Any], float] | None = None
    #: let frames be captured (advance the simulated clock, or wait a little).
    let_time_pass: Callable[[Any], None] = _sleep
    #: ``colour_only_params`` is a dict (False: None, an RGB-D-only device).
    colour_only: bool = True


@dataclass
class RobotRig(Rig):
    #: send a stream of samples at the device's pace (lockstep step, robot cycle, or as fast as called).
    stream: Callable[[Any, np.ndarray], None] = _stream_as_called
    #: make a stop possible (the lockstep fake must free-run for the stop to complete).
    halt_prep: Callable[[Any], None] = _nothing
    #: let time pass while nothing is commanded.
    idle: Callable[[Any], None] = _nothing
    #: a counter of what reached the device's command path (executed samples, samples given to
    #: the world, libfranka cycles, follower pushes).
    reached: Callable[[Any], int] = _unset

    def teardown(self) -> None:
        for dev in reversed(self.created):
            if dev.is_open:
                self.halt_prep(dev)
            dev.close()


@dataclass
class AGVRig(Rig):
    advance: Callable[[Any], None] = _sleep
    #: (v, omega) setpoints that reached the AGV (its own log, a spy on the world, or the wire).
    sent: Callable[[Any], list[tuple[float, float]]] = _unset


def _camera_rig(case: str, request: pytest.FixtureRequest) -> CameraRig:
    if case in ("mock", "mock-mono"):
        params = MockCamera.Params() if case == "mock" else MockCamera.Params(mono=True, depth=False)
        return CameraRig(
            "camera",
            case,
            "mock",
            params,
            MockCamera,
            mono=case == "mock-mono",
            known_invalid=((0, 0),),  # the background behind the box: no return
            sim_time=lambda cam: cam.clock.now(),
            let_time_pass=lambda cam: cam.clock.sleep(0.1),
        )
    if case in ("mujoco", "mujoco-basler"):
        params = MujocoCamera.Params(camera="sr300" if case == "mujoco" else "basler")
        return CameraRig(
            "camera",
            case,
            "mujoco",
            params,
            lambda p: MujocoCamera(p, mujoco_context()),
            sim_time=lambda cam: cam.world.time,
            let_time_pass=lambda cam: cam.world.step(100),
        )
    if case == "sr300":
        path, _, _ = request.getfixturevalue("sr300_scene")
        return CameraRig(
            "camera",
            case,
            "sr300",
            SR300Camera.Params(playback_file=path),
            SR300Camera,
            known_invalid=SR300_INVALID_PX,
            colour_only=False,
        )
    if case == "basler":
        folder, _ = request.getfixturevalue("basler_rgb_dir")
        # the backend exports PYLON_CAMEMU for the process; undo that after the test
        request.getfixturevalue("monkeypatch").delenv("PYLON_CAMEMU", raising=False)
        return CameraRig(
            "camera", case, "basler", BaslerCamera.Params(emulated=1, image_dir=folder), BaslerCamera
        )
    raise AssertionError(case)


def _spied_mujoco_robot(p: BackendParams) -> MujocoRobot:
    """A ``MujocoRobot`` whose world counts the joint-velocity samples it is given."""
    ctx = mujoco_context()
    world = shared_world(ctx)
    real = world.arm_command
    world.arm_commands = 0

    def spy(*args: Any, **kw: Any) -> None:
        world.arm_commands += 1
        real(*args, **kw)

    world.arm_command = spy  # type: ignore[method-assign]
    return MujocoRobot(p, ctx)


def _fr3_stream(robot: FR3Robot, samples: np.ndarray) -> None:
    """Start the motion, then send one sample per robot cycle (as the servo loop clocks itself)."""
    robot.command_velocity(np.zeros(robot.n_joints))
    for dq in samples:
        assert robot.wait_cycle(0.5), "franky-sim stopped cycling"
        robot.command_velocity(dq)


def _robot_rig(case: str, request: pytest.FixtureRequest) -> RobotRig:
    if case == "mock":
        return RobotRig(
            "robot",
            case,
            "mock",
            MockRobot.Params(),
            MockRobot,
            reached=lambda r: int(np.isin(r.history().kind, ("command", "stop")).sum()),
        )
    if case == "mujoco":
        return RobotRig(
            "robot",
            case,
            "mujoco",
            MujocoRobot.Params(),
            _spied_mujoco_robot,
            idle=lambda r: r.world.step(10),
            reached=lambda r: r.world.arm_commands,
        )
    if case == "panda":
        fake = request.getfixturevalue("fake_libfranka")

        def stream(robot: PandaRobot, samples: np.ndarray) -> None:
            for dq in samples:
                robot.command_velocity(dq)
                fake.step()  # one libfranka cycle per sample

        return RobotRig(
            "robot",
            case,
            "panda",
            PandaRobot.Params(**PANDA_FAKE_PARAMS),
            PandaRobot,
            stream=stream,
            halt_prep=lambda r: fake.free_run(),
            reached=lambda r: len(fake.control_calls) + len(fake.sent),
        )
    if case == "fr3":
        host = request.getfixturevalue("franky_sim")
        # a loaded machine may stall this process for tens of ms: the stall timeout is raised
        params = FR3Robot.Params(ip=host, realtime_config="ignore", command_timeout_s=0.3)
        return RobotRig(
            "robot",
            case,
            "fr3",
            params,
            FR3Robot,
            stream=_fr3_stream,
            idle=_sleep,
            reached=lambda r: r.stream_stats().pushed + int(r.motion_active),
        )
    raise AssertionError(case)


def _agv_rig(case: str, request: pytest.FixtureRequest) -> AGVRig:
    if case == "mock":
        return AGVRig(
            "agv",
            case,
            "mock",
            MockAGV.Params(),
            MockAGV,
            advance=lambda agv: agv.step(0.01),
            sent=lambda agv: [(c.v, c.omega) for c in agv.commands if c.delivered],
        )
    if case == "mujoco":
        logs: dict[int, list[tuple[float, float]]] = {}

        def build(p: BackendParams) -> MujocoAGV:
            ctx = mujoco_context()
            world = shared_world(ctx)
            log: list[tuple[float, float]] = []
            real = world.agv_command

            def spy(v: float, omega: float) -> None:
                log.append((float(v), float(omega)))
                real(v, omega)

            world.agv_command = spy  # type: ignore[method-assign]
            agv = MujocoAGV(p, ctx)
            logs[id(agv)] = log
            return agv

        return AGVRig(
            "agv",
            case,
            "mujoco",
            MujocoAGV.Params(),
            build,
            advance=lambda agv: agv.world.step(10),
            sent=lambda agv: list(logs[id(agv)]),
        )
    if case == "agv-serial":
        fw = request.getfixturevalue("agv_firmware")

        def sent(agv: SerialAGV) -> list[tuple[float, float]]:
            """Setpoints on the wire, in order; the host never writes a malformed sentence."""
            out = []
            for m in fw.link.host_sentences():
                assert not isinstance(m, proto.FrameError), f"the host sent a bad sentence: {m}"
                if isinstance(m, proto.Command):
                    out.append((m.v, m.omega))
                elif isinstance(m, proto.Stop):
                    out.append((0.0, 0.0))
            return out

        return AGVRig("agv", case, "agv-serial", serial_agv_params(fw.path), SerialAGV, sent=sent)
    raise AssertionError(case)


def _rig(kind: str, case: str, request: pytest.FixtureRequest) -> Rig:
    return {"camera": _camera_rig, "robot": _robot_rig, "agv": _agv_rig}[kind](case, request)


def _rig_fixture(request: pytest.FixtureRequest) -> Iterator[Any]:
    rig = _rig(*request.param, request)
    yield rig
    rig.teardown()


any_rig = pytest.fixture(params=_params_of())(_rig_fixture)
camera_rig = pytest.fixture(params=_params_of("camera"))(_rig_fixture)
robot_rig = pytest.fixture(params=_params_of("robot"))(_rig_fixture)
agv_rig = pytest.fixture(params=_params_of("agv"))(_rig_fixture)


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


def test_unopened_device_refuses_use_and_closes_quietly(any_rig):
    dev = any_rig.make()
    assert not dev.is_open
    with pytest.raises(DeviceNotOpen):
        dev.info()
    for call in any_rig.uses(dev):
        with pytest.raises(DeviceNotOpen):
            call()
    if isinstance(dev, Robot):
        dev.deactivate()  # documented: a no-op when not open
        assert not dev.is_active
    dev.close()
    dev.close()
    assert not dev.is_open


def test_open_twice_is_harmless_and_close_is_idempotent(any_rig):
    rig = any_rig
    dev = rig.make()
    dev.open()
    dev.open()
    assert dev.is_open
    rig.exercise(dev)
    info = dev.info()
    assert isinstance(info, DeviceInfo) and info.backend == rig.name
    dev.close()
    assert not dev.is_open
    dev.close()
    assert not dev.is_open
    with pytest.raises(DeviceNotOpen):
        dev.info()
    for call in rig.uses(dev):
        with pytest.raises(DeviceNotOpen):
            call()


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


# -- cameras ---------------------------------------------------------------------------------------


def _check_frame(f: Frame, cam: Camera, rig: CameraRig) -> None:
    assert isinstance(f, Frame)
    if rig.mono:
        assert f.color.ndim == 2 and f.is_mono
    else:
        assert f.color.ndim == 3 and f.color.shape[2] == 3
    assert f.color.dtype == np.uint8
    h, w = f.color.shape[:2]
    assert f.intrinsics == cam.intrinsics
    assert (f.intrinsics.width, f.intrinsics.height) == (w, h)
    if not cam.has_depth:
        assert f.depth is None
        return
    d = f.depth
    assert d is not None and d.dtype == np.float32 and d.shape == (h, w)
    assert not np.any(d == 0.0), "invalid depth must be NaN, never 0"
    assert not np.any(np.isinf(d))
    valid = np.isfinite(d)
    assert valid.any() and np.all(d[valid] > 0)
    for r, c in rig.known_invalid:
        assert np.isnan(d[r, c]), f"pixel {(r, c)} has no valid depth in this scene, got {d[r, c]}"


def test_camera_read_delivers_frames_of_the_documented_format(camera_rig):
    rig = camera_rig
    cam = rig.make()
    cam.open()
    frames = [cam.read(timeout=5.0) for _ in range(3)]
    for f in frames:
        _check_frame(f, cam, rig)
    idx = [f.index for f in frames]
    assert idx == sorted(set(idx)), f"frame indices must increase, got {idx}"
    for bad in (0.0, -0.5):
        with pytest.raises(ValueError, match="timeout"):
            cam.read(timeout=bad)
    later = cam.read(timeout=5.0)  # a refused timeout broke nothing
    _check_frame(later, cam, rig)
    assert later.index > idx[-1]


def test_camera_latest_never_blocks_and_only_returns_newer_frames(camera_rig):
    rig = camera_rig
    cam = rig.make()
    cam.open()
    last = cam.read(timeout=5.0).index
    for _ in range(4):
        t_sim = rig.sim_time(cam) if rig.sim_time else None
        t0 = time.monotonic()
        f = cam.latest()
        if rig.sim_time is not None:
            assert rig.sim_time(cam) == t_sim, "latest() advanced the simulated clock"
        else:  # real time: a sanity bound only (it polls librealsense / pylon queues)
            assert time.monotonic() - t0 < 1.0
        if f is not None:
            _check_frame(f, cam, rig)
            assert f.index > last
            last = f.index
        if rig.sim_time is not None:
            assert f is None or cam.latest() is None  # each frame is delivered once
            rig.let_time_pass(cam)
            f = cam.latest()
            assert f is not None and f.index > last, "frames captured meanwhile are not offered"
            last = f.index
        else:
            rig.let_time_pass(cam)


def test_camera_capabilities_match_the_opened_camera(camera_rig):
    rig = camera_rig
    cls = rig.cls
    caps = cls.capabilities(rig.params)
    assert caps.hardware is cls.hardware
    cam = rig.make()
    assert caps.has_depth is cam.has_depth  # known before open
    cam.open()
    assert caps.has_depth is cam.has_depth
    assert (cam.read(timeout=5.0).depth is not None) is caps.has_depth
    cam.close()
    overrides = cls.colour_only_params(rig.params)
    if not rig.colour_only:
        assert overrides is None
        return
    assert isinstance(overrides, dict)
    planar = cls.Params.model_validate(rig.params.model_dump() | overrides)
    assert cls.capabilities(planar).has_depth is False
    cam = rig.make(planar)
    cam.open()
    assert not cam.has_depth
    f = cam.read(timeout=5.0)
    assert f.depth is None and f.intrinsics == cam.intrinsics


# -- robots ----------------------------------------------------------------------------------------

#: A short, smooth joint-velocity ramp 0 -> AMP (sin^2, 0.2 s): at most ~1.6 rad/s^2 and ~25 rad/s^3,
#: far inside both the Panda's and the FR3's limits. Joints 2, 4, 6 only (FR3's joint 7 chatters).
AMP = np.array([0.0, 0.2, 0.0, 0.2, 0.0, 0.2, 0.0])
N_RAMP = 200
RAMP = np.outer(np.sin(0.5 * math.pi * np.arange(1, N_RAMP + 1) / N_RAMP) ** 2, AMP)
REST = 5e-3  # rad/s: "at rest" for a measured joint velocity


def _at_rest(rig: RobotRig, robot: Robot) -> bool:
    return wait_until(lambda: float(np.max(np.abs(robot.state().dq))) < REST, lambda: rig.idle(robot))


def test_robot_limits_are_consistent(robot_rig):
    robot = robot_rig.make()
    robot.open()
    lim, n = robot.limits, robot.n_joints
    assert n == len(robot.joint_names) == lim.n == len(AMP)
    for name in ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max"):
        arr = np.asarray(getattr(lim, name))
        assert arr.shape == (n,) and np.all(np.isfinite(arr)), name
    assert np.all(lim.q_min < lim.q_max)
    assert np.all(lim.dq_max > 0) and np.all(lim.ddq_max > 0) and np.all(lim.dddq_max > 0)
    assert robot.control_period > 0


def test_open_robot_is_readable_but_refuses_commands(robot_rig):
    rig = robot_rig
    robot = rig.make()
    robot.open()
    st = robot.state()
    lim = robot.limits
    assert isinstance(st, RobotState) and st.q.shape == st.dq.shape == (robot.n_joints,)
    assert np.all(np.isfinite(st.q)) and np.all(st.q > lim.q_min) and np.all(st.q < lim.q_max)
    assert not robot.is_active
    n0 = rig.reached(robot)
    for dq in (np.zeros(robot.n_joints), 0.5 * AMP):
        with pytest.raises(NotActive):
            robot.command_velocity(dq)
    for _ in range(10):
        rig.idle(robot)
    assert rig.reached(robot) == n0, "a refused command reached the arm"
    assert np.allclose(robot.state().q, st.q, rtol=0, atol=1e-4), "the inactive arm moved"
    assert robot.error() is None  # refusing is not an error


def test_active_robot_rejects_bad_commands_without_sending_them(robot_rig):
    rig = robot_rig
    robot = rig.make()
    robot.open()
    robot.activate()
    assert robot.is_active
    n, lim = robot.n_joints, robot.limits
    q0, sent0 = robot.state().q, rig.reached(robot)
    for shape in ((n + 1,), (n - 1,), (n, 1)):
        with pytest.raises(ValueError, match="shape"):
            robot.command_velocity(np.zeros(shape))
    assert robot.error() is None
    over = np.zeros(n)
    over[3] = lim.dq_max[3] * 1.01
    nan = np.zeros(n)
    nan[1] = np.nan
    inf = np.zeros(n)
    inf[5] = -np.inf
    for bad in (nan, inf, over, -over):
        with pytest.raises(LimitViolation):
            robot.command_velocity(bad)
        assert robot.error() is not None  # libfranka-style: the arm is in an error state now
        robot.recover()
        assert robot.error() is None
    assert rig.reached(robot) == sent0, "a rejected command reached the arm"
    assert np.allclose(robot.state().q, q0, rtol=0, atol=1e-4)
    assert robot.is_active


def test_active_robot_follows_a_smooth_stream_and_deactivate_stops_it(robot_rig):
    rig = robot_rig
    robot = rig.make()
    robot.open()
    robot.activate()
    q0 = robot.state().q
    rig.stream(robot, RAMP)
    moved = robot.state().q - q0
    expected = AMP * N_RAMP * robot.control_period / 2  # integral of the ramp
    on = AMP > 0
    assert np.all(moved[on] > 0.5 * expected[on]) and np.all(moved[on] < 1.5 * expected[on]), moved
    assert np.all(np.abs(moved[~on]) < 0.25 * expected.max()), moved
    assert np.all(np.abs(robot.state().dq[on]) > 0.5 * AMP[on])  # still moving at the end of the ramp
    rig.halt_prep(robot)
    robot.deactivate()
    assert not robot.is_active and robot.error() is None
    assert _at_rest(rig, robot), f"not at rest after deactivate(): dq = {robot.state().dq}"
    q_rest, n_rest = robot.state().q, rig.reached(robot)
    with pytest.raises(NotActive):
        robot.command_velocity(0.5 * AMP)
    assert rig.reached(robot) == n_rest
    assert np.allclose(robot.state().q, q_rest, rtol=0, atol=1e-3)
    robot.deactivate()  # idempotent
    assert not robot.is_active


def test_robot_close_deactivates_first(robot_rig):
    rig = robot_rig
    robot = rig.make()
    robot.open()
    robot.activate()
    rig.stream(robot, RAMP[: N_RAMP // 2])
    stops: list[bool] = []
    real_stop = robot.stop

    def stop() -> None:
        stops.append(robot.is_open)
        real_stop()

    robot.stop = stop  # type: ignore[method-assign]
    rig.halt_prep(robot)
    robot.close()
    assert stops and all(stops), "close() did not stop the arm while still connected"
    assert not robot.is_active and not robot.is_open
    robot.close()
    robot.open()  # reconnect: inactive and at rest
    assert not robot.is_active
    assert _at_rest(rig, robot), f"the arm was left moving: dq = {robot.state().dq}"
    with pytest.raises(NotActive):
        robot.command_velocity(np.zeros(robot.n_joints))


# -- AGVs ------------------------------------------------------------------------------------------


def _check_odometry(o: AGVOdometry) -> None:
    assert isinstance(o, AGVOdometry)
    assert all(math.isfinite(v) for v in (o.x, o.y, o.theta, o.v, o.omega, o.t))


def test_agv_drives_within_limits_and_stops(agv_rig):
    rig = agv_rig
    agv = rig.make()
    agv.open()
    step = lambda: rig.advance(agv)  # noqa: E731
    assert wait_until(lambda: agv.status().link_ok, step)
    st = agv.status()
    assert isinstance(st, AGVStatus) and isinstance(st.faults, tuple)
    assert all(isinstance(f, str) for f in st.faults)
    start = agv.odometry()
    _check_odometry(start)
    v, w = 0.5 * agv.v_max, 0.25 * agv.omega_max
    agv.command(v, w)
    assert wait_until(lambda: rig.sent(agv)[-1:] == [(v, w)], step), rig.sent(agv)[-3:]
    assert wait_until(lambda: agv.odometry().v > 0.5 * v and agv.odometry().omega > 0.5 * w, step)
    agv.stop()
    assert wait_until(lambda: rig.sent(agv)[-1:] == [(0.0, 0.0)], step)
    assert wait_until(lambda: abs(agv.odometry().v) < 1e-3 and abs(agv.odometry().omega) < 1e-3, step)
    end = agv.odometry()
    _check_odometry(end)
    assert math.hypot(end.x - start.x, end.y - start.y) > 0.01 and end.t > start.t
    assert isinstance(agv.status(), AGVStatus)


def test_agv_refuses_commands_beyond_its_limits_and_sends_nothing(agv_rig):
    rig = agv_rig
    agv = rig.make()
    agv.open()
    n = len(rig.sent(agv))
    vm, wm = agv.v_max, agv.omega_max
    bad = [
        (1.01 * vm, 0.0),
        (-1.5 * vm, 0.0),
        (0.0, 1.01 * wm),
        (0.0, -2.0 * wm),
        (math.nan, 0.0),
        (0.0, math.nan),
        (math.inf, 0.0),
        (0.0, -math.inf),
    ]
    for v, w in bad:
        with pytest.raises(ValueError, match="outside"):
            agv.command(v, w)
    agv.stop()  # a marker: once it has arrived, anything sent before it has arrived too
    assert wait_until(lambda: len(rig.sent(agv)) > n, lambda: rig.advance(agv))
    assert rig.sent(agv)[n:] == [(0.0, 0.0)], "a refused command reached the AGV"
    odo = agv.odometry()
    assert abs(odo.v) < 1e-3 and abs(odo.omega) < 1e-3  # still at rest
