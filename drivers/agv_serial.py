"""AGV over a serial line (backend ``agv-serial``), protocol v1 of ``drivers.agv_protocol``.

One background I/O thread per AGV:

* reads and decodes everything the AGV sends (``$ODO``, ``$STA``, ``$ACK``,
  ``$ERR``); malformed input is counted per kind in ``status().protocol`` and
  never updates odometry;
* every ``heartbeat_s`` re-asserts the current setpoint (``$CMD`` while moving,
  ``$PNG`` at rest), so the firmware watchdog stays fed and a command lost to
  line noise is repaired within one heartbeat.

``command()`` validates, then writes one ``$CMD`` immediately. When the line
dies (USB unplugged, pty master closed), the next ``command()``/``odometry()``/
``stop()`` raises ``DeviceDisconnected``; ``status()`` keeps working and reports
``link_ok=False`` with fault ``disconnected``. ``link_ok`` is also False when no
valid sentence arrived for ``link_timeout_s``.

``odometry().t`` is the host ``time.monotonic()`` at which that ``$ODO`` arrived;
``odometry().agv_time`` is the AGV's own clock for the same sample.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass

from pydantic import Field, field_validator, model_validator

from drivers import agv_protocol as proto
from drivers.agv import AGV
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceDisconnected, DeviceNotFound
from drivers.types import AGVOdometry, AGVStatus, DeviceInfo

STANDARD_BAUDS = (
    1200,
    2400,
    4800,
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    921600,
    1000000,
)


@dataclass(frozen=True)
class SerialAGVStatus(AGVStatus):
    """``AGVStatus`` plus link diagnostics of the serial protocol.

    Attributes:
        protocol: copy of the decoder counters (valid sentences, errors per kind).
        last_protocol_error: text of the most recent rejected sentence (host side).
        last_agv_error: text of the most recent ``$ERR`` the AGV sent.
        acks: number of ``$ACK`` received; ``last_ack_seq`` the latest seq.
        agv_time: AGV clock (s) of the latest ``$ODO``.
        write_timeouts: writes that timed out (the heartbeat re-sends the setpoint).
    """

    protocol: proto.ProtocolStats | None = None
    last_protocol_error: str | None = None
    last_agv_error: str | None = None
    acks: int = 0
    last_ack_seq: int | None = None
    agv_time: float | None = None
    write_timeouts: int = 0


@dataclass(frozen=True)
class SerialAGVOdometry(AGVOdometry):
    """``AGVOdometry`` (``t`` = host arrival time) plus ``agv_time``, the AGV clock (s) of the sample."""

    agv_time: float | None = None


class SerialAGV(AGV):
    """Differential-drive AGV speaking ``drivers.agv_protocol`` over pyserial."""

    backend_name = "agv-serial"

    class Params(BackendParams):
        port: str = Field(description="serial device, e.g. /dev/ttyUSB0 or a pty path")
        baud: int = Field(115200, description=f"line speed (baud), one of {STANDARD_BAUDS}")
        timeout_s: float = Field(
            0.1,
            gt=0,
            le=1.0,
            description="serial write timeout (s); reads poll at min(timeout_s, heartbeat_s/2)",
        )
        connect_timeout_s: float = Field(
            2.0, ge=0, description="open() waits this long (s) for the first valid $ODO; 0 = don't wait"
        )
        heartbeat_s: float = Field(
            0.1, gt=0, description="period (s) of setpoint re-assertion / $PNG; must be < the AGV watchdog"
        )
        link_timeout_s: float = Field(
            0.5, gt=0, description="link_ok turns False after this long (s) without a valid sentence"
        )
        v_max: float = Field(0.5, gt=0, description="largest |v| (m/s) command() accepts")
        omega_max: float = Field(2.0, gt=0, description="largest |omega| (rad/s) command() accepts")

        @field_validator("baud")
        @classmethod
        def _standard_baud(cls, v: int) -> int:
            if v not in STANDARD_BAUDS:
                raise ValueError(f"baud {v} is not a standard rate; use one of {STANDARD_BAUDS}")
            return v

        @model_validator(mode="after")
        def _heartbeat_faster_than_link_timeout(self) -> SerialAGV.Params:
            if self.heartbeat_s >= self.link_timeout_s:
                raise ValueError(
                    f"heartbeat_s ({self.heartbeat_s}) must be < link_timeout_s ({self.link_timeout_s})"
                )
            return self

    params: Params

    def __init__(self, params: Params, context: BackendContext | None = None) -> None:
        super().__init__(params, context)
        self.v_max = params.v_max
        self.omega_max = params.omega_max
        self._ser = None
        self._lock = threading.Lock()  # guards state below
        self._wlock = threading.Lock()  # serialises writes
        self._thread: threading.Thread | None = None
        self._running = False
        self._reset_state()

    def _reset_state(self) -> None:
        self._decoder = proto.SentenceDecoder(accept=proto.AGV_TO_HOST)
        self._odo: SerialAGVOdometry | None = None
        self._agv_time: float | None = None
        self._sta: proto.Status | None = None
        self._last_rx: float | None = None
        self._last_tx = 0.0
        self._write_timeouts = 0
        self._setpoint = (0.0, 0.0)
        self._seq = 0
        self._acks = 0
        self._last_ack: int | None = None
        self._last_agv_error: str | None = None
        self._disconnected: str | None = None
        self._first_odo = threading.Event()

    # -- discovery / lifecycle ----------------------------------------------------------------------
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

    def _open(self) -> None:
        import serial

        p = self.params
        try:
            self._ser = serial.Serial(
                p.port, p.baud, timeout=min(p.timeout_s, p.heartbeat_s / 2), write_timeout=p.timeout_s
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            ports = ", ".join(d.extra["port"] for d in self.find()) or "none found"
            raise DeviceNotFound(
                f"AGV serial port '{p.port}' cannot be opened ({exc}); available ports: {ports}"
            ) from exc
        self._reset_state()
        self._running = True
        self._thread = threading.Thread(target=self._io_loop, name=f"agv-serial-{p.port}", daemon=True)
        self._thread.start()
        if p.connect_timeout_s > 0 and not self._first_odo.wait(p.connect_timeout_s):
            stats = self._decoder.stats.copy()
            self._shutdown()
            raise DeviceNotFound(
                f"port '{p.port}' opened at {p.baud} baud but no AGV odometry arrived within "
                f"{p.connect_timeout_s} s (valid sentences: {stats.valid}, rejected: {stats.total_errors}, "
                f"noise bytes: {stats.noise_bytes}; last error: {stats.last_error}). "
                "Check the baud rate, the cable and that the AGV firmware speaks protocol v1."
            )

    def _close(self) -> None:
        if self._disconnected is None:
            with contextlib.suppress(DeviceDisconnected):
                self._send(proto.Stop(self._next_seq()))
        self._shutdown()

    def _shutdown(self) -> None:
        self._running = False
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def info(self) -> DeviceInfo:
        self._require_open()
        return DeviceInfo(
            backend=self.backend_name,
            model=f"serial AGV (protocol v{proto.PROTOCOL_VERSION})",
            serial=self.params.port,
            extra={"baud": str(self.params.baud)},
        )

    # -- AGV interface --------------------------------------------------------------------------
    def _command(self, v: float, omega: float) -> None:
        self._check_connected()
        with self._lock:
            self._setpoint = (v, omega)
        seq = self._next_seq()
        self._send(proto.Stop(seq) if (v, omega) == (0.0, 0.0) else proto.Command(seq, v, omega))

    def _odometry(self) -> SerialAGVOdometry:
        self._check_connected()
        with self._lock:
            odo = self._odo
        if odo is None:
            raise DeviceDisconnected(f"no odometry received from the AGV on {self.params.port} yet")
        return odo

    def _status(self) -> SerialAGVStatus:
        now = time.monotonic()
        with self._lock:
            age = None if self._last_rx is None else now - self._last_rx
            faults = list(self._sta.fault_names) if self._sta is not None else []
            link_ok = self._disconnected is None and age is not None and age <= self.params.link_timeout_s
            if self._disconnected is not None:
                faults.append("disconnected")
            elif not link_ok:
                faults.append("link_timeout")
            stats = self._decoder.stats.copy()
            return SerialAGVStatus(
                battery_v=None if self._sta is None else self._sta.battery_v,
                battery_frac=None if self._sta is None else self._sta.battery_frac,
                faults=tuple(faults),
                link_ok=link_ok,
                last_rx_age=age,
                protocol=stats,
                last_protocol_error=stats.last_error,
                last_agv_error=self._last_agv_error,
                acks=self._acks,
                last_ack_seq=self._last_ack,
                agv_time=self._agv_time,
                write_timeouts=self._write_timeouts,
            )

    # -- internals ----------------------------------------------------------------------------------
    def _check_connected(self) -> None:
        if self._disconnected is not None:
            raise DeviceDisconnected(f"AGV on {self.params.port} disconnected: {self._disconnected}")

    def _next_seq(self) -> int:
        with self._lock:
            self._seq = (self._seq + 1) % proto.SEQ_MODULO
            return self._seq

    def _send(self, msg: proto.Message) -> None:
        """Write one sentence. A write timeout is transient (counted; the heartbeat re-sends the
        setpoint); any other failure means the line is gone -> ``DeviceDisconnected``."""
        import serial

        data = proto.encode(msg)
        try:
            with self._wlock:
                if self._ser is None:
                    raise DeviceDisconnected(f"AGV on {self.params.port} is closed")
                self._ser.write(data)
                self._last_tx = time.monotonic()
        except serial.SerialTimeoutException:
            with self._lock:
                self._write_timeouts += 1
            self._last_tx = time.monotonic()  # retry at the next heartbeat, not in a tight loop
        except (serial.SerialException, OSError) as exc:
            self._mark_disconnected(f"write failed: {exc}")
            raise DeviceDisconnected(f"AGV on {self.params.port} disconnected: {exc}") from exc

    def _mark_disconnected(self, reason: str) -> None:
        with self._lock:
            if self._disconnected is None:
                self._disconnected = reason

    def _io_loop(self) -> None:
        import serial

        ser = self._ser
        hb = self.params.heartbeat_s
        while self._running and ser is not None:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._running:
                    self._mark_disconnected(f"read failed: {exc}")
                return
            if data:
                self._ingest(data, time.monotonic())
            if time.monotonic() - self._last_tx >= hb:
                with self._lock:
                    v, w = self._setpoint
                seq = self._next_seq()
                try:
                    self._send(proto.Ping(seq) if (v, w) == (0.0, 0.0) else proto.Command(seq, v, w))
                except DeviceDisconnected:
                    return

    def _ingest(self, data: bytes, t_rx: float) -> None:
        items = self._decoder.feed(data)
        with self._lock:
            for item in items:
                if isinstance(item, proto.FrameError):
                    continue  # counted in the decoder's stats
                self._last_rx = t_rx
                if isinstance(item, proto.Odometry):
                    self._odo = SerialAGVOdometry(
                        item.x, item.y, item.theta, item.v, item.omega, t_rx, item.t
                    )
                    self._agv_time = item.t
                    self._first_odo.set()
                elif isinstance(item, proto.Status):
                    self._sta = item
                elif isinstance(item, proto.Ack):
                    self._acks += 1
                    self._last_ack = item.seq
                elif isinstance(item, proto.AgvError):
                    code = proto.ERR_CODES.get(item.code, f"code {item.code}")
                    self._last_agv_error = f"{code}: {item.text}"
