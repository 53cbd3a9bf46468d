"""The workspace guard in the MuJoCo loop: a command that drives the camera into the table stops above it.

The heights are measured on the simulator's true camera pose (``world.truth``),
not on the servo's FK or estimate; an unreachable target ends the run at once.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from servo_app.config import apply_overrides
from servo_app.control import PBVS, TwistCommand, check_stream
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.status import EndReason
from tests.fakes.configs import sim_config

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.slow

#: Camera optical axis (its +z) points down at the start; this twist drives it at the table at 0.25 m/s.
PLUNGE = np.array([0.0, 0.0, 0.25, 0.0, 0.0, 0.0])


class Plunge(PBVS):
    """PBVS whose twist is replaced by a straight dive along the optical axis (the goal stays valid)."""

    def compute(self, T_camera_object: np.ndarray, t: float) -> TwistCommand:
        return dataclasses.replace(super().compute(T_camera_object, t), v_c=PLUNGE.copy())


def test_driving_the_camera_into_the_table_stops_above_the_minimum_height() -> None:
    cfg = apply_overrides(
        sim_config(width=160, height=120),
        {"sim.agv.start": [0.45, 0.45, 0.0], "sim.distractors.enabled": False},  # nothing under the camera
    )
    ws = cfg.servo.mapping.workspace
    floor = ws.table_z_m + ws.min_camera_height_m
    heights: list[float] = []
    limited: list[tuple[str, ...]] = []

    def watch(session: ServoSession, t: float) -> None:
        heights.append(float(session.devices.robot.world.truth.T_base_camera("sr300")[2, 3]))  # type: ignore[attr-defined]
        if session.servo is not None and session.servo.last is not None:
            limited.append(session.servo.last.joint.report.limited)

    opts = RunOptions(estimator="truth", offset=None, max_time_s=3.5, write_log=False, stop_on_converge=False)
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, opts)
        session.servo.law = Plunge(cfg.servo.T_cdes_object, cfg.servo.pbvs, session.group)  # type: ignore[union-attr]
        summary = run_lockstep(session, hooks=[watch])
        robot_error = dev.robot.error()
    assert robot_error is None
    assert summary["end_reason"] is EndReason.MAX_TIME, summary["terminal"]
    assert heights[0] > floor + 0.3  # it started well above the table...
    assert min(heights) >= floor  # ...and the TRUE camera never went below the minimum height
    assert heights[-1] < floor + 0.005  # it did get there (the guard, not something else, stopped it)
    assert any("workspace" in names for names in limited)
    stream = session.stream()
    assert check_stream(stream, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []


def test_a_target_beyond_reach_ends_the_run_within_a_second() -> None:
    far = {"xyz": [0.0, 0.0, 1.0], "rpy": [3.14159265, 0.0, 0.0]}  # camera 1 m above the block
    cfg = apply_overrides(sim_config(width=160, height=120), {"servo.T_cdes_object": far})
    opts = RunOptions(estimator="truth", offset=None, max_time_s=10.0, write_log=False)
    with open_devices(cfg) as dev:
        summary = run_lockstep(ServoSession(cfg, dev, opts))
    assert summary["end_reason"] is EndReason.OUT_OF_REACH
    assert summary["terminal"].startswith("out_of_reach: target out of reach: needs 0.9")
    assert "reach 0.85 m" in summary["terminal"]
    assert summary["time_s"] < 1.0 and not summary["converged"]
