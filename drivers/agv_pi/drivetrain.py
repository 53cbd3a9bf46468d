"""The AGV's two wheels on the Raspberry Pi's GPIO, through gpiozero.

Each wheel is an H-bridge driven by two PWM pins (``gpiozero.Motor``: duty in
[-1, 1], forward positive) and a quadrature encoder (``gpiozero.RotaryEncoder``,
one step per full quadrature cycle, unbounded count). gpiozero is imported
when a ``Drivetrain`` is built, so the rest of ``drivers`` never needs it;
tests pass gpiozero's ``MockFactory`` as ``pin_factory``.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from drivers._lazy import require
from drivers.agv_pi.config import AgvPiConfig, WheelPins

GPIOZERO = "gpiozero==2.0.1.post3"


class Wheels(Protocol):
    """What the control loop needs from the hardware (``Drivetrain``, or a test double)."""

    def drive(self, left: float, right: float) -> None:
        """PWM duty of the left and right wheel in [-1, 1] (forward positive)."""
        ...

    def stop(self) -> None:
        """Both wheels' PWM to 0 at once."""
        ...

    def steps(self) -> tuple[int, int]:
        """Cumulative encoder steps (left, right), forward positive."""
        ...

    def close(self) -> None: ...


class _Wheel:
    def __init__(self, gz: Any, pins: WheelPins, pwm_frequency_hz: float, pin_factory: Any) -> None:
        self.motor = gz.Motor(
            pins.forward, pins.backward, enable=pins.enable, pwm=True, pin_factory=pin_factory
        )
        for out in (self.motor.forward_device, self.motor.backward_device):
            out.frequency = pwm_frequency_hz
        self.encoder = gz.RotaryEncoder(pins.encoder_a, pins.encoder_b, max_steps=0, pin_factory=pin_factory)
        self.sign = -1 if pins.encoder_reversed else 1

    def close(self) -> None:
        self.motor.stop()
        self.motor.close()
        self.encoder.close()


class Drivetrain:
    """Left and right wheel of ``cfg`` on gpiozero (``pin_factory`` None: gpiozero's default)."""

    def __init__(self, cfg: AgvPiConfig, pin_factory: Any = None) -> None:
        gz = require(
            "gpiozero",
            pip=GPIOZERO,
            backend="agv-pi",
            system_hint="On Raspberry Pi OS also install python3-lgpio (apt) for the GPIO pin factory.",
        )
        left = _Wheel(gz, cfg.left, cfg.pwm_frequency_hz, pin_factory)
        try:
            right = _Wheel(gz, cfg.right, cfg.pwm_frequency_hz, pin_factory)
        except Exception:
            left.close()
            raise
        self._wheels = (left, right)

    def drive(self, left: float, right: float) -> None:
        for wheel, duty in zip(self._wheels, (left, right), strict=True):
            if not math.isfinite(duty):
                raise ValueError(f"PWM duty must be finite, got {duty!r}")
            wheel.motor.value = max(-1.0, min(1.0, duty))

    def stop(self) -> None:
        for wheel in self._wheels:
            wheel.motor.stop()

    def duties(self) -> tuple[float, float]:
        """The PWM duties in effect (left, right), forward positive."""
        left, right = (float(w.motor.value) for w in self._wheels)
        return left, right

    def steps(self) -> tuple[int, int]:
        left, right = (w.sign * int(w.encoder.steps) for w in self._wheels)
        return left, right

    def close(self) -> None:
        for wheel in self._wheels:
            wheel.close()
