"""Backend registry: config names -> backend classes, imported lazily.

Importing a backend *module* never imports its vendor library (that happens
in ``open()``), so resolving a name is cheap and works everywhere.
"""

from __future__ import annotations

import importlib
from typing import Literal

from drivers.device import Device

Kind = Literal["camera", "robot", "agv"]

#: kind -> config name -> "module:Class"
BACKENDS: dict[str, dict[str, str]] = {
    "camera": {
        "mock": "drivers.mock.camera:MockCamera",
        "mujoco": "drivers.mujoco.camera:MujocoCamera",
        "sr300": "drivers.realsense:SR300Camera",
        "basler": "drivers.basler:BaslerCamera",
    },
    "robot": {
        "mock": "drivers.mock.robot:MockRobot",
        "mujoco": "drivers.mujoco.robot:MujocoRobot",
        "panda": "drivers.franka:PandaRobot",
        "fr3": "drivers.franka:FR3Robot",
    },
    "agv": {
        "mock": "drivers.mock.agv:MockAGV",
        "mujoco": "drivers.mujoco.agv:MujocoAGV",
        "agv-serial": "drivers.agv_serial:SerialAGV",
    },
}


class UnknownBackend(KeyError):
    """A config named a backend that does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


def names(kind: Kind) -> list[str]:
    """Known backend names of one kind, sorted."""
    return sorted(BACKENDS[kind])


def resolve(kind: Kind, name: str) -> type[Device]:
    """The backend class for ``name`` (e.g. ``resolve("camera", "sr300")``)."""
    if kind not in BACKENDS:
        raise UnknownBackend(f"unknown device kind '{kind}'; known: {sorted(BACKENDS)}")
    try:
        target = BACKENDS[kind][name]
    except KeyError:
        raise UnknownBackend(
            f"unknown {kind} backend '{name}'; known {kind} backends: {', '.join(names(kind))}"
        ) from None
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, attr)
