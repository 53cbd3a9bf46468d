"""Build and open the devices a config names, as one unit.

``open_devices(cfg)`` constructs every backend with one shared
``BackendContext`` (so MuJoCo backends act on one world and mock backends on
one clock), opens them in a safe order (AGV, camera, then the arm last) and
closes them in reverse, also on errors. Nothing is opened before the whole
config has been validated (``servo_app.config.load_config`` does that).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

from drivers import AGV, BackendContext, Camera, Robot
from servo_app.config import AppConfig


@dataclass
class Devices:
    """The open devices of one run."""

    camera: Camera
    robot: Robot
    agv: AGV | None
    context: BackendContext


def make_context(cfg: AppConfig) -> BackendContext:
    """Context shared by the backends of one run (carries the sim world params)."""
    ctx = BackendContext()
    if cfg.sim_params is not None:
        ctx.set("mujoco.world_params", cfg.sim_params)
    return ctx


@contextlib.contextmanager
def open_devices(cfg: AppConfig, context: BackendContext | None = None) -> Iterator[Devices]:
    """Construct and open camera, robot and (optional) AGV; close all on exit."""
    ctx = context if context is not None else make_context(cfg)
    camera = cfg.camera.create(ctx)
    robot = cfg.robot.create(ctx)
    agv = cfg.agv.create(ctx) if cfg.agv is not None else None
    assert isinstance(camera, Camera) and isinstance(robot, Robot)
    with contextlib.ExitStack() as stack:
        if agv is not None:
            stack.enter_context(agv)
        stack.enter_context(camera)
        stack.enter_context(robot)
        yield Devices(camera=camera, robot=robot, agv=agv, context=ctx)  # type: ignore[arg-type]
