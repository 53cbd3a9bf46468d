"""Rigs of the contract tests (``tests/drivers/test_contract*.py``): every device backend CI can open.

Each backend is brought up without hardware, the way its own tests do it (the
fixtures live in ``tests/drivers/conftest.py``):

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
camera     replay        an MCAP recording of the mock camera played in a loop
                         (``replay_recordings``, four frames)
camera     replay-mono   the same of the mock camera's ``mono: true, depth: false``
robot      mock          joint-velocity mock arm (Panda limits, mock clock)
robot      mujoco        simulated Panda of a lockstep ``SimWorld``
robot      panda         ``PandaRobot`` over the fake ``panda_py`` (``fake_libfranka``;
                         libfranka 0.9 cannot run here), stepped in lockstep
robot      fr3           ``FR3Robot`` (pylibfranka) against franky-sim (``franky_sim``),
                         paced by the robot's own 1 kHz cycle                  [vendor, slow]
robot      ssc32         ``SSC32Robot`` (position set-points) over a real pty to
                         ``drivers.ssc32_emulator`` (``ssc32_board``)                 [vendor]
agv        mock          unicycle mock AGV (mock clock)
agv        mujoco        simulated AGV of a lockstep ``SimWorld``
agv        agv-serial    ``SerialAGV`` over a real pty to ``drivers.agv_firmware_sim``
                         (``agv_firmware``; every host byte is recorded)              [vendor]
========== ============= ===============================================================

A failed ``open()`` is provoked where a backend has a way to fail without
hardware (the mocks have none): a camera name already open in the same MuJoCo
world, an invalid ``sim:`` section, a missing ``.bag`` or ``.mcap``, an unknown emulator
serial, a refused libfranka connection, a serial port that does not exist.

Time: simulated backends are advanced explicitly (mock clock / ``world.step``),
real-time ones are polled until an event or a count shows up; nothing asserts a
wall-clock rate.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pytest

from drivers import agv_protocol as proto
from drivers import registry
from drivers.agv import AGV
from drivers.agv_serial import SerialAGV
from drivers.basler import BaslerCamera
from drivers.camera import Camera
from drivers.device import BackendParams, Device
from drivers.franka import FR3Robot, PandaRobot
from drivers.mock.agv import MockAGV
from drivers.mock.camera import MockCamera
from drivers.mock.robot import MockRobot
from drivers.mujoco.agv import MujocoAGV
from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.robot import MujocoRobot
from drivers.mujoco.world import shared_world
from drivers.realsense import SR300Camera
from drivers.replay import ReplayCamera
from drivers.robot import Robot
from drivers.ssc32 import SSC32Robot
from drivers.types import AGVOdometry, Frame, RobotState
from tests.fakes.agv_link import serial_agv_params
from tests.fakes.libfranka import PANDA_FAKE_PARAMS
from tests.fakes.mujoco_context import mujoco_context
from tests.fakes.realsense_scene import INVALID_PX as SR300_INVALID_PX
from tests.fakes.ssc32_link import ssc32_params

KIND_BASE = {"camera": Camera, "robot": Robot, "agv": AGV}
HARDWARE = {
    ("camera", "sr300"),
    ("camera", "basler"),
    ("robot", "panda"),
    ("robot", "fr3"),
    ("robot", "ssc32"),
}

vendor = pytest.mark.vendor

#: (kind, case, registry name, marks) of every case below.
CASES: list[tuple[str, str, str, tuple[pytest.MarkDecorator, ...]]] = [
    ("camera", "mock", "mock", ()),
    ("camera", "mock-mono", "mock", ()),
    ("camera", "mujoco", "mujoco", ()),
    ("camera", "mujoco-basler", "mujoco", ()),
    ("camera", "sr300", "sr300", (vendor,)),
    ("camera", "basler", "basler", (vendor,)),
    ("camera", "replay", "replay", ()),
    ("camera", "replay-mono", "replay", ()),
    ("robot", "mock", "mock", ()),
    ("robot", "mujoco", "mujoco", ()),
    ("robot", "panda", "panda", ()),
    ("robot", "fr3", "fr3", (vendor, pytest.mark.slow)),
    ("robot", "ssc32", "ssc32", (vendor,)),
    ("agv", "mock", "mock", ()),
    ("agv", "mujoco", "mujoco", ()),
    ("agv", "agv-serial", "agv-serial", (vendor,)),
]

#: (kind, case) -> registry name.
REGISTRY_NAMES = {(kind, case): name for kind, case, name, _ in CASES}


def params_of(kind: str | None = None) -> list[Any]:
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

    kind: ClassVar[str]
    case: str
    params: BackendParams
    build: Callable[[BackendParams], Device]
    created: list[Device] = field(default_factory=list)

    @property
    def name(self) -> str:
        """The case's registry name (``CASES``)."""
        return REGISTRY_NAMES[self.kind, self.case]

    @property
    def cls(self) -> type[Device]:
        return registry.resolve(self.kind, self.name)  # type: ignore[arg-type]

    def make(self, params: BackendParams | None = None) -> Any:
        """A new, unopened device (fresh context / world) with ``params`` (default: the rig's)."""
        dev = self.build(self.params if params is None else params)
        self.created.append(dev)
        return dev

    def make_open(self, params: BackendParams | None = None) -> Any:
        """``make(params)``, opened."""
        dev = self.make(params)
        dev.open()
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
    kind: ClassVar[str] = "camera"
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
    kind: ClassVar[str] = "robot"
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
    kind: ClassVar[str] = "agv"
    advance: Callable[[Any], None] = _sleep
    #: (v, omega) setpoints that reached the AGV (its own log, a spy on the world, or the wire).
    sent: Callable[[Any], list[tuple[float, float]]] = _unset


def _camera_rig(case: str, request: pytest.FixtureRequest) -> CameraRig:
    if case in ("mock", "mock-mono"):
        params = MockCamera.Params() if case == "mock" else MockCamera.Params(mono=True, depth=False)
        return CameraRig(
            case,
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
            case,
            params,
            lambda p: MujocoCamera(p, mujoco_context()),
            sim_time=lambda cam: cam.world.time,
            let_time_pass=lambda cam: cam.world.step(100),
        )
    if case == "sr300":
        path, _, _ = request.getfixturevalue("sr300_scene")
        return CameraRig(
            case,
            SR300Camera.Params(playback_file=path),
            SR300Camera,
            known_invalid=SR300_INVALID_PX,
            colour_only=False,
        )
    if case == "basler":
        folder, _ = request.getfixturevalue("basler_rgb_dir")
        # the backend exports PYLON_CAMEMU for the process; undo that after the test
        request.getfixturevalue("monkeypatch").delenv("PYLON_CAMEMU", raising=False)
        return CameraRig(case, BaslerCamera.Params(emulated=1, image_dir=folder), BaslerCamera)
    if case in ("replay", "replay-mono"):
        files = request.getfixturevalue("replay_recordings")
        mono = case == "replay-mono"
        return CameraRig(
            case,
            ReplayCamera.Params(file=files["mono" if mono else "rgbd"], loop=True),
            ReplayCamera,
            mono=mono,
            known_invalid=() if mono else ((0, 0),),  # the mock's background: no return
            colour_only=mono,  # a recording with depth cannot be made colour-only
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


def _mock_robot_reached(robot: MockRobot) -> int:
    """Samples the mock arm executed (the commands and stops of its history)."""
    return int(np.isin(robot.history().kind, ("command", "stop")).sum())


def _robot_rig(case: str, request: pytest.FixtureRequest) -> RobotRig:
    if case == "mock":
        return RobotRig(case, MockRobot.Params(), MockRobot, reached=_mock_robot_reached)
    if case == "mujoco":
        return RobotRig(
            case,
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
            case,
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
            case,
            params,
            FR3Robot,
            stream=_fr3_stream,
            idle=_sleep,
            reached=lambda r: r.stream_stats().pushed + int(r.motion_active),
        )
    if case == "ssc32":
        board = request.getfixturevalue("ssc32_board")
        # the robot writes group moves only: the board's count of them is what reached the arm
        return RobotRig(
            case, ssc32_params(board.path), SSC32Robot, idle=_sleep, reached=lambda r: board.emu.moves
        )
    raise AssertionError(case)


def _agv_rig(case: str, request: pytest.FixtureRequest) -> AGVRig:
    if case == "mock":
        return AGVRig(
            case,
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
            case,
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

        return AGVRig(case, serial_agv_params(fw.path), SerialAGV, sent=sent)
    raise AssertionError(case)


def build_rig(kind: str, case: str, request: pytest.FixtureRequest) -> Rig:
    return {"camera": _camera_rig, "robot": _robot_rig, "agv": _agv_rig}[kind](case, request)


def rig_fixture(request: pytest.FixtureRequest) -> Iterator[Any]:
    """Body of a rig fixture (``pytest.fixture(params=params_of(kind))(rig_fixture)``): (kind, case)."""
    rig = build_rig(*request.param, request)
    yield rig
    rig.teardown()
