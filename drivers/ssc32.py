"""Hobby-servo arm on a Lynxmotion SSC-32 / SSC-32U serial servo controller (backend ``ssc32``).

A position-commanded arm (``drivers.robot.PositionRobot``): the servo stack's
jerk-limited joint-velocity stream is integrated into joint set-points, one
per ``control_period_s``, and every ``move_period_s`` (at most 50 Hz) the
current set-point goes out as one group move of every channel::

    #<ch>P<pw>S<spd>#<ch>P<pw>S<spd>...T<move_period ms>\\r

so the servos move linearly from set-point to set-point and arrive when the
next one is sent. ``S`` is each channel's velocity limit (``dq_max`` x
``us_per_rad`` x ``speed_margin``): the board itself never moves a servo
faster, whatever arrives. Protocol facts and their sources:
``drivers.ssc32_protocol``.

Calibration, per channel (``channels[i]``)::

    pulse_us = pulse_us_at_zero + direction * us_per_rad * q_rad

State. The SSC-32 has no encoders and the servos report nothing:
``state().q`` is the commanded set-point, ``state().dq`` the commanded
velocity. Every ``readback_period_s`` (default 0.25 s) the backend reads the
pulses back with ``QP`` (10 µs resolution, ``readback()``) and checks that
each lies between the pulses commanded since the previous read-back
(± ``readback_tolerance_us``): that read-back is also the link supervision,
since the board answers nothing else.

Open, activate. ``open()`` sends ``VER`` (no answer: ``DeviceNotFound``
naming the port and baud) and reads every channel's pulse: a channel that
already generates one (the board was left running) starts from it; a channel
without a pulse (the board was powered up since) starts at its ``start_rad``
and **jumps there at the servo's own speed on ``activate()``**, since the
board does not know where the servo is. ``activate()`` sends the set-point
of every channel (the hold).

Faults. No reply within ``reply_timeout_s`` (``communication_timeout``), a
malformed or implausible reply, unsolicited bytes or a channel that lost its
pulse (``bad_reply``) and a failing port (``link_lost``: unplugged, pty
closed) put the arm in its error state: no motion is sent any more and
``command_velocity`` / ``command_position`` raise ``RobotError`` (or
``DeviceDisconnected`` when the write itself failed) with the cause. Hobby
servos hold the last pulse the board generates, so the arm completes at most
the move in flight (one ``move_period_s`` of motion) and holds. ``recover()``
re-checks the link (``VER`` and ``QP``) and clears the error only when the
board answers and holds what was commanded. ``deactivate()`` stops (the
usual jerk-limited deceleration), then, where the link still works, sends the
current set-point again and waits for ``Q`` to report the move done.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field, field_validator, model_validator

from drivers import ssc32_protocol as proto
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceDisconnected, DeviceNotFound, ProtocolError, RobotError
from drivers.robot import PositionRobot
from drivers.types import DeviceInfo, RobotLimits, RobotState

log = logging.getLogger(__name__)

#: Error names of link faults (the read-back stops until ``recover()``).
COMMUNICATION_TIMEOUT = "communication_timeout"
BAD_REPLY = "bad_reply"
LINK_LOST = "link_lost"
LINK_FAULTS = (COMMUNICATION_TIMEOUT, BAD_REPLY, LINK_LOST)

#: Share of a move period the group move may take on the wire (the rest is for the read-back).
WIRE_SHARE = 0.75

#: A standard hobby servo: 2000 µs of pulse over 180°.
DEFAULT_US_PER_RAD = 2000.0 / math.pi


class SSC32Channel(BackendParams):
    """One joint on one SSC-32 channel: calibration (µs, rad), direction, limits (rad, rad/s...)."""

    name: str = Field(description="joint name")
    channel: int = Field(ge=0, le=proto.N_CHANNELS - 1, description="SSC-32 channel 0-31")
    pulse_us_at_zero: float = Field(
        1500.0, ge=proto.PULSE_MIN_US, le=proto.PULSE_MAX_US, description="pulse width at 0 rad (µs)"
    )
    us_per_rad: float = Field(
        DEFAULT_US_PER_RAD, gt=0, le=5000, description="pulse width per radian (µs/rad; 636.6 = 2000 µs/180°)"
    )
    direction: int = Field(1, description="+1: the pulse grows with the joint angle, -1: it shrinks")
    min_rad: float = Field(-1.2, description="lower joint limit (rad)")
    max_rad: float = Field(1.2, description="upper joint limit (rad)")
    start_rad: float = Field(
        0.0,
        description="set-point of a channel without a pulse at open() (rad); it jumps there on activate()",
    )
    dq_max: float = Field(1.5, gt=0, le=20.0, description="velocity limit (rad/s)")
    ddq_max: float = Field(6.0, gt=0, le=500.0, description="acceleration limit (rad/s^2)")
    dddq_max: float = Field(60.0, gt=0, le=50000.0, description="jerk limit (rad/s^3)")

    @field_validator("direction")
    @classmethod
    def _sign(cls, v: int) -> int:
        if v not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {v}")
        return v

    @model_validator(mode="after")
    def _check(self) -> SSC32Channel:
        if not self.min_rad < self.max_rad:
            raise ValueError(f"min_rad ({self.min_rad}) must be < max_rad ({self.max_rad})")
        if not self.min_rad <= self.start_rad <= self.max_rad:
            raise ValueError(f"start_rad ({self.start_rad}) must be within [min_rad, max_rad]")
        for key in ("min_rad", "max_rad"):
            pw = self.pulse_us(getattr(self, key))
            if not proto.PULSE_MIN_US <= pw <= proto.PULSE_MAX_US:
                raise ValueError(
                    f"{key} = {getattr(self, key)} rad is pulse {pw:.0f} µs, outside the board's "
                    f"{proto.PULSE_MIN_US}..{proto.PULSE_MAX_US} µs (check pulse_us_at_zero, us_per_rad)"
                )
        return self

    def pulse_us(self, q_rad: float) -> float:
        """Pulse width (µs) of joint angle ``q_rad`` (rad)."""
        return self.pulse_us_at_zero + self.direction * self.us_per_rad * q_rad

    def angle_rad(self, pulse_us: float) -> float:
        """Joint angle (rad) of pulse width ``pulse_us`` (µs)."""
        return (pulse_us - self.pulse_us_at_zero) / (self.direction * self.us_per_rad)


def _default_channels() -> tuple[SSC32Channel, ...]:
    return tuple(SSC32Channel(name=f"joint{i + 1}", channel=i) for i in range(7))


@dataclass(frozen=True)
class SSC32Status:
    """Link diagnostics of an open SSC-32 (``SSC32Robot.link_status()``).

    Attributes:
        firmware: the ``VER`` reply.
        moves_sent: group moves written since open.
        readbacks: ``QP`` read-backs that passed their check.
        last_readback_us: pulses (µs, 0 = none) of the latest read-back, in channel order.
        last_readback_t: host ``time.monotonic()`` (s) of it.
        error: the current error (name and cause) or None.
    """

    firmware: str
    moves_sent: int
    readbacks: int
    last_readback_us: tuple[int, ...]
    last_readback_t: float
    error: str | None


class _LinkFault(Exception):
    def __init__(self, name: str, detail: str) -> None:
        super().__init__(f"{name}: {detail}")
        self.name, self.detail = name, detail


class SSC32Robot(PositionRobot):
    """A hobby-servo arm on an SSC-32 over pyserial (see the module docstring)."""

    backend_name = "ssc32"
    hardware = True

    class Params(BackendParams):
        port: str = Field(description="serial device, e.g. /dev/ttyUSB0 or a pty path")
        baud: int = Field(115200, description=f"line speed (baud), one of {proto.BOARD_BAUDS}")
        channels: tuple[SSC32Channel, ...] = Field(
            default_factory=_default_channels, description="the joints, base to tip"
        )
        control_period_s: float = Field(
            0.02, ge=0.001, le=0.5, description="period of command_velocity / command_position calls (s)"
        )
        move_period_s: float = Field(
            0.02,
            ge=0.02,
            le=0.5,
            description="period of the group moves on the wire (s, T of each move; >= 0.02: at most 50 Hz); "
            "a whole multiple of control_period_s",
        )
        speed_margin: float = Field(
            1.25, ge=1.0, le=3.0, description="S of each channel = dq_max x us_per_rad x this (µs/s)"
        )
        reply_timeout_s: float = Field(0.1, gt=0, le=2.0, description="longest wait for a reply (s)")
        connect_timeout_s: float = Field(1.0, gt=0, le=10.0, description="longest wait for VER at open (s)")
        readback_period_s: float = Field(
            0.25, ge=0.05, le=5.0, description="period of the QP read-back / link check (s)"
        )
        readback_tolerance_us: float = Field(
            20.0, ge=10.0, le=200.0, description="slack of the read-back check (µs; QP resolves 10 µs)"
        )
        hold_timeout_s: float = Field(
            1.0, gt=0, le=10.0, description="deactivate() waits this long (s) for Q to report the hold done"
        )

        @field_validator("baud")
        @classmethod
        def _board_baud(cls, v: int) -> int:
            if v not in proto.BOARD_BAUDS:
                raise ValueError(
                    f"baud {v} is not a rate the SSC-32 supports; use one of {proto.BOARD_BAUDS}"
                )
            return v

        @model_validator(mode="after")
        def _check(self) -> SSC32Robot.Params:
            if not self.channels:
                raise ValueError("channels: at least one joint is needed")
            for key in ("channel", "name"):
                seen: dict[object, int] = {}
                for i, ch in enumerate(self.channels):
                    value = getattr(ch, key)
                    if value in seen:
                        raise ValueError(
                            f"channels[{i}].{key} {value!r} is also channels[{seen[value]}].{key}"
                        )
                    seen[value] = i
            k = self.move_period_s / self.control_period_s
            if abs(k - round(k)) > 1e-6 * k:
                raise ValueError(
                    f"move_period_s ({self.move_period_s}) must be a whole multiple of control_period_s "
                    f"({self.control_period_s})"
                )
            if abs(self.move_period_s * 1000 - round(self.move_period_s * 1000)) > 1e-6:
                raise ValueError(f"move_period_s ({self.move_period_s}) must be a whole number of ms (T)")
            n = proto.group_move_length([c.channel for c in self.channels], self.speeds(), self.time_ms)
            wire = proto.wire_time_s(n, self.baud)
            if wire > WIRE_SHARE * self.move_period_s:
                fast = [
                    b for b in proto.BOARD_BAUDS if proto.wire_time_s(n, b) <= WIRE_SHARE * self.move_period_s
                ]
                raise ValueError(
                    f"move_period_s {self.move_period_s} s is too short at baud {self.baud}: a group move of "
                    f"{len(self.channels)} channels is {n} bytes = {wire * 1000:.1f} ms on the wire, more "
                    f"than {WIRE_SHARE:.0%} of the period; use move_period_s >= "
                    f"{math.ceil(wire / WIRE_SHARE * 1000) / 1000:g}"
                    + (f" or baud {fast[0]} or more" if fast else "")
                )
            return self

        @property
        def time_ms(self) -> int:
            """``T`` of every group move (ms)."""
            return round(self.move_period_s * 1000)

        @property
        def moves_every(self) -> int:
            """Set-points (control periods) per group move."""
            return round(self.move_period_s / self.control_period_s)

        def speeds(self) -> list[int | None]:
            """``S`` of each channel (µs/s)."""
            return [proto.speed_cap_us_s(c.dq_max, c.us_per_rad, self.speed_margin) for c in self.channels]

    params: Params

    def __init__(self, params: Params, context: BackendContext | None = None) -> None:
        super().__init__(params, context)
        p = self.params
        self._names = tuple(c.name for c in p.channels)
        self._limits = RobotLimits(
            q_min=np.array([c.min_rad for c in p.channels]),
            q_max=np.array([c.max_rad for c in p.channels]),
            dq_max=np.array([c.dq_max for c in p.channels]),
            ddq_max=np.array([c.ddq_max for c in p.channels]),
            dddq_max=np.array([c.dddq_max for c in p.channels]),
        )
        self._chans = [c.channel for c in p.channels]
        self._speeds = p.speeds()
        self._qp_request = proto.format_query_pulses(self._chans)
        self._ser: Any = None
        self._qlock = threading.Lock()  # one query (write + reply) at a time
        self._wlock = threading.Lock()  # one write at a time (moves and queries)
        self._lock = threading.Lock()  # the state below; taken after the two others
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._firmware = ""
        self._error: str | None = None
        n = len(self._chans)
        self._reset_setpoint(np.array([c.start_rad for c in p.channels]))
        self._sent = np.full(n, np.nan)  # last pulses written (µs); NaN: none yet
        self._acc_lo = np.full(n, np.nan)  # pulses commanded since the last query (µs)
        self._acc_hi = np.full(n, np.nan)
        self._readings = np.zeros(n)  # latest read-back (µs; 0 = no pulse)
        #: (lowest, highest pulse commanded, reading) as of the latest query (µs), for its check
        self._hull = (self._acc_lo.copy(), self._acc_hi.copy(), self._readings.copy())
        self._read_t = 0.0
        self._moves = 0
        self._readbacks = 0
        self._samples = 0
        self._unsent = False  # a set-point is newer than the last group move

    # -- identity ---------------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> RobotLimits:
        return self._limits

    @property
    def control_period(self) -> float:
        """Seconds between two ``command_velocity`` / ``command_position`` calls (``control_period_s``)."""
        return self.params.control_period_s

    @classmethod
    def control_period_of(cls, params: BackendParams | None) -> float:
        """``control_period_s`` of ``params`` (the loop must call at this period)."""
        if not isinstance(params, SSC32Robot.Params):
            raise TypeError(f"SSC32Robot params expected, got {type(params).__name__}")
        return params.control_period_s

    @classmethod
    def find(cls) -> list[DeviceInfo]:
        from serial.tools import list_ports

        return [
            DeviceInfo(
                backend=cls.backend_name,
                model=p.description or "serial port",
                serial=p.serial_number or "",
                extra={"port": p.device, "hwid": p.hwid or ""},
            )
            for p in list_ports.comports()
        ]

    def info(self) -> DeviceInfo:
        self._require_open()
        return DeviceInfo(
            backend=self.backend_name,
            model="Lynxmotion SSC-32 servo controller",
            serial=self.params.port,
            firmware=self._firmware,
            extra={"baud": str(self.params.baud), "channels": ",".join(map(str, self._chans))},
        )

    # -- lifecycle --------------------------------------------------------------------------------
    def _open(self) -> None:
        import serial

        p = self.params
        try:
            self._ser = serial.Serial(p.port, p.baud, timeout=0.01, write_timeout=p.reply_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            ports = ", ".join(d.extra["port"] for d in self.find()) or "none found"
            raise DeviceNotFound(
                f"SSC-32 serial port '{p.port}' cannot be opened ({exc}); available ports: {ports}"
            ) from exc
        self._error = None
        self._moves = self._readbacks = self._samples = 0
        try:
            with self._qlock:
                self._firmware = self._handshake(p.connect_timeout_s)
                pulses = self._query_pulses()
        except _LinkFault as exc:
            self._release_port()
            raise DeviceNotFound(
                f"no SSC-32 answered on '{p.port}' at {p.baud} baud ({exc.detail}); check the baud rate "
                "(the board's jumpers or button), the cable and the logic supply (VL)"
            ) from exc
        q = np.array([c.start_rad for c in p.channels])
        for i, (c, pw) in enumerate(zip(p.channels, pulses, strict=True)):
            if pw >= proto.PULSE_MIN_US:
                q[i] = c.angle_rad(pw)
                if not c.min_rad <= q[i] <= c.max_rad:
                    self._release_port()
                    raise RobotError(
                        f"SSC-32 on '{p.port}': joint {c.name} (channel {c.channel}) is held at {pw} µs = "
                        f"{q[i]:+.3f} rad, outside [{c.min_rad}, {c.max_rad}] rad; check its calibration "
                        "or power the servos off and back on"
                    )
        self._reset_setpoint(q)
        with self._lock:
            self._readings[:] = pulses
            self._read_t = time.monotonic()
            pulsed = self._readings >= proto.PULSE_MIN_US
            self._sent[:] = np.where(pulsed, self._readings, np.nan)
            self._acc_lo[:] = self._sent
            self._acc_hi[:] = self._sent
        self._stop_evt.clear()
        self._thread = threading.Thread(target=self._supervise, name=f"ssc32-{p.port}", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        self._stop_evt.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=self.params.reply_timeout_s + 2.0)
        self._thread = None
        self._release_port()

    def _release_port(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def _activate(self) -> None:
        """Send the hold: every channel to its set-point (a channel without a pulse jumps there)."""
        unpulsed = [c.name for c, pw in zip(self.params.channels, self._readings, strict=True) if pw == 0]
        if unpulsed:
            log.warning(
                "SSC-32: %s had no pulse; they go to their start_rad at the servos' own speed",
                ", ".join(unpulsed),
            )
        self._samples = 0
        self._send_move(self._q_set)
        self._wait_done("activate")

    def _deactivate(self) -> None:
        """After the stop: send the set-point again (the hold) and wait for ``Q`` to report it done."""
        if self._link_fault is not None:
            log.warning(
                "SSC-32 on %s: no hold sent (%s); the servos hold their last pulse",
                self.params.port,
                self._error,
            )
            return
        self._send_move(self._q_set)
        self._wait_done("deactivate")

    def _wait_done(self, what: str) -> None:
        """Poll ``Q`` until the board reports the move done (its reply also shows it took the move).

        Raises:
            RobotError: no or a bad reply (the error state is entered).
        """
        deadline = time.monotonic() + self.params.hold_timeout_s
        try:
            with self._qlock:
                while self._query_status(proto.MOTION_STATUS, "Q"):
                    if time.monotonic() > deadline:
                        log.warning(
                            "SSC-32: %s: the hold move still runs after %.2f s",
                            what,
                            self.params.hold_timeout_s,
                        )
                        return
                    time.sleep(0.01)
        except _LinkFault as exc:
            self._latch(exc)
            raise RobotError(
                f"SSC-32 on {self.params.port}: {what}: {exc}; the servos hold their last pulse"
            ) from exc

    # -- state and errors -------------------------------------------------------------------------
    def _state(self) -> RobotState:
        return RobotState(q=self._q_set.copy(), dq=self._dq_set.copy(), t=time.monotonic(), error=self._error)

    def readback(self) -> tuple[float, np.ndarray]:
        """(host time s, joint angles rad) of the latest ``QP`` read-back; NaN for a channel without a pulse.

        The angles are the pulses the board generates (10 µs resolution, e.g. 0.016 rad at
        636.6 µs/rad), not measured servo positions.
        """
        self._require_open()
        with self._lock:
            read, t = self._readings.copy(), self._read_t
        q = np.array(
            [c.angle_rad(pw) if pw > 0 else np.nan for c, pw in zip(self.params.channels, read, strict=True)]
        )
        return t, q

    def link_status(self) -> SSC32Status:
        """Diagnostics of the link (see ``SSC32Status``)."""
        self._require_open()
        with self._lock:
            return SSC32Status(
                self._firmware,
                self._moves,
                self._readbacks,
                tuple(int(v) for v in self._readings),
                self._read_t,
                self._error,
            )

    def error(self) -> str | None:
        """The error state: ``"name: cause"`` for link faults, a libfranka-style name otherwise."""
        return self._error

    def _set_error(self, name: str) -> None:
        with self._lock:
            if self._error is None:
                self._error = name
        self._dq_set = np.zeros(self.n_joints)
        self._ddq_set = np.zeros(self.n_joints)

    def _latch(self, fault: _LinkFault) -> None:
        with self._lock:
            if self._error is None or self._error.split(":")[0] not in LINK_FAULTS:
                self._error = f"{fault.name}: {fault.detail}"
        log.error("SSC-32 on %s: %s; no more moves are sent", self.params.port, fault)
        self._dq_set = np.zeros(self.n_joints)
        self._ddq_set = np.zeros(self.n_joints)

    @property
    def _link_fault(self) -> str | None:
        err = self._error
        name = None if err is None else err.split(":")[0]
        return name if name in LINK_FAULTS else None

    def recover(self) -> None:
        """Clear the error state once the board answers and holds what was last commanded.

        Sends ``VER``, waits (``hold_timeout_s``) for ``Q`` to report the move in flight done,
        then compares every channel's ``QP`` with the pulse last commanded.

        Raises:
            DeviceDisconnected: the port is gone (close() and open() again).
            RobotError: the board still does not answer, or its pulses differ from the last
                commanded ones (the error state stays).
        """
        self._require_open()
        if self._error is None:
            return
        if self._link_fault == LINK_LOST:
            raise DeviceDisconnected(
                f"SSC-32 on {self.params.port}: {self._error}; close() and open() the arm again"
            )
        try:
            with self._qlock:
                self._drain()
                self._handshake(self.params.reply_timeout_s)
                deadline = time.monotonic() + self.params.hold_timeout_s
                while self._query_status(proto.MOTION_STATUS, "Q") and time.monotonic() < deadline:
                    time.sleep(0.01)  # the move in flight ends first
                pulses = self._query_pulses()
        except _LinkFault as exc:
            raise RobotError(f"SSC-32 on {self.params.port}: recover() failed: {exc}") from exc
        with self._lock:
            sent = self._sent.copy()
        tol = self.params.readback_tolerance_us
        for i, c in enumerate(self.params.channels):
            if not np.isnan(sent[i]) and abs(pulses[i] - sent[i]) > tol:
                raise RobotError(
                    f"SSC-32 on {self.params.port}: recover() refused: joint {c.name} (channel {c.channel}) "
                    f"generates {pulses[i]} µs, not the {sent[i]:.0f} µs last commanded (board reset?); "
                    "close() and open() the arm again"
                )
        with self._lock:
            self._readings[:] = pulses
            self._read_t = time.monotonic()
            self._acc_lo[:] = sent
            self._acc_hi[:] = sent
            self._error = None
        self._reset_setpoint(self._q_set)

    # -- motion -----------------------------------------------------------------------------------
    def _command_position(self, q: np.ndarray) -> None:
        """Keep the set-point; every ``moves_every``-th one goes out as a group move."""
        self._samples += 1
        if self._samples % self.params.moves_every == 0:
            self._send_move(q)
        else:
            self._unsent = True

    def _end_of_stop(self) -> None:
        if self._unsent and self._error is None:
            self._send_move(self._q_set)

    def _send_move(self, q: np.ndarray) -> None:
        """Write one group move to ``q`` (rad), ``T`` = ``move_period_s``.

        Raises:
            DeviceDisconnected: the write failed (the port is gone).
            RobotError: the write timed out (the port accepts nothing).
        """
        pulses = [round(c.pulse_us(float(v))) for c, v in zip(self.params.channels, q, strict=True)]
        moves = [
            proto.ServoMove(ch, pw, s) for ch, pw, s in zip(self._chans, pulses, self._speeds, strict=True)
        ]
        data = proto.format_group_move(moves, self.params.time_ms)
        with self._wlock:
            try:
                self._write(data)
            except _LinkFault as exc:
                self._latch(exc)
                what = f"SSC-32 on {self.params.port}: {exc}; no more moves are sent, the servos hold"
                if exc.name == LINK_LOST:
                    raise DeviceDisconnected(what) from exc
                raise RobotError(what) from exc
            with self._lock:
                pw = np.asarray(pulses, dtype=float)
                self._sent[:] = pw
                self._acc_lo[:] = np.fmin(self._acc_lo, pw)
                self._acc_hi[:] = np.fmax(self._acc_hi, pw)
                self._moves += 1
        self._unsent = False

    # -- I/O --------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        import serial

        ser = self._ser
        if ser is None:
            raise _LinkFault(LINK_LOST, "the port is closed")
        try:
            ser.write(data)
        except serial.SerialTimeoutException as exc:
            raise _LinkFault(
                COMMUNICATION_TIMEOUT, f"write not taken within {self.params.reply_timeout_s} s"
            ) from exc
        except (serial.SerialException, OSError) as exc:
            raise _LinkFault(LINK_LOST, f"the port vanished (write failed: {exc})") from exc

    def _read(self, n: int, timeout_s: float, until: bytes | None = None) -> bytes:
        """Up to ``n`` bytes within ``timeout_s`` (s), or up to and including ``until``."""
        import serial

        ser = self._ser
        if ser is None:
            raise _LinkFault(LINK_LOST, "the port is closed")
        buf = bytearray()
        deadline = time.monotonic() + timeout_s
        while len(buf) < n and time.monotonic() < deadline:
            try:
                chunk = ser.read(1 if until is not None else n - len(buf))
            except (serial.SerialException, OSError, TypeError) as exc:
                raise _LinkFault(LINK_LOST, f"the port vanished (read failed: {exc})") from exc
            buf += chunk
            if until is not None and buf.endswith(until):
                break
        return bytes(buf)

    def _drain(self) -> bytes:
        """Whatever the board sent unasked (``_qlock`` held)."""
        import serial

        ser = self._ser
        if ser is None:
            raise _LinkFault(LINK_LOST, "the port is closed")
        try:
            waiting = ser.in_waiting
            return bytes(ser.read(waiting)) if waiting else b""
        except (serial.SerialException, OSError, TypeError) as exc:
            raise _LinkFault(LINK_LOST, f"the port vanished (read failed: {exc})") from exc

    def _handshake(self, timeout_s: float) -> str:
        """``VER`` -> the version string (``_qlock`` held)."""
        self._drain()
        with self._wlock:
            self._write(proto.VERSION)
        line = self._read(80, timeout_s, until=proto.CR)
        if not line.endswith(proto.CR):
            raise _LinkFault(COMMUNICATION_TIMEOUT, f"no reply to VER within {timeout_s} s (got {line!r})")
        try:
            return proto.parse_version(line)
        except ProtocolError as exc:
            raise _LinkFault(BAD_REPLY, str(exc)) from exc

    def _query_status(self, request: bytes, what: str) -> bool:
        """``Q`` -> True while moving (``_qlock`` held)."""
        with self._wlock:
            self._write(request)
        data = self._read(1, self.params.reply_timeout_s)
        if not data:
            raise _LinkFault(
                COMMUNICATION_TIMEOUT, f"no reply to {what} within {self.params.reply_timeout_s} s"
            )
        try:
            return proto.parse_motion_status(data)
        except ProtocolError as exc:
            raise _LinkFault(BAD_REPLY, str(exc)) from exc

    def _query_pulses(self, snapshot: bool = False) -> tuple[int, ...]:
        """``QP`` of every channel -> pulses (µs). With ``snapshot``: also the range commanded since the
        previous query, for the read-back check (``_qlock`` held)."""
        n = len(self._chans)
        with self._wlock:
            self._write(self._qp_request)
            if snapshot:
                with self._lock:
                    self._hull = (self._acc_lo.copy(), self._acc_hi.copy(), self._readings.copy())
                    self._acc_lo[:] = self._sent
                    self._acc_hi[:] = self._sent
        data = self._read(n, self.params.reply_timeout_s)
        if len(data) < n:
            raise _LinkFault(
                COMMUNICATION_TIMEOUT,
                f"no reply to QP within {self.params.reply_timeout_s} s ({len(data)} of {n} bytes: {data!r})",
            )
        extra = self._drain()
        try:
            return proto.parse_pulse_reply(data + extra, n)
        except ProtocolError as exc:
            raise _LinkFault(BAD_REPLY, str(exc)) from exc

    def _supervise(self) -> None:
        """The read-back thread: every ``readback_period_s``, ``QP`` and its check."""
        while not self._stop_evt.wait(self.params.readback_period_s):
            if self._link_fault is not None:
                continue
            try:
                with self._qlock:
                    stray = self._drain()
                    if stray:
                        raise _LinkFault(
                            BAD_REPLY, f"{len(stray)} unexpected bytes from the board: {stray[:32]!r}"
                        )
                    pulses = self._query_pulses(snapshot=True)
                self._check_readback(pulses)
            except _LinkFault as exc:
                if not self._stop_evt.is_set():
                    self._latch(exc)

    def _check_readback(self, pulses: tuple[int, ...]) -> None:
        """Each pulse lies between the pulses commanded since the previous read-back (± tolerance)."""
        lo, hi, prev = self._hull
        tol = self.params.readback_tolerance_us
        for i, c in enumerate(self.params.channels):
            if np.isnan(lo[i]):
                continue  # never commanded: nothing to compare with
            pw = pulses[i]
            if pw == 0:
                raise _LinkFault(
                    BAD_REPLY,
                    f"joint {c.name} (channel {c.channel}) generates no pulse although it was commanded "
                    "(board reset? check its supply)",
                )
            a, b = (lo[i], hi[i]) if prev[i] == 0 else (min(lo[i], prev[i]), max(hi[i], prev[i]))
            if not a - tol <= pw <= b + tol:
                raise _LinkFault(
                    BAD_REPLY,
                    f"joint {c.name} (channel {c.channel}) reads back {pw} µs, outside the "
                    f"{a:.0f}..{b:.0f} µs commanded since the previous read-back",
                )
        with self._lock:
            self._readings[:] = pulses
            self._read_t = time.monotonic()
            self._readbacks += 1
