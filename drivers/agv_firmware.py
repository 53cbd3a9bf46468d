"""The AGV end of protocol v2, shared by the AGV program (``drivers.agv_pi``) and the simulator.

``FirmwareProtocol`` is the protocol state machine of the AGV (no I/O, no
clock of its own: every call gets the AGV time ``t``, s):

* handshake: ``$HEL`` with this version starts a session (setpoint at rest,
  sequence check restarted at the HEL's seq) and is answered by ``$VER``; a
  HEL with another version gets ``$VER`` + ``$ERR,6`` and ends the session;
* ``$CMD`` / ``$PNG`` are accepted only in a session (else ``$ERR,7``), with a
  sequence number after the last accepted one (else ``$ERR,8``); ``$STP`` is
  always accepted: stopping is never refused;
* a ``$CMD`` beyond the AGV's own limits is clamped (fault
  ``command_clamped``, ``$ERR,5``);
* watchdog: no valid HEL/CMD/STP/PNG for ``watchdog_s`` -> setpoint 0 and fault
  ``watchdog`` until the next valid ``$CMD``;
* the owner sends telemetry (``odometry``, ``status``) only while ``session``;
* every rejected sentence is counted by reason in ``stats`` (fault
  ``rx_errors`` for 1 s, ``$ERR`` reply unless ``reply_errors`` is off) and
  changes nothing else.

``serve`` runs any ``FirmwareEnd`` (the program or the simulator) on a byte
link in real time: host bytes are handled as they arrive, and ``tick()`` is
called every ``period_s``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from drivers.agv_links import ByteLink
from drivers.agv_protocol import (
    HOST_TO_AGV,
    PROTOCOL_VERSION,
    SEQ_MODULO,
    Ack,
    AgvError,
    Command,
    FrameError,
    Hello,
    Message,
    Odometry,
    Ping,
    SentenceDecoder,
    Status,
    Stop,
    Version,
    err_code,
    fault_mask,
)
from drivers.agv_sequence import SeqCheck

#: How long (s) fault ``rx_errors`` stays raised after a rejected host sentence.
RX_ERROR_HOLD_S = 1.0


@dataclass(frozen=True)
class FirmwareLimits:
    """The AGV's own limits: largest |v| (m/s) and |omega| (rad/s), watchdog period (s)."""

    v_max: float = 1.0
    omega_max: float = 3.0
    watchdog_s: float = 0.5


class FirmwareProtocol:
    """Protocol state of the AGV end (see the module doc).

    Attributes:
        setpoint: (v m/s, omega rad/s) the AGV should drive at now (0 after STP, watchdog, new session).
        faults: fault bit mask (``FAULT_BITS``); the owner sets its own bits with ``set_fault``.
        session: a handshake with a matching version happened.
        commands / acks: accepted ``$CMD`` / acknowledged sentences.
    """

    def __init__(
        self,
        firmware: str,
        limits: FirmwareLimits | None = None,
        *,
        reply_errors: bool = True,
        version: int = PROTOCOL_VERSION,
    ) -> None:
        self.firmware = firmware
        self.limits = limits or FirmwareLimits()
        self.reply_errors = reply_errors
        self.version = version
        self.decoder = SentenceDecoder(accept=HOST_TO_AGV)
        self.stats = self.decoder.stats
        self._host_seq = SeqCheck("host")
        self.session = False
        self.setpoint: tuple[float, float] = (0.0, 0.0)
        self.faults = 0
        self.commands = 0
        self.acks = 0
        self._last_rx_t: float | None = None  # AGV time of the last valid host sentence
        self._last_error_t: float | None = None
        self._odo_seq = 0

    # -- owner interface ---------------------------------------------------------------------------
    @property
    def rx_errors(self) -> int:
        """Host sentences rejected so far (all reasons)."""
        return self.stats.total_errors

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.faults & fault_mask("watchdog"))

    def set_fault(self, name: str, active: bool) -> None:
        bit = fault_mask(name)
        self.faults = self.faults | bit if active else self.faults & ~bit

    def tick(self, t: float) -> None:
        """Advance to AGV time ``t`` (s): the watchdog and the ``rx_errors`` hold."""
        if self._last_rx_t is None:
            self._last_rx_t = t  # the watchdog period starts at boot
        if t - self._last_rx_t > self.limits.watchdog_s:
            self.set_fault("watchdog", True)
            self.setpoint = (0.0, 0.0)
        if self._last_error_t is not None and t - self._last_error_t > RX_ERROR_HOLD_S:
            self.set_fault("rx_errors", False)

    def odometry(self, t: float, x: float, y: float, theta: float, v: float, omega: float) -> Odometry:
        """The next ``$ODO`` (numbered): AGV time (s), pose (m, m, rad), measured twist (m/s, rad/s)."""
        msg = Odometry(t, x, y, theta, v, omega, self._odo_seq)
        self._odo_seq = (self._odo_seq + 1) % SEQ_MODULO
        return msg

    def status(self, t: float, battery_v: float | None = None, battery_frac: float | None = None) -> Status:
        """The ``$STA`` at AGV time ``t`` (s): battery (V, [0, 1]; None = not measured) and the faults."""
        return Status(t, battery_v, battery_frac, self.faults)

    # -- receiving ---------------------------------------------------------------------------------
    def receive(self, data: bytes, t: float) -> list[Message]:
        """Handle host bytes that arrived at AGV time ``t`` (s); the replies to send."""
        replies: list[Message] = []
        for item in self.decoder.feed(data):
            if isinstance(item, FrameError):
                self._rejected(item, t, replies, decoded=False)
            elif isinstance(item, Hello):
                self._hello(item, t, replies)
            else:
                self._host_sentence(item, t, replies)
        return replies

    def _rejected(self, err: FrameError, t: float, replies: list[Message], *, decoded: bool) -> None:
        if decoded:
            self.stats.reject(err)  # the decoder counted it as valid
        self._last_error_t = t
        self.set_fault("rx_errors", True)
        if self.reply_errors and err.kind != "noise":
            replies.append(AgvError(err_code(err.kind), str(err)))

    def _accepted(self, seq: int, t: float, replies: list[Message]) -> None:
        self._last_rx_t = t
        self.acks += 1
        replies.append(Ack(seq, t))

    def _hello(self, msg: Hello, t: float, replies: list[Message]) -> None:
        replies.append(Version(self.version, msg.seq, t, self.firmware))
        self.setpoint = (0.0, 0.0)
        if msg.version != self.version:
            self.session = False
            err = FrameError(
                "version", f"host speaks protocol v{msg.version}, this AGV speaks v{self.version}"
            )
            self._rejected(err, t, replies, decoded=True)
            return
        self.session = True
        self._host_seq.reset(msg.seq)
        self._last_rx_t = t

    def _host_sentence(self, msg: Message, t: float, replies: list[Message]) -> None:
        assert isinstance(msg, (Command, Stop, Ping)), msg  # the decoder accepts HOST_TO_AGV only
        if not self.session:
            if isinstance(msg, Stop):  # stopping is never refused
                self.setpoint = (0.0, 0.0)
                self._accepted(msg.seq, t, replies)
                return
            err = FrameError("no_session", f"{msg.TYPE} before a protocol v{self.version} handshake")
            self._rejected(err, t, replies, decoded=True)
            return
        seq_err = self._host_seq.check(msg.seq)
        if seq_err is not None:
            self._rejected(seq_err, t, replies, decoded=True)
            return
        if isinstance(msg, Command):
            self._drive(msg, replies)
        elif isinstance(msg, Stop):
            self.setpoint = (0.0, 0.0)
        self._accepted(msg.seq, t, replies)

    def _drive(self, msg: Command, replies: list[Message]) -> None:
        lim = self.limits
        v = max(-lim.v_max, min(lim.v_max, msg.v))
        w = max(-lim.omega_max, min(lim.omega_max, msg.omega))
        clamped = (v, w) != (msg.v, msg.omega)
        self.set_fault("command_clamped", clamped)
        if clamped and self.reply_errors:
            replies.append(AgvError(5, f"command clamped to {v:.3f} {w:.3f}"))
        self.commands += 1
        self.setpoint = (v, w)
        self.set_fault("watchdog", False)


class FirmwareEnd(Protocol):
    """An AGV end that ``serve`` can run: handles host bytes, ticks at a fixed period."""

    def handle(self, data: bytes) -> list[bytes]:
        """Host bytes in; encoded reply sentences out."""
        ...

    def tick(self) -> list[bytes]:
        """One control period: advance, and the encoded telemetry due now."""
        ...


def every(rate_hz: float, tick_hz: float) -> int:
    """Ticks between two events at ``rate_hz`` when ticking at ``tick_hz`` (at least 1)."""
    return max(1, round(tick_hz / rate_hz))


def serve(
    link: ByteLink,
    end: FirmwareEnd,
    period_s: float,
    running: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Run ``end`` on ``link`` until ``running()`` is False, ticking every ``period_s`` (s) of ``clock``.

    Ticks missed while the process was held up are caught up one by one (so a
    simulated clock tracks real time), except after a stall of more than 1 s,
    which is skipped. ``OSError`` from the link (closed under us) propagates.
    """
    t_next = clock()
    while running():
        data = link.read_available(max(0.0, t_next - clock()))
        out = end.handle(data) if data else []
        now = clock()
        if now - t_next > 1.0:
            t_next = now
        while now >= t_next:
            out += end.tick()
            t_next += period_s
        if out:
            link.write(b"".join(out))
