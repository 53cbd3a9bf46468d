"""The Lynxmotion SSC-32 / SSC-32U serial servo controller protocol: formatting and parsing (no I/O).

From the Lynxmotion SSC-32U user guide ("Electronics Guide": command group,
query movement status, query pulse width, baud) and the SSC-32 manual:

* ASCII commands, each ended by a carriage return (``\\r``); no checksum, no
  acknowledgement: the board answers queries only.
* Group move ``#<ch>P<pw>S<spd> ... T<time>\\r``: channel 0-31, pulse width
  500-2500 µs, ``S`` the largest speed of that servo (µs/s), ``T`` the time of
  the whole group (ms). All channels of a group start and end together; a
  servo never moves faster than its ``S`` (the group then takes longer) and
  the group takes at least ``T``.
* ``Q\\r``: one byte, ``+`` while a move is in progress, ``.`` when it is done
  (sent 50 µs to 5 ms later).
* ``QP <ch>\\r``: one binary byte = the channel's current pulse width / 10
  (150 for 1500 µs); several ``QP`` in one command give one byte each.
* ``VER\\r``: the firmware version, a text line such as ``SSC32-V2.50USB\\r``.
* ``STOP <ch>\\r``: the servo stops where it is (mid-move).
* Line speed: 8N1; the SSC-32 selects 2400, 9600, 38400 or 115200 baud with
  its jumpers, the SSC-32U 9600, 38400 or 115200 with its button (default
  9600) and any other rate written to its register R4 (e.g. 19200, 57600).

The controller has no position feedback: ``QP`` reports the pulse it
generates, not where the servo is, and a channel that was never commanded
since power-up generates no pulse (the emulator answers 0 for it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errors import ProtocolError

#: Channels of the board.
N_CHANNELS = 32
#: Pulse widths a move may command (µs).
PULSE_MIN_US = 500
PULSE_MAX_US = 2500
#: Resolution of a ``QP`` reply (µs per unit of the reply byte).
QP_UNIT_US = 10
#: Line speeds (baud) this backend accepts: the boards' jumper/button rates from 9600 up, and the
#: SSC-32U's register-R4 rates 19200 and 57600.
BOARD_BAUDS = (9600, 19200, 38400, 57600, 115200)
#: Bits on the wire per byte (8N1: start, 8 data, stop).
BITS_PER_BYTE = 10

MOTION_STATUS = b"Q\r"
VERSION = b"VER\r"
CR = b"\r"
MOVING = b"+"
DONE = b"."


@dataclass(frozen=True)
class ServoMove:
    """One channel of a group move: channel 0-31, pulse width (µs), largest speed (µs/s) or None."""

    channel: int
    pulse_us: int
    speed_us_s: int | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.channel < N_CHANNELS:
            raise ValueError(f"SSC-32 channel {self.channel} is not in 0..{N_CHANNELS - 1}")
        if not PULSE_MIN_US <= self.pulse_us <= PULSE_MAX_US:
            raise ValueError(
                f"channel {self.channel}: pulse width {self.pulse_us} µs is outside "
                f"{PULSE_MIN_US}..{PULSE_MAX_US} µs"
            )
        if self.speed_us_s is not None and self.speed_us_s <= 0:
            raise ValueError(f"channel {self.channel}: speed must be > 0 µs/s, got {self.speed_us_s}")


def format_group_move(moves: Sequence[ServoMove], time_ms: int | None = None) -> bytes:
    """``#<ch>P<pw>[S<spd>]...[T<time>]\\r`` for ``moves`` (at least one), ``time_ms`` for the group."""
    if not moves:
        raise ValueError("a group move needs at least one channel")
    parts = [
        f"#{m.channel}P{m.pulse_us}" + ("" if m.speed_us_s is None else f"S{m.speed_us_s}") for m in moves
    ]
    if time_ms is not None:
        if time_ms <= 0:
            raise ValueError(f"group move time must be > 0 ms, got {time_ms}")
        parts.append(f"T{time_ms}")
    return "".join(parts).encode("ascii") + CR


def format_query_pulses(channels: Sequence[int]) -> bytes:
    """``QP <ch> QP <ch> ...\\r``: one reply byte per channel, in this order."""
    if not channels:
        raise ValueError("a pulse-width query needs at least one channel")
    for ch in channels:
        if not 0 <= ch < N_CHANNELS:
            raise ValueError(f"SSC-32 channel {ch} is not in 0..{N_CHANNELS - 1}")
    return " ".join(f"QP {ch}" for ch in channels).encode("ascii") + CR


def format_stop(channel: int) -> bytes:
    """``STOP <ch>\\r``: the servo stops at its current pulse width."""
    if not 0 <= channel < N_CHANNELS:
        raise ValueError(f"SSC-32 channel {channel} is not in 0..{N_CHANNELS - 1}")
    return f"STOP {channel}".encode("ascii") + CR


def parse_pulse_reply(data: bytes, n: int) -> tuple[int, ...]:
    """Pulse widths (µs, multiples of 10; 0 = no pulse) from the ``n``-byte reply to a ``QP`` query.

    Raises:
        ProtocolError: not exactly ``n`` bytes, or a byte above ``PULSE_MAX_US / 10``.
    """
    if len(data) != n:
        raise ProtocolError(f"QP reply has {len(data)} bytes, expected {n} (one per channel): {data!r}")
    out = tuple(b * QP_UNIT_US for b in data)
    for i, pw in enumerate(out):
        if pw > PULSE_MAX_US:
            raise ProtocolError(
                f"QP reply byte {i} is {data[i]} ({pw} µs), above the largest pulse {PULSE_MAX_US} µs"
            )
    return out


def parse_motion_status(data: bytes) -> bool:
    """True while a move is in progress (``+``), False when done (``.``).

    Raises:
        ProtocolError: any other reply.
    """
    if data == MOVING:
        return True
    if data == DONE:
        return False
    raise ProtocolError(f"Q reply is {data!r}, expected b'+' (moving) or b'.' (done)")


def parse_version(line: bytes) -> str:
    """The version text of a ``VER`` reply (``line`` without its ``\\r``).

    Raises:
        ProtocolError: empty, or not printable ASCII (another device, or the wrong baud rate).
    """
    text = line.strip(b"\r\n ")
    if not text or not all(32 <= b < 127 for b in text):
        raise ProtocolError(f"VER reply {line!r} is not a printable version string")
    return text.decode("ascii")


def group_move_length(channels: Sequence[int], speeds_us_s: Sequence[int | None], time_ms: int | None) -> int:
    """Longest size (bytes) of a group move over ``channels``: every pulse width has 4 digits."""
    n = sum(
        len(f"#{ch}P2500") + (0 if s is None else len(f"S{s}"))
        for ch, s in zip(channels, speeds_us_s, strict=True)
    )
    return n + (0 if time_ms is None else len(f"T{time_ms}")) + len(CR)


def wire_time_s(n_bytes: int, baud: int) -> float:
    """Seconds ``n_bytes`` take on an 8N1 line at ``baud``."""
    return n_bytes * BITS_PER_BYTE / baud


def speed_cap_us_s(dq_max_rad_s: float, us_per_rad: float, margin: float) -> int:
    """The ``S`` (µs/s) of a channel: its velocity limit (rad/s) x ``us_per_rad`` x ``margin``, rounded up."""
    return max(1, math.ceil(dq_max_rad_s * us_per_rad * margin))
