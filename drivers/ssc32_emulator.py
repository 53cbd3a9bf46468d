"""SSC-32 servo controller emulator: the board's end of the serial line, with servo slew dynamics.

Pure Python; it plays the board on one end of a byte link (a pty master in the
tests, or a serial port for lab use), so ``drivers.ssc32.SSC32Robot`` can be
exercised through a real pseudo-terminal without the board. The protocol is
that of ``drivers.ssc32_protocol`` (see its docstring for the sources):

* input is taken byte by byte into a line, ended by ``\\r`` (``\\n`` is
  ignored, ESC drops the line so far, a line over ``MAX_LINE`` bytes or with a
  non-ASCII byte is garbage); spaces between fields are optional;
* ``#<ch>P<pw>[S<spd>]...[T<ms>]``: group move. Each channel's pulse slews
  linearly from where it is to its target; the group takes
  ``max(T, max over channels of distance / S)`` and all channels arrive
  together. Without ``S`` and ``T`` the pulse jumps. A channel that has
  generated no pulse yet jumps to its first target (the board does not know
  where the servo is);
* ``Q`` -> ``+`` / ``.``; ``QP <ch>...`` -> one byte per channel, pulse / 10
  (0 for a channel without a pulse); ``VER`` -> ``version`` + ``\\r``;
  ``STOP <ch>`` -> that channel stops where it is;
* anything else (unknown command, channel > 31, pulse outside 500-2500 µs,
  malformed numbers) is ignored as the board would, and counted in
  ``garbage`` with the line in ``last_garbage``.

The pulse is what the board generates; real servos follow it with their own
lag, which is not modelled.

Fault injection (tests): ``drop_replies(n)`` (the next n replies are not
sent), ``garble_replies(n)`` (the next n replies are replaced by wrong bytes),
``mute`` (the board reads and does nothing: no replies, no moves),
``power_cycle()`` (a reset: every pulse stops),
``inject_raw(bytes)`` (unsolicited bytes), and ``close()`` (the line vanishes:
for a pty the host sees its port disconnected).

Use from Python (tests)::

    pty = open_pty_pair()
    emu = SSC32Emulator(pty.master_fd)
    emu.start()             # background thread, real time
    ... SSC32Robot(SSC32Robot.Params(port=pty.path)) ...
    emu.close()

From a shell (lab users testing the host side)::

    python -m drivers.ssc32_emulator --pty                            # prints the pty path
    python -m drivers.ssc32_emulator --port /dev/ttyUSB1 --baud 115200  # over a null-modem cable
"""

from __future__ import annotations

import argparse
import collections
import re
import threading
import time
from dataclasses import dataclass, field

from drivers import ssc32_protocol as proto
from drivers.agv_firmware import serve
from drivers.agv_links import ByteLink, FdLink, PtyPair, SerialLink, open_pty_pair

__all__ = ["EmulatorConfig", "GroupMove", "SSC32Emulator", "main", "open_pty_pair"]

#: Longest command line accepted (bytes); a longer one is garbage.
MAX_LINE = 512
ESC = 0x1B
#: The board's pulse resolution (µs): a pulse within half of it of its target has arrived.
PULSE_RESOLUTION_US = 1.0

_MOVE_LINE = re.compile(r"(?:#\d+P\d+(?:S\d+)?)+(?:T\d+)?")
_MOVE_ITEM = re.compile(r"#(\d+)P(\d+)(?:S(\d+))?")
_QP_LINE = re.compile(r"(?:QP\d+)+")
_STOP_LINE = re.compile(r"STOP(\d+)")


@dataclass
class EmulatorConfig:
    """Emulated board: version string, tick rate (Hz) of the slew integration, initial pulses (µs)."""

    version: str = "SSC32-V2.50USB"
    tick_hz: float = 500.0
    #: channel -> pulse width (µs) the board already generates at start (e.g. a board left running).
    initial_pulses: dict[int, float] = field(default_factory=dict)
    #: recent group moves kept in ``moves_log``.
    log_length: int = 10000


@dataclass(frozen=True)
class GroupMove:
    """One accepted group move: (channel, pulse µs, speed µs/s or None) per servo, group time (ms)."""

    servos: tuple[tuple[int, int, int | None], ...]
    time_ms: int | None
    t: float  # emulator clock (s) when it was accepted


class SSC32Emulator:
    """The SSC-32 end of a byte link (pty master fd, or a ``ByteLink``); see the module docstring."""

    def __init__(self, link: int | ByteLink, config: EmulatorConfig | None = None) -> None:
        self.link: ByteLink = FdLink(link) if isinstance(link, int) else link
        self.cfg = config or EmulatorConfig()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._closed = False
        self._t = 0.0
        self._line = bytearray()
        self._discarding = False  # inside an overlong line: drop until its \r
        self._pulse = [0.0] * proto.N_CHANNELS  # µs; 0 = no pulse yet
        self._target = [0.0] * proto.N_CHANNELS
        self._rate = [0.0] * proto.N_CHANNELS  # µs/s of the current move
        for ch, pw in self.cfg.initial_pulses.items():
            self._pulse[ch] = self._target[ch] = float(pw)
        #: counters and logs (read them under no lock: ints and appends are atomic enough for tests)
        self.moves = 0
        self.queries = 0
        self.garbage = 0
        self.last_garbage: bytes | None = None
        self.replies_dropped = 0
        self.moves_log: collections.deque[GroupMove] = collections.deque(maxlen=self.cfg.log_length)
        self.link_error: str | None = None
        # fault injection
        self.mute = False
        self._drop = 0
        self._garble = 0
        self._pending_raw: list[bytes] = []

    # -- control --------------------------------------------------------------------------------
    def start(self) -> None:
        """Run the board in a daemon thread, paced in real time."""
        if self._thread is None:
            self._running = True
            self._thread = threading.Thread(target=self._run, name="ssc32-emulator", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the thread (the line stays open: the board no longer answers)."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop and close the link; for a pty the host's port then vanishes."""
        self.stop()
        if not self._closed:
            self._closed = True
            self.link.close()

    def __enter__(self) -> SSC32Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- fault injection ------------------------------------------------------------------------
    def drop_replies(self, n: int) -> None:
        """Do not send the next ``n`` replies (a lost byte on the line, a board busy elsewhere)."""
        with self._lock:
            self._drop += int(n)

    def garble_replies(self, n: int) -> None:
        """Replace the next ``n`` replies by wrong bytes of another length."""
        with self._lock:
            self._garble += int(n)

    def power_cycle(self) -> None:
        """The board resets (a brown-out): every channel stops generating its pulse."""
        with self._lock:
            self._pulse = [0.0] * proto.N_CHANNELS
            self._target = [0.0] * proto.N_CHANNELS
            self._line.clear()

    def inject_raw(self, data: bytes) -> None:
        """Send ``data`` unsolicited at the next output opportunity."""
        with self._lock:
            self._pending_raw.append(bytes(data))

    # -- inspection -----------------------------------------------------------------------------
    def pulse(self, channel: int) -> float:
        """Pulse width (µs) the board generates on ``channel`` now (0 = none)."""
        with self._lock:
            return self._pulse[channel]

    def target(self, channel: int) -> float:
        """Pulse width (µs) ``channel`` is moving to."""
        with self._lock:
            return self._target[channel]

    def moving(self) -> bool:
        """True while some channel has not reached its target (what ``Q`` reports)."""
        with self._lock:
            return self._moving()

    @property
    def time(self) -> float:
        """Emulator clock (s)."""
        with self._lock:
            return self._t

    # -- the board ------------------------------------------------------------------------------
    def handle(self, data: bytes) -> list[bytes]:
        """Process bytes from the host, one at a time; returns the replies (no I/O)."""
        out: list[bytes] = []
        with self._lock:
            if self.mute:
                return out
            for b in data:
                if b == ESC:
                    self._line.clear()
                    self._discarding = False
                elif b == 0x0D:
                    if self._discarding:
                        self._discarding = False
                        self._line.clear()
                        continue
                    line, self._line = bytes(self._line), bytearray()
                    reply = self._execute(line)
                    if reply is not None:
                        out.extend(self._reply(reply))
                elif b == 0x0A or self._discarding:
                    continue
                elif len(self._line) >= MAX_LINE:
                    self._flag(bytes(self._line[:32]) + b"...")
                    self._line.clear()
                    self._discarding = True
                else:
                    self._line.append(b)
        return out

    def tick(self) -> list[bytes]:
        """Advance the slew by one ``1 / tick_hz`` step; returns pending unsolicited bytes."""
        self.step(1.0 / self.cfg.tick_hz)
        with self._lock:
            raw, self._pending_raw = b"".join(self._pending_raw), []
        return [raw] if raw else []

    def step(self, dt: float) -> None:
        """Move every pulse towards its target at its move's rate for ``dt`` seconds."""
        with self._lock:
            self._t += dt
            for ch in range(proto.N_CHANNELS):
                d = self._target[ch] - self._pulse[ch]
                if d == 0.0:
                    continue
                stepped = self._rate[ch] * dt
                if abs(d) <= max(stepped, PULSE_RESOLUTION_US / 2):
                    self._pulse[ch] = self._target[ch]
                else:
                    self._pulse[ch] += stepped if d > 0 else -stepped

    # -- internals (lock held) ------------------------------------------------------------------
    def _moving(self) -> bool:
        return any(p != t for p, t in zip(self._pulse, self._target, strict=True))

    def _flag(self, line: bytes) -> None:
        self.garbage += 1
        self.last_garbage = line

    def _reply(self, reply: bytes) -> list[bytes]:
        if self._drop > 0:
            self._drop -= 1
            self.replies_dropped += 1
            return []
        if self._garble > 0:
            self._garble -= 1
            return [bytes((0xFF - b) for b in reply) + b"\xfe"]
        return [reply]

    def _execute(self, raw: bytes) -> bytes | None:
        """Run one command line; returns its reply (None: no reply)."""
        if not raw.strip(b" "):
            return None
        if any(b >= 0x80 for b in raw):
            self._flag(raw)
            return None
        line = raw.decode("ascii").replace(" ", "").upper()
        if line == "Q":
            self.queries += 1
            return proto.MOVING if self._moving() else proto.DONE
        if line == "VER":
            self.queries += 1
            return self.cfg.version.encode("ascii") + proto.CR
        if _QP_LINE.fullmatch(line):
            channels = [int(c) for c in re.findall(r"QP(\d+)", line)]
            if any(c >= proto.N_CHANNELS for c in channels):
                self._flag(raw)
                return None
            self.queries += 1
            return bytes(min(255, round(self._pulse[c] / proto.QP_UNIT_US)) for c in channels)
        m = _STOP_LINE.fullmatch(line)
        if m:
            ch = int(m.group(1))
            if ch >= proto.N_CHANNELS:
                self._flag(raw)
            else:
                self._target[ch] = self._pulse[ch]
            return None
        if _MOVE_LINE.fullmatch(line):
            self._group_move(raw, line)
            return None
        self._flag(raw)
        return None

    def _group_move(self, raw: bytes, text: str) -> None:
        t_match = re.search(r"T(\d+)$", text)
        time_ms = int(t_match.group(1)) if t_match else None
        servos: list[tuple[int, int, int | None]] = []
        for m in _MOVE_ITEM.finditer(text):
            ch, pw = int(m.group(1)), int(m.group(2))
            spd = int(m.group(3)) if m.group(3) is not None else None
            if ch >= proto.N_CHANNELS or not proto.PULSE_MIN_US <= pw <= proto.PULSE_MAX_US or spd == 0:
                self._flag(raw)  # the whole group is refused
                return
            servos.append((ch, pw, spd))
        duration = 0.0 if time_ms is None else time_ms / 1000.0
        for ch, pw, spd in servos:
            if self._pulse[ch] == 0.0:
                self._pulse[ch] = float(pw)  # no pulse yet: the first target is taken at once
            if spd is not None:
                duration = max(duration, abs(pw - self._pulse[ch]) / spd)
        for ch, pw, _ in servos:
            self._target[ch] = float(pw)
            dist = abs(pw - self._pulse[ch])
            self._rate[ch] = dist / duration if duration > 0 else float("inf")
            if duration <= 0:
                self._pulse[ch] = float(pw)
        self.moves += 1
        self.moves_log.append(GroupMove(tuple(servos), time_ms, self._t))

    def _run(self) -> None:
        try:
            serve(self.link, self, 1.0 / self.cfg.tick_hz, lambda: self._running)
        except OSError as exc:  # the link was closed under us
            self.link_error = str(exc)
        finally:
            self._running = False


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: run the emulator on a new pty or a serial port until Ctrl+C."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="create a pseudo-terminal and print its path")
    where.add_argument("--port", help="serial device to serve (e.g. /dev/ttyUSB1 via a null-modem cable)")
    ap.add_argument("--baud", type=int, default=115200, help="line speed of --port (baud)")
    ap.add_argument("--channels", default="0,1,2,3,4,5,6", help="channels to print (comma separated)")
    args = ap.parse_args(argv)
    shown = [int(c) for c in args.channels.split(",") if c.strip()]
    pty: PtyPair | None = None
    if args.pty:
        pty = open_pty_pair()
        emu = SSC32Emulator(pty.master_fd)
        print(f"SSC-32 emulator on {pty.path} (use it as the ssc32 port); Ctrl+C to stop", flush=True)
    else:
        emu = SSC32Emulator(SerialLink(args.port, args.baud))
        print(f"SSC-32 emulator on {args.port} @ {args.baud} baud; Ctrl+C to stop", flush=True)
    emu.start()
    try:
        while True:
            time.sleep(1.0)
            pulses = " ".join(f"{c}:{emu.pulse(c):6.0f}" for c in shown)
            print(
                f"t={emu.time:7.2f}s µs {pulses} moves={emu.moves} queries={emu.queries} "
                f"garbage={emu.garbage}",
                flush=True,
            )
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        if pty is not None:
            pty.close_slave()


if __name__ == "__main__":
    main()
