"""Typed configuration of the AGV program: serial line, pins, wheel geometry, limits (SI units).

Loaded from YAML by ``load_config``; every problem is reported as one line per
key, naming the file, the key path, the bad value and what is expected::

    invalid AGV program config /etc/agv-pi.yaml:
      left.encoder_a: got 40; expected less than or equal to 27 [BCM GPIO number]

Pin numbers are BCM GPIO numbers (0..27), each used once.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.agv_links import STANDARD_BAUDS

Gpio = Annotated[int, Field(ge=0, le=27, description="BCM GPIO number")]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class WheelPins(_Section):
    """One wheel: H-bridge inputs and the quadrature encoder's two channels."""

    forward: Gpio = Field(description="H-bridge input that drives the wheel forward (PWM)")
    backward: Gpio = Field(description="H-bridge input that drives the wheel backward (PWM)")
    enable: Gpio | None = Field(
        None, description="H-bridge enable, held high while running; null = tied high"
    )
    encoder_a: Gpio = Field(description="encoder channel A")
    encoder_b: Gpio = Field(description="encoder channel B")
    encoder_reversed: bool = Field(False, description="the encoder counts down when the wheel turns forward")

    def pins(self) -> dict[str, int]:
        named = {
            "forward": self.forward,
            "backward": self.backward,
            "encoder_a": self.encoder_a,
            "encoder_b": self.encoder_b,
        }
        if self.enable is not None:
            named["enable"] = self.enable
        return named


class Geometry(_Section):
    """Wheels and encoders (m, steps)."""

    wheel_radius_m: float = Field(gt=0, le=1.0, description="wheel radius (m)")
    track_m: float = Field(gt=0, le=5.0, description="distance between the wheels' contact points (m)")
    encoder_steps_per_rev: int = Field(
        gt=0, description="full quadrature cycles (RotaryEncoder steps) per wheel revolution"
    )
    max_wheel_speed_mps: float = Field(gt=0, le=10.0, description="wheel ground speed at PWM duty 1 (m/s)")

    @property
    def metres_per_step(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_m / self.encoder_steps_per_rev


class Limits(_Section):
    """The AGV's own limits (commands beyond them are clamped) and its watchdog."""

    v_max_mps: float = Field(0.5, gt=0, le=5.0, description="largest |v| (m/s)")
    omega_max_radps: float = Field(2.0, gt=0, le=20.0, description="largest |omega| (rad/s)")
    accel_max_mps2: float = Field(1.0, gt=0, description="ramp of v (m/s^2)")
    alpha_max_radps2: float = Field(4.0, gt=0, description="ramp of omega (rad/s^2)")
    watchdog_s: float = Field(
        0.5, gt=0, le=5.0, description="motors stop after this long (s) without a valid command"
    )


class AgvPiConfig(_Section):
    """Everything the AGV program reads (``config/agv-pi/agv-pi.yaml`` documents every key)."""

    port: str = Field("/dev/serial0", min_length=1, description="serial device of the link to the host")
    baud: int = Field(115200, description=f"line speed (baud), one of {STANDARD_BAUDS}")
    control_rate_hz: float = Field(100.0, gt=0, le=1000.0, description="control loop rate (Hz)")
    odo_rate_hz: float = Field(50.0, gt=0, description="$ODO rate (Hz), at most control_rate_hz")
    status_rate_hz: float = Field(5.0, gt=0, description="$STA rate (Hz), at most control_rate_hz")
    pwm_frequency_hz: float = Field(
        1000.0, gt=0, le=100000.0, description="PWM frequency of the motor pins (Hz)"
    )
    speed_gain: float = Field(
        0.0, ge=0, description="duty per m/s of wheel-speed error added to the feed-forward (0 = open loop)"
    )
    speed_window_s: float = Field(0.1, gt=0, le=2.0, description="window of the measured wheel speeds (s)")
    left: WheelPins
    right: WheelPins
    geometry: Geometry
    limits: Limits = Field(default_factory=Limits)

    @field_validator("baud")
    @classmethod
    def _standard_baud(cls, v: int) -> int:
        if v not in STANDARD_BAUDS:
            raise ValueError(f"baud {v} is not a standard rate; use one of {STANDARD_BAUDS}")
        return v

    @model_validator(mode="after")
    def _check(self) -> AgvPiConfig:
        used: dict[int, str] = {}
        for side, wheel in (("left", self.left), ("right", self.right)):
            for name, pin in wheel.pins().items():
                if pin in used:
                    raise ValueError(f"GPIO {pin} is used twice: {used[pin]} and {side}.{name}")
                used[pin] = f"{side}.{name}"
        for key in ("odo_rate_hz", "status_rate_hz"):
            if getattr(self, key) > self.control_rate_hz:
                raise ValueError(
                    f"{key} ({getattr(self, key)}) must be <= control_rate_hz ({self.control_rate_hz})"
                )
        return self


class AgvPiConfigError(ValueError):
    """The config file is missing, not YAML, or has invalid keys (the message lists every problem)."""


def _problem_line(err: Any) -> str:
    loc = ".".join(str(p) for p in err["loc"])
    msg = str(err["msg"]).removeprefix("Value error, ").removeprefix("Input should be ")
    if not loc:  # a check across keys: its message names them
        return msg
    if err["type"] == "missing":
        return f"{loc}: missing; required"
    if err["type"] == "extra_forbidden":
        return f"{loc}: unknown key"
    return f"{loc}: got {err['input']!r}; expected {msg}"


def parse_config(data: Any, source: str, **overrides: Any) -> AgvPiConfig:
    """Validate ``data`` (a mapping, e.g. parsed YAML) with ``overrides`` (non-None values win)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise AgvPiConfigError(
            f"invalid AGV program config {source}: expected a mapping, got {type(data).__name__}"
        )
    data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    try:
        return AgvPiConfig.model_validate(data)
    except ValidationError as exc:
        lines = [f"invalid AGV program config {source}:"]
        lines += [f"  {_problem_line(e)}" for e in exc.errors()]
        raise AgvPiConfigError("\n".join(lines)) from None


def load_config(path: str | Path, **overrides: Any) -> AgvPiConfig:
    """Read and validate the YAML file ``path`` (``overrides`` as in ``parse_config``).

    Raises:
        AgvPiConfigError: naming the file and every bad key.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise AgvPiConfigError(
            f"AGV program config {p} cannot be read ({exc.strerror}); "
            "copy config/agv-pi/agv-pi.yaml there and edit it"
        ) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise AgvPiConfigError(f"AGV program config {p} is not valid YAML: {exc}") from None
    return parse_config(data, str(p), **overrides)
