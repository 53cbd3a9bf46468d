"""SSC-32 protocol formatting / parsing, the backend's config, and the emulator's parser and slew (no I/O)."""

from __future__ import annotations

import math
import os

import pydantic
import pytest

from drivers import ssc32_protocol as proto
from drivers.errors import ProtocolError
from drivers.ssc32 import SSC32Channel, SSC32Robot
from drivers.ssc32_emulator import EmulatorConfig, SSC32Emulator

# -- formatting and parsing -------------------------------------------------------------------------


def test_group_move_format():
    moves = [proto.ServoMove(0, 1500, 750), proto.ServoMove(17, 750), proto.ServoMove(5, 2250, 100)]
    assert proto.format_group_move(moves, 20) == b"#0P1500S750#17P750#5P2250S100T20\r"
    assert proto.format_group_move(moves[:1]) == b"#0P1500S750\r"
    with pytest.raises(ValueError):
        proto.format_group_move([], 20)
    with pytest.raises(ValueError):
        proto.format_group_move(moves, 0)


@pytest.mark.parametrize(
    ("args", "match"),
    [((32, 1500), "channel 32"), ((0, 499), "outside"), ((0, 2501), "outside"), ((0, 1500, 0), "speed")],
)
def test_servo_move_refuses_what_the_board_cannot_do(args, match):
    with pytest.raises(ValueError, match=match):
        proto.ServoMove(*args)


def test_queries_and_replies():
    assert proto.format_query_pulses([0, 5, 31]) == b"QP 0 QP 5 QP 31\r"
    assert proto.format_stop(3) == b"STOP 3\r"
    assert proto.parse_pulse_reply(bytes([150, 75, 0]), 3) == (1500, 750, 0)
    with pytest.raises(ProtocolError, match="2 bytes, expected 3"):
        proto.parse_pulse_reply(bytes([150, 75]), 3)
    with pytest.raises(ProtocolError, match="above"):
        proto.parse_pulse_reply(bytes([251]), 1)
    assert proto.parse_motion_status(b"+") is True
    assert proto.parse_motion_status(b".") is False
    with pytest.raises(ProtocolError, match="expected"):
        proto.parse_motion_status(b"x")
    assert proto.parse_version(b"SSC32-V2.50USB\r") == "SSC32-V2.50USB"
    for bad in (b"\r", b"\xff\xfe\r"):
        with pytest.raises(ProtocolError):
            proto.parse_version(bad)


def test_wire_budget():
    n = proto.group_move_length(range(7), [1194] * 7, 20)
    assert n == len(proto.format_group_move([proto.ServoMove(c, 2500, 1194) for c in range(7)], 20))
    assert proto.wire_time_s(n, 115200) < 0.75 * 0.02 < proto.wire_time_s(n, 38400)
    assert proto.speed_cap_us_s(1.5, 2000 / math.pi, 1.25) == 1194


# -- config -----------------------------------------------------------------------------------------


def test_channel_calibration_round_trip():
    c = SSC32Channel(name="j", channel=3, pulse_us_at_zero=1400.0, us_per_rad=600.0, direction=-1)
    assert c.pulse_us(0.5) == pytest.approx(1100.0)
    assert c.angle_rad(1100.0) == pytest.approx(0.5)
    assert c.angle_rad(c.pulse_us(-0.3)) == pytest.approx(-0.3)


def test_defaults_are_a_7_joint_arm_at_50_hz():
    p = SSC32Robot.Params(port="/dev/ttyUSB0")
    robot = SSC32Robot(p)
    assert robot.n_joints == 7 and robot.command_mode == "position" and robot.hardware
    assert robot.control_period == 0.02 and p.moves_every == 1 and p.time_ms == 20
    assert robot.limits.n == 7
    assert SSC32Robot.control_period_of(SSC32Robot.Params(port="x", control_period_s=0.001)) == 0.001


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"baud": 4800}, "baud 4800 is not a rate the SSC-32 supports"),
        ({"baud": "115200"}, "baud"),
        ({"baud": 38400}, r"move_period_s 0.02 s is too short at baud 38400.*baud 115200"),
        ({"baud": 9600, "move_period_s": 0.05, "control_period_s": 0.05}, r"use move_period_s >= 0.123"),
        ({"control_period_s": 0.015}, "whole multiple of control_period_s"),
        ({"move_period_s": 0.01}, "move_period_s"),
        ({"channels": []}, "at least one joint"),
        ({"channels": [{"name": "a", "channel": 1}, {"name": "b", "channel": 1}]}, r"channels\[1\].channel"),
        ({"channels": [{"name": "a", "channel": 1}, {"name": "a", "channel": 2}]}, r"channels\[1\].name"),
        ({"channels": [{"name": "a", "channel": 32}]}, r"channels.0.channel"),
        ({"channels": [{"name": "a", "channel": 0, "direction": 2}]}, "direction must be"),
        ({"channels": [{"name": "a", "channel": 0, "direction": True}]}, "direction"),
        ({"channels": [{"name": "a", "channel": 0, "min_rad": 0.5, "max_rad": 0.1}]}, "min_rad"),
        ({"channels": [{"name": "a", "channel": 0, "start_rad": 2.0}]}, "start_rad"),
        ({"channels": [{"name": "a", "channel": 0, "max_rad": 2.0}]}, r"max_rad = 2.0 rad is pulse 2773 µs"),
        ({"channels": [{"name": "a", "channel": 0, "us_per_rad": 0.0}]}, "us_per_rad"),
        ({"bogus": 1}, "Extra inputs"),
    ],
)
def test_bad_config_names_the_key(kw, match):
    with pytest.raises(pydantic.ValidationError, match=match):
        SSC32Robot.Params.model_validate({"port": "/dev/ttyUSB0"} | kw)


def test_slower_moves_fit_slower_lines():
    p = SSC32Robot.Params(port="x", baud=9600, move_period_s=0.13, control_period_s=0.01)
    assert p.moves_every == 13 and p.time_ms == 130


# -- the emulator, driven directly ------------------------------------------------------------------


@pytest.fixture
def board():
    emu = SSC32Emulator(os.open(os.devnull, os.O_RDWR), EmulatorConfig(initial_pulses={1: 1500.0}))
    yield emu
    emu.close()


def _run(emu: SSC32Emulator, seconds: float, dt: float = 0.001) -> None:
    for _ in range(round(seconds / dt)):
        emu.step(dt)


def test_emulator_replies(board):
    assert board.handle(b"VER\r") == [b"SSC32-V2.50USB\r"]
    assert board.handle(b"Q\r") == [b"."]
    assert board.handle(b"QP 0 QP 1\r") == [bytes([0, 150])]  # channel 0: no pulse yet
    assert board.handle(b"qp1\r") == [bytes([150])]  # case and spaces do not matter
    assert board.handle(b"\n") == []


def test_emulator_slews_at_s_and_arrives_at_t_together(board):
    # byte by byte, with spaces: channel 1 has 500 µs to go at <= 1000 µs/s, so the group takes 0.5 s
    for b in b"#1 P2000 S1000 #0 P1000 T100\r":
        assert board.handle(bytes([b])) == []
    assert board.pulse(0) == 1000.0  # a channel without a pulse takes its first target at once
    assert board.handle(b"Q\r") == [b"+"]
    _run(board, 0.25)
    assert board.pulse(1) == pytest.approx(1750.0, abs=2.0)
    _run(board, 0.26)
    assert board.pulse(1) == 2000.0 and board.handle(b"Q\r") == [b"."]
    # T alone: 1 s for 1000 µs and 500 µs, both arrive together
    board.handle(b"#1P1000#0P1500T1000\r")
    _run(board, 0.5)
    assert (board.pulse(1), board.pulse(0)) == pytest.approx((1500.0, 1250.0), abs=2.0)
    board.handle(b"STOP 1\r")
    _run(board, 0.6)
    assert board.pulse(1) == pytest.approx(1500.0, abs=2.0) and board.pulse(0) == 1500.0
    assert board.moves == 2 and board.garbage == 0
    (first, second) = board.moves_log
    assert first.servos == ((1, 2000, 1000), (0, 1000, None)) and first.time_ms == 100
    assert second.time_ms == 1000


def test_emulator_ignores_and_counts_garbage(board):
    bad = [
        b"#40P1500\r",  # no channel 40
        b"#1P3000\r",  # pulse out of range
        b"#1P1500S0\r",  # zero speed
        b"#1X1500\r",  # unknown field
        b"HELLO\r",
        b"QP 40\r",
        b"\xc3\xa9\r",  # non-ASCII
        b"#1P" + b"9" * 600 + b"\r",  # overlong
    ]
    for line in bad:
        assert board.handle(line) == []
    assert board.garbage == len(bad) and board.moves == 0
    assert board.pulse(1) == 1500.0
    assert board.handle(b"#1P16\x1b#1P1600\r") == [] and board.target(1) == 1600.0  # ESC drops the line


def test_emulator_fault_injection(board):
    board.drop_replies(1)
    assert board.handle(b"QP 1\r") == [] and board.replies_dropped == 1
    board.garble_replies(1)
    (garbled,) = board.handle(b"QP 1\r")
    assert garbled != bytes([150]) and len(garbled) == 2
    board.mute = True
    assert board.handle(b"VER\r#1P1000\r") == [] and board.target(1) == 1500.0
    board.mute = False
    board.inject_raw(b"noise")
    assert board.tick() == [b"noise"]
