"""MujocoRobot: close() and deactivate() of a moving arm are jerk-limited stops, like the real backends'.

Every joint-velocity sample the robot gives the world is recorded (a spy on
``SimWorld.arm_command``); the stop is checked on those samples (finite
differences over the 1 ms control period) and on the simulated arm's measured
velocity afterwards. No assertion depends on wall-clock time: in realtime the
tests wait for the arm to move (an event), with a generous deadline.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest

from drivers.errors import RobotError
from drivers.mujoco.robot import MujocoRobot
from drivers.mujoco.world import SimWorld, shared_world
from drivers.types import PANDA_LIMITS
from tests.fakes.mujoco_context import mujoco_context

DT = 1e-3
V = np.array([0.0, 0.3, 0.0, -0.3, 0.0, 0.4, 0.0])  # rad/s: joints 2, 4, 6
N_RAMP = 200


@dataclass
class Rig:
    robot: MujocoRobot
    world: SimWorld
    sent: list[np.ndarray] = field(default_factory=list)
    interrupt_at: int | None = None  # raise KeyboardInterrupt instead of sending sample number k

    def samples(self) -> np.ndarray:
        return np.array(self.sent)


@pytest.fixture(params=["lockstep", "realtime"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    ctx = mujoco_context(clock=request.param)
    world = shared_world(ctx)
    robot = MujocoRobot(None, ctx)
    r = Rig(robot, world)
    real = world.arm_command

    def spy(dq: np.ndarray, *args: object, **kw: object) -> None:
        if r.interrupt_at is not None and len(r.sent) == r.interrupt_at:
            r.interrupt_at = None
            raise KeyboardInterrupt  # what a second Ctrl-C during the stop raises
        r.sent.append(np.array(dq, dtype=float))
        real(dq, *args, **kw)  # type: ignore[arg-type]

    world.arm_command = spy  # type: ignore[method-assign]
    yield r
    robot.close()
    world.close()


def _move(r: Rig) -> None:
    """Ramp to ``V`` (sin^2 over 0.2 s, well inside the limits) and keep going until the arm moves."""
    r.robot.open()
    r.robot.activate()
    for k in range(1, N_RAMP + 1):
        r.robot.command_velocity(V * np.sin(0.5 * np.pi * k / N_RAMP) ** 2)
    deadline = time.monotonic() + 30.0
    while float(np.max(np.abs(r.robot.state().dq))) < 0.5 * float(np.max(np.abs(V))):
        assert time.monotonic() < deadline, "the simulated arm never moved"
        r.robot.command_velocity(V)
        if r.world.lockstep:
            continue
        time.sleep(DT)


def _assert_jerk_limited_stop(r: Rig, first: int, stop_scale: float = 0.9) -> None:
    """Samples ``first``.. decelerate from the stream to exact zero within the scaled limits."""
    s = r.samples()
    a = np.diff(s, axis=0) / DT
    j = np.diff(s, n=2, axis=0) / DT**2
    assert len(s) - first > 20, "not a deceleration: the arm was stopped in a few samples"
    assert np.all(np.abs(a[first - 1 :]) <= stop_scale * PANDA_LIMITS.ddq_max * (1 + 1e-9))
    assert np.all(np.abs(j[first - 2 :]) <= stop_scale * PANDA_LIMITS.dddq_max * (1 + 1e-6))
    assert np.max(np.abs(a[first - 1 :]) / PANDA_LIMITS.ddq_max) > 0.5 * stop_scale  # it braked, not drifted
    assert np.array_equal(s[-1], np.zeros(7)) and np.array_equal(s[-2], np.zeros(7))


def _assert_at_rest(r: Rig) -> None:
    dq = r.world.arm_state()[1]
    assert float(np.max(np.abs(dq))) < r.robot.params.rest_velocity, f"still moving: dq = {dq}"


def test_close_of_a_moving_arm_decelerates_to_rest(rig: Rig):
    _move(rig)
    n_moving = len(rig.sent)
    rig.robot.close()
    assert not rig.robot.is_open
    _assert_jerk_limited_stop(rig, n_moving)
    _assert_at_rest(rig)


def test_deactivate_of_a_moving_arm_decelerates_to_rest(rig: Rig):
    _move(rig)
    n_moving = len(rig.sent)
    rig.robot.deactivate()
    assert rig.robot.is_open and not rig.robot.is_active and rig.robot.error() is None
    _assert_jerk_limited_stop(rig, n_moving)
    _assert_at_rest(rig)
    n = len(rig.sent)
    rig.robot.close()  # at rest already: nothing more is sent
    assert len(rig.sent) == n


def test_close_finishes_a_stop_cut_short_by_ctrl_c(rig: Rig):
    """A second Ctrl-C during deactivate() interrupts the stop; close() still brings the arm to rest."""
    _move(rig)
    n_moving = len(rig.sent)
    rig.interrupt_at = n_moving + 15
    with pytest.raises(KeyboardInterrupt):
        rig.robot.deactivate()
    assert not rig.robot.is_active
    assert np.any(rig.sent[-1] != 0.0), "the stop was not cut short: the case is not exercised"
    rig.robot.close()
    assert len(rig.sent) > n_moving + 20  # the stop went on from where it was cut
    _assert_jerk_limited_stop(rig, n_moving)
    _assert_at_rest(rig)


def test_an_arm_that_does_not_settle_ends_in_stop_timeout():
    """The stop is bounded: a world whose arm is never at rest errs after stop_timeout_s."""
    ctx = mujoco_context()
    world = shared_world(ctx)
    robot = MujocoRobot(MujocoRobot.Params(stop_timeout_s=0.2, rest_velocity=1e-12), ctx)
    try:
        robot.open()
        robot.activate()
        for k in range(1, N_RAMP + 1):
            robot.command_velocity(V * np.sin(0.5 * np.pi * k / N_RAMP) ** 2)
        t0 = world.time
        with pytest.raises(RobotError, match="stop_timeout"):
            robot.stop()
        assert robot.error() == "stop_timeout"
        assert world.time - t0 == pytest.approx(0.2)  # simulated time: the bound held
    finally:
        robot.close()
        world.close()
