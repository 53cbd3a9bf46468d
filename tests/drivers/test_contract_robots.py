"""Contract test, robots: limits, refused and rejected commands, following a stream, stopping.

Rigs (how each backend case is built and driven without hardware): ``tests/fakes/contract_rigs.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.errors import LimitViolation, NotActive
from drivers.robot import Robot
from drivers.types import RobotState
from tests.fakes.contract_rigs import RobotRig, params_of, rig_fixture, wait_until

robot_rig = pytest.fixture(params=params_of("robot"))(rig_fixture)


@pytest.fixture
def open_robot(robot_rig: RobotRig) -> Robot:
    """A new robot of ``robot_rig``, opened (stopped and closed by the rig's teardown)."""
    return robot_rig.make_open()


#: A short, smooth joint-velocity ramp 0 -> AMP (sin^2, 0.2 s): at most ~1.6 rad/s^2 and ~25 rad/s^3,
#: far inside both the Panda's and the FR3's limits. Joints 2, 4, 6 only (FR3's joint 7 chatters).
AMP = np.array([0.0, 0.2, 0.0, 0.2, 0.0, 0.2, 0.0])
N_RAMP = 200
RAMP = np.outer(np.sin(0.5 * math.pi * np.arange(1, N_RAMP + 1) / N_RAMP) ** 2, AMP)
REST = 5e-3  # rad/s: "at rest" for a measured joint velocity


def _at_rest(rig: RobotRig, robot: Robot) -> bool:
    return wait_until(lambda: float(np.max(np.abs(robot.state().dq))) < REST, lambda: rig.idle(robot))


def test_robot_limits_are_consistent(open_robot):
    robot = open_robot
    lim, n = robot.limits, robot.n_joints
    assert n == len(robot.joint_names) == lim.n == len(AMP)
    for name in ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max"):
        arr = np.asarray(getattr(lim, name))
        assert arr.shape == (n,) and np.all(np.isfinite(arr)), name
    assert np.all(lim.q_min < lim.q_max)
    assert np.all(lim.dq_max > 0) and np.all(lim.ddq_max > 0) and np.all(lim.dddq_max > 0)
    assert robot.control_period > 0


def test_open_robot_is_readable_but_refuses_commands(robot_rig, open_robot):
    rig, robot = robot_rig, open_robot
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


def test_active_robot_rejects_bad_commands_without_sending_them(robot_rig, open_robot):
    rig, robot = robot_rig, open_robot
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


def test_active_robot_follows_a_smooth_stream_and_deactivate_stops_it(robot_rig, open_robot):
    rig, robot = robot_rig, open_robot
    robot.activate()
    q0 = robot.state().q
    rig.stream(robot, RAMP)
    moved = robot.state().q - q0
    expected = AMP * N_RAMP * robot.control_period / 2  # integral of the ramp
    on = AMP > 0
    # a wall-clock backend (franky-sim) keeps moving at the ramp's end speed while this thread is
    # descheduled before it reads the state: the upper bound leaves room for that, not for a unit error
    assert np.all(moved[on] > 0.5 * expected[on]) and np.all(moved[on] < 3.0 * expected[on]), moved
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


def test_robot_close_deactivates_first(robot_rig, open_robot):
    rig, robot = robot_rig, open_robot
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
