"""The host's protocol state machine (``HostLink``) against the AGV's (``FirmwareProtocol``), in memory.

No threads and no wall clock: every call gets an explicit time, so link loss,
recovery and the ordering checks are exact.
"""

from __future__ import annotations

import pytest

from drivers import agv_protocol as proto
from drivers.agv_firmware import FirmwareProtocol
from drivers.agv_host_link import HostLink
from drivers.errors import DeviceDisconnected

TIMEOUT_S = 0.5


class Pair:
    """A ``HostLink`` wired to a ``FirmwareProtocol``; host and AGV time are the same ``t`` (s)."""

    def __init__(self, agv_version: int = proto.PROTOCOL_VERSION) -> None:
        self.host = HostLink(TIMEOUT_S)
        self.agv = FirmwareProtocol("test-agv", version=agv_version)
        self.t = 0.0
        self.agv.tick(self.t)
        self.cut = False  # host -> AGV direction broken

    def send(self, msgs: list[proto.Message]) -> list[proto.Message]:
        """Host sentences to the AGV; the AGV's replies go back to the host (unless cut)."""
        if self.cut:
            return []
        replies = self.agv.receive(b"".join(proto.encode(m) for m in msgs), self.t)
        self.to_host(*replies)
        return replies

    def to_host(self, *msgs: proto.Message) -> list[proto.Message]:
        return self.host.receive(b"".join(proto.encode(m) for m in msgs), self.t)

    def odometry(self) -> list[proto.Message]:
        return self.to_host(self.agv.odometry(self.t, 0.0, 0.0, 0.0, *self.agv.setpoint))

    def connect(self) -> None:
        self.send([self.host.hello()])
        self.odometry()

    def advance(self, dt: float, *, telemetry: bool = True) -> list[proto.Message]:
        """Let ``dt`` s pass in 50 ms steps: AGV watchdog, host heartbeat and supervision, odometry."""
        sent: list[proto.Message] = []
        for _ in range(round(dt / 0.05)):
            self.t += 0.05
            self.agv.tick(self.t)
            if telemetry:
                self.odometry()
            out = self.host.outgoing(self.t, heartbeat=True)
            self.send(out)
            sent += out
        return sent


def _types(msgs):
    return [type(m).__name__ for m in msgs]


def test_handshake_starts_a_session_on_both_ends():
    p = Pair()
    assert p.host.link_fault(p.t) == "no_session"
    replies = p.send([p.host.hello()])
    assert _types(replies) == ["Version"]
    assert p.host.session and p.agv.session
    assert (p.host.agv_version, p.host.firmware) == (2, "test-agv")
    p.odometry()
    assert p.host.link_fault(p.t) is None and p.host.odometry is not None


def test_agv_of_another_version_is_refused_naming_both_versions():
    p = Pair(agv_version=3)
    replies = p.send([p.host.hello()])
    assert _types(replies) == ["Version", "AgvError"]
    assert replies[1].code == 6 and "v2" in replies[1].text and "v3" in replies[1].text
    assert p.host.version_error == "the AGV speaks protocol v3, this host speaks v2"
    assert p.host.link_fault(p.t) == "version_mismatch"
    assert not p.agv.session and p.agv.stats.errors["version"] == 1
    with pytest.raises(DeviceDisconnected, match="version_mismatch"):
        p.host.command(0.1, 0.0, p.t)
    # even a command written by hand is refused by the AGV: no session
    replies = p.send([proto.Command(99, 0.2, 0.0)])
    assert _types(replies) == ["AgvError"] and replies[0].code == 7
    assert p.agv.setpoint == (0.0, 0.0) and p.agv.commands == 0


def test_v1_peer_is_recognised():
    p = Pair()
    body = b"ODO,1.000,0.0,0.0,0.0,0.0,0.0"
    v1 = b"$" + body + b"*" + f"{proto.xor_checksum(body):02X}".encode() + b"\r\n"
    assert p.host.receive(v1, 0.0) == []
    assert p.host.version_error == "the AGV speaks protocol v1 (XOR checksum), this host speaks v2"
    assert p.host.stats.errors["version"] == 1


def test_nothing_but_ver_and_err_is_accepted_before_the_handshake():
    p = Pair()
    assert p.to_host(proto.Odometry(0.1, 1.0, 0.0, 0.0, 0.0, 0.0, 0), proto.Ack(1, 0.1)) == []
    assert p.host.stats.errors["no_session"] == 2 and p.host.odometry is None
    assert p.host.stats.valid == 0  # rejected after decoding: not counted as accepted
    assert len(p.to_host(proto.AgvError(2, "x"))) == 1


def test_odometry_sequence_and_clock_checks():
    p = Pair()
    p.connect()
    first = p.host.odometry
    assert first is not None
    n = first.seq
    assert p.to_host(proto.Odometry(1.0, 0.5, 0, 0, 0, 0, n)) == []  # repeated number
    assert p.to_host(proto.Odometry(1.0, 0.5, 0, 0, 0, 0, (n - 3) % proto.SEQ_MODULO)) == []  # older
    assert len(p.to_host(proto.Odometry(1.0, 0.5, 0, 0, 0, 0, n + 1))) == 1
    assert p.to_host(proto.Odometry(0.5, 9.9, 0, 0, 0, 0, n + 2)) == []  # AGV clock went back
    assert p.to_host(proto.Status(0.4, None, None, 0)) == []  # ... for STA too
    e = p.host.stats.errors
    assert (e["seq_repeated"], e["seq_out_of_order"], e["time_backwards"]) == (1, 1, 2)
    assert p.host.odometry == proto.Odometry(1.0, 0.5, 0, 0, 0, 0, n + 1), "rejected ODO never updates"
    assert p.host.stats.last_error.startswith("time_backwards: STA")


def test_ack_checks():
    p = Pair()
    p.connect()
    cmd = p.host.command(0.2, 0.0, p.t)
    (ack,) = p.send([cmd])
    assert ack == proto.Ack(cmd.seq, p.t) and p.host.acks == 1
    assert p.to_host(ack) == []  # repeated
    assert p.to_host(proto.Ack(cmd.seq + 50, p.t)) == []  # never sent
    assert p.to_host(proto.Ack(cmd.seq - 1, p.t)) == []  # older (the VER's seq)
    e = p.host.stats.errors
    assert (e["seq_repeated"], e["ack_unsolicited"], e["seq_out_of_order"]) == (1, 1, 1)
    assert p.host.acks == 1


def test_link_loss_sends_stop_and_never_reasserts_motion():
    p = Pair()
    p.connect()
    p.send([p.host.command(0.2, 0.1, p.t)])
    sent = p.advance(0.3)
    assert sent and all(isinstance(m, proto.Command) and (m.v, m.omega) == (0.2, 0.1) for m in sent)
    assert p.agv.setpoint == (0.2, 0.1)
    # the AGV goes silent (its telemetry stops, the host's sentences are lost)
    p.cut = True
    t_cut = p.t
    sent = p.advance(0.4, telemetry=False)
    assert all(isinstance(m, proto.Command) for m in sent), "not lost yet: heartbeats re-assert"
    sent = p.advance(0.4, telemetry=False)
    first_stop = next(i for i, m in enumerate(sent) if isinstance(m, proto.Stop))
    assert all(isinstance(m, proto.Command) for m in sent[:first_stop])
    assert p.t - t_cut > TIMEOUT_S
    after = sent[first_stop:]
    assert {type(m) for m in after} == {proto.Stop, proto.Hello}, "stop re-sent, session re-sought"
    assert not any(isinstance(m, proto.Command) for m in after), "motion is never re-asserted"
    h = p.host
    assert h.setpoint == (0.0, 0.0) and h.stopped_by_link_loss
    assert (h.link_losses, h.last_link_fault) == (1, "link_timeout")  # telemetry and ACKs stopped together
    assert h.link_fault(p.t) == "link_timeout"
    with pytest.raises(DeviceDisconnected, match="refused"):
        h.command(0.2, 0.1, p.t)
    p.host.command(0.0, 0.0, p.t)  # stop is always accepted
    # the link comes back: the AGV is stopped by the STP and stays at rest
    p.cut = False
    sent = p.advance(0.3)
    assert h.link_fault(p.t) is None and h.latched_fault is None
    assert p.agv.setpoint == (0.0, 0.0)
    assert not any(isinstance(m, proto.Command) for m in sent)
    assert isinstance(sent[-1], proto.Ping)
    assert h.stopped_by_link_loss and h.link_losses == 1
    # ... until a new command
    p.send([h.command(0.1, 0.0, p.t)])
    assert p.agv.setpoint == (0.1, 0.0) and not h.stopped_by_link_loss
    assert all(isinstance(m, proto.Command) for m in p.advance(0.2))


def test_agv_that_stops_acknowledging_is_a_link_loss():
    p = Pair()
    p.connect()
    p.send([p.host.command(0.2, 0.0, p.t)])
    p.cut = True  # telemetry still arrives, the AGV no longer hears the host
    sent = p.advance(1.0)
    assert p.host.last_link_fault == "ack_timeout"
    assert any(isinstance(m, proto.Stop) for m in sent)
    assert p.agv.watchdog_tripped and p.agv.setpoint == (0.0, 0.0)  # and the AGV's watchdog stopped it


def test_agv_watchdog_while_moving_is_a_link_loss():
    p = Pair()
    p.connect()
    p.send([p.host.command(0.2, 0.0, p.t)])
    t_accepted = p.t
    # an STA from before the AGV accepted the command (watchdog still up from boot) is no loss
    p.to_host(proto.Status(t_accepted, None, None, proto.fault_mask("watchdog")))
    assert p.host.outgoing(p.t, heartbeat=False) == []
    p.t += 0.1
    p.to_host(proto.Status(p.t, None, None, proto.fault_mask("watchdog")))
    (stop,) = p.host.outgoing(p.t, heartbeat=False)
    assert isinstance(stop, proto.Stop) and p.host.last_link_fault == "agv_watchdog"


def test_a_lost_stop_is_sent_again():
    p = Pair()
    p.connect()
    p.send([p.host.command(0.2, 0.0, p.t)])
    stop = p.host.command(0.0, 0.0, p.t)  # this $STP never reaches the AGV
    assert isinstance(stop, proto.Stop)
    (ping,) = p.host.heartbeat(p.t)
    assert isinstance(ping, proto.Ping)
    p.send([ping])  # its ACK passes over the STP's seq
    (again,) = p.host.heartbeat(p.t)
    assert isinstance(again, proto.Stop) and again.seq > stop.seq
    p.send([again])
    assert p.agv.setpoint == (0.0, 0.0)
    assert isinstance(p.host.heartbeat(p.t)[0], proto.Ping)


def test_rebooted_agv_gets_a_new_session():
    p = Pair()
    p.connect()
    p.advance(2.0)
    p.agv = FirmwareProtocol("test-agv")  # rebooted: no session, clock back near 0
    replies = p.send([proto.Ping(p.host.heartbeat(p.t)[0].seq)])
    assert _types(replies) == ["AgvError"] and replies[0].code == 7
    assert p.host.link_fault(p.t) == "no_session"
    (stop,) = p.host.outgoing(p.t, heartbeat=False)
    assert isinstance(stop, proto.Stop)
    out = p.host.heartbeat(p.t)
    assert _types(out) == ["Stop", "Hello"]
    agv_t = 0.01  # the new AGV clock
    replies = p.agv.receive(b"".join(proto.encode(m) for m in out), agv_t)
    assert p.host.receive(b"".join(proto.encode(m) for m in replies), p.t)
    assert p.host.session
    odo = p.agv.odometry(agv_t, 0, 0, 0, 0, 0)
    assert p.host.receive(proto.encode(odo), p.t), "the new AGV clock is the baseline after VER"
    assert p.host.link_fault(p.t) is None
