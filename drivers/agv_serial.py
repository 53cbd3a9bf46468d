"""AGV over a serial line (backend ``agv-serial``), protocol v2 of ``drivers.agv_protocol``.

The protocol state (handshake, ordering checks, link supervision, what to
re-assert) is ``drivers.agv_host_link.HostLink``; this class is its I/O shell,
with one background thread per AGV that

* reads and decodes everything the AGV sends (``$VER``, ``$ODO``, ``$STA``,
  ``$ACK``, ``$ERR``); rejected input is counted per reason in
  ``status().protocol`` and never updates odometry;
* every ``heartbeat_s`` re-asserts the current motion (``$CMD``) or sends
  ``$PNG`` at rest, so the AGV's watchdog stays fed;
* declares the link lost when no valid sentence, or no ``$ACK``, arrived for
  ``link_timeout_s``: it then sends ``$STP``, stops re-asserting motion and
  keeps sending ``$STP`` + ``$HEL`` until the AGV answers again. Motion resumes
  only with a new ``command()`` once ``status().link_ok``; a motion command
  while the link is down raises ``DeviceDisconnected``.

``open()`` sends ``$HEL`` and waits for the AGV's ``$VER`` and first ``$ODO``; an
AGV that speaks another protocol version is refused with
``ProtocolVersionError`` naming both versions. When the line dies (USB
unplugged, pty master closed), the next ``command()``/``odometry()``/``stop()``
raises ``DeviceDisconnected``; ``status()`` keeps working and reports
``link_ok=False`` with ``link_fault`` ``disconnected``.

``odometry().t`` is the host ``time.monotonic()`` at which that ``$ODO`` arrived;
``odometry().agv_time`` is the AGV's own clock for the same sample.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import Field, field_validator, model_validator

from drivers import agv_protocol as proto
from drivers.agv import AGV, AGVLinkStatus
from drivers.agv_host_link import HostLink
from drivers.agv_links import STANDARD_BAUDS
from drivers.device import BackendContext, BackendParams
from drivers.errors import DeviceDisconnected, DeviceNotFound
from drivers.types import AGVOdometry, DeviceInfo


@dataclass(frozen=True)
class SerialAGVStatus(AGVLinkStatus):
    """``AGVLinkStatus`` (``drivers.agv``) plus diagnostics of the serial protocol.

    Attributes:
        protocol: copy of the receive counters (accepted sentences, rejections per reason:
            framing, CRC, values, session and ordering, ``proto.ERROR_KINDS``).
        last_protocol_error: text of the most recent rejected sentence (host side).
        last_agv_error: text of the most recent ``$ERR`` the AGV sent.
        acks: number of ``$ACK`` accepted; ``last_ack_seq`` the latest acknowledged seq.
        agv_time: AGV clock (s) of the latest ``$ODO``.
        write_timeouts: writes that timed out (the heartbeat re-sends the setpoint).
        agv_protocol_version / firmware: what the AGV's ``$VER`` said (None before it).
    """

    protocol: proto.ProtocolStats | None = None
    last_protocol_error: str | None = None
    last_agv_error: str | None = None
    acks: int = 0
    last_ack_seq: int | None = None
    agv_time: float | None = None
    write_timeouts: int = 0
    agv_protocol_version: int | None = None
    firmware: str | None = None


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
            2.0,
            ge=0,
            description="open() waits this long (s) for the handshake and the first $ODO; 0 = don't wait",
        )
        heartbeat_s: float = Field(
            0.1, gt=0, description="period (s) of setpoint re-assertion / $PNG; must be < the AGV watchdog"
        )
        link_timeout_s: float = Field(
            0.5,
            gt=0,
            description="the link is lost (the AGV is sent $STP, motion is not re-asserted) after this "
            "long (s) without a valid sentence or without an $ACK",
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
        self._ser: Any = None
        self._lock = threading.Lock()  # guards the state below (taken after _wlock when both are)
        self._wlock = threading.Lock()  # serialises building + writing sentences, so seqs go out in order
        self._thread: threading.Thread | None = None
        self._running = False
        self._reset_state()

    def _reset_state(self) -> None:
        self._host = HostLink(self.params.link_timeout_s)
        self._last_tx = 0.0
        self._write_timeouts = 0
        self._disconnected: str | None = None
        self._ready = threading.Event()  # handshake + first $ODO, or a version mismatch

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
        try:
            self._transmit(lambda: [self._host.hello()])
        except DeviceDisconnected as exc:
            self._shutdown()
            raise DeviceNotFound(f"AGV serial port '{p.port}' failed on the first write: {exc}") from exc
        if p.connect_timeout_s > 0:
            self._ready.wait(p.connect_timeout_s)
        with self._lock:
            version_error = self._host.version_error
            ready = self._host.session and self._host.odometry is not None
            stats = self._host.stats.copy()
        if version_error is not None:
            self._shutdown()
            raise proto.ProtocolVersionError(
                f"AGV on '{p.port}' refused: {version_error}. Run the AGV program of this rgbd-servo "
                "version on the AGV (python -m drivers.agv_pi)."
            )
        if p.connect_timeout_s > 0 and not ready:
            self._shutdown()
            raise DeviceNotFound(
                f"port '{p.port}' opened at {p.baud} baud but no AGV odometry arrived within "
                f"{p.connect_timeout_s} s after the protocol v{proto.PROTOCOL_VERSION} handshake "
                f"(valid sentences: {stats.valid}, rejected: {stats.total_errors}, "
                f"noise bytes: {stats.noise_bytes}; last error: {stats.last_error}). "
                f"Check the baud rate, the cable and that the AGV program speaks protocol "
                f"v{proto.PROTOCOL_VERSION}."
            )

    def _close(self) -> None:
        if self._disconnected is None:
            with contextlib.suppress(DeviceDisconnected):
                self._transmit(lambda: [self._host.command(0.0, 0.0, time.monotonic())])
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
        with self._lock:
            firmware = self._host.firmware or "unknown"
        return DeviceInfo(
            backend=self.backend_name,
            model=f"serial AGV (protocol v{proto.PROTOCOL_VERSION})",
            serial=self.params.port,
            firmware=firmware,
            extra={"baud": str(self.params.baud)},
        )

    # -- AGV interface --------------------------------------------------------------------------
    def _command(self, v: float, omega: float) -> None:
        self._check_connected()
        try:
            self._transmit(lambda: [self._host.command(v, omega, time.monotonic())])
        except DeviceDisconnected as exc:
            raise DeviceDisconnected(f"AGV on {self.params.port}: {exc}") from exc

    def _odometry(self) -> SerialAGVOdometry:
        self._check_connected()
        with self._lock:
            odo, t_rx = self._host.odometry, self._host.odometry_rx
        if odo is None or t_rx is None:
            raise DeviceDisconnected(f"no odometry received from the AGV on {self.params.port} yet")
        return SerialAGVOdometry(odo.x, odo.y, odo.theta, odo.v, odo.omega, t_rx, odo.t)

    def _status(self) -> SerialAGVStatus:
        now = time.monotonic()
        with self._lock:
            h = self._host
            fault = h.supervise(now)  # latched here too: the $STP goes out within one I/O poll
            if self._disconnected is not None:
                fault = "disconnected"
            age = None if h.last_rx is None else now - h.last_rx
            sta = h.status
            faults = list(sta.fault_names) if sta is not None else []
            if fault is not None:
                faults.append(fault)
            stats = h.stats.copy()
            return SerialAGVStatus(
                battery_v=None if sta is None else sta.battery_v,
                battery_frac=None if sta is None else sta.battery_frac,
                faults=tuple(faults),
                link_ok=fault is None,
                last_rx_age=age,
                link_fault=fault,
                stopped_by_link_loss=h.stopped_by_link_loss,
                link_losses=h.link_losses,
                last_link_fault=h.last_link_fault,
                protocol=stats,
                last_protocol_error=stats.last_error,
                last_agv_error=h.last_agv_error,
                acks=h.acks,
                last_ack_seq=h.last_ack_seq,
                agv_time=None if h.odometry is None else h.odometry.t,
                write_timeouts=self._write_timeouts,
                agv_protocol_version=h.agv_version,
                firmware=h.firmware,
            )

    # -- internals ----------------------------------------------------------------------------------
    def _check_connected(self) -> None:
        if self._disconnected is not None:
            raise DeviceDisconnected(f"AGV on {self.params.port} disconnected: {self._disconnected}")

    def _transmit(self, build: Callable[[], list[proto.Message]]) -> None:
        """Build sentences from the protocol state and write them, both under the write lock, so
        sequence numbers reach the wire in the order they were taken."""
        with self._wlock:
            with self._lock:
                msgs = build()
            if msgs:
                self._write(b"".join(proto.encode(m) for m in msgs))

    def _write(self, data: bytes) -> None:
        """Write (``_wlock`` held). A write timeout is transient (counted; the heartbeat re-sends
        the setpoint); any other failure means the line is gone -> ``DeviceDisconnected``."""
        import serial

        try:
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
        while self._running and ser is not None:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._running:
                    self._mark_disconnected(f"read failed: {exc}")
                return
            if data:
                self._ingest(data, time.monotonic())
            try:
                self._transmit(self._due)
            except DeviceDisconnected:
                return

    def _due(self) -> list[proto.Message]:
        """What the I/O loop must send now (``_lock`` held): a loss's ``$STP``, then the heartbeat."""
        now = time.monotonic()
        return self._host.outgoing(now, heartbeat=now - self._last_tx >= self.params.heartbeat_s)

    def _ingest(self, data: bytes, t_rx: float) -> None:
        with self._lock:
            self._host.receive(data, t_rx)
            if self._host.version_error is not None or (
                self._host.session and self._host.odometry is not None
            ):
                self._ready.set()
