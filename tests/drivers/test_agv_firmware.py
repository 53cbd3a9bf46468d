"""The AGV end's protocol state machine (shared by the AGV program and the simulator), on explicit times."""

from __future__ import annotations

import pytest

from drivers import agv_protocol as proto
from drivers.agv_firmware import FirmwareLimits, FirmwareProtocol, every

WATCHDOG_S = 0.5


def _fw(**kw) -> FirmwareProtocol:
    return FirmwareProtocol("test-agv", FirmwareLimits(v_max=1.0, omega_max=3.0, watchdog_s=WATCHDOG_S), **kw)


def _rx(fw: FirmwareProtocol, t: float, *msgs: proto.Message | bytes) -> list[proto.Message]:
    data = b"".join(m if isinstance(m, bytes) else proto.encode(m) for m in msgs)
    return fw.receive(data, t)


def _session(fw: FirmwareProtocol, seq: int = 1, t: float = 0.0) -> None:
    (ver,) = _rx(fw, t, proto.Hello(proto.PROTOCOL_VERSION, seq))
    assert ver == proto.Version(proto.PROTOCOL_VERSION, seq, t, "test-agv") and fw.session


def test_motion_needs_a_session_but_stop_never_does():
    fw = _fw()
    (err,) = _rx(fw, 0.0, proto.Command(1, 0.2, 0.0))
    assert isinstance(err, proto.AgvError) and err.code == 7
    assert fw.setpoint == (0.0, 0.0) and fw.commands == 0 and fw.stats.errors["no_session"] == 1
    assert _rx(fw, 0.0, proto.Stop(2)) == [proto.Ack(2, 0.0)]
    assert fw.stats.valid == 1  # the STP; the refused CMD is not counted as accepted
    _session(fw, seq=3)
    assert _rx(fw, 0.1, proto.Command(4, 0.2, 0.1)) == [proto.Ack(4, 0.1)]
    assert fw.setpoint == (0.2, 0.1) and fw.commands == 1


def test_repeated_and_old_sequence_numbers_are_refused():
    fw = _fw()
    _session(fw, seq=10)
    assert _rx(fw, 0.0, proto.Command(11, 0.2, 0.0)) == [proto.Ack(11, 0.0)]
    replies = _rx(fw, 0.0, proto.Command(11, 0.9, 0.0), proto.Command(7, 0.9, 0.0), proto.Command(10, 0.9, 0))
    assert [r.code for r in replies] == [8, 8, 8]
    assert fw.setpoint == (0.2, 0.0) and fw.commands == 1
    e = fw.stats.errors
    assert (e["seq_repeated"], e["seq_out_of_order"]) == (1, 2)


def test_hello_starts_at_rest_and_restarts_the_sequence():
    fw = _fw()
    _session(fw, seq=100)
    _rx(fw, 0.0, proto.Command(101, 0.3, 0.0))
    _session(fw, seq=5)  # a new host (or the same after a loss)
    assert fw.setpoint == (0.0, 0.0)
    assert _rx(fw, 0.0, proto.Command(6, 0.1, 0.0)) == [proto.Ack(6, 0.0)]


def test_hello_of_another_version_ends_the_session():
    fw = _fw()
    _session(fw)
    _rx(fw, 0.0, proto.Command(2, 0.3, 0.0))
    ver, err = _rx(fw, 0.1, proto.Hello(3, 3))
    assert ver == proto.Version(2, 3, 0.1, "test-agv")
    assert isinstance(err, proto.AgvError) and err.code == 6 and "v3" in err.text and "v2" in err.text
    assert not fw.session and fw.setpoint == (0.0, 0.0)
    (err,) = _rx(fw, 0.1, proto.Command(4, 0.3, 0.0))
    assert err.code == 7


def test_watchdog_stops_after_its_period_and_only_a_command_clears_it():
    fw = _fw()
    fw.tick(0.0)
    _session(fw)
    _rx(fw, 0.0, proto.Command(2, 0.2, 0.0))
    fw.tick(WATCHDOG_S - 0.01)
    assert fw.setpoint == (0.2, 0.0) and not fw.watchdog_tripped
    _rx(fw, WATCHDOG_S - 0.01, b"$CMD,3,0.2,0.0*0000\r\n")  # a bad sentence does not feed it
    fw.tick(WATCHDOG_S + 0.01)
    assert fw.setpoint == (0.0, 0.0) and fw.watchdog_tripped
    assert "watchdog" in proto.fault_names(fw.status(WATCHDOG_S).faults)
    _rx(fw, 0.6, proto.Ping(4))
    fw.tick(0.61)
    assert fw.watchdog_tripped and fw.setpoint == (0.0, 0.0), "a heartbeat does not restart motion"
    _rx(fw, 0.7, proto.Command(5, 0.1, 0.0))
    fw.tick(0.71)
    assert not fw.watchdog_tripped and fw.setpoint == (0.1, 0.0)


def test_watchdog_runs_from_boot():
    fw = _fw()
    fw.tick(10.0)
    fw.tick(10.0 + WATCHDOG_S + 0.01)
    assert fw.watchdog_tripped


def test_clamping_and_error_replies():
    fw = _fw()
    _session(fw)
    err, ack = _rx(fw, 0.0, proto.Command(2, 9.0, -9.0))
    assert isinstance(err, proto.AgvError) and err.code == 5 and ack == proto.Ack(2, 0.0)
    assert fw.setpoint == (1.0, -3.0) and fw.faults & proto.fault_mask("command_clamped")
    _rx(fw, 0.0, proto.Command(3, 0.5, 0.0))
    assert not fw.faults & proto.fault_mask("command_clamped")
    quiet = _fw(reply_errors=False)
    assert quiet.receive(b"garbage\n$XYZ*00\r\n", 0.0) == []
    assert quiet.rx_errors == 2


def test_rx_errors_fault_is_held_for_a_second():
    fw = _fw()
    fw.receive(proto.frame("CMD,1,0.1,0.0", bad_checksum=True), 1.0)
    assert fw.faults & proto.fault_mask("rx_errors")
    fw.tick(1.9)
    assert fw.faults & proto.fault_mask("rx_errors")
    fw.tick(2.1)
    assert not fw.faults & proto.fault_mask("rx_errors")


def test_odometry_numbers_wrap_and_status_carries_the_faults():
    fw = _fw()
    fw._odo_seq = proto.SEQ_MODULO - 1
    assert [fw.odometry(0.0, 0, 0, 0, 0, 0).seq for _ in range(3)] == [proto.SEQ_MODULO - 1, 0, 1]
    fw.set_fault("estop", True)
    sta = fw.status(1.0, 24.0, 0.5)
    assert sta == proto.Status(1.0, 24.0, 0.5, proto.fault_mask("estop"))
    fw.set_fault("estop", False)
    assert fw.status(1.0).faults == 0


@pytest.mark.parametrize(("rate", "tick", "n"), [(50, 200, 4), (5, 100, 20), (300, 100, 1)])
def test_every(rate, tick, n):
    assert every(rate, tick) == n
