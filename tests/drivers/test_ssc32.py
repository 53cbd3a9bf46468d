"""SSC32Robot through a real pseudo-terminal, against the SSC-32 emulator (``drivers.ssc32_emulator``).

Timing: nothing here asserts a rate or a delay. Samples are sent as fast as
the test calls (the backend integrates them by count, not by the wall clock),
what reached the board is read from the emulator's own log, and faults are
waited for with a generous deadline. The link's reply timeout is 1 s
(``ssc32_params``), so a stalled thread on a loaded machine does not trip a
fault in the tests that are not about one.
"""

from __future__ import annotations

import os
import re
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from drivers import registry
from drivers.errors import DeviceDisconnected, DeviceNotFound, DriverError, LimitViolation, RobotError
from drivers.robot import PositionRobot
from drivers.ssc32 import SSC32Robot
from drivers.ssc32_emulator import EmulatorConfig
from tests.fakes.ssc32_link import EmulatorOnPty, ssc32_params, start_emulator

pytestmark = pytest.mark.vendor  # goes through a real pty + pyserial

DEADLINE_S = 10.0  # generous: waits end as soon as the event is seen
CHANNELS = [
    {"name": "base", "channel": 0},
    {"name": "shoulder", "channel": 3, "pulse_us_at_zero": 1400.0, "us_per_rad": 600.0, "direction": -1},
    {"name": "elbow", "channel": 7, "min_rad": -0.5, "max_rad": 0.5},
]


def _wait(pred: Callable[[], bool], timeout: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def arm(ssc32_board: EmulatorOnPty) -> Iterator[tuple[EmulatorOnPty, SSC32Robot]]:
    """(board, robot): 3 joints, set-points every 5 ms, group moves every 20 ms; open, inactive."""
    robot = SSC32Robot(ssc32_params(ssc32_board.path, channels=CHANNELS, control_period_s=0.005))
    robot.open()
    yield ssc32_board, robot
    robot.close()


def _pulses(robot: SSC32Robot, q: np.ndarray) -> tuple[int, ...]:
    return tuple(round(c.pulse_us(float(v))) for c, v in zip(robot.params.channels, q, strict=True))


def _wire(board: EmulatorOnPty) -> list[tuple[int, ...]]:
    """Pulses (µs) of every group move the board took, in channel order of ``CHANNELS``."""
    return [tuple(pw for _, pw, _ in m.servos) for m in board.emu.moves_log]


def test_registry_open_and_activate(arm):
    board, robot = arm
    assert registry.resolve("robot", "ssc32") is SSC32Robot
    assert isinstance(robot, PositionRobot) and robot.command_mode == "position"
    info = robot.info()
    assert (info.backend, info.serial, info.firmware) == ("ssc32", board.path, "SSC32-V2.50USB")
    assert robot.joint_names == ("base", "shoulder", "elbow")
    st = robot.state()
    assert np.all(st.q == 0.0) and np.all(st.dq == 0.0) and st.error is None
    assert board.emu.moves == 0, "open() moved the arm"
    robot.activate()  # returns once the board took the hold
    assert board.emu.moves == 1
    (hold,) = board.emu.moves_log
    speeds = robot.params.speeds()
    assert hold.servos == ((0, 1500, speeds[0]), (3, 1400, speeds[1]), (7, 1500, speeds[2]))
    assert hold.time_ms == 20
    assert board.emu.pulse(3) == 1400.0


def test_velocity_stream_goes_out_as_timed_group_moves_every_fourth_sample(arm):
    board, robot = arm
    robot.activate()
    dt = robot.control_period
    ramp = np.linspace(0.0, 1.0, 40)[:, None] * np.array([0.4, -0.3, 0.2])
    q = np.zeros(3)
    for dq in ramp:
        robot.command_velocity(dq)
        q = q + dq * dt
    assert np.allclose(robot.state().q, q, atol=1e-12)  # the state is the integrated set-point
    assert np.allclose(robot.state().dq, ramp[-1])
    assert _wait(lambda: board.emu.moves == 1 + 40 // 4)  # 40 set-points, one move per 4 (20 ms)
    log = list(board.emu.moves_log)[1:]
    assert all(m.time_ms == 20 for m in log)
    assert all(tuple(s for _, _, s in m.servos) == tuple(robot.params.speeds()) for m in log)
    assert _wire(board)[-1] == _pulses(robot, q)
    assert robot.params.channels[1].pulse_us(q[1]) > 1400  # direction -1: the pulse grows as q falls
    assert board.emu.garbage == 0
    robot.deactivate()  # the jerk-limited stop, then the hold; the board reports it done
    assert not robot.is_active and np.all(robot.state().dq == 0)
    q_rest = robot.state().q
    assert np.all(np.sign(q_rest - q) == np.sign(ramp[-1]))  # it decelerated, no jump back
    assert _wire(board)[-1] == _pulses(robot, q_rest)
    assert not board.emu.moving()
    assert tuple(board.emu.pulse(c["channel"]) for c in CHANNELS) == _pulses(robot, q_rest)


def test_command_position_checks_steps_and_limits_before_sending(arm):
    board, robot = arm
    robot.activate()
    v = robot.limits.dq_max * robot.control_period  # the largest step per period (rad)
    for k in range(1, 9):
        robot.command_position(np.array([0.5, 0.5, 0.5]) * v * k / 8)
    assert _wait(lambda: board.emu.moves == 3)
    n = board.emu.moves
    with pytest.raises(LimitViolation, match="set-point step"):
        robot.command_position(robot.state().q + np.array([0.0, 1.1, 0.0]) * v)
    robot.recover()
    with pytest.raises(LimitViolation, match="outside"):
        for _ in range(2000):  # creep up to the elbow's 0.5 rad limit
            robot.command_velocity(np.array([0.0, 0.0, robot.limits.dq_max[2] * 0.5]))
    assert robot.error() == "joint_position_limits_violation"
    assert robot.state().q[2] <= 0.5
    robot.recover()
    assert robot.error() is None
    with pytest.raises(ValueError, match="shape"):
        robot.command_position(np.zeros(4))
    robot.deactivate()
    assert all(pw[2] <= round(robot.params.channels[2].pulse_us(0.5)) for pw in _wire(board)[n:])


def test_readback_follows_the_board_pulses(arm):
    _, robot = arm
    robot.activate()
    for _ in range(40):
        robot.command_velocity(np.array([0.3, 0.3, 0.0]))
    robot.deactivate()
    q = robot.state().q
    n = robot.link_status().readbacks
    assert _wait(lambda: robot.link_status().readbacks > n + 1)
    _, q_read = robot.readback()
    resolution = 10.0 / np.array([c.us_per_rad for c in robot.params.channels])
    assert np.all(np.abs(q_read - q) <= resolution)
    assert robot.error() is None


def test_reopen_takes_over_the_pulses_the_board_holds(arm):
    board, robot = arm
    robot.activate()
    for _ in range(20):
        robot.command_velocity(np.array([0.4, 0.0, -0.4]))
    robot.deactivate()
    q_held = robot.state().q
    robot.close()
    moves = board.emu.moves
    robot.open()
    assert board.emu.moves == moves, "open() moved the arm"
    resolution = 10.0 / np.array([c.us_per_rad for c in robot.params.channels])
    assert np.all(np.abs(robot.state().q - q_held) <= resolution)
    robot.activate()  # the hold: the pulses the board reported, so at most a few µs of motion
    assert _wait(lambda: board.emu.moves == moves + 1)
    assert np.all(np.abs(np.array(_wire(board)[-1]) - np.array(_pulses(robot, q_held))) <= 10)


def test_open_refuses_a_board_holding_a_joint_outside_its_limits():
    board = start_emulator(EmulatorConfig(initial_pulses={7: 2400.0}))  # elbow: +1.41 rad, limit 0.5
    try:
        robot = SSC32Robot(ssc32_params(board.path, channels=CHANNELS))
        with pytest.raises(RobotError, match=r"elbow \(channel 7\) is held at 2400 µs"):
            robot.open()
        assert not robot.is_open and board.emu.moves == 0
    finally:
        board.close()


# -- faults: the arm stops sending motion and holds ---------------------------------------------------


def _moving_arm(board: EmulatorOnPty, robot: SSC32Robot) -> None:
    robot.activate()
    for _ in range(8):
        robot.command_velocity(np.array([0.2, 0.2, 0.2]))
    assert _wait(lambda: board.emu.moves == 3)


def _check_holds(board: EmulatorOnPty, robot: SSC32Robot, error: str) -> None:
    """In ``error``: motion commands raise and reach nothing; deactivate and close do not raise."""
    moves = board.emu.moves
    with pytest.raises(RobotError, match=error):
        robot.command_velocity(np.array([0.2, 0.2, 0.2]))
    with pytest.raises(RobotError, match=error):
        robot.command_position(robot.state().q)
    assert robot.state().error.startswith(error)
    robot.deactivate()  # no stop is possible or needed: the servos hold their last pulse
    assert not robot.is_active and board.emu.moves == moves


def test_a_silent_board_is_a_timeout_and_recover_needs_it_back(arm):
    board, robot = arm
    _moving_arm(board, robot)
    board.emu.mute = True
    assert _wait(lambda: (robot.error() or "").startswith("communication_timeout"))
    assert "no reply to QP" in robot.error()
    _check_holds(board, robot, "communication_timeout")
    with pytest.raises(RobotError, match="recover"):
        robot.recover()
    board.emu.mute = False
    robot.recover()
    assert robot.error() is None
    robot.activate()
    robot.command_velocity(np.array([0.1, 0.0, 0.0]))


@pytest.mark.parametrize(
    ("fault", "error", "detail"),
    [
        (lambda emu: emu.drop_replies(1), "communication_timeout", "no reply to QP"),
        (lambda emu: emu.garble_replies(1), "bad_reply", "QP reply|reads back"),
        (lambda emu: emu.inject_raw(b"hello"), "bad_reply", "unexpected bytes"),
        (lambda emu: emu.power_cycle(), "bad_reply", "no pulse although it was commanded"),
    ],
    ids=["dropped", "garbled", "unsolicited", "board-reset"],
)
def test_bad_replies_put_the_arm_in_error_and_it_holds(arm, fault, error, detail):
    board, robot = arm
    _moving_arm(board, robot)
    fault(board.emu)
    assert _wait(lambda: robot.error() is not None)
    assert robot.error().startswith(error) and re.search(detail, robot.error())
    _check_holds(board, robot, error)
    if error == "bad_reply" and "pulse" in detail:
        with pytest.raises(RobotError, match="recover\\(\\) refused"):
            robot.recover()  # the board no longer holds what was commanded
    else:
        robot.recover()  # the line works again
        assert robot.error() is None


def test_a_vanished_port_is_link_lost_and_close_still_works(arm):
    board, robot = arm
    _moving_arm(board, robot)
    board.emu.close()  # closes the pty master: the port is gone
    with pytest.raises(DriverError, match=robot.params.port):
        for _ in range(100_000):  # the read-back thread sees it, or a write does
            robot.command_velocity(np.array([0.1, 0.1, 0.1]))
    assert _wait(lambda: (robot.error() or "").startswith("link_lost"))
    with pytest.raises(RobotError, match="link_lost"):
        robot.command_velocity(np.zeros(3))
    with pytest.raises(DeviceDisconnected, match="open"):
        robot.recover()
    robot.close()  # no exception: nothing can be sent, the servos hold
    assert not robot.is_open


# -- open errors ------------------------------------------------------------------------------------


def _talker(fd: int, line: bytes, stop: threading.Event) -> threading.Thread:
    def talk() -> None:  # pyserial flushes input on open, so keep talking
        while not stop.wait(0.03):
            os.write(fd, line)

    thread = threading.Thread(target=talk, daemon=True)
    thread.start()
    return thread


def test_open_errors_name_the_port_and_the_baud():
    with pytest.raises(DeviceNotFound, match="/dev/ttyDOES_NOT_EXIST"):
        SSC32Robot(ssc32_params("/dev/ttyDOES_NOT_EXIST")).open()
    silent = start_emulator()
    silent.emu.mute = True
    try:
        robot = SSC32Robot(ssc32_params(silent.path, connect_timeout_s=0.3))
        with pytest.raises(DeviceNotFound, match=r"no SSC-32 answered .* at 115200 baud .*no reply to VER"):
            robot.open()
        assert not robot.is_open
    finally:
        silent.close()
    noisy = start_emulator()
    noisy.emu.stop()  # something else on the line: binary noise, never a version
    stop = threading.Event()
    talker = _talker(noisy.pty.master_fd, b"\x00\x91\xff\r", stop)
    try:
        robot = SSC32Robot(ssc32_params(noisy.path, connect_timeout_s=0.5))
        with pytest.raises(DeviceNotFound, match="no SSC-32 answered"):
            robot.open()
    finally:
        stop.set()
        talker.join()
        noisy.close()
