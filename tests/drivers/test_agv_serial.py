"""SerialAGV through a real pseudo-terminal, against the reference firmware simulator."""

from __future__ import annotations

import math
import os
import threading
import time

import pydantic
import pytest

from drivers import agv_protocol as proto
from drivers import registry
from drivers.agv_firmware_sim import AGVFirmwareSim, FirmwareConfig, open_pty_pair
from drivers.agv_serial import SerialAGV
from drivers.errors import DeviceDisconnected, DeviceNotFound
from tests.fakes.agv_link import FIRMWARE_WATCHDOG_S as WATCHDOG_S
from tests.fakes.agv_link import serial_agv_params as _params

pytestmark = pytest.mark.vendor  # goes through a real pty + pyserial


@pytest.fixture
def link(agv_firmware):
    """(sim, agv): firmware simulator on the pty master (``agv_firmware``), SerialAGV on the slave path."""
    agv = SerialAGV(_params(agv_firmware.path))
    agv.open()
    yield agv_firmware.sim, agv
    agv.close()


def _wait(pred, timeout=1.5, period=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period)
    return False


def _check_arc(agv: SerialAGV, v: float, w: float, span: float = 0.4) -> None:
    """Two odometry samples in steady state lie on the unicycle arc of (v, w)."""
    o1 = agv.odometry()
    time.sleep(span)
    o2 = agv.odometry()
    dt = o2.agv_time - o1.agv_time  # the AGV's clock: host arrival times jitter under load
    assert (o1.v, o1.omega, o2.v, o2.omega) == pytest.approx((v, w, v, w), abs=1e-4)
    dth = math.atan2(math.sin(o2.theta - o1.theta), math.cos(o2.theta - o1.theta))
    assert dth == pytest.approx(w * dt, rel=0.05)
    chord = math.hypot(o2.x - o1.x, o2.y - o1.y)
    assert chord == pytest.approx(2 * v / w * math.sin(dth / 2), rel=0.03)
    heading = math.atan2(o2.y - o1.y, o2.x - o1.x)  # chord direction = mid-arc heading
    mid = o1.theta + dth / 2
    assert math.atan2(math.sin(heading - mid), math.cos(heading - mid)) == pytest.approx(0.0, abs=0.02)


def test_registry_and_info(link):
    _, agv = link
    assert registry.resolve("agv", "agv-serial") is SerialAGV
    info = agv.info()
    assert info.backend == "agv-serial" and info.serial == agv.params.port
    assert _wait(lambda: agv.status().battery_frac is not None)  # $STA comes at 5 Hz
    st = agv.status()
    assert st.link_ok and st.faults == () and st.last_rx_age < 0.2
    assert 0.0 < st.battery_frac <= 1.0 and st.battery_v > 19.0


def test_command_integrates_unicycle_and_stop_halts(link):
    sim, agv = link
    agv.command(0.3, 0.8)
    assert _wait(lambda: abs(agv.odometry().v - 0.3) < 1e-4 and abs(agv.odometry().omega - 0.8) < 1e-4)
    _check_arc(agv, 0.3, 0.8)
    # The heartbeat keeps it moving for several watchdog periods without new command() calls.
    time.sleep(3 * WATCHDOG_S)
    assert agv.odometry().v == pytest.approx(0.3, abs=1e-4)
    assert "watchdog" not in agv.status().faults
    agv.stop()
    assert _wait(lambda: agv.odometry().v == 0.0 and agv.odometry().omega == 0.0, timeout=0.5)
    rest = agv.odometry()
    time.sleep(0.15)
    later = agv.odometry()
    assert (later.x, later.y, later.theta) == (rest.x, rest.y, rest.theta)
    st = agv.status()
    assert st.acks > 5 and st.protocol.total_errors == 0
    assert sim.decoder.stats.total_errors == 0  # the host never sent a bad sentence


def test_watchdog_stops_agv_when_host_goes_silent_and_heartbeat_resumes(link):
    sim, agv = link
    agv.command(0.2, 0.0)
    assert _wait(lambda: agv.odometry().v == pytest.approx(0.2, abs=1e-4))
    sim.drop_rx = True  # the AGV no longer hears the host (cut RX wire)
    t_cut = time.monotonic()
    assert _wait(lambda: agv.odometry().v == 0.0, timeout=WATCHDOG_S + 0.5)
    assert time.monotonic() - t_cut >= WATCHDOG_S * 0.8
    assert _wait(lambda: "watchdog" in agv.status().faults, timeout=0.5)
    assert agv.status().link_ok  # AGV -> host still flows
    sim.drop_rx = False  # the next heartbeat re-asserts the setpoint
    assert _wait(lambda: agv.odometry().v == pytest.approx(0.2, abs=1e-4), timeout=0.5)
    assert _wait(lambda: "watchdog" not in agv.status().faults, timeout=0.5)


def test_garbage_from_the_agv_is_counted_and_odometry_stays_correct(link):
    sim, agv = link
    agv.command(0.25, -0.6)
    assert _wait(lambda: abs(agv.odometry().omega + 0.6) < 1e-4)
    sim.corrupt_checksums(5)
    sim.inject_raw(b"\x00\xff\xfe line noise ")
    sim.inject_raw(b"$ODO,1.0,2.0")  # truncated by the next sentence
    sim.inject_raw(b"$" + b"9" * 300 + b"\r\n")  # overlong
    sim.inject_raw(frame_nan := proto.frame("ODO,1.000,nan,0.0,0.0,0.0,0.0"))
    sim.inject_raw(proto.frame(b"ODO,1.000,\xc3\xa9,0,0,0,0"))  # non-ASCII
    sim.inject_raw(proto.frame("ZZZ,1"))
    assert b"nan" in frame_nan
    time.sleep(0.3)
    st = agv.status()
    e = st.protocol.errors
    assert e["checksum"] >= 5 and e["truncated"] >= 1 and e["overlong"] >= 1
    assert e["bad_value"] >= 1 and e["non_ascii"] >= 1 and e["unknown_sentence"] >= 1 and e["noise"] >= 1
    assert st.last_protocol_error and st.link_ok
    odo = agv.odometry()
    assert all(math.isfinite(x) for x in (odo.x, odo.y, odo.theta, odo.v, odo.omega))
    _check_arc(agv, 0.25, -0.6)  # odometry is still exactly the AGV's motion


def test_firmware_ignores_bad_host_sentences():
    sim = AGVFirmwareSim(os.open(os.devnull, os.O_RDWR), FirmwareConfig(watchdog_s=1.0))
    try:
        sim.handle(proto.encode(proto.Command(1, 0.2, 0.1)))
        sim.step(0.01)
        bad = (
            b"\xffgarbage"
            + proto.frame("CMD,2,nan,0.0")
            + proto.frame("CMD,3,0.9,0.0", bad_checksum=True)
            + b"$CMD,4,0.9,0.0\r\n"
            + proto.encode(proto.Odometry(0, 0, 0, 0, 0, 0))  # wrong direction
        )
        replies = sim.handle(bad)
        s = sim.state()
        assert (s.v_set, s.omega_set) == (0.2, 0.1)  # no bad sentence changed the setpoint
        assert s.rx_errors == 5 and s.faults & proto.fault_mask("rx_errors")
        codes = sorted(proto.decode_sentence(r).code for r in replies)
        assert codes == [1, 2, 3, 4]  # checksum, truncated, unknown (ODO to AGV), bad value
        for _ in range(120):  # 1.2 s of silence (bad sentences do not feed the watchdog)
            sim.step(0.01)
        s = sim.state()
        assert (s.v_set, s.v) == (0.0, 0.0) and s.faults & proto.fault_mask("watchdog")
        # an over-limit command is clamped and flagged
        (ack_or_err, *rest) = sim.handle(proto.encode(proto.Command(5, 9.0, 0.0)))
        assert sim.state().v_set == sim.cfg.v_max
        assert {type(proto.decode_sentence(r)) for r in (ack_or_err, *rest)} == {proto.AgvError, proto.Ack}
    finally:
        sim.close()


def test_pty_closed_mid_run_raises_device_disconnected(link):
    sim, agv = link
    agv.command(0.1, 0.0)
    sim.close()  # closes the pty master: the line is gone
    assert _wait(lambda: not agv.status().link_ok, timeout=1.0)
    st = agv.status()
    assert "disconnected" in st.faults
    with pytest.raises(DeviceDisconnected, match=agv.params.port):
        agv.command(0.1, 0.0)
    with pytest.raises(DeviceDisconnected):
        agv.odometry()
    agv.close()  # closing a dead link does not raise


def test_link_timeout_when_agv_goes_quiet(link):
    sim, agv = link
    sim.stop()  # firmware frozen, line still open
    assert _wait(lambda: not agv.status().link_ok, timeout=1.0)
    st = agv.status()
    assert "link_timeout" in st.faults and st.last_rx_age > agv.params.link_timeout_s
    agv.command(0.0, 0.0)  # still writable: not a disconnect


def test_command_limits_are_enforced_before_sending(link):
    sim, agv = link
    n = sim.state().commands
    with pytest.raises(ValueError, match="outside"):
        agv.command(agv.params.v_max * 1.01, 0.0)
    with pytest.raises(ValueError):
        agv.command(float("nan"), 0.0)
    time.sleep(0.1)
    s = sim.state()
    assert s.commands == n and (s.v_set, s.omega_set) == (0.0, 0.0)


def test_open_errors_name_the_port():
    with pytest.raises(DeviceNotFound, match="/dev/ttyDOES_NOT_EXIST"):
        SerialAGV(_params("/dev/ttyDOES_NOT_EXIST")).open()
    pty = open_pty_pair()  # a port with something that is not an AGV on it
    quit_noise = threading.Event()

    def noise():  # pyserial flushes input on open, so keep talking
        while not quit_noise.wait(0.03):
            os.write(pty.master_fd, b"hello world\r\n")

    talker = threading.Thread(target=noise, daemon=True)
    talker.start()
    try:
        agv = SerialAGV(_params(pty.path, connect_timeout_s=0.3))
        with pytest.raises(DeviceNotFound, match=r"no AGV odometry.*noise bytes: [1-9]"):
            agv.open()
        assert not agv.is_open
    finally:
        quit_noise.set()
        talker.join()
        os.close(pty.master_fd)
        pty.close_slave()


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"baud": 12345}, "standard"),
        ({"heartbeat_s": 0.5, "link_timeout_s": 0.5}, "heartbeat_s"),
        ({"v_max": -1.0}, "greater than 0"),
        ({"bogus": 1}, "Extra inputs"),
    ],
)
def test_params_validation(kw, msg):
    with pytest.raises(pydantic.ValidationError, match=msg):
        SerialAGV.Params(**({"port": "/dev/ttyUSB0"} | kw))


def test_find_lists_ports():
    found = SerialAGV.find()
    assert all(d.backend == "agv-serial" and d.extra["port"] for d in found)
