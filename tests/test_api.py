"""The flat public API of ``servo_app`` and the robot lifecycle it runs through."""

from __future__ import annotations

import subprocess
import sys

import servo_app
from tests.fakes.configs import mock_config


def test_import_is_light_and_names_resolve_on_first_use() -> None:
    code = "import sys, servo_app; print(sorted(m for m in sys.modules if m.startswith('servo_app.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    for name in ("load_config", "open_devices", "ServoSession", "RunOptions", "run_lockstep", "run_realtime"):
        assert name in servo_app.__all__ and callable(getattr(servo_app, name))


def test_a_run_through_the_flat_api_activates_the_arm_only_while_it_runs() -> None:
    cfg = mock_config()
    with servo_app.open_devices(cfg) as devices:
        assert devices.robot.is_open and not devices.robot.is_active  # connected, commands refused
        session = servo_app.ServoSession(cfg, devices, servo_app.RunOptions(max_time_s=0.3, write_log=False))
        summary = servo_app.run_lockstep(session)
        assert not devices.robot.is_active  # deactivated (stopped) when the run ended
        assert devices.robot.commands_executed == summary["stream"]["samples"] > 0
    assert summary["end_reason"] == "max_time"
