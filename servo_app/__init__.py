"""rgbd-servo application: config, perception, control, the servo loop and the CLI.

The public API, flat::

    from servo_app import load_config, open_devices, ServoSession, RunOptions, run_lockstep

    cfg = load_config("config/sim.yaml")
    with open_devices(cfg) as devices:                  # connected and readable; the arm is inactive
        session = ServoSession(cfg, devices, RunOptions(max_time_s=5.0))
        summary = run_lockstep(session)                 # activates the arm, runs, deactivates it

``run_realtime`` replaces ``run_lockstep`` on hardware (``run.clock: realtime``).
The names are imported on first use, so ``import servo_app`` stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> module that defines it.
_API = {
    "load_config": "servo_app.config",
    "open_devices": "servo_app.devices",
    "ServoSession": "servo_app.loop.session",
    "RunOptions": "servo_app.loop.session",
    "run_lockstep": "servo_app.loop.lockstep",
    "run_realtime": "servo_app.loop.realtime",
}

__all__ = [
    "RunOptions",
    "ServoSession",
    "__version__",
    "load_config",
    "open_devices",
    "run_lockstep",
    "run_realtime",
]

if TYPE_CHECKING:
    from servo_app.config import load_config
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.realtime import run_realtime
    from servo_app.loop.session import RunOptions, ServoSession


def __getattr__(name: str) -> Any:
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'servo_app' has no attribute {name!r}")
