"""Pre-flight refuses a desired camera pose outside the workspace or beyond reach; the run ends at once.

On mock devices (fast): the arm at the ready pose, its camera looking straight
down from 0.54 m (``T_flange_camera`` = 5 cm along the flange z axis).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from drivers.transforms import make_T
from servo_app.config import parse_config
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.preflight import preflight
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.status import CheckLevel, EndReason
from servo_app.perception.types import ObjectPose, PoseQuality
from tests.fakes.configs import mock_config_data, with_updates

#: The block's orientation in the camera that the default desired pose has (top face to the camera).
R_TOP = np.diag([1.0, -1.0, -1.0])


class Seen:
    """An estimator that always finds the block at ``xyz`` (camera frame, m), top face to the camera."""

    def __init__(self, xyz: tuple[float, float, float]) -> None:
        self.T = make_T(R_TOP, xyz)

    def reset(self) -> None:
        pass

    def estimate(self, frame: Any) -> ObjectPose:
        return ObjectPose(self.T.copy(), PoseQuality(found=True), 0.0)


def checks(xyz: tuple[float, float, float], **updates: Any) -> dict[str, tuple[CheckLevel, str]]:
    cfg = parse_config(with_updates(mock_config_data(), updates), "<t>")
    with open_devices(cfg) as dev:
        rep = preflight(cfg, dev, Seen(xyz))
    return {c.name: (c.level, c.detail) for c in rep.checks}


def test_a_reachable_goal_inside_the_workspace_passes() -> None:
    c = checks((0.0, 0.0, 0.3))
    assert c["workspace"][0] is CheckLevel.OK and c["desired pose"][0] is CheckLevel.OK
    assert "reachable, inside" in c["desired pose"][1]


def test_a_desired_camera_pose_below_the_minimum_height_is_refused() -> None:
    c = checks((0.0, 0.0, 0.8))  # block 0.8 m below the camera: the goal 0.3 m above it is under 0.15 m
    level, detail = c["desired pose"]
    assert level is CheckLevel.ERROR
    assert detail.startswith("desired camera pose outside the workspace: the camera at [")
    assert "beyond the minimum height above the table (z >= 0.15 m)" in detail and "\n" not in detail


def test_a_goal_beyond_reach_is_refused() -> None:
    level, detail = checks((0.9, 0.0, 0.3))["desired pose"]
    assert level is CheckLevel.ERROR
    assert detail.startswith("target out of reach: needs 1.") and detail.endswith("reach 0.85 m")


def test_a_goal_beyond_a_configured_wall_is_refused() -> None:
    wall = [{"name": "wall", "n": [0.0, -1.0, 0.0], "d": 0.1}]  # y <= 0.1 m
    # camera -y is base (+0.71, +0.71, 0) at the ready pose: the block 0.21 m to base +y
    level, detail = checks((0.0, -0.3, 0.3), **{"servo.mapping.workspace.half_spaces": wall})["desired pose"]
    assert level is CheckLevel.ERROR and "beyond half-space 'wall'" in detail


def test_an_arm_outside_the_workspace_now_is_refused() -> None:
    c = checks((0.0, 0.0, 0.3), **{"servo.mapping.workspace.table_z_m": 0.45})  # camera at 0.54 < 0.60
    level, detail = c["workspace"]
    assert level is CheckLevel.ERROR and "move the arm into servo.mapping.workspace first" in detail


def test_disabled_workspace_is_a_warning_and_no_goal_check() -> None:
    c = checks((0.9, 0.0, 0.3), **{"servo.mapping.workspace.enabled": False})
    assert c["workspace"][0] is CheckLevel.WARNING and "desired pose" not in c


def test_a_run_to_a_target_beyond_reach_ends_within_a_second_with_its_reason() -> None:
    far = {"xyz": [0.0, 0.0, 1.0], "rpy": [3.14159265, 0.0, 0.0]}  # the camera 1 m from the block
    cfg = parse_config(with_updates(mock_config_data(), {"servo.T_cdes_object": far}), "<t>")
    opts = RunOptions(estimator="truth", offset=None, max_time_s=10.0, write_log=False)
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, opts)
        summary = run_lockstep(session)
    assert summary["end_reason"] is EndReason.OUT_OF_REACH
    assert summary["terminal"].startswith("out_of_reach: target out of reach: needs ")
    assert summary["time_s"] < 1.0 and not summary["converged"]
    assert summary["stream"]["limit_violations"] == 0


def test_the_configured_workspace_reaches_the_mapping_guard() -> None:
    from servo_app.control import PandaKinematics
    from servo_app.loop.wiring import build_mapper

    box = {"min": [-0.2, -0.5, 0.05], "max": [0.8, 0.5, 1.0]}
    wall = [{"name": "wall", "n": [0.0, -1.0, 0.0], "d": 0.4}]
    updates = {"servo.mapping.workspace.box": box, "servo.mapping.workspace.half_spaces": wall}
    cfg = parse_config(with_updates(mock_config_data(), updates), "<t>")
    mapper = build_mapper(cfg, PandaKinematics())
    assert mapper.workspace is not None and mapper.workspace.params is cfg.servo.mapping.workspace
    labels = [b.label for b in mapper.workspace.bounds]
    assert "the workspace box (z >= 0.05 m)" in labels and "half-space 'wall'" in labels
