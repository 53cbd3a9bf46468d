"""A ``BackendContext`` holding a MuJoCo world configuration, as the sim backends' tests build it."""

from __future__ import annotations

from typing import Any

from drivers.device import BackendContext
from drivers.mujoco.world import WorldParams


def mujoco_context(**world_params: Any) -> BackendContext:
    """A fresh context whose ``SimWorld`` (built on first use) has ``WorldParams(**world_params)``."""
    return BackendContext(**{"mujoco.world_params": WorldParams(**world_params)})
