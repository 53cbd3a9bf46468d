"""The AGV program (``drivers.agv_pi``) on gpiozero's mock pins.

Control-loop tests drive ``AgvPiProgram`` with an explicit clock, so the
watchdog and the ramps are checked exactly without the wall clock. The pty
tests run the program in real time against ``SerialAGV`` (or a raw host
end) over a real pseudo-terminal and wait for events with generous
deadlines; the only timing assertion is a lower bound (the watchdog cannot
stop the motors before its period).
"""

from __future__ import annotations

import configparser
import itertools
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from drivers import agv_protocol as proto
from drivers.agv_host_link import HostLink
from drivers.agv_kinematics import arc_step, body_twist, wheel_speeds
from drivers.agv_links import FdLink, open_pty_pair
from drivers.agv_pi.config import AgvPiConfig, AgvPiConfigError, load_config, parse_config
from drivers.agv_pi.drivetrain import Drivetrain
from drivers.agv_pi.program import AgvPiProgram, main, run
from drivers.agv_pi.wheel_odometry import WheelOdometer
from drivers.agv_serial import SerialAGV
from tests.fakes.agv_link import serial_agv_params

gpiozero = pytest.importorskip(
    "gpiozero", reason="gpiozero (pip install gpiozero==2.0.1.post3) runs the AGV program"
)
mock_pins = pytest.importorskip("gpiozero.pins.mock")

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "config" / "agv-pi" / "agv-pi.yaml"
DEADLINE_S = 10.0
LEFT = {"forward": 12, "backward": 13, "encoder_a": 5, "encoder_b": 6}
RIGHT = {"forward": 18, "backward": 19, "encoder_a": 20, "encoder_b": 21}
GEOMETRY = {"wheel_radius_m": 0.05, "track_m": 0.3, "encoder_steps_per_rev": 100, "max_wheel_speed_mps": 0.5}
LIMITS = {"accel_max_mps2": 2.0, "alpha_max_radps2": 8.0, "watchdog_s": 0.5}


def _cfg(**kw: Any) -> AgvPiConfig:
    data = {"left": LEFT, "right": RIGHT, "geometry": GEOMETRY, "limits": LIMITS} | kw
    return parse_config(data, "test")


@pytest.fixture
def pins() -> Iterator[Any]:
    """gpiozero's mock pin factory (PWM-capable pins) as the default factory."""
    factory = mock_pins.MockFactory(pin_class=mock_pins.MockPWMPin)
    old = gpiozero.Device.pin_factory
    gpiozero.Device.pin_factory = factory
    yield factory
    factory.reset()
    gpiozero.Device.pin_factory = old


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def agv(pins) -> Iterator[tuple[AgvPiProgram, Clock, Any]]:
    """(program on mock pins, its clock, the pin factory); the host's handshake already done."""
    clock = Clock()
    wheels = Drivetrain(_cfg())
    program = AgvPiProgram(_cfg(), wheels, clock=clock)
    (ver,) = program.handle(proto.encode(proto.Hello(proto.PROTOCOL_VERSION, 1)))
    assert proto.decode_sentence(ver) == proto.Version(2, 1, 0.0, "agv-pi")
    yield program, clock, pins
    wheels.close()


def _duty(pins: Any, gpio: int) -> float:
    return float(pins.pin(gpio).state)


def _duties(pins: Any) -> tuple[float, float, float, float]:
    """PWM duty of (left forward, left backward, right forward, right backward)."""
    lf, lb, rf, rb = (_duty(pins, g) for g in (12, 13, 18, 19))
    return lf, lb, rf, rb


def _run(program: AgvPiProgram, clock: Clock, seconds: float, dt: float = 0.01) -> list[proto.Message]:
    out: list[bytes] = []
    for _ in range(round(seconds / dt)):
        clock.t += dt
        out += program.tick()
    return [proto.decode_sentence(s) for s in out]


def _turn(pins: Any, a: int, b: int, steps: int) -> None:
    """Drive a quadrature encoder on pins ``a``, ``b`` by ``steps`` full cycles (negative: backwards)."""
    pa, pb = pins.pin(a), pins.pin(b)
    first, second = (pa, pb) if steps > 0 else (pb, pa)
    for _ in range(abs(steps)):
        first.drive_low()
        second.drive_low()
        first.drive_high()
        second.drive_high()


# -- config ---------------------------------------------------------------------------------------


def test_example_config_is_valid():
    cfg = load_config(EXAMPLE)
    assert cfg.port == "/dev/serial0" and cfg.limits.watchdog_s == 0.5
    assert cfg.right.encoder_reversed and cfg.geometry.metres_per_step == pytest.approx(
        2 * math.pi * 0.05 / 330
    )
    assert load_config(EXAMPLE, port="/dev/ttyUSB0", baud=None).port == "/dev/ttyUSB0"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"left": LEFT | {"encoder_a": 40}}, "left.encoder_a: got 40; expected less than or equal to 27"),
        (
            {"left": LEFT | {"encoder_a": "5"}},
            "left.encoder_a: got '5'; expected a valid integer",
        ),
        ({"right": RIGHT | {"forward": 12}}, "GPIO 12 is used twice: left.forward and right.forward"),
        ({"geometry": {"wheel_radius_m": 0.05}}, "geometry.track_m: missing"),
        ({"geometry": GEOMETRY | {"track_m": 0}}, "geometry.track_m: got 0; expected greater than 0"),
        ({"baud": 12345}, "baud: got 12345; expected baud 12345 is not a standard rate"),
        ({"odo_rate_hz": 500.0}, "odo_rate_hz (500.0) must be <= control_rate_hz (100.0)"),
        ({"wheels": {}}, "wheels: unknown key"),
    ],
)
def test_config_errors_name_the_key_and_the_value(change, message):
    with pytest.raises(AgvPiConfigError) as info:
        _cfg(**change)
    text = str(info.value)
    assert text.startswith("invalid AGV program config test:")
    assert message in text


def test_config_file_errors(tmp_path):
    with pytest.raises(AgvPiConfigError, match=r"missing\.yaml cannot be read.*copy config/agv-pi/agv-pi"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("left: [1, 2\n")
    with pytest.raises(AgvPiConfigError, match="not valid YAML"):
        load_config(bad)
    bad.write_text("- 1\n")
    with pytest.raises(AgvPiConfigError, match="expected a mapping"):
        load_config(bad)


# -- kinematics and odometry ---------------------------------------------------------------------


def test_wheel_kinematics_round_trip():
    left, right = wheel_speeds(0.2, 1.0, 0.3)
    assert (left, right) == pytest.approx((0.05, 0.35))
    assert body_twist(left, right, 0.3) == pytest.approx((0.2, 1.0))
    assert arc_step(0, 0, 0, 1.0, 0.0) == pytest.approx((1.0, 0.0, 0.0))
    x, y, th = arc_step(0, 0, 0, math.pi / 2, math.pi / 2)  # quarter circle of radius 1
    assert (x, y, th) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_wheel_odometer_straight_and_in_place():
    odo = WheelOdometer(metres_per_step=0.01, track_m=0.5, window_s=0.1)
    odo.update(0.0, 0, 0)
    for k in range(1, 11):
        odo.update(0.01 * k, 5 * k, 5 * k)  # 5 steps per 10 ms on both wheels: 5 m/s
    assert (odo.x, odo.y, odo.theta) == pytest.approx((0.5, 0.0, 0.0))
    assert odo.twist == pytest.approx((5.0, 0.0))
    spin = WheelOdometer(metres_per_step=0.01, track_m=0.5)
    spin.update(0.0, 0, 0)
    spin.update(0.1, -25, 25)  # 0.5 m of opposite wheel travel over a 0.5 m track: 1 rad
    assert (spin.x, spin.y, spin.theta) == pytest.approx((0.0, 0.0, 1.0))
    assert spin.twist == pytest.approx((0.0, 10.0))


# -- the control loop on mock pins, on an explicit clock -----------------------------------------


def test_command_sets_pwm_duty_after_the_ramp(agv):
    program, clock, pins = agv
    assert _duties(pins) == (0.0, 0.0, 0.0, 0.0)
    (ack,) = program.handle(proto.encode(proto.Command(2, 0.2, 0.0)))
    assert proto.decode_sentence(ack) == proto.Ack(2, 0.0)
    _run(program, clock, 0.05)
    mid = _duty(pins, 12)
    assert 0.0 < mid < 0.4, "the speed ramps at accel_max"
    _run(program, clock, 0.2)
    assert _duties(pins) == pytest.approx((0.4, 0.0, 0.4, 0.0))  # 0.2 m/s / 0.5 m/s at duty 1
    assert pins.pin(12).frequency == 1000.0
    program.handle(proto.encode(proto.Command(3, 0.0, 1.0)))  # turn in place, counter-clockwise
    _run(program, clock, 0.4)
    assert _duties(pins) == pytest.approx((0.0, 0.3, 0.3, 0.0))  # wheels at -/+ 0.15 m/s


def test_saturated_wheels_keep_the_curvature(pins):
    clock = Clock()
    cfg = _cfg(limits=LIMITS | {"v_max_mps": 2.0, "omega_max_radps": 5.0, "accel_max_mps2": 10.0})
    wheels = Drivetrain(cfg)
    try:
        program = AgvPiProgram(cfg, wheels, clock=clock)
        program.handle(proto.encode(proto.Hello(2, 1)) + proto.encode(proto.Command(2, 1.0, 2.0)))
        _run(program, clock, 0.3)
        left, right = wheel_speeds(1.0, 2.0, 0.3)  # 0.7, 1.3 m/s: beyond 0.5 m/s at duty 1
        assert _duty(pins, 18) == pytest.approx(1.0)
        assert _duty(pins, 12) == pytest.approx(left / right)
    finally:
        wheels.close()


def test_watchdog_stops_the_motors_at_once_after_half_a_second(agv):
    program, clock, pins = agv
    program.handle(proto.encode(proto.Command(2, 0.2, 0.0)))
    t_cmd = clock.t
    _run(program, clock, 0.48)
    assert _duty(pins, 12) == pytest.approx(0.4) and program.watchdog_stops == 0
    replies = _run(program, clock, 0.04)  # past 0.5 s of silence
    assert clock.t - t_cmd > 0.5
    assert _duties(pins) == (0.0, 0.0, 0.0, 0.0), "PWM 0 at once, no ramp"
    assert program.watchdog_stops == 1 and program.protocol.watchdog_tripped
    sta = [m for m in _run(program, clock, 0.2) + replies if isinstance(m, proto.Status)]
    assert sta and "watchdog" in sta[-1].fault_names and sta[-1].battery_v is None
    program.handle(proto.encode(proto.Ping(3)))  # a heartbeat alone does not restart motion
    _run(program, clock, 0.1)
    assert _duty(pins, 12) == 0.0
    program.handle(proto.encode(proto.Command(4, 0.2, 0.0)))
    _run(program, clock, 0.3)
    assert _duty(pins, 12) == pytest.approx(0.4) and not program.protocol.watchdog_tripped


def test_heartbeats_keep_it_driving(agv):
    program, clock, pins = agv
    program.handle(proto.encode(proto.Command(2, 0.2, 0.0)))
    for seq in range(3, 23):  # 2 s of heartbeats every 0.1 s
        _run(program, clock, 0.1)
        program.handle(proto.encode(proto.Ping(seq)))
    assert _duty(pins, 12) == pytest.approx(0.4) and program.watchdog_stops == 0


def test_stop_decelerates_to_rest(agv):
    program, clock, pins = agv
    program.handle(proto.encode(proto.Command(2, 0.2, 0.0)))
    _run(program, clock, 0.3)
    program.handle(proto.encode(proto.Stop(3)))
    samples = []
    for _ in range(20):
        _run(program, clock, 0.01)
        samples.append(_duty(pins, 12))
    assert samples[0] < 0.4 and samples[-1] == 0.0
    assert all(b <= a for a, b in itertools.pairwise(samples)), "monotonic deceleration"
    assert not program.protocol.watchdog_tripped


def test_bad_frames_never_move_the_wheels(agv):
    program, clock, pins = agv
    body = b"CMD,2,0.2000,0.0000"
    v1 = b"$" + body + b"*" + f"{proto.xor_checksum(body):02X}".encode() + b"\r\n"
    good = proto.encode(proto.Command(2, 0.05, 0.0))
    bad = [
        good.replace(b"0.0500", b"0.1400"),  # the double flip XOR could not see
        proto.frame("CMD,2,0.2,0.0", bad_checksum=True),
        v1,
        proto.frame("CMD,2,nan,0.0"),
        b"$CMD,2,0.2,0.0\r\n",
        b"\x00\xff noise",
        proto.encode(proto.Command(1, 0.2, 0.0)),  # the HEL's own seq: repeated
        proto.encode(proto.Odometry(0, 0, 0, 0, 0, 0, 1)),  # wrong direction
    ]
    replies = [proto.decode_sentence(r) for r in program.handle(b"".join(bad))]
    _run(program, clock, 0.3)
    assert _duties(pins) == (0.0, 0.0, 0.0, 0.0)
    assert program.protocol.commands == 0 and all(isinstance(r, proto.AgvError) for r in replies)
    e = program.protocol.stats.errors
    assert e["checksum"] == 2 and e["version"] == 1 and e["bad_value"] == 1 and e["truncated"] == 1
    assert e["noise"] == 1 and e["seq_repeated"] == 1 and e["unknown_sentence"] == 1
    fresh = AgvPiProgram(_cfg(), program.wheels, clock=clock)  # no handshake yet
    (err,) = fresh.handle(proto.encode(proto.Command(5, 0.2, 0.0)))
    assert proto.decode_sentence(err).code == 7
    _run(fresh, clock, 0.2)
    assert _duty(pins, 12) == 0.0


def test_encoder_edges_become_odometry(agv):
    program, clock, pins = agv
    _run(program, clock, 0.05)
    _turn(pins, 5, 6, 50)  # left wheel: half a revolution forward
    _turn(pins, 20, 21, 50)  # right wheel too
    odo = [m for m in _run(program, clock, 0.05) if isinstance(m, proto.Odometry)]
    half_rev = math.pi * 0.05
    assert odo[-1].x == pytest.approx(half_rev, abs=1e-4) and odo[-1].y == pytest.approx(0.0)
    assert odo[-1].theta == pytest.approx(0.0) and odo[-1].v > 0
    _turn(pins, 5, 6, -100)  # left wheel a full revolution back, right wheel still: a left turn
    odo += [m for m in _run(program, clock, 0.05) if isinstance(m, proto.Odometry)]
    assert odo[-1].theta == pytest.approx(2 * math.pi * 0.05 / 0.3, abs=1e-5)  # (d_right - d_left) / track
    seqs = [m.seq for m in odo]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_reversed_encoder_counts_forward(pins):
    wheels = Drivetrain(_cfg(right=RIGHT | {"encoder_reversed": True}, left=LEFT | {"enable": 16}))
    try:
        _turn(pins, 20, 21, -7)
        _turn(pins, 5, 6, 3)
        assert wheels.steps() == (3, 7)
        assert _duty(pins, 16) == 1.0, "the enable pin is held high"
        wheels.drive(0.5, -0.25)
        assert wheels.duties() == (0.5, -0.25) and _duties(pins) == (0.5, 0.0, 0.0, 0.25)
        with pytest.raises(ValueError, match="finite"):
            wheels.drive(float("nan"), 0.0)
        wheels.stop()
        assert _duties(pins) == (0.0, 0.0, 0.0, 0.0)
    finally:
        wheels.close()


# -- real time, over a real pseudo-terminal ------------------------------------------------------


def _wait(pred, timeout=DEADLINE_S, period=0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period)
    return pred()


@pytest.fixture
def on_pty(pins) -> Iterator[tuple[AgvPiProgram, str, Any]]:
    """(program, pty slave path for the host, pins): the program serving the pty master in a thread."""
    pty = open_pty_pair()
    cfg = _cfg()
    wheels = Drivetrain(cfg)
    program = AgvPiProgram(cfg, wheels)
    stop = threading.Event()
    thread = threading.Thread(target=run, args=(program, FdLink(pty.master_fd), stop), daemon=True)
    thread.start()
    yield program, pty.path, pins
    stop.set()
    thread.join(timeout=DEADLINE_S)
    wheels.close()
    os.close(pty.master_fd)
    pty.close_slave()


@pytest.mark.vendor
def test_serial_agv_drives_the_program_over_a_pty(on_pty):
    program, path, pins = on_pty
    agv = SerialAGV(serial_agv_params(path, link_timeout_s=2.0, heartbeat_s=0.05))
    agv.open()
    try:
        assert agv.status().firmware == "agv-pi" and agv.status().agv_protocol_version == 2
        agv.command(0.2, 0.0)
        assert _wait(lambda: _duties(pins) == pytest.approx((0.4, 0.0, 0.4, 0.0)))
        _turn(pins, 5, 6, 20)
        _turn(pins, 20, 21, 20)
        assert _wait(lambda: agv.odometry().x == pytest.approx(20 * 2 * math.pi * 0.05 / 100, abs=1e-4))
        agv.stop()
        assert _wait(lambda: _duties(pins) == (0.0, 0.0, 0.0, 0.0))
        assert program.watchdog_stops == 0 and program.protocol.rx_errors == 0
        assert agv.status().protocol.total_errors == 0
    finally:
        agv.close()


class RawHost:
    """The host end as raw writes to the pty slave; a thread keeps reading (decoded by a ``HostLink``)."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        self.host = HostLink(link_timeout_s=DEADLINE_S)
        self.received: list[proto.Message] = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        link = FdLink(self.fd)
        while not self._done.is_set():
            data = link.read_available(0.05)
            with self._lock:
                self.received += self.host.receive(data, time.monotonic())

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def messages(self) -> list[proto.Message]:
        with self._lock:
            return list(self.received)

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=DEADLINE_S)
        os.close(self.fd)


@pytest.mark.vendor
def test_watchdog_and_bad_frames_over_a_pty(on_pty):
    program, path, pins = on_pty
    raw = RawHost(path)
    try:
        hello = raw.host.hello()
        raw.write(proto.encode(hello))
        assert _wait(lambda: raw.host.session)
        bad = proto.encode(proto.Command(hello.seq + 1, 0.05, 0.0)).replace(b"0.0500", b"0.1400")
        raw.write(bad + proto.frame("CMD,3,0.3,0.0", bad_checksum=True) + b"$CMD,4,0.3\r\n")
        assert _wait(lambda: program.protocol.rx_errors >= 3)
        assert _wait(lambda: sum(isinstance(m, proto.AgvError) for m in raw.messages()) >= 3)
        assert _duties(pins) == (0.0, 0.0, 0.0, 0.0), "bad frames never move the wheels"
        raw.write(proto.encode(proto.Command(hello.seq + 5, 0.2, 0.0)))
        t_sent = time.monotonic()
        assert _wait(lambda: _duty(pins, 12) > 0.0)
        assert _wait(lambda: program.watchdog_stops == 1)  # the host then says nothing
        assert time.monotonic() - t_sent >= 0.5, "not before the watchdog period"
        assert _duties(pins) == (0.0, 0.0, 0.0, 0.0)

        def watchdog_reported() -> bool:
            return any(isinstance(m, proto.Status) and "watchdog" in m.fault_names for m in raw.messages())

        assert _wait(watchdog_reported)
    finally:
        raw.close()


@pytest.mark.vendor
def test_command_line_program_stops_cleanly_on_sigterm(tmp_path):
    pty = open_pty_pair()
    env = os.environ | {"PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.agv_pi", "--config", str(EXAMPLE), "--port", pty.path, "--mock-pins"],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    host = HostLink(link_timeout_s=2.0)
    link = FdLink(pty.master_fd)
    try:
        deadline = time.monotonic() + DEADLINE_S
        while not host.session and time.monotonic() < deadline:
            link.write(proto.encode(host.hello()))  # until the program has opened the port and answers
            host.receive(link.read_available(0.2), time.monotonic())
        assert host.session and host.firmware == "agv-pi"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=DEADLINE_S)
        assert proc.returncode == 0, err
        assert "SIGTERM: stopping" in err and "stopped:" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(pty.master_fd)
        pty.close_slave()


def test_command_line_errors(tmp_path, capsys):
    bad = tmp_path / "agv.yaml"
    bad.write_text("left: {forward: 99}\n")
    assert main(["--config", str(bad)]) == 2
    assert "left.forward: got 99" in capsys.readouterr().err
    assert main(["--config", str(EXAMPLE), "--check-config"]) == 0
    assert '"watchdog_s": 0.5' in capsys.readouterr().out


def test_systemd_unit_runs_the_program():
    unit = configparser.ConfigParser(interpolation=None, strict=False)
    unit.optionxform = str
    unit.read(REPO / "config" / "agv-pi" / "agv-pi.service")
    svc = unit["Service"]
    assert "-m drivers.agv_pi --config /etc/agv-pi.yaml" in svc["ExecStart"]
    assert "--check-config" in svc["ExecStartPre"]
    assert (svc["KillSignal"], svc["Restart"], svc["RestartPreventExitStatus"]) == (
        "SIGTERM",
        "on-failure",
        "2",
    )
    assert "gpio" in svc["SupplementaryGroups"] and "dialout" in svc["SupplementaryGroups"]
    assert unit["Install"]["WantedBy"] == "multi-user.target"
