"""The host end of AGV protocol v2 as a state machine: no I/O, no threads, no clock of its own.

``SerialAGV`` owns one ``HostLink`` and feeds it the bytes it reads and the host
time (``time.monotonic()``, s) they arrived at; it writes what the methods
return. Tests and the fuzz suite drive it directly.

Receiving (``receive``): the decoder's framing and CRC checks, then

* session: before a ``$VER`` with this host's version answered a ``$HEL`` it
  sent, only ``$VER`` and ``$ERR`` are accepted (others: ``no_session``);
* ordering: ``$ACK``/``$VER`` must acknowledge a seq the host sent, in order
  (``seq_repeated``, ``seq_out_of_order``, ``ack_unsolicited``); ``$ODO`` numbers
  must move forward; the AGV time of ``$ACK``/``$ODO``/``$STA`` must not go
  backwards (``time_backwards``). A ``$VER`` restarts both baselines (a
  rebooted AGV's clock starts again at 0).

Every rejection is counted in ``stats`` by reason and changes nothing else.

Link supervision (``supervise``, from ``outgoing``, ``command`` and the owner's
status reads, so a loss is latched the moment it is seen): the link is down
(``link_fault``) when the version does not match, there is no session, no
valid sentence arrived for ``link_timeout_s`` (``link_timeout``), no ACK did
(``ack_timeout``: the AGV no longer hears the host), or an ``$STA`` newer than
the AGV's acceptance of the current motion reports the AGV's watchdog
(``agv_watchdog``). On the transition to down, the host zeroes its setpoint
and ``outgoing`` sends ``$STP``; while down each heartbeat sends ``$STP`` and
``$HEL`` (to re-establish a session with a rebooted AGV) and a motion command
is refused.
When the link is back the AGV stays at rest until the next motion command.

Heartbeat (``heartbeat``, every ``heartbeat_s``, via ``outgoing``): ``$CMD``
re-asserting the current motion, else ``$STP`` again if the last one was
passed over by a later ACK (lost), else ``$PNG``.
"""

from __future__ import annotations

from collections import deque

from drivers.agv_protocol import (
    AGV_TO_HOST,
    ERR_CODES,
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
    fault_mask,
)
from drivers.agv_sequence import SEQ_WINDOW, AckCheck, ClockCheck, SeqCheck, seq_ahead
from drivers.errors import DeviceDisconnected

_WATCHDOG = fault_mask("watchdog")
_NO_SESSION_CODE = 7
_HELLOS_KEPT = 64  # a VER may answer any of the latest HELs (one per heartbeat while the link is down)


class HostLink:
    """Protocol state of the host end of one AGV link (see the module doc)."""

    def __init__(self, link_timeout_s: float, *, version: int = PROTOCOL_VERSION) -> None:
        self.link_timeout_s = float(link_timeout_s)
        self.version = version
        self.decoder = SentenceDecoder(accept=AGV_TO_HOST)
        self.stats = self.decoder.stats
        self._seq = 0
        self._acks = AckCheck()
        self._odo_seq = SeqCheck("ODO")
        self._agv_clock = ClockCheck()
        self._hellos: deque[int] = deque(maxlen=_HELLOS_KEPT)  # HEL seqs not answered yet
        # what the AGV said
        self.session = False
        self.ever_connected = False
        self.agv_version: int | None = None
        self.firmware: str | None = None
        self.version_error: str | None = None
        self.odometry: Odometry | None = None
        self.odometry_rx: float | None = None  # host time (s) the latest $ODO arrived
        self.status: Status | None = None
        self.last_rx: float | None = None  # host time (s) of the latest accepted sentence
        self.last_ack_rx: float | None = None  # ... of the latest accepted $ACK / $VER
        self.acks = 0
        self.last_ack_seq: int | None = None
        self.last_agv_error: str | None = None
        # the setpoint the host asserts
        self.setpoint: tuple[float, float] = (0.0, 0.0)
        self._setpoint_seq: int | None = None  # seq of the latest CMD/STP of the current setpoint
        self._setpoint_acked = True
        self._stop_lost = False
        self._motion_accepted_t: float | None = None  # AGV time the AGV first acknowledged this motion
        self._agv_watchdog = False
        # supervision
        self.latched_fault: str | None = None  # the reason of the current loss, while it lasts
        self.last_link_fault: str | None = None
        self.link_losses = 0
        self.stopped_by_link_loss = False
        self._stop_due = False

    # -- sending -----------------------------------------------------------------------------------
    @property
    def moving(self) -> bool:
        return self.setpoint != (0.0, 0.0)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % SEQ_MODULO
        self._acks.sent(self._seq)
        return self._seq

    def _setpoint_sentence(self) -> Command | Stop:
        seq = self._next_seq()
        msg: Command | Stop = Command(seq, *self.setpoint) if self.moving else Stop(seq)
        self._setpoint_seq, self._setpoint_acked, self._stop_lost = seq, False, False
        return msg

    def hello(self) -> Hello:
        """A handshake sentence (sent by ``open()`` and while the link is down)."""
        seq = self._next_seq()
        self._hellos.append(seq)
        return Hello(self.version, seq)

    def command(self, v: float, omega: float, now: float) -> Command | Stop:
        """The sentence for a new setpoint ``v`` (m/s), ``omega`` (rad/s); ``$STP`` for (0, 0).

        Raises:
            DeviceDisconnected: a motion command while the link is down (nothing is to be sent).
        """
        if (v, omega) != (0.0, 0.0):
            fault = self.supervise(now)
            if fault is not None:
                raise DeviceDisconnected(
                    f"AGV link down ({fault}): motion command v={v} m/s, omega={omega} rad/s refused; "
                    "the AGV was stopped and stays at rest until a command after the link is back"
                )
            if not self.moving:
                self._motion_accepted_t = None
            self.stopped_by_link_loss = False
        self.setpoint = (v, omega)
        return self._setpoint_sentence()

    def heartbeat(self, now: float) -> list[Message]:
        """What to send this heartbeat (see the module doc)."""
        if self.latched_fault is not None:
            return [self._setpoint_sentence(), self.hello()]
        if not self.session:
            return [self.hello()]
        if self.moving or self._stop_lost:
            return [self._setpoint_sentence()]
        return [Ping(self._next_seq())]

    # -- supervision -------------------------------------------------------------------------------
    def link_fault(self, now: float) -> str | None:
        """Why the link is down at host time ``now`` (s), or None when it is up."""
        if self.version_error is not None:
            return "version_mismatch"
        if not self.session:
            return "no_session"
        if self.last_rx is None or now - self.last_rx > self.link_timeout_s:
            return "link_timeout"
        if self.last_ack_rx is None or now - self.last_ack_rx > self.link_timeout_s:
            return "ack_timeout"
        if self._agv_watchdog:
            return "agv_watchdog"
        return None

    def supervise(self, now: float) -> str | None:
        """Latch a link loss (setpoint zeroed, a ``$STP`` due) or notice the link is back; the fault now.

        Pure state: the ``$STP`` goes out with the next ``outgoing``.
        """
        fault = self.link_fault(now)
        if fault is None:
            self.latched_fault = None
        elif self.ever_connected and self.latched_fault is None:
            self.latched_fault = self.last_link_fault = fault
            self.link_losses += 1
            self.stopped_by_link_loss = True
            self._agv_watchdog = False
            self.setpoint = (0.0, 0.0)
            self._stop_due = True
        return fault

    def outgoing(self, now: float, *, heartbeat: bool) -> list[Message]:
        """What to send now: the ``$STP`` of a loss just latched, then (``heartbeat``) the heartbeat's."""
        self.supervise(now)
        out: list[Message] = []
        if self._stop_due:
            self._stop_due = False
            out.append(self._setpoint_sentence())
        if heartbeat:
            out += self.heartbeat(now)
        return out

    # -- receiving ---------------------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> list[Message]:
        """Decode and check ``data`` that arrived at host time ``now`` (s); the accepted messages."""
        accepted: list[Message] = []
        for item in self.decoder.feed(data):
            if isinstance(item, FrameError):
                if item.kind == "version" and not self.ever_connected:
                    self.version_error = (
                        f"the AGV speaks protocol v1 (XOR checksum), this host speaks v{self.version}"
                    )
                continue  # counted by the decoder
            err = self._problem(item)
            if err is not None:
                self.stats.reject(err)
                continue
            self._apply(item, now)
            accepted.append(item)
        return accepted

    def _problem(self, msg: Message) -> FrameError | None:
        if isinstance(msg, Version):
            if msg.seq not in self._hellos:
                return FrameError("ack_unsolicited", f"VER {msg.seq} answers no HEL the host sent")
            return self._acks.problem(msg.seq, "VER")
        if isinstance(msg, AgvError):
            return None
        if not self.session:
            return FrameError("no_session", f"{msg.TYPE} before a protocol v{self.version} handshake")
        if isinstance(msg, Ack):
            return self._agv_clock.problem(msg.t, "ACK") or self._acks.problem(msg.seq)
        if isinstance(msg, Odometry):
            return self._agv_clock.problem(msg.t, "ODO") or self._odo_seq.problem(msg.seq)
        if isinstance(msg, Status):
            return self._agv_clock.problem(msg.t, "STA")
        return FrameError("unknown_sentence", f"{msg.TYPE} not expected by the host")

    def _apply(self, msg: Message, now: float) -> None:
        self.last_rx = now
        if isinstance(msg, Version):
            self._acknowledged(msg.seq, now)
            later = [s for s in self._hellos if 0 < seq_ahead(s, msg.seq) < SEQ_WINDOW]
            self._hellos = deque(later, maxlen=_HELLOS_KEPT)
            self.agv_version, self.firmware = msg.version, msg.firmware
            if msg.version != self.version:
                self.session = False
                self.version_error = (
                    f"the AGV speaks protocol v{msg.version}, this host speaks v{self.version}"
                )
                return
            self.session, self.ever_connected, self.version_error = True, True, None
            self._agv_clock.reset(msg.t)
            self._odo_seq.reset()
        elif isinstance(msg, Ack):
            self._agv_clock.accept(msg.t)
            self._acknowledged(msg.seq, now)
            self.acks += 1
            if msg.seq == self._setpoint_seq:
                self._setpoint_acked = True
                if self.moving and self._motion_accepted_t is None:
                    self._motion_accepted_t = msg.t
            elif (
                not self._setpoint_acked
                and self._setpoint_seq is not None
                and self._acks.skipped(self._setpoint_seq, msg.seq)
            ):
                self._stop_lost = not self.moving  # a lost CMD is re-sent by every heartbeat anyway
        elif isinstance(msg, Odometry):
            self._agv_clock.accept(msg.t)
            self._odo_seq.accept(msg.seq)
            self.odometry, self.odometry_rx = msg, now
        elif isinstance(msg, Status):
            self._agv_clock.accept(msg.t)
            self.status = msg
            accepted_t = self._motion_accepted_t
            if self.moving and msg.faults & _WATCHDOG and accepted_t is not None and msg.t > accepted_t:
                self._agv_watchdog = True
        elif isinstance(msg, AgvError):
            self.last_agv_error = f"{ERR_CODES.get(msg.code, f'code {msg.code}')}: {msg.text}"
            if msg.code == _NO_SESSION_CODE:
                self.session = False  # the AGV forgot the session: it restarted

    def _acknowledged(self, seq: int, now: float) -> None:
        self._acks.accept(seq)
        self.last_ack_seq, self.last_ack_rx = seq, now
