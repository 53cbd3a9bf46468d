"""The stereo end-point task in the MuJoCo sim with 2 cm / 2 deg of head calibration error, judged by
ground truth (slow): without a compensation, and with the one fitted through that calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from servo_app.config import AppConfig, apply_overrides, load_config
from servo_app.devices import open_devices
from servo_app.endpoint.compensation_motion import compensation_document, fit_in_sim, save_compensation
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession

pytestmark = pytest.mark.slow

CONFIG = Path(__file__).resolve().parents[2] / "config" / "stereo-sim.yaml"
HEAD_ERROR = [0.02, 0.0, 0.0, 0.0, 2.0, 0.0]  # 2 cm along x, 2 deg about y (left camera frame)


def _config(obj: str) -> AppConfig:
    return apply_overrides(
        load_config(CONFIG), {"perception.endpoint.object": obj, "perception.endpoint.head_error": HEAD_ERROR}
    )


def _run(cfg: AppConfig) -> dict[str, Any]:
    with open_devices(cfg) as devices:
        return run_lockstep(ServoSession(cfg, devices, RunOptions(write_log=False, max_time_s=15.0)))


def test_with_2cm_2deg_of_head_error_the_gripper_still_reaches_the_pre_grasp_point() -> None:
    summary = _run(_config("blue"))
    assert summary["converged"], summary["end_reason"]
    # a 2 cm / 2 deg head error alone would put the gripper ~2 cm off; the end-point loop removes it
    # up to the head's rotation error times the remaining offset and the stereo bias (measured 1.3 mm)
    assert summary["final_true_error"]["t_mm"] < 1.8
    assert summary["stream"]["limit_violations"] == 0


def test_with_the_compensation_fitted_through_the_head_error_the_gripper_is_within_a_millimetre(
    tmp_path: Path,
) -> None:
    cfg = _config("cyan")  # the object whose silhouette the pixel grid biased most
    fit = fit_in_sim(cfg, poses=8)
    assert fit.compensation.rms_before_m > 0.03 and fit.compensation.rms_after_m < 0.0015
    path = save_compensation(tmp_path / "comp.yaml", compensation_document(fit))
    summary = _run(apply_overrides(cfg, {"perception.endpoint.compensation_file": str(path)}))
    assert summary["converged"], summary["end_reason"]
    assert summary["final_true_error"]["t_mm"] < 1.0
    assert summary["stream"]["limit_violations"] == 0
