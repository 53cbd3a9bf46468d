"""Reference AGV firmware simulator speaking protocol v1 (``drivers.agv_protocol``).

It plays the AGV end of a serial link, so the host side (``SerialAGV``) can be
exercised through a real pseudo-terminal or a real serial port, without an AGV:

* unicycle kinematics integrated at ``rate_hz`` with acceleration limits
  (``accel_max`` m/s^2, ``alpha_max`` rad/s^2) towards the commanded (v, omega),
  clamped to the firmware's own ``v_max`` / ``omega_max`` (fault ``command_clamped``
  and ``$ERR,5`` when a command had to be clamped);
* watchdog: no valid ``$CMD``/``$STP``/``$PNG`` for ``watchdog_s`` -> setpoint 0
  and fault ``watchdog`` until the next valid ``$CMD``;
* battery: charge drains with an idle power plus a speed-proportional term;
  voltage is linear between ``battery_v_empty`` and ``battery_v_full``; fault
  ``low_battery`` below ``low_battery_frac``, motion disabled at 0 (``battery_empty``);
* ``$ODO`` at ``odo_rate_hz``, ``$STA`` at ``status_rate_hz``, ``$ACK`` for each
  accepted host sentence, ``$ERR`` for rejected ones (``reply_errors``);
* fault injection for tests: ``inject_raw(bytes)``, ``corrupt_checksums(n)``,
  ``drop_rx`` (ignore everything the host sends, as with a broken RX wire),
  ``estop``.

Malformed input never crashes it and never changes the setpoint.

Use from Python (tests)::

    pty = open_pty_pair()
    sim = AGVFirmwareSim(pty.master_fd)
    sim.start()                 # background thread, real time
    ...  SerialAGV(SerialAGV.Params(port=pty.path)) ...
    sim.close()                 # stops the thread, closes master_fd (the host sees a disconnect)

Use from a shell (lab users testing the host side)::

    python -m drivers.agv_firmware_sim --pty            # prints the pty path to give SerialAGV
    python -m drivers.agv_firmware_sim --port /dev/ttyUSB1 --baud 115200   # over a null-modem cable
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Protocol

from drivers import agv_protocol as proto
from drivers.types import PlanarMotion


class ByteLink(Protocol):
    """What the simulator needs from its end of the line."""

    def read_available(self, timeout_s: float) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class FdLink:
    """A raw file descriptor (pty master, or any tty fd)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def read_available(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], max(timeout_s, 0.0))
        if not ready:
            return b""
        try:
            return os.read(self.fd, 4096)
        except OSError as exc:
            if exc.errno != errno.EIO:  # EIO: no process has the slave open right now
                raise
            time.sleep(max(timeout_s, 0.001))
            return b""

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class SerialLink:
    """A pyserial port (for running the simulator on real serial hardware)."""

    def __init__(self, port: str, baud: int) -> None:
        import serial  # pyserial is a core dependency; imported here to keep the module light

        self._ser = serial.Serial(port, baud, timeout=0.0)

    def read_available(self, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        while True:
            data = self._ser.read(self._ser.in_waiting or 1)
            if data or time.monotonic() >= deadline:
                return data
            time.sleep(0.001)

    def write(self, data: bytes) -> None:
        self._ser.write(data)

    def close(self) -> None:
        self._ser.close()


@dataclass
class PtyPair:
    """A pseudo-terminal in raw mode: ``master_fd`` for the simulator, ``path`` for the host.

    The slave end is kept open here (``slave_fd``) so the master never sees EIO
    while the host has not opened it yet or reopens it.
    """

    master_fd: int
    slave_fd: int
    path: str

    def close_slave(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.slave_fd)


def open_pty_pair() -> PtyPair:
    """Create a raw-mode pty (no echo, no line editing) before anyone opens the slave.

    Raw mode matters: with the default canonical mode the slave would echo the
    simulator's output back to it.
    """
    master_fd, slave_fd = os.openpty()
    tty.setraw(slave_fd)
    return PtyPair(master_fd, slave_fd, os.ttyname(slave_fd))


@dataclass
class FirmwareConfig:
    """Physical and protocol parameters of the simulated AGV (SI units)."""

    rate_hz: float = 200.0  # integration rate
    odo_rate_hz: float = 50.0
    status_rate_hz: float = 5.0
    watchdog_s: float = 0.5
    v_max: float = 1.0  # m/s
    omega_max: float = 3.0  # rad/s
    accel_max: float = 2.0  # m/s^2
    alpha_max: float = 8.0  # rad/s^2
    battery_v_full: float = 25.2  # 6S Li-ion
    battery_v_empty: float = 19.8
    battery_frac0: float = 0.9
    battery_capacity_j: float = 5.0e5  # ~140 Wh
    idle_power_w: float = 15.0
    drive_power_w_per_mps: float = 60.0
    low_battery_frac: float = 0.15
    reply_errors: bool = True


@dataclass(frozen=True)
class FirmwareState(PlanarMotion):
    """Snapshot of the simulated AGV (AGV clock, odometry frame)."""

    v_set: float
    omega_set: float
    battery_frac: float
    faults: int
    commands: int
    acks: int
    rx_errors: int


def _approach(x: float, target: float, step: float) -> float:
    return target if abs(target - x) <= step else x + math.copysign(step, target - x)


class AGVFirmwareSim:
    """Simulated AGV firmware on one end of a byte link (pty master fd, or ``ByteLink``)."""

    def __init__(self, link: int | ByteLink, config: FirmwareConfig | None = None) -> None:
        self.link: ByteLink = FdLink(link) if isinstance(link, int) else link
        self.cfg = config or FirmwareConfig()
        self.decoder = proto.SentenceDecoder(accept=proto.HOST_TO_AGV)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._closed = False
        # kinematic state
        self._t = 0.0
        self._x = self._y = self._theta = 0.0
        self._v = self._omega = 0.0
        self._v_set = self._omega_set = 0.0
        self._battery = self.cfg.battery_frac0
        self._faults = 0
        self._last_rx_t = 0.0  # AGV clock of the last valid host sentence
        self._last_rx_error_t = -1e9
        self._commands = self._acks = 0
        # fault injection
        self.drop_rx = False
        self.estop = False
        self._corrupt = 0
        self._pending_raw: list[bytes] = []
        self.link_error: str | None = None

    # -- public control -------------------------------------------------------------------------
    def start(self) -> None:
        """Run the firmware loop in a daemon thread, paced in real time."""
        if self._thread is None:
            self._running = True
            self._thread = threading.Thread(target=self._run, name="agv-firmware-sim", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the loop thread (the link stays open)."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        """Stop and close the link; for a pty the host then sees a disconnect."""
        self.stop()
        if not self._closed:
            self._closed = True
            self.link.close()

    def __enter__(self) -> AGVFirmwareSim:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def inject_raw(self, data: bytes) -> None:
        """Send ``data`` verbatim at the next output opportunity (noise, bad frames)."""
        with self._lock:
            self._pending_raw.append(bytes(data))

    def corrupt_checksums(self, n: int) -> None:
        """Send the next ``n`` sentences with a wrong checksum."""
        with self._lock:
            self._corrupt += int(n)

    def state(self) -> FirmwareState:
        with self._lock:
            return FirmwareState(
                self._t,
                self._x,
                self._y,
                self._theta,
                self._v,
                self._omega,
                self._v_set,
                self._omega_set,
                self._battery,
                self._faults,
                self._commands,
                self._acks,
                self.decoder.stats.total_errors,
            )

    # -- simulation -----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (no I/O); called by the loop."""
        cfg = self.cfg
        with self._lock:
            self._t += dt
            if self._t - self._last_rx_t > cfg.watchdog_s:
                if not self._faults & proto.fault_mask("watchdog"):
                    self._faults |= proto.fault_mask("watchdog")
                self._v_set = self._omega_set = 0.0
            if self.estop:
                self._faults |= proto.fault_mask("estop")
            else:
                self._faults &= ~proto.fault_mask("estop")
            if self._t - self._last_rx_error_t > 1.0:
                self._faults &= ~proto.fault_mask("rx_errors")
            # battery
            power = cfg.idle_power_w + cfg.drive_power_w_per_mps * abs(self._v)
            self._battery = max(0.0, self._battery - power * dt / cfg.battery_capacity_j)
            low = proto.fault_mask("low_battery")
            self._faults = self._faults | low if self._battery < cfg.low_battery_frac else self._faults & ~low
            if self._battery <= 0.0:
                self._faults |= proto.fault_mask("battery_empty")
            blocked = self.estop or self._battery <= 0.0
            v_t = 0.0 if blocked else self._v_set
            w_t = 0.0 if blocked else self._omega_set
            self._v = _approach(self._v, v_t, cfg.accel_max * dt)
            self._omega = _approach(self._omega, w_t, cfg.alpha_max * dt)
            # exact unicycle integration over dt for constant (v, omega)
            th = self._theta
            if abs(self._omega) > 1e-9:
                r = self._v / self._omega
                self._x += r * (math.sin(th + self._omega * dt) - math.sin(th))
                self._y -= r * (math.cos(th + self._omega * dt) - math.cos(th))
            else:
                self._x += self._v * dt * math.cos(th)
                self._y += self._v * dt * math.sin(th)
            self._theta = math.atan2(math.sin(th + self._omega * dt), math.cos(th + self._omega * dt))

    def handle(self, data: bytes) -> list[bytes]:
        """Process bytes from the host; returns the reply sentences (no I/O)."""
        replies: list[bytes] = []
        if self.drop_rx:
            return replies
        for item in self.decoder.feed(data):
            with self._lock:
                if isinstance(item, proto.FrameError):
                    self._last_rx_error_t = self._t
                    self._faults |= proto.fault_mask("rx_errors")
                    if self.cfg.reply_errors and item.kind != "noise":
                        code = {"checksum": 1, "unknown_sentence": 3, "bad_value": 4}.get(item.kind, 2)
                        replies.append(self._out(proto.AgvError(code, str(item))))
                    continue
                # the decoder accepts HOST_TO_AGV only; anything else became a FrameError above
                assert isinstance(item, (proto.Command, proto.Stop, proto.Ping)), item
                self._last_rx_t = self._t
                if isinstance(item, proto.Command):
                    self._commands += 1
                    v = max(-self.cfg.v_max, min(self.cfg.v_max, item.v))
                    w = max(-self.cfg.omega_max, min(self.cfg.omega_max, item.omega))
                    clamped = proto.fault_mask("command_clamped")
                    if (v, w) != (item.v, item.omega):
                        self._faults |= clamped
                        if self.cfg.reply_errors:
                            replies.append(
                                self._out(proto.AgvError(5, f"command clamped to {v:.3f} {w:.3f}"))
                            )
                    else:
                        self._faults &= ~clamped
                    self._v_set, self._omega_set = v, w
                    self._faults &= ~proto.fault_mask("watchdog")
                elif isinstance(item, proto.Stop):
                    self._v_set = self._omega_set = 0.0
                self._acks += 1
                replies.append(self._out(proto.Ack(item.seq)))
        return replies

    def odometry_sentence(self) -> bytes:
        with self._lock:
            return self._out(proto.Odometry(self._t, self._x, self._y, self._theta, self._v, self._omega))

    def status_sentence(self) -> bytes:
        with self._lock:
            span = self.cfg.battery_v_full - self.cfg.battery_v_empty
            volts = self.cfg.battery_v_empty + span * self._battery
            return self._out(proto.Status(volts, self._battery, self._faults))

    def _out(self, msg: proto.Message) -> bytes:
        """Encode, applying a pending checksum corruption (lock held)."""
        if self._corrupt > 0:
            self._corrupt -= 1
            body = proto.encode(msg)[1:-5]
            return proto.frame(body, bad_checksum=True)
        return proto.encode(msg)

    def _take_raw(self) -> bytes:
        with self._lock:
            raw, self._pending_raw = b"".join(self._pending_raw), []
            return raw

    def _run(self) -> None:
        cfg = self.cfg
        dt = 1.0 / cfg.rate_hz
        odo_every = max(1, round(cfg.rate_hz / cfg.odo_rate_hz))
        sta_every = max(1, round(cfg.rate_hz / cfg.status_rate_hz))
        t_next = time.monotonic()
        k = 0
        try:
            while self._running:
                out = []
                for reply in self.handle(self.link.read_available(max(0.0, t_next - time.monotonic()))):
                    out.append(reply)
                now = time.monotonic()
                if now - t_next > 1.0:  # suspended for a long time: do not replay it
                    t_next = now
                while now >= t_next:  # catch up step by step, so the AGV clock tracks real time
                    self.step(dt)
                    k += 1
                    t_next += dt
                    raw = self._take_raw()
                    if raw:
                        out.append(raw)
                    if k % odo_every == 0:
                        out.append(self.odometry_sentence())
                    if k % sta_every == 0:
                        out.append(self.status_sentence())
                if out:
                    self.link.write(b"".join(out))
        except OSError as exc:  # link closed under us
            self.link_error = str(exc)
        finally:
            self._running = False


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: run the simulator on a new pty or on a serial port until Ctrl+C."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="create a pseudo-terminal and print its path")
    where.add_argument("--port", help="serial device to serve (e.g. /dev/ttyUSB1 via a null-modem cable)")
    ap.add_argument("--baud", type=int, default=115200)
    ap.add_argument("--watchdog", type=float, default=0.5, help="watchdog period (s)")
    args = ap.parse_args(argv)
    cfg = FirmwareConfig(watchdog_s=args.watchdog)
    pty: PtyPair | None = None
    if args.pty:
        pty = open_pty_pair()
        sim = AGVFirmwareSim(pty.master_fd, cfg)
        print(f"AGV firmware simulator on {pty.path} (use it as SerialAGV port); Ctrl+C to stop", flush=True)
    else:
        sim = AGVFirmwareSim(SerialLink(args.port, args.baud), cfg)
        print(f"AGV firmware simulator on {args.port} @ {args.baud} baud; Ctrl+C to stop", flush=True)
    sim.start()
    try:
        while True:
            time.sleep(1.0)
            s = sim.state()
            print(
                f"t={s.t:7.2f}s x={s.x:+.3f} y={s.y:+.3f} th={s.theta:+.3f} v={s.v:+.3f} w={s.omega:+.3f} "
                f"batt={s.battery_frac:.3f} faults={proto.fault_names(s.faults)} rx_err={s.rx_errors}",
                flush=True,
            )
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()
        if pty is not None:
            pty.close_slave()


if __name__ == "__main__":
    main()
