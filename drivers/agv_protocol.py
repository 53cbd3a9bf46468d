"""AGV serial protocol v1: pure framing, encoding and parsing (no I/O).

The host (``drivers.agv_serial.SerialAGV``) and the AGV firmware
(``drivers.agv_firmware_sim`` is the reference implementation) exchange
NMEA-style ASCII sentences over a serial line (8N1, default 115200 baud)::

    $<TYPE>,<field>,<field>...*HH\\r\\n

* ``TYPE`` is three upper-case letters; fields are comma separated.
* ``HH`` is the XOR of every byte strictly between ``$`` and ``*``, as two
  upper-case hex digits (lower case is accepted on input).
* The terminator is ``\\n``; a preceding ``\\r`` is optional and ignored.
* A sentence is at most ``MAX_SENTENCE_BYTES`` (96) bytes from ``$`` to ``\\n``.
* Only printable ASCII (0x20-0x7E) is allowed inside a sentence.
* Numbers are plain decimals (``-0.25``, ``12``): no exponent, no ``nan``/``inf``,
  no ``_``. Integers are unsigned decimals. SI units everywhere.

Host -> AGV:

========================================  =========================================================
``$CMD,<seq>,<v>,<omega>*HH``             set forward speed v (m/s) and yaw rate omega (rad/s)
``$STP,<seq>*HH``                         decelerate to rest (same as CMD 0,0)
``$PNG,<seq>*HH``                         heartbeat (keeps the watchdog fed, changes nothing)
========================================  =========================================================

AGV -> host:

==================================================  ===============================================
``$ACK,<seq>*HH``                                   a CMD/STP/PNG with this seq was accepted
``$ODO,<t>,<x>,<y>,<theta>,<v>,<omega>*HH``         odometry: AGV clock t (s), pose in the odometry
                                                    frame (m, m, rad), measured v (m/s), omega
                                                    (rad/s); sent periodically (50 Hz reference)
``$STA,<battery V>,<battery frac>,<faults>*HH``     status: battery voltage (V), charge in [0, 1],
                                                    fault bit mask as 4 hex digits (``FAULT_BITS``)
``$ERR,<code>,<text>*HH``                           the AGV rejected something (``ERR_CODES``)
==================================================  ===============================================

``seq`` is a 16-bit counter (0..65535, wraps) chosen by the host.

Safety rules both ends follow:

* The AGV stops (and raises fault ``watchdog``) when no valid CMD/STP/PNG
  arrived for its watchdog period (0.5 s in the reference firmware); the next
  valid CMD clears it. The host sends a heartbeat every ``heartbeat_s``.
* A sentence that fails any check is discarded whole: it never changes a
  setpoint, never feeds the watchdog and never updates odometry. The reader
  resynchronises on the next ``$``.

Parsing is incremental: ``SentenceDecoder.feed(bytes)`` returns a list whose
items are decoded messages or ``FrameError`` values (never raised), and keeps
per-kind counters in ``ProtocolStats``. ``decode_sentence`` / ``encode`` are the
single-sentence primitives.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import ClassVar, Literal

from drivers.errors import ProtocolError
from drivers.types import PlanarMotion

PROTOCOL_VERSION = 1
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
}

ErrorKind = Literal[
    "checksum", "truncated", "overlong", "non_ascii", "malformed", "bad_value", "unknown_sentence", "noise"
]
ERROR_KINDS: tuple[str, ...] = (
    "checksum",
    "truncated",
    "overlong",
    "non_ascii",
    "malformed",
    "bad_value",
    "unknown_sentence",
    "noise",
)


class FrameError(ProtocolError):
    """One rejected sentence (or run of noise bytes).

    Attributes:
        kind: one of ``ERROR_KINDS``.
        raw: the offending bytes (truncated to ``MAX_SENTENCE_BYTES``).
    """

    def __init__(self, kind: ErrorKind, message: str, raw: bytes | bytearray = b"") -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.raw = bytes(raw[:MAX_SENTENCE_BYTES])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FrameError) and (self.kind, str(self)) == (other.kind, str(other))

    def __hash__(self) -> int:
        return hash((self.kind, str(self)))


# -- messages ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """Host -> AGV: drive at ``v`` m/s forward and ``omega`` rad/s yaw rate."""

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
class Ack(_SeqOnly):
    """AGV -> host: sentence ``seq`` accepted."""

    TYPE: ClassVar[str] = "ACK"


@dataclass(frozen=True)
class Odometry(PlanarMotion):
    """AGV -> host: AGV clock ``t`` (s), pose (m, m, rad) and measured twist (m/s, rad/s)."""

    TYPE: ClassVar[str] = "ODO"


@dataclass(frozen=True)
class Status:
    """AGV -> host: battery voltage (V), charge fraction [0, 1], fault bit mask."""

    battery_v: float
    battery_frac: float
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


Message = Command | Stop | Ping | Ack | Odometry | Status | AgvError
HOST_TO_AGV: tuple[type, ...] = (Command, Stop, Ping)
AGV_TO_HOST: tuple[type, ...] = (Ack, Odometry, Status, AgvError)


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


# -- encoding ------------------------------------------------------------------------------------


def checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the part between ``$`` and ``*``)."""
    c = 0
    for b in body:
        c ^= b
    return c


def _num(x: float, decimals: int) -> str:
    if not math.isfinite(x):
        raise ValueError(f"cannot encode non-finite value {x!r}")
    s = f"{x:.{decimals}f}"
    return "0" + s[2:] if s.startswith("-") and float(s) == 0.0 else s  # no "-0.000"


def _seq(seq: int) -> str:
    if not 0 <= int(seq) < SEQ_MODULO:
        raise ValueError(f"seq must be in 0..{SEQ_MODULO - 1}, got {seq}")
    return str(int(seq))


_TEXT_FORBIDDEN = re.compile(r"[^\x20-\x7e]|[$*,]")


def _fields(msg: Message) -> list[str]:
    if isinstance(msg, Command):
        return [_seq(msg.seq), _num(msg.v, 4), _num(msg.omega, 4)]
    if isinstance(msg, _SeqOnly):
        return [_seq(msg.seq)]
    if isinstance(msg, Odometry):
        return [
            _num(msg.t, 3),
            _num(msg.x, 4),
            _num(msg.y, 4),
            _num(msg.theta, 5),
            _num(msg.v, 4),
            _num(msg.omega, 4),
        ]
    if isinstance(msg, Status):
        if not 0 <= msg.faults <= 0xFFFF:
            raise ValueError(f"fault mask must fit 16 bits, got {msg.faults:#x}")
        return [_num(msg.battery_v, 2), _num(msg.battery_frac, 3), f"{msg.faults:04X}"]
    if isinstance(msg, AgvError):
        return [str(int(msg.code)), _TEXT_FORBIDDEN.sub("_", msg.text)[:48]]
    raise TypeError(f"not a protocol message: {msg!r}")


def encode(msg: Message) -> bytes:
    """One complete sentence ``$TYPE,...*HH\\r\\n`` as bytes.

    Raises:
        ValueError: a field is non-finite or out of range (nothing is produced).
    """
    body = ",".join([msg.TYPE, *_fields(msg)]).encode("ascii")
    out = b"$" + body + b"*" + f"{checksum(body):02X}".encode("ascii") + b"\r\n"
    if len(out) > MAX_SENTENCE_BYTES:
        raise ValueError(f"sentence longer than {MAX_SENTENCE_BYTES} bytes: {out!r}")
    return out


def frame(body: str | bytes, *, bad_checksum: bool = False) -> bytes:
    """Wrap an arbitrary body as ``$body*HH\\r\\n`` (test/fault-injection helper).

    With ``bad_checksum`` the checksum is deliberately wrong.
    """
    b = body.encode("ascii", "replace") if isinstance(body, str) else bytes(body)
    c = checksum(b) ^ (0x5A if bad_checksum else 0)
    return b"$" + b + b"*" + f"{c:02X}".encode("ascii") + b"\r\n"


# -- decoding ------------------------------------------------------------------------------------

_DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")
_UINT = re.compile(r"\d{1,5}")
_HEX4 = re.compile(r"[0-9A-Fa-f]{1,4}")


def _float(s: str, name: str, raw: bytes) -> float:
    if not _DECIMAL.fullmatch(s):
        raise FrameError("bad_value", f"field {name}={s!r} is not a finite decimal number", raw)
    return float(s)


def _uint(s: str, name: str, raw: bytes, limit: int = SEQ_MODULO) -> int:
    if not _UINT.fullmatch(s) or int(s) >= limit:
        raise FrameError("bad_value", f"field {name}={s!r} is not an integer in 0..{limit - 1}", raw)
    return int(s)


_LAYOUT: dict[str, tuple[type, tuple[str, ...]]] = {
    "CMD": (Command, ("seq", "v", "omega")),
    "STP": (Stop, ("seq",)),
    "PNG": (Ping, ("seq",)),
    "ACK": (Ack, ("seq",)),
    "ODO": (Odometry, ("t", "x", "y", "theta", "v", "omega")),
    "STA": (Status, ("battery_v", "battery_frac", "faults")),
    "ERR": (AgvError, ("code", "text")),
}


def decode_sentence(line: bytes) -> Message:
    """Decode one sentence (``$...*HH``, with or without the line terminator).

    Raises:
        FrameError: with ``kind`` naming the first check that failed.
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
    if star < 0 or len(s) - star != 3:
        raise FrameError("truncated", "missing '*HH' checksum", raw)
    body, hh = s[1:star], s[star + 1 :]
    try:
        expected = int(hh.decode("ascii"), 16)
    except ValueError:
        raise FrameError("malformed", f"checksum {hh!r} is not two hex digits", raw) from None
    got = checksum(body)
    if got != expected:
        raise FrameError("checksum", f"checksum {expected:02X} != computed {got:02X}", raw)
    parts = body.decode("ascii").split(",")
    kind = parts[0]
    if kind not in _LAYOUT:
        raise FrameError("unknown_sentence", f"unknown sentence type {kind!r}", raw)
    cls, names = _LAYOUT[kind]
    values = parts[1:]
    if len(values) != len(names):
        raise FrameError("malformed", f"{kind} needs {len(names)} fields, got {len(values)}", raw)
    if cls is AgvError:
        return AgvError(code=_uint(values[0], "code", raw, 1000), text=values[1])
    if cls is Status:
        if not _HEX4.fullmatch(values[2]):
            raise FrameError("bad_value", f"fault mask {values[2]!r} is not hex", raw)
        frac = _float(values[1], "battery_frac", raw)
        if not 0.0 <= frac <= 1.0:
            raise FrameError("bad_value", f"battery_frac {frac} outside [0, 1]", raw)
        return Status(_float(values[0], "battery_v", raw), frac, int(values[2], 16))
    kwargs: dict[str, float | int] = {}
    for name, text in zip(names, values, strict=True):
        kwargs[name] = _uint(text, name, raw) if name == "seq" else _float(text, name, raw)
    return cls(**kwargs)


@dataclass
class ProtocolStats:
    """Counters of a ``SentenceDecoder`` (mutable, owned by one reader)."""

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
