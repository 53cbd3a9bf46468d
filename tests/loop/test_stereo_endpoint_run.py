"""The stereo end-point task in the MuJoCo sim, judged by ground truth (slow)."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_app.config import apply_overrides, load_config
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession

pytestmark = pytest.mark.slow

CONFIG = Path(__file__).resolve().parents[2] / "config" / "stereo-sim.yaml"


def test_with_2cm_2deg_of_head_error_the_gripper_still_reaches_the_pre_grasp_point() -> None:
    cfg = apply_overrides(
        load_config(CONFIG),
        {
            "perception.endpoint.object": "blue",
            "perception.endpoint.head_error": [0.02, 0.0, 0.0, 0.0, 2.0, 0.0],
        },
    )
    with open_devices(cfg) as devices:
        summary = run_lockstep(ServoSession(cfg, devices, RunOptions(write_log=False, max_time_s=15.0)))
    assert summary["converged"], summary["end_reason"]
    # a 2 cm / 2 deg head error alone would put the gripper ~2 cm off; the end-point loop removes
    # it up to the stereo centroids' bias (measured 1.8 mm for blue)
    assert summary["final_true_error"]["t_mm"] < 2.0
    assert summary["stream"]["limit_violations"] == 0
