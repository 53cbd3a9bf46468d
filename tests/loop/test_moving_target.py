"""``--target moving --speed`` keeps the configured start and path; a short lockstep run on it."""

from __future__ import annotations

import argparse
import math
import os

import numpy as np
import pytest

from servo_app.commands.run import add_arguments, config_overrides, options_from_args
from servo_app.config import ConfigError, apply_overrides, load_config


def _cli(*argv: str):
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(list(argv))
    base = load_config("config/sim.yaml")
    cfg = apply_overrides(base, config_overrides(base, args))
    return cfg, options_from_args(cfg, args)


def test_speed_sets_the_path_speed_and_keeps_the_configured_start_and_path():
    cfg, opts = _cli(
        "--target", "moving", "--speed", "0.1",
        "--set", "sim.agv.start=[0.5, -0.1, 0.3]", "--set", "sim.agv.path.kind=arc",
    )  # fmt: skip
    agv = cfg.sim_params.agv
    assert tuple(agv.start) == (0.5, -0.1, 0.3)
    assert agv.path.kind == "arc" and agv.path.speed == 0.1
    assert opts.target == "moving" and opts.target_speed == 0.1


def test_without_speed_the_run_uses_the_configured_path_speed():
    cfg, opts = _cli("--target", "moving", "--set", "sim.agv.path.speed=0.15")
    assert opts.target_speed == 0.15 == cfg.sim_params.agv.path.speed
    assert tuple(cfg.sim_params.agv.start) == tuple(load_config("config/sim.yaml").sim_params.agv.start)


def test_a_speed_the_path_cannot_take_is_a_config_error():
    with pytest.raises(ConfigError, match="omega_max"):
        _cli("--target", "moving", "--speed", "0.3", "--set", "sim.agv.path.kind=figure_eight")


@pytest.mark.slow
def test_a_short_lockstep_run_on_the_moving_target_keeps_the_true_error_bounded():
    pytest.importorskip("mujoco")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from drivers.mujoco.agv_path import chassis_distance
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.session import ServoSession

    cfg, opts = _cli(
        "--target", "moving", "--speed", "0.1", "--estimator", "truth", "--max-time", "4",
        "--set", "servo.pbvs.gain=12.0", "--set", "servo.mapping.v_max=0.5",
        "--set", "servo.mapping.omega_max=1.0",
    )  # fmt: skip
    opts = opts.model_copy(update={"write_log": False})
    with open_devices(cfg) as dev:
        world = dev.robot.world
        start = world.truth.agv_pose()
        session = ServoSession(cfg, dev, opts)
        s = run_lockstep(session)
        end = world.truth.agv_pose()
        drive = session.scene.drive
    agv = cfg.sim_params.agv
    assert s["end_reason"] == "max_time"
    assert drive is None  # stopped at the end of the run
    assert math.hypot(end[0] - start[0], end[1] - start[1]) > 0.05  # the block moved ...
    assert abs(end[1] - start[1]) < 2e-3 and abs(end[2] - start[2]) < 1e-3  # ... along the line
    assert chassis_distance(end, agv.size) >= agv.keepout_radius
    late = [r["true_e_t"] for r in session.log.rows if r["t"] > 2.5 and r.get("true_e_t") is not None]
    assert len(late) > 30
    assert float(np.max(late)) < 5e-3, float(np.max(late))  # tracked: truth within 5 mm at 0.1 m/s
