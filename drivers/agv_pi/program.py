"""The AGV program's control loop, and its command line (``python -m drivers.agv_pi``).

Every control period (``control_rate_hz``) ``AgvPiProgram.tick``:

1. runs the protocol's watchdog (``FirmwareProtocol.tick``): after
   ``limits.watchdog_s`` without a valid HEL/CMD/STP/PNG the motors are
   stopped at once (PWM 0, no ramp) and stay stopped until the next ``$CMD``;
2. reads the encoders into the odometry (``WheelOdometer``);
3. ramps the body setpoint (v, omega) towards the protocol's setpoint at
   ``accel_max_mps2`` / ``alpha_max_radps2`` (so ``$STP`` decelerates), splits it
   into wheel ground speeds and sets each wheel's PWM duty to
   ``speed / max_wheel_speed_mps`` plus ``speed_gain`` x the measured speed
   error; when a wheel would saturate both duties are scaled down together,
   keeping the curvature;
4. during a session, sends ``$ODO`` at ``odo_rate_hz`` and ``$STA`` at
   ``status_rate_hz`` (no battery measurement: its fields are empty).

Host bytes are handled as they arrive (``handle``), between ticks. The AGV
clock is the program's monotonic time since start (s).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType

from drivers import agv_protocol as proto
from drivers._lazy import require
from drivers.agv_firmware import FirmwareLimits, FirmwareProtocol, every, serve
from drivers.agv_kinematics import ramp, wheel_speeds
from drivers.agv_links import ByteLink, SerialLink
from drivers.agv_pi.config import AgvPiConfig, AgvPiConfigError, load_config
from drivers.agv_pi.drivetrain import GPIOZERO, Drivetrain, Wheels
from drivers.agv_pi.wheel_odometry import WheelOdometer
from drivers.errors import BackendUnavailable

log = logging.getLogger("drivers.agv_pi")

FIRMWARE_NAME = "agv-pi"
DEFAULT_CONFIG = "/etc/agv-pi.yaml"


class AgvPiProgram:
    """The AGV end on real wheels (a ``FirmwareEnd`` for ``drivers.agv_firmware.serve``).

    Attributes:
        protocol: the protocol state machine (setpoint, faults, counters).
        odometer: pose and measured twist from the encoders.
        watchdog_stops: how many times the watchdog stopped the motors.
    """

    def __init__(self, cfg: AgvPiConfig, wheels: Wheels, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.wheels = wheels
        self._clock = clock
        self._t0 = clock()
        lim = cfg.limits
        self.protocol = FirmwareProtocol(
            FIRMWARE_NAME, FirmwareLimits(lim.v_max_mps, lim.omega_max_radps, lim.watchdog_s)
        )
        g = cfg.geometry
        self.odometer = WheelOdometer(g.metres_per_step, g.track_m, cfg.speed_window_s)
        self.watchdog_stops = 0
        self._v = self._omega = 0.0  # ramped body setpoint (m/s, rad/s)
        self._t_last = 0.0
        self._k = 0
        self._odo_every = every(cfg.odo_rate_hz, cfg.control_rate_hz)
        self._sta_every = every(cfg.status_rate_hz, cfg.control_rate_hz)
        self._session = False

    def now(self) -> float:
        """AGV clock (s since the program started)."""
        return max(0.0, self._clock() - self._t0)

    def handle(self, data: bytes) -> list[bytes]:
        replies = [proto.encode(m) for m in self.protocol.receive(data, self.now())]
        if self.protocol.session != self._session:
            self._session = self.protocol.session
            log.info("host session %s", "started" if self._session else "ended")
        return replies

    def tick(self) -> list[bytes]:
        t = self.now()
        dt, self._t_last = max(0.0, t - self._t_last), t
        p = self.protocol
        tripped_before = p.watchdog_tripped
        p.tick(t)
        self.odometer.update(t, *self.wheels.steps())
        if p.watchdog_tripped:
            self._v = self._omega = 0.0
            self.wheels.stop()
            if not tripped_before:
                self.watchdog_stops += 1
                log.warning(
                    "watchdog: no valid command for %.2f s, motors stopped", self.cfg.limits.watchdog_s
                )
        else:
            lim = self.cfg.limits
            v_set, w_set = p.setpoint
            self._v = ramp(self._v, v_set, lim.accel_max_mps2 * dt)
            self._omega = ramp(self._omega, w_set, lim.alpha_max_radps2 * dt)
            self.wheels.drive(*self._duties())
        self._k += 1
        out = []
        if p.session and self._k % self._odo_every == 0:
            v, w = self.odometer.twist
            o = self.odometer
            out.append(proto.encode(p.odometry(t, o.x, o.y, o.theta, v, w)))
        if p.session and self._k % self._sta_every == 0:
            out.append(proto.encode(p.status(t)))
        return out

    def _duties(self) -> tuple[float, float]:
        """PWM duties (left, right) for the ramped setpoint: feed-forward + speed feedback."""
        g, gain = self.cfg.geometry, self.cfg.speed_gain
        targets = wheel_speeds(self._v, self._omega, g.track_m)
        duties = [
            0.0 if target == 0.0 else target / g.max_wheel_speed_mps + gain * (target - measured)
            for target, measured in zip(targets, self.odometer.wheel_v, strict=True)
        ]
        peak = max(abs(d) for d in duties)
        scale = 1.0 / peak if peak > 1.0 else 1.0
        return duties[0] * scale, duties[1] * scale

    def shutdown(self) -> None:
        """Stop the motors (the program is ending)."""
        self.wheels.stop()


def run(program: AgvPiProgram, link: ByteLink, stop: threading.Event) -> None:
    """Serve the host on ``link`` until ``stop`` is set; the motors are stopped however it ends."""
    try:
        serve(link, program, 1.0 / program.cfg.control_rate_hz, lambda: not stop.is_set())
    finally:
        program.shutdown()


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m drivers.agv_pi",
        description=f"AGV program: serial protocol v{proto.PROTOCOL_VERSION} to the host, motors and "
        "encoders on the GPIO (gpiozero), watchdog stop.",
    )
    ap.add_argument("--config", default=DEFAULT_CONFIG, help=f"YAML config (default {DEFAULT_CONFIG})")
    ap.add_argument("--port", help="serial device (overrides the config's port), e.g. /dev/serial0")
    ap.add_argument("--baud", type=int, help="line speed (overrides the config's baud)")
    ap.add_argument(
        "--mock-pins", action="store_true", help="use gpiozero's mock pins: a bench check without motors"
    )
    ap.add_argument("--check-config", action="store_true", help="validate the config, print it and exit")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Exit status: 0 stopped by SIGTERM/SIGINT, 1 serial port or GPIO unusable, 2 bad config."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="agv-pi: %(message)s", stream=sys.stderr)
    try:
        cfg = load_config(args.config, port=args.port, baud=args.baud)
    except AgvPiConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.check_config:
        print(cfg.model_dump_json(indent=2))
        return 0
    pin_factory = None
    try:
        if args.mock_pins:
            mock = require("gpiozero.pins.mock", pip=GPIOZERO, backend="agv-pi")
            pin_factory = mock.MockFactory(pin_class=mock.MockPWMPin)
        wheels = Drivetrain(cfg, pin_factory)
    except (BackendUnavailable, ImportError) as exc:
        print(f"agv-pi: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # gpiozero's pin errors (pin in use, no pin factory) have no common base
        print(f"agv-pi: the GPIO pins of {args.config} cannot be used: {exc}", file=sys.stderr)
        return 1
    try:
        link = SerialLink(cfg.port, cfg.baud)
    except Exception as exc:  # pyserial's SerialException, OSError, ValueError
        wheels.close()
        print(f"agv-pi: serial port {cfg.port} cannot be opened at {cfg.baud} baud: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    log.info(
        "protocol v%d on %s at %d baud, watchdog %.2f s, control %.0f Hz",
        proto.PROTOCOL_VERSION,
        cfg.port,
        cfg.baud,
        cfg.limits.watchdog_s,
        cfg.control_rate_hz,
    )
    program = AgvPiProgram(cfg, wheels)
    try:
        run(program, link, stop)
    except OSError as exc:
        log.error("serial link failed: %s", exc)
        return 1
    finally:
        wheels.close()
        link.close()
    p = program.protocol
    log.info(
        "stopped: %d commands, %d rejected sentences, %d watchdog stops",
        p.commands,
        p.rx_errors,
        program.watchdog_stops,
    )
    return 0
