"""AGV serial protocol v2: pure framing, encoding and parsing (no I/O).

The host (``drivers.agv_serial.SerialAGV``, state machine ``drivers.agv_host_link``)
and the AGV (``drivers.agv_firmware``: the AGV program ``drivers.agv_pi`` and the
simulator ``drivers.agv_firmware_sim``) exchange NMEA-style ASCII sentences over
a serial line (8N1, default 115200 baud)::

    $<TYPE>,<field>,<field>...*HHHH\\r\\n

* ``TYPE`` is three upper-case letters; fields are comma separated.
* ``HHHH`` is the CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF,
  no reflection, no final XOR; check value 0x29B1 for ``123456789``) of every
  byte strictly between ``$`` and ``*``, as four upper-case hex digits. It
  detects every error of 1, 2 or an odd number of bits and every burst of up to
  16 bits in a sentence (the XOR checksum of v1 missed two flips of the same bit).
* The terminator is ``\\n``; a preceding ``\\r`` is optional and ignored.
* A sentence is at most ``MAX_SENTENCE_BYTES`` (96) bytes from ``$`` to ``\\n``.
* Only printable ASCII (0x20-0x7E) is allowed inside a sentence.
* Numbers are plain decimals (``-0.25``, ``12``): no exponent, no ``nan``/``inf``,
  no ``_``. Integers are unsigned decimals. SI units everywhere. ``t`` is the
  AGV's clock (s since it started, never negative, never going backwards).

Host -> AGV (``seq`` is the host's 16-bit counter, +1 per sentence, wrapping):

========================================  =========================================================
``$HEL,<version>,<seq>*HHHH``             handshake: the host speaks protocol ``version``
``$CMD,<seq>,<v>,<omega>*HHHH``           set forward speed v (m/s) and yaw rate omega (rad/s)
``$STP,<seq>*HHHH``                       decelerate to rest (same as CMD 0,0); always accepted
``$PNG,<seq>*HHHH``                       heartbeat (keeps the watchdog fed, changes nothing)
========================================  =========================================================

AGV -> host:

==========================================================  =======================================
``$VER,<version>,<seq>,<t>,<firmware>*HHHH``                answer to HEL ``seq``: the AGV's
                                                            protocol version and firmware name
``$ACK,<seq>,<t>*HHHH``                                     host sentence ``seq`` accepted at AGV
                                                            time t (s)
``$ODO,<seq>,<t>,<x>,<y>,<theta>,<v>,<omega>*HHHH``         odometry number ``seq`` (the AGV's own
                                                            16-bit counter): AGV time t (s), pose
                                                            in the odometry frame (m, m, rad),
                                                            measured v (m/s), omega (rad/s)
``$STA,<t>,<battery V>,<battery frac>,<faults>*HHHH``       status at AGV time t: battery voltage
                                                            (V) and charge in [0, 1] (both empty
                                                            when not measured), fault bit mask as
                                                            4 hex digits (``FAULT_BITS``)
``$ERR,<code>,<text>*HHHH``                                 the AGV rejected something (``ERR_CODES``)
==========================================================  =======================================

Handshake and versions: the first field of ``HEL`` and ``VER`` is the protocol
version, and their layout and the framing stay the same in every version from
2 on, so a mismatch is always reported with both numbers. The AGV answers every
``HEL`` with ``VER``; on a matching version it starts a new session (setpoint at
rest, the sequence check restarted at the HEL's ``seq``); on another version it
adds ``$ERR,6`` and accepts no motion. The AGV sends ``$ODO`` / ``$STA`` only
during a session. A v1 sentence (``*HH`` XOR checksum) is rejected as kind
``version``, naming v1.

Ordering (``drivers.agv_sequence``): each end rejects sentences whose sequence
number repeats or goes back, and the host rejects AGV times that go backwards
and ACKs of sentences it never sent; each rejection is counted by reason.

Safety rules both ends follow:

* The AGV stops (and raises fault ``watchdog``) when no valid HEL/CMD/STP/PNG
  arrived for its watchdog period (0.5 s); the next valid CMD clears it. The
  host sends a heartbeat every ``heartbeat_s``.
* When the host declares the link lost (no valid sentence or no ACK for its
  link timeout) it sends ``$STP``, stops re-asserting motion and waits for a
  new command once the link is back.
* A sentence that fails any check is discarded whole: it never changes a
  setpoint, never feeds the watchdog and never updates odometry. The reader
  resynchronises on the next ``$``.

Parsing is incremental: ``SentenceDecoder.feed(bytes)`` returns a list whose
items are decoded messages or ``FrameError`` values (never raised), and keeps
per-kind counters in ``ProtocolStats``. ``decode_sentence`` / ``encode`` are the
single-sentence primitives.
"""

from __future__ import annotations

import binascii
import math
import re
from dataclasses import dataclass, field
from typing import ClassVar, Literal, get_args

from drivers.errors import ProtocolError
from drivers.types import PlanarMotion

PROTOCOL_VERSION = 2
MAX_SENTENCE_BYTES = 96
SEQ_MODULO = 1 << 16

#: Fault bit -> name, as sent in ``$STA`` (bit mask, 4 hex digits).
FAULT_BITS: dict[int, str] = {
    0x0001: "watchdog",  # stopped because the host went silent
    0x0002: "low_battery",  # charge below the firmware's threshold
    0x0004: "estop",  # emergency stop pressed
    0x0008: "motor",  # motor driver fault
    0x0010: "command_clamped",  # last command exceeded the AGV's own limits and was clamped
    0x0020: "rx_errors",  # the AGV discarded malformed host sentences recently
    0x0040: "battery_empty",  # charge exhausted: motion disabled
}

#: ``$ERR`` codes.
ERR_CODES: dict[int, str] = {
    1: "bad_checksum",
    2: "bad_frame",  # truncated, overlong, non-ASCII, wrong field count
    3: "unknown_sentence",
    4: "bad_value",  # non-numeric / NaN / inf field
    5: "out_of_range",  # command beyond the AGV's limits (clamped)
    6: "version_mismatch",  # HEL (or a v1 sentence) with another protocol version
    7: "no_session",  # CMD/PNG before a handshake with a matching version
    8: "bad_sequence",  # sequence number repeated or going back
}

ErrorKind = Literal[
    "checksum",
    "truncated",
    "overlong",
    "non_ascii",
    "malformed",
    "bad_value",
    "unknown_sentence",
    "noise",
    "version",
    "no_session",
    "seq_repeated",
    "seq_out_of_order",
    "ack_unsolicited",
    "time_backwards",
]
#: Every rejection reason, as counted in ``ProtocolStats.errors``: framing and values (the decoder),
#: then session and ordering (the two ends' state machines).
ERROR_KINDS: tuple[str, ...] = get_args(ErrorKind)

#: ``$ERR`` code the AGV replies with for each rejection reason.
_ERR_CODE_OF_KIND: dict[str, int] = {
    "checksum": 1,
    "unknown_sentence": 3,
    "bad_value": 4,
    "version": 6,
    "no_session": 7,
    "seq_repeated": 8,
    "seq_out_of_order": 8,
}


def err_code(kind: str) -> int:
    """The ``$ERR`` code for a rejection reason (``bad_frame`` for the framing kinds without their own)."""
    return _ERR_CODE_OF_KIND.get(kind, 2)


class FrameError(ProtocolError):
    """One rejected sentence (or run of noise bytes).

    Attributes:
        kind: one of ``ERROR_KINDS``.
        raw: the offending bytes (truncated to ``MAX_SENTENCE_BYTES``).
    """

    def __init__(self, kind: ErrorKind, message: str, raw: bytes | bytearray = b"") -> None:
        super().__init__(f"{kind}: {message}")
        self.kind: ErrorKind = kind
        self.raw = bytes(raw[:MAX_SENTENCE_BYTES])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FrameError) and (self.kind, str(self)) == (other.kind, str(other))

    def __hash__(self) -> int:
        return hash((self.kind, str(self)))


class ProtocolVersionError(ProtocolError):
    """The peer speaks another protocol version (the message names both)."""


# -- messages ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hello:
    """Host -> AGV: handshake; the host speaks protocol ``version``."""

    version: int
    seq: int
    TYPE: ClassVar[str] = "HEL"


@dataclass(frozen=True)
class Command:
    """Host -> AGV: drive at ``v`` m/s forward and ``omega`` rad/s yaw rate (AGV body frame)."""

    seq: int
    v: float
    omega: float
    TYPE: ClassVar[str] = "CMD"


@dataclass(frozen=True)
class _SeqOnly:
    """A message whose one field is ``seq`` (``<TYPE>,<seq>`` on the wire)."""

    seq: int
    TYPE: ClassVar[str]


@dataclass(frozen=True)
class Stop(_SeqOnly):
    """Host -> AGV: decelerate to rest."""

    TYPE: ClassVar[str] = "STP"


@dataclass(frozen=True)
class Ping(_SeqOnly):
    """Host -> AGV: heartbeat."""

    TYPE: ClassVar[str] = "PNG"


@dataclass(frozen=True)
class Version:
    """AGV -> host: answer to ``$HEL`` ``seq``: the AGV's protocol ``version`` and ``firmware`` name."""

    version: int
    seq: int
    t: float
    firmware: str
    TYPE: ClassVar[str] = "VER"


@dataclass(frozen=True)
class Ack:
    """AGV -> host: host sentence ``seq`` accepted at AGV time ``t`` (s)."""

    seq: int
    t: float
    TYPE: ClassVar[str] = "ACK"


@dataclass(frozen=True)
class Odometry(PlanarMotion):
    """AGV -> host: AGV clock ``t`` (s), pose (m, m, rad), measured twist (m/s, rad/s), number ``seq``."""

    seq: int
    TYPE: ClassVar[str] = "ODO"


@dataclass(frozen=True)
class Status:
    """AGV -> host: AGV time ``t`` (s), battery voltage (V) and charge [0, 1] (None: not measured), faults."""

    t: float
    battery_v: float | None
    battery_frac: float | None
    faults: int
    TYPE: ClassVar[str] = "STA"

    @property
    def fault_names(self) -> tuple[str, ...]:
        return fault_names(self.faults)


@dataclass(frozen=True)
class AgvError:
    """AGV -> host: the AGV rejected a sentence or value (``code`` in ``ERR_CODES``)."""

    code: int
    text: str
    TYPE: ClassVar[str] = "ERR"


Message = Hello | Command | Stop | Ping | Version | Ack | Odometry | Status | AgvError
HOST_TO_AGV: tuple[type, ...] = (Hello, Command, Stop, Ping)
AGV_TO_HOST: tuple[type, ...] = (Version, Ack, Odometry, Status, AgvError)


def fault_names(mask: int) -> tuple[str, ...]:
    """Names of the bits set in a ``$STA`` fault mask (unknown bits as ``bit<N>``)."""
    names = [name for bit, name in FAULT_BITS.items() if mask & bit]
    known = sum(FAULT_BITS)
    names += [f"bit{i}" for i in range(16) if mask & ~known & (1 << i)]
    return tuple(names)


def fault_mask(*names: str) -> int:
    """Inverse of ``fault_names`` for known names."""
    lookup = {name: bit for bit, name in FAULT_BITS.items()}
    mask = 0
    for n in names:
        mask |= lookup[n]
    return mask


# -- checksums -----------------------------------------------------------------------------------


def crc16(body: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``body`` (the part between ``$`` and ``*``).

    ``binascii.crc_hqx`` is this CRC (polynomial 0x1021, MSB first) with the
    initial value given, here 0xFFFF.
    """
    return binascii.crc_hqx(body, 0xFFFF)


def xor_checksum(body: bytes) -> int:
    """The protocol v1 checksum (XOR of the body bytes); only used to recognise a v1 peer."""
    c = 0
    for b in body:
        c ^= b
    return c


# -- encoding ------------------------------------------------------------------------------------


def _num(x: float, decimals: int) -> str:
    if not math.isfinite(x):
        raise ValueError(f"cannot encode non-finite value {x!r}")
    s = f"{x:.{decimals}f}"
    return "0" + s[2:] if s.startswith("-") and float(s) == 0.0 else s  # no "-0.000"


def _opt_num(x: float | None, decimals: int) -> str:
    return "" if x is None else _num(x, decimals)


def _time(t: float) -> str:
    if not t >= 0.0:
        raise ValueError(f"AGV time must be >= 0 s, got {t!r}")
    return _num(t, 3)


def _uint(value: int, name: str, limit: int = SEQ_MODULO) -> str:
    if not 0 <= int(value) < limit:
        raise ValueError(f"{name} must be in 0..{limit - 1}, got {value}")
    return str(int(value))


_TEXT_FORBIDDEN = re.compile(r"[^\x20-\x7e]|[$*,]")


def _text(s: str, size: int) -> str:
    return _TEXT_FORBIDDEN.sub("_", s)[:size]


def _fields(msg: Message) -> list[str]:
    if isinstance(msg, Hello):
        return [_uint(msg.version, "version", 1000), _uint(msg.seq, "seq")]
    if isinstance(msg, Command):
        return [_uint(msg.seq, "seq"), _num(msg.v, 4), _num(msg.omega, 4)]
    if isinstance(msg, _SeqOnly):
        return [_uint(msg.seq, "seq")]
    if isinstance(msg, Version):
        return [
            _uint(msg.version, "version", 1000),
            _uint(msg.seq, "seq"),
            _time(msg.t),
            _text(msg.firmware, 24),
        ]
    if isinstance(msg, Ack):
        return [_uint(msg.seq, "seq"), _time(msg.t)]
    if isinstance(msg, Odometry):
        return [
            _uint(msg.seq, "seq"),
            _time(msg.t),
            _num(msg.x, 4),
            _num(msg.y, 4),
            _num(msg.theta, 5),
            _num(msg.v, 4),
            _num(msg.omega, 4),
        ]
    if isinstance(msg, Status):
        if not 0 <= msg.faults <= 0xFFFF:
            raise ValueError(f"fault mask must fit 16 bits, got {msg.faults:#x}")
        return [_time(msg.t), _opt_num(msg.battery_v, 2), _opt_num(msg.battery_frac, 3), f"{msg.faults:04X}"]
    if isinstance(msg, AgvError):
        return [_uint(msg.code, "code", 1000), _text(msg.text, 48)]
    raise TypeError(f"not a protocol message: {msg!r}")


def _wrap(body: bytes, crc: int) -> bytes:
    return b"$" + body + b"*" + f"{crc:04X}".encode("ascii") + b"\r\n"


def encode(msg: Message) -> bytes:
    """One complete sentence ``$TYPE,...*HHHH\\r\\n`` as bytes.

    Raises:
        ValueError: a field is non-finite or out of range, or the sentence would be
            longer than ``MAX_SENTENCE_BYTES`` (nothing is produced).
    """
    body = ",".join([msg.TYPE, *_fields(msg)]).encode("ascii")
    out = _wrap(body, crc16(body))
    if len(out) > MAX_SENTENCE_BYTES:
        raise ValueError(f"sentence longer than {MAX_SENTENCE_BYTES} bytes: {out!r}")
    return out


def frame(body: str | bytes, *, bad_checksum: bool = False) -> bytes:
    """Wrap an arbitrary body as ``$body*HHHH\\r\\n`` (test/fault-injection helper).

    With ``bad_checksum`` the CRC is deliberately wrong.
    """
    b = body.encode("ascii", "replace") if isinstance(body, str) else bytes(body)
    return _wrap(b, crc16(b) ^ (0x5A5A if bad_checksum else 0))


# -- decoding ------------------------------------------------------------------------------------

_DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")
_UINT = re.compile(r"\d{1,5}")
_HEX4 = re.compile(rb"[0-9A-F]{4}")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}")


def _float(s: str, name: str, raw: bytes) -> float:
    if not _DECIMAL.fullmatch(s):
        raise FrameError("bad_value", f"field {name}={s!r} is not a finite decimal number", raw)
    return float(s)


def _opt_float(s: str, name: str, raw: bytes) -> float | None:
    return None if s == "" else _float(s, name, raw)


def _agv_time(s: str, raw: bytes) -> float:
    t = _float(s, "t", raw)
    if t < 0.0:
        raise FrameError("bad_value", f"AGV time t={s!r} is negative", raw)
    return t


def _int(s: str, name: str, raw: bytes, limit: int = SEQ_MODULO) -> int:
    if not _UINT.fullmatch(s) or int(s) >= limit:
        raise FrameError("bad_value", f"field {name}={s!r} is not an integer in 0..{limit - 1}", raw)
    return int(s)


def _fields_of(kind: str, values: list[str], raw: bytes) -> Message:
    """Build the message of ``kind`` from its (already counted) field strings."""
    if kind == "HEL":
        return Hello(_int(values[0], "version", raw, 1000), _int(values[1], "seq", raw))
    if kind == "CMD":
        return Command(
            _int(values[0], "seq", raw), _float(values[1], "v", raw), _float(values[2], "omega", raw)
        )
    if kind == "STP":
        return Stop(_int(values[0], "seq", raw))
    if kind == "PNG":
        return Ping(_int(values[0], "seq", raw))
    if kind == "VER":
        version, seq = _int(values[0], "version", raw, 1000), _int(values[1], "seq", raw)
        return Version(version, seq, _agv_time(values[2], raw), values[3])
    if kind == "ACK":
        return Ack(_int(values[0], "seq", raw), _agv_time(values[1], raw))
    if kind == "ODO":
        seq, t = _int(values[0], "seq", raw), _agv_time(values[1], raw)
        x, y, th, v, w = (
            _float(s, n, raw) for s, n in zip(values[2:], ("x", "y", "theta", "v", "omega"), strict=True)
        )
        return Odometry(t, x, y, th, v, w, seq)
    if kind == "STA":
        t = _agv_time(values[0], raw)
        frac = _opt_float(values[2], "battery_frac", raw)
        if frac is not None and not 0.0 <= frac <= 1.0:
            raise FrameError("bad_value", f"battery_frac {frac} outside [0, 1]", raw)
        if not _HEX4.fullmatch(values[3].encode("ascii")):
            raise FrameError("bad_value", f"fault mask {values[3]!r} is not 4 upper-case hex digits", raw)
        return Status(t, _opt_float(values[1], "battery_v", raw), frac, int(values[3], 16))
    assert kind == "ERR", kind
    return AgvError(_int(values[0], "code", raw, 1000), values[1])


#: Sentence type -> number of fields.
_FIELD_COUNT: dict[str, int] = {
    "HEL": 2,
    "CMD": 3,
    "STP": 1,
    "PNG": 1,
    "VER": 4,
    "ACK": 2,
    "ODO": 7,
    "STA": 4,
    "ERR": 2,
}


def decode_sentence(line: bytes) -> Message:
    """Decode one sentence (``$...*HHHH``, with or without the line terminator).

    Raises:
        FrameError: with ``kind`` naming the first check that failed (``version``
            for a protocol v1 sentence with a valid XOR checksum).
    """
    raw = bytes(line)
    s = raw.rstrip(b"\r\n")
    if len(raw) > MAX_SENTENCE_BYTES:
        raise FrameError("overlong", f"{len(raw)} bytes > {MAX_SENTENCE_BYTES}", raw)
    if any(b < 0x20 or b > 0x7E for b in s):
        raise FrameError("non_ascii", "non-printable or non-ASCII byte inside a sentence", raw)
    if not s.startswith(b"$"):
        raise FrameError("malformed", "sentence does not start with '$'", raw)
    star = s.rfind(b"*")
    if star < 0:
        raise FrameError("truncated", "missing '*HHHH' CRC", raw)
    body, hh = s[1:star], s[star + 1 :]
    if len(hh) == 2 and _HEX2.fullmatch(hh) and int(hh, 16) == xor_checksum(body):
        raise FrameError(
            "version",
            f"protocol v1 sentence (XOR checksum *{hh.decode()}): the peer speaks v1, "
            f"this end speaks v{PROTOCOL_VERSION}",
            raw,
        )
    if len(hh) != 4:
        raise FrameError("truncated", f"missing '*HHHH' CRC (got {len(hh)} characters after '*')", raw)
    if not _HEX4.fullmatch(hh):
        raise FrameError("malformed", f"CRC {hh!r} is not four upper-case hex digits", raw)
    expected, got = int(hh, 16), crc16(body)
    if got != expected:
        raise FrameError("checksum", f"CRC {expected:04X} != computed {got:04X}", raw)
    parts = body.decode("ascii").split(",")
    kind, values = parts[0], parts[1:]
    if kind not in _FIELD_COUNT:
        raise FrameError("unknown_sentence", f"unknown sentence type {kind!r}", raw)
    if len(values) != _FIELD_COUNT[kind]:
        raise FrameError("malformed", f"{kind} needs {_FIELD_COUNT[kind]} fields, got {len(values)}", raw)
    return _fields_of(kind, values, raw)


@dataclass
class ProtocolStats:
    """Counters of one end's receiver (mutable, owned by one reader).

    ``valid`` counts the sentences accepted; ``errors`` counts every rejection
    by reason (``ERROR_KINDS``): the decoder's, and those of the session and
    ordering checks of the state machine that owns these stats (``reject``).
    """

    valid: int = 0
    errors: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_KINDS, 0))
    noise_bytes: int = 0
    last_error: str | None = None

    @property
    def total_errors(self) -> int:
        return sum(self.errors.values())

    def copy(self) -> ProtocolStats:
        return ProtocolStats(self.valid, dict(self.errors), self.noise_bytes, self.last_error)

    def record(self, err: FrameError) -> None:
        self.errors[err.kind] += 1
        self.last_error = str(err)

    def reject(self, err: FrameError) -> None:
        """A sentence the decoder accepted is rejected by a later check: count it there instead."""
        self.valid -= 1
        self.record(err)


class SentenceDecoder:
    """Incremental byte-stream -> sentence decoder that never raises on bad input.

    ``feed`` splits the stream into sentences: a sentence starts at ``$`` and
    ends at ``\\n``. A ``$`` inside an unfinished sentence ends that sentence as
    ``truncated`` and starts a new one (resync). Bytes outside any sentence
    (other than CR/LF) are ``noise``, reported once per run. A sentence growing
    beyond ``MAX_SENTENCE_BYTES`` is reported ``overlong`` and skipped up to the
    next ``$``. Only messages of the types in ``accept`` are returned as
    messages; others are ``unknown_sentence`` errors (e.g. an AGV sentence
    echoed back to the AGV).
    """

    def __init__(self, accept: tuple[type, ...] | None = None) -> None:
        self.accept = accept
        self.stats = ProtocolStats()
        self._buf = bytearray()
        self._in_sentence = False
        self._skipping = False  # inside an overlong sentence
        self._noise = 0

    def feed(self, data: bytes) -> list[Message | FrameError]:
        out: list[Message | FrameError] = []
        for b in data:
            if b == 0x24:  # '$'
                self._flush_noise(out)
                if self._in_sentence and not self._skipping:
                    self._error(out, FrameError("truncated", "sentence cut short by a new '$'", self._buf))
                self._buf = bytearray(b"$")
                self._in_sentence, self._skipping = True, False
            elif not self._in_sentence:
                if b not in (0x0D, 0x0A):
                    self._noise += 1
                    self.stats.noise_bytes += 1
            elif b == 0x0A:  # '\n'
                if not self._skipping:
                    self._buf.append(b)
                    self._finish(out)
                self._in_sentence, self._skipping = False, False
                self._buf = bytearray()
            elif not self._skipping:
                self._buf.append(b)
                if len(self._buf) >= MAX_SENTENCE_BYTES:
                    self._error(
                        out,
                        FrameError(
                            "overlong", f"no end of sentence within {MAX_SENTENCE_BYTES} bytes", self._buf
                        ),
                    )
                    self._skipping = True
                    self._buf = bytearray()
        return out

    def flush(self) -> list[Message | FrameError]:
        """Report a pending partial sentence / noise run (e.g. at end of stream)."""
        out: list[Message | FrameError] = []
        self._flush_noise(out)
        if self._in_sentence and not self._skipping and self._buf:
            self._error(out, FrameError("truncated", "stream ended inside a sentence", self._buf))
        self._buf, self._in_sentence, self._skipping = bytearray(), False, False
        return out

    def _finish(self, out: list[Message | FrameError]) -> None:
        try:
            msg = decode_sentence(bytes(self._buf))
        except FrameError as err:
            self._error(out, err)
            return
        if self.accept is not None and not isinstance(msg, self.accept):
            self._error(
                out, FrameError("unknown_sentence", f"{msg.TYPE} not expected in this direction", self._buf)
            )
            return
        self.stats.valid += 1
        out.append(msg)

    def _flush_noise(self, out: list[Message | FrameError]) -> None:
        if self._noise:
            self._error(out, FrameError("noise", f"{self._noise} byte(s) outside any sentence"))
            self._noise = 0

    def _error(self, out: list[Message | FrameError], err: FrameError) -> None:
        self.stats.record(err)
        out.append(err)
