"""Reference AGV firmware simulator speaking protocol v2 (``drivers.agv_protocol``).

It plays the AGV end of a serial link, so the host side (``SerialAGV``) can be
exercised through a real pseudo-terminal or a real serial port, without an AGV.
The protocol (handshake, sequence check, watchdog, clamping, replies) is the
AGV program's own ``drivers.agv_firmware.FirmwareProtocol``; this module adds
the physics in place of the motors:

* unicycle kinematics integrated at ``rate_hz`` with acceleration limits
  (``accel_max`` m/s^2, ``alpha_max`` rad/s^2) towards the setpoint (v, omega);
* battery: charge drains with an idle power plus a speed-proportional term;
  voltage is linear between ``battery_v_empty`` and ``battery_v_full``; fault
  ``low_battery`` below ``low_battery_frac``, motion disabled at 0 (``battery_empty``);
* ``$ODO`` at ``odo_rate_hz``, ``$STA`` at ``status_rate_hz``, during a session;
* fault injection for tests: ``inject_raw(bytes)``, ``corrupt_checksums(n)``,
  ``drop_rx`` (ignore everything the host sends, as with a broken RX wire),
  ``estop``, ``FirmwareConfig.protocol_version`` (an AGV of another version).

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
import threading
import time
from dataclasses import dataclass

from drivers import agv_protocol as proto
from drivers.agv_firmware import FirmwareLimits, FirmwareProtocol, every, serve
from drivers.agv_kinematics import arc_step, ramp
from drivers.agv_links import ByteLink, FdLink, PtyPair, SerialLink, open_pty_pair
from drivers.types import PlanarMotion

__all__ = [
    "AGVFirmwareSim",
    "ByteLink",
    "FdLink",
    "FirmwareConfig",
    "FirmwareState",
    "PtyPair",
    "SerialLink",
    "main",
    "open_pty_pair",
]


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
    protocol_version: int = proto.PROTOCOL_VERSION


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


class AGVFirmwareSim:
    """Simulated AGV firmware on one end of a byte link (pty master fd, or ``ByteLink``)."""

    def __init__(self, link: int | ByteLink, config: FirmwareConfig | None = None) -> None:
        self.link: ByteLink = FdLink(link) if isinstance(link, int) else link
        self.cfg = config or FirmwareConfig()
        cfg = self.cfg
        self.protocol = FirmwareProtocol(
            "agv-firmware-sim",
            FirmwareLimits(cfg.v_max, cfg.omega_max, cfg.watchdog_s),
            reply_errors=cfg.reply_errors,
            version=cfg.protocol_version,
        )
        self.decoder = self.protocol.decoder
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._closed = False
        # kinematic state (AGV clock, odometry frame)
        self._t = 0.0
        self._x = self._y = self._theta = 0.0
        self._v = self._omega = 0.0
        self._battery = cfg.battery_frac0
        self._k = 0
        self._odo_every = every(cfg.odo_rate_hz, cfg.rate_hz)
        self._sta_every = every(cfg.status_rate_hz, cfg.rate_hz)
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
        """Send the next ``n`` sentences with a wrong CRC."""
        with self._lock:
            self._corrupt += int(n)

    def state(self) -> FirmwareState:
        with self._lock:
            p = self.protocol
            return FirmwareState(
                self._t,
                self._x,
                self._y,
                self._theta,
                self._v,
                self._omega,
                p.setpoint[0],
                p.setpoint[1],
                self._battery,
                p.faults,
                p.commands,
                p.acks,
                p.rx_errors,
            )

    # -- simulation -----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (no I/O); called by the loop."""
        cfg = self.cfg
        with self._lock:
            self._t += dt
            p = self.protocol
            p.tick(self._t)
            p.set_fault("estop", self.estop)
            power = cfg.idle_power_w + cfg.drive_power_w_per_mps * abs(self._v)
            self._battery = max(0.0, self._battery - power * dt / cfg.battery_capacity_j)
            p.set_fault("low_battery", self._battery < cfg.low_battery_frac)
            if self._battery <= 0.0:
                p.set_fault("battery_empty", True)
            blocked = self.estop or self._battery <= 0.0
            v_t, w_t = (0.0, 0.0) if blocked else p.setpoint
            self._v = ramp(self._v, v_t, cfg.accel_max * dt)
            self._omega = ramp(self._omega, w_t, cfg.alpha_max * dt)
            self._x, self._y, self._theta = arc_step(
                self._x, self._y, self._theta, self._v * dt, self._omega * dt
            )

    def handle(self, data: bytes) -> list[bytes]:
        """Process bytes from the host; returns the encoded reply sentences (no I/O)."""
        if self.drop_rx:
            return []
        with self._lock:
            return [self._out(m) for m in self.protocol.receive(data, self._t)]

    def tick(self) -> list[bytes]:
        """One integration step of ``1 / rate_hz`` s, and the telemetry due (``FirmwareEnd``)."""
        self.step(1.0 / self.cfg.rate_hz)
        self._k += 1
        out = []
        with self._lock:
            raw, self._pending_raw = b"".join(self._pending_raw), []
        if raw:
            out.append(raw)
        if self.protocol.session:  # telemetry only to a host that completed the handshake
            if self._k % self._odo_every == 0:
                out.append(self.odometry_sentence())
            if self._k % self._sta_every == 0:
                out.append(self.status_sentence())
        return out

    def odometry_sentence(self) -> bytes:
        with self._lock:
            return self._out(
                self.protocol.odometry(self._t, self._x, self._y, self._theta, self._v, self._omega)
            )

    def status_sentence(self) -> bytes:
        with self._lock:
            span = self.cfg.battery_v_full - self.cfg.battery_v_empty
            volts = self.cfg.battery_v_empty + span * self._battery
            return self._out(self.protocol.status(self._t, volts, self._battery))

    def _out(self, msg: proto.Message) -> bytes:
        """Encode, applying a pending CRC corruption (lock held)."""
        if self._corrupt > 0:
            self._corrupt -= 1
            body = proto.encode(msg)[1:-7]
            return proto.frame(body, bad_checksum=True)
        return proto.encode(msg)

    def _run(self) -> None:
        try:
            serve(self.link, self, 1.0 / self.cfg.rate_hz, lambda: self._running)
        except OSError as exc:  # link closed under us
            self.link_error = str(exc)
        finally:
            self._running = False


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: run the simulator on a new pty or on a serial port until Ctrl+C."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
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
