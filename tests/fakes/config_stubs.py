"""Stub backends and small helpers for the config tests (``tests/config``).

The stubs are registered under the real backend names (``use_stubs``), so the
schema tests do not depend on other backends' parameters; only their Params
and declared capabilities matter. The registry resolves them by the dotted
paths in ``STUBS`` / ``STUB_OVERRIDES`` (this module).
"""

from __future__ import annotations

import ipaddress
import textwrap
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pytest
from pydantic import Field

from drivers import registry
from drivers.camera import CameraCapabilities
from drivers.device import BackendParams, Device
from drivers.types import DeviceInfo
from servo_app.config import ConfigError, load_config, parse_config

REPO = Path(__file__).resolve().parents[2]
CONFIG_FILES = sorted((REPO / "config").glob("*.yaml"))


# -----------------------------------------------------------------------------
# Stub backends (Params only matter here)
# -----------------------------------------------------------------------------
class _StubDevice(Device):
    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def info(self) -> DeviceInfo:
        return DeviceInfo(backend=self.backend_name, model="stub", serial="0")


class StubCamera(_StubDevice):
    """Stands in for every RGB-D camera backend."""

    backend_name = "stub-camera"

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        return CameraCapabilities(has_depth=True)

    class Params(BackendParams):
        serial: str | None = Field(None, description="serial number")
        width: int = Field(640, gt=0, description="image width, px")
        height: int = Field(480, gt=0, description="image height, px")
        fps: int = Field(30, gt=0, le=90, description="frame rate, 1/s")
        intrinsics_file: str | None = Field(None, description="calibration file")


class StubRobot(_StubDevice):
    """Stands in for the simulated and mock arms."""

    backend_name = "stub-robot"
    hardware: ClassVar[bool] = False

    class Params(BackendParams):
        ip: ipaddress.IPv4Address = Field(ipaddress.IPv4Address("172.16.0.2"), description="FCI address")
        timeout_s: float = Field(1.0, gt=0, description="connect timeout, s")


class StubArm(StubRobot):
    """Stands in for the real arms (panda, fr3): the stricter rules apply."""

    hardware: ClassVar[bool] = True


class StubPlanarCamera(StubCamera):
    """Stands in for a colour-only camera (basler)."""

    @classmethod
    def capabilities(cls, params: BackendParams | None = None) -> CameraCapabilities:
        return CameraCapabilities(has_depth=False)


class StubAGV(_StubDevice):
    backend_name = "stub-agv"

    class Params(BackendParams):
        port: str = Field("/dev/ttyUSB0", description="serial device")
        baud: Literal[9600, 57600, 115200] = Field(115200, description="baud rate, bit/s")


class StubWorldParams(BackendParams):
    timestep_s: float = Field(0.002, gt=0, description="physics step, s")
    render_width: int = Field(640, gt=0, description="render width, px")


STUBS = {
    "camera": "tests.fakes.config_stubs:StubCamera",
    "robot": "tests.fakes.config_stubs:StubRobot",
    "agv": "tests.fakes.config_stubs:StubAGV",
}
#: Backends whose stub declares other capabilities (as the real class does).
STUB_OVERRIDES = {
    ("camera", "basler"): "tests.fakes.config_stubs:StubPlanarCamera",
    ("robot", "panda"): "tests.fakes.config_stubs:StubArm",
    ("robot", "fr3"): "tests.fakes.config_stubs:StubArm",
}
#: What ``servo_app.config.loader.SIM_PARAMS_TARGETS`` becomes under the ``stubs`` fixture.
STUB_SIM_PARAMS_TARGETS = ("tests.fakes.config_stubs:StubWorldParams",)


def use_stubs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every registered device backend name resolves to a stub (for this test)."""
    for kind, target in STUBS.items():
        for name in list(registry.BACKENDS[kind]):
            monkeypatch.setitem(registry.BACKENDS[kind], name, STUB_OVERRIDES.get((kind, name), target))


# -----------------------------------------------------------------------------
# Documents and errors
# -----------------------------------------------------------------------------
MINIMAL = """\
camera:
  backend: mock
robot:
  backend: mock
"""

MINIMAL_DATA = {"camera": {"backend": "mock"}, "robot": {"backend": "mock"}}


def base_config() -> dict[str, Any]:
    """A valid real-hardware-like config (mock-like camera, Panda, serial AGV)."""
    return {
        "camera": {"backend": "sr300", "params": {"serial": "617205001234", "width": 640}},
        "robot": {"backend": "panda", "params": {"ip": "172.16.0.2"}},
        "agv": {"backend": "agv-serial", "params": {"port": "/dev/ttyUSB0", "baud": 115200}},
        "hand_eye": {"T_flange_camera": np.eye(4).tolist()},
        "servo": {"pbvs": {"gain": {"lambda_0": 4.0, "lambda_inf": 0.4}}},
        "run": {"clock": "realtime"},
    }


def write_yaml(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def load_error(path: str | Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value


def parse_error(data: Any, **kw: Any) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_config(data, "test.yaml", **kw)
    return info.value
