"""SerialAGV through a real pseudo-terminal, against the reference firmware simulator.

Timing: nothing here asserts a rate or an upper bound on a delay. Tests wait
for an event or a count with a generous deadline; the one lower bound (the
AGV's watchdog cannot fire before its period) is safe on a loaded machine.
The link's own windows are wider than the shared fixture's, so a stalled
thread on a busy machine does not trip a loss in the tests that are not about
one.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterator

import pydantic
import pytest

from drivers import agv_protocol as proto
from drivers import registry
from drivers.agv_firmware_sim import AGVFirmwareSim, FdLink, FirmwareConfig, open_pty_pair
from drivers.agv_serial import SerialAGV
from drivers.errors import DeviceDisconnected, DeviceNotFound
from tests.fakes.agv_link import FirmwareOnPty, RecordingLink
from tests.fakes.agv_link import serial_agv_params as _params

pytestmark = pytest.mark.vendor  # goes through a real pty + pyserial

WATCHDOG_S = 0.75  # the firmware's watchdog in these tests (s)
LINK_TIMEOUT_S = 0.6  # the host's (s)
DEADLINE_S = 10.0  # generous: waits end as soon as the event is seen


def _firmware(config: FirmwareConfig | None = None) -> FirmwareOnPty:
    pty = open_pty_pair()
    link = RecordingLink(FdLink(pty.master_fd))
    sim = AGVFirmwareSim(link, config or FirmwareConfig(watchdog_s=WATCHDOG_S))
    sim.start()
    return FirmwareOnPty(sim, pty, link)


@pytest.fixture
def fw() -> Iterator[FirmwareOnPty]:
    f = _firmware()
    yield f
    f.sim.close()
    f.pty.close_slave()


@pytest.fixture
def link(fw: FirmwareOnPty) -> Iterator[tuple[AGVFirmwareSim, SerialAGV]]:
    """(sim, agv): firmware simulator on the pty master, SerialAGV on the slave path."""
    agv = SerialAGV(_params(fw.path, link_timeout_s=LINK_TIMEOUT_S))
    agv.open()
    yield fw.sim, agv
    agv.close()


def _wait(pred, timeout=DEADLINE_S, period=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period)
    return pred()


def _setpoints(fw: FirmwareOnPty) -> list[proto.Message]:
    """The host's CMD / STP sentences on the wire, in order."""
    return [m for m in fw.link.host_sentences() if isinstance(m, (proto.Command, proto.Stop))]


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


def test_registry_info_and_handshake(link, fw):
    _, agv = link
    assert registry.resolve("agv", "agv-serial") is SerialAGV
    info = agv.info()
    assert info.backend == "agv-serial" and info.serial == agv.params.port
    assert info.firmware == "agv-firmware-sim" and "protocol v2" in info.model
    assert _wait(lambda: agv.status().battery_frac is not None)  # $STA comes at 5 Hz
    st = agv.status()
    assert st.link_ok and st.faults == () and st.link_fault is None
    assert st.last_rx_age < LINK_TIMEOUT_S
    assert (st.agv_protocol_version, st.firmware) == (2, "agv-firmware-sim")
    assert (st.link_losses, st.stopped_by_link_loss, st.last_link_fault) == (0, False, None)
    assert 0.0 < st.battery_frac <= 1.0 and st.battery_v > 19.0
    first = fw.link.host_sentences()[0]
    assert first == proto.Hello(proto.PROTOCOL_VERSION, first.seq)


def test_command_integrates_unicycle_and_stop_halts(link):
    sim, agv = link
    agv.command(0.3, 0.8)
    assert _wait(lambda: abs(agv.odometry().v - 0.3) < 1e-4 and abs(agv.odometry().omega - 0.8) < 1e-4)
    _check_arc(agv, 0.3, 0.8)
    # The heartbeat keeps it moving for several watchdog periods without new command() calls.
    time.sleep(2 * WATCHDOG_S)
    assert agv.odometry().v == pytest.approx(0.3, abs=1e-4)
    assert "watchdog" not in agv.status().faults
    agv.stop()
    assert _wait(lambda: agv.odometry().v == 0.0 and agv.odometry().omega == 0.0)
    rest = agv.odometry()
    time.sleep(0.15)
    later = agv.odometry()
    assert (later.x, later.y, later.theta) == (rest.x, rest.y, rest.theta)
    st = agv.status()
    assert st.acks > 5 and st.protocol.total_errors == 0
    assert sim.decoder.stats.total_errors == 0  # the host never sent a bad sentence


def test_agv_that_stops_hearing_the_host_is_stopped_and_stays_stopped(link, fw):
    sim, agv = link
    agv.command(0.2, 0.0)
    assert _wait(lambda: agv.odometry().v == pytest.approx(0.2, abs=1e-4))
    sim.drop_rx = True  # the AGV no longer hears the host (cut RX wire); AGV -> host still flows
    t_cut = time.monotonic()
    assert _wait(lambda: agv.odometry().v == 0.0)
    assert time.monotonic() - t_cut >= WATCHDOG_S * 0.8  # the AGV's watchdog, not anything earlier
    assert _wait(lambda: "watchdog" in agv.status().faults)
    assert _wait(lambda: agv.status().link_losses == 1)
    st = agv.status()
    assert st.last_link_fault in ("ack_timeout", "agv_watchdog") and st.stopped_by_link_loss
    n_before = len(_setpoints(fw))
    sim.drop_rx = False
    assert _wait(lambda: agv.status().link_ok)  # the AGV answers the host's $HEL again
    time.sleep(2 * 0.05)  # a few heartbeats
    assert agv.odometry().v == 0.0 and sim.state().v_set == 0.0, "motion never resumes by itself"
    after = _setpoints(fw)[n_before:]
    assert after and all(isinstance(m, proto.Stop) for m in after)
    assert agv.status().stopped_by_link_loss
    agv.command(0.2, 0.0)  # an explicit new command
    assert _wait(lambda: agv.odometry().v == pytest.approx(0.2, abs=1e-4))
    assert _wait(lambda: "watchdog" not in agv.status().faults)
    assert not agv.status().stopped_by_link_loss


def test_link_loss_sends_stop_and_refuses_motion_until_a_new_command(link, fw):
    sim, agv = link
    agv.command(0.25, 0.0)
    assert _wait(lambda: sim.state().v_set == 0.25)
    sim.stop()  # firmware frozen (line still open): no valid sentence, no ACK
    assert _wait(lambda: not agv.status().link_ok)
    assert _wait(lambda: agv.status().link_fault == "link_timeout")
    st = agv.status()
    assert "link_timeout" in st.faults and st.last_rx_age > agv.params.link_timeout_s
    assert st.link_losses == 1 and st.stopped_by_link_loss
    assert st.last_link_fault in ("link_timeout", "ack_timeout")
    with pytest.raises(DeviceDisconnected, match="refused"):
        agv.command(0.25, 0.0)
    agv.command(0.0, 0.0)  # stop is always accepted (and the line is still writable)
    sim.start()  # the firmware runs again and reads what the host sent meanwhile
    assert _wait(lambda: agv.status().link_ok)  # it answered the host's $HEL
    assert sim.state().v_set == 0.0 and agv.status().stopped_by_link_loss
    wire = _setpoints(fw)
    last_cmd = max(i for i, m in enumerate(wire) if isinstance(m, proto.Command))
    assert isinstance(wire[last_cmd + 1], proto.Stop), "the loss is followed by a $STP"
    assert all(isinstance(m, proto.Stop) for m in wire[last_cmd + 1 :]), "no motion re-asserted"
    agv.command(0.1, 0.0)
    assert _wait(lambda: sim.state().v_set == 0.1)


def test_garbage_from_the_agv_is_counted_and_odometry_stays_correct(link):
    sim, agv = link
    agv.command(0.25, -0.6)
    assert _wait(lambda: abs(agv.odometry().omega + 0.6) < 1e-4 and abs(agv.odometry().v - 0.25) < 1e-4)
    sim.corrupt_checksums(5)
    sim.inject_raw(b"\x00\xff\xfe line noise ")
    sim.inject_raw(b"$ODO,1,1.0,2.0")  # truncated by the next sentence
    sim.inject_raw(b"$" + b"9" * 300 + b"\r\n")  # overlong
    sim.inject_raw(frame_nan := proto.frame("ODO,1,1.000,nan,0.0,0.0,0.0,0.0"))
    sim.inject_raw(proto.frame(b"ODO,1,1.000,\xc3\xa9,0,0,0,0"))  # non-ASCII
    sim.inject_raw(proto.frame("ZZZ,1"))
    sim.inject_raw(proto.encode(proto.Odometry(0.001, 5.0, 5.0, 0.0, 0.0, 0.0, 7)))  # valid CRC, old clock
    assert b"nan" in frame_nan

    def counted() -> bool:
        e = agv.status().protocol.errors
        return (
            all(
                e[k] >= 1
                for k in ("truncated", "overlong", "bad_value", "non_ascii", "unknown_sentence", "noise")
            )
            and e["checksum"] >= 5
            and e["time_backwards"] + e["seq_out_of_order"] + e["seq_repeated"] >= 1
        )

    assert _wait(counted)
    st = agv.status()
    assert st.last_protocol_error and st.link_ok
    odo = agv.odometry()
    assert all(math.isfinite(x) for x in (odo.x, odo.y, odo.theta, odo.v, odo.omega))
    assert abs(odo.x - 5.0) > 1.0, "the stale $ODO was not taken"
    _check_arc(agv, 0.25, -0.6)  # odometry is still exactly the AGV's motion


def test_firmware_ignores_bad_host_sentences():
    sim = AGVFirmwareSim(os.open(os.devnull, os.O_RDWR), FirmwareConfig(watchdog_s=1.0))
    try:
        (ver,) = sim.handle(proto.encode(proto.Hello(proto.PROTOCOL_VERSION, 1)))
        assert proto.decode_sentence(ver) == proto.Version(2, 1, 0.0, "agv-firmware-sim")
        sim.handle(proto.encode(proto.Command(2, 0.2, 0.1)))
        sim.step(0.01)
        bad = (
            b"\xffgarbage"
            + proto.frame("CMD,3,nan,0.0")
            + proto.frame("CMD,4,0.9,0.0", bad_checksum=True)
            + b"$CMD,5,0.9,0.0\r\n"
            + proto.encode(proto.Odometry(0, 0, 0, 0, 0, 0, 1))  # wrong direction
            + proto.encode(proto.Command(2, 0.9, 0.0))  # replayed seq
        )
        replies = sim.handle(bad)
        s = sim.state()
        assert (s.v_set, s.omega_set) == (0.2, 0.1)  # no bad sentence changed the setpoint
        assert s.rx_errors == 6 and s.faults & proto.fault_mask("rx_errors")
        codes = sorted(proto.decode_sentence(r).code for r in replies)
        assert codes == [1, 2, 3, 4, 8]  # checksum, truncated, unknown (ODO to AGV), bad value, sequence
        for _ in range(120):  # 1.2 s of silence (bad sentences do not feed the watchdog)
            sim.step(0.01)
        s = sim.state()
        assert (s.v_set, s.v) == (0.0, 0.0) and s.faults & proto.fault_mask("watchdog")
        # an over-limit command is clamped and flagged
        (ack_or_err, *rest) = sim.handle(proto.encode(proto.Command(6, 9.0, 0.0)))
        assert sim.state().v_set == sim.cfg.v_max
        assert {type(proto.decode_sentence(r)) for r in (ack_or_err, *rest)} == {proto.AgvError, proto.Ack}
    finally:
        sim.close()


def test_pty_closed_mid_run_raises_device_disconnected(link):
    sim, agv = link
    agv.command(0.1, 0.0)
    sim.close()  # closes the pty master: the line is gone
    assert _wait(lambda: not agv.status().link_ok)
    assert _wait(lambda: agv.status().link_fault == "disconnected")
    assert "disconnected" in agv.status().faults
    with pytest.raises(DeviceDisconnected, match=agv.params.port):
        agv.command(0.1, 0.0)
    with pytest.raises(DeviceDisconnected):
        agv.odometry()
    agv.close()  # closing a dead link does not raise


def test_command_limits_are_enforced_before_sending(link):
    sim, agv = link
    n = sim.state().commands
    with pytest.raises(ValueError, match="outside"):
        agv.command(agv.params.v_max * 1.01, 0.0)
    with pytest.raises(ValueError):
        agv.command(float("nan"), 0.0)
    agv.stop()  # a marker: once acknowledged, anything sent before it has arrived too
    acks = agv.status().acks
    assert _wait(lambda: agv.status().acks > acks)
    s = sim.state()
    assert s.commands == n and (s.v_set, s.omega_set) == (0.0, 0.0)


def test_open_refuses_an_agv_of_another_version():
    f = _firmware(FirmwareConfig(protocol_version=3))
    try:
        agv = SerialAGV(_params(f.path))
        with pytest.raises(proto.ProtocolVersionError, match=r"speaks protocol v3, this host speaks v2"):
            agv.open()
        assert not agv.is_open
        assert f.sim.state().commands == 0
    finally:
        f.sim.close()
        f.pty.close_slave()


def _talker(pty, line: bytes, stop: threading.Event) -> threading.Thread:
    def talk():  # pyserial flushes input on open, so keep talking
        while not stop.wait(0.03):
            os.write(pty.master_fd, line)

    thread = threading.Thread(target=talk, daemon=True)
    thread.start()
    return thread


def test_open_refuses_a_v1_agv():
    pty = open_pty_pair()
    body = b"ODO,1.000,0.0000,0.0000,0.00000,0.0000,0.0000"
    v1 = b"$" + body + b"*" + f"{proto.xor_checksum(body):02X}".encode() + b"\r\n"
    stop = threading.Event()
    talker = _talker(pty, v1, stop)
    try:
        agv = SerialAGV(_params(pty.path, connect_timeout_s=DEADLINE_S))
        with pytest.raises(
            proto.ProtocolVersionError, match=r"protocol v1 \(XOR checksum\), this host speaks v2"
        ):
            agv.open()
    finally:
        stop.set()
        talker.join()
        os.close(pty.master_fd)
        pty.close_slave()


def test_open_errors_name_the_port():
    with pytest.raises(DeviceNotFound, match="/dev/ttyDOES_NOT_EXIST"):
        SerialAGV(_params("/dev/ttyDOES_NOT_EXIST")).open()
    pty = open_pty_pair()  # a port with something that is not an AGV on it
    stop = threading.Event()
    talker = _talker(pty, b"hello world\r\n", stop)
    try:
        agv = SerialAGV(_params(pty.path, connect_timeout_s=0.3))
        with pytest.raises(DeviceNotFound, match=r"no AGV odometry.*noise bytes: [1-9]"):
            agv.open()
        assert not agv.is_open
    finally:
        stop.set()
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
