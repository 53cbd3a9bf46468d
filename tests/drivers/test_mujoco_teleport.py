"""A teleport of the simulated arm (the run's initial offset) is never shown by an older frame."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.mujoco.camera import MujocoCamera
from drivers.mujoco.robot import MujocoRobot
from drivers.mujoco.world import shared_world
from tests.fakes.mujoco_context import mujoco_context


@pytest.mark.slow
def test_the_first_frame_after_a_teleport_shows_the_new_arm_pose_in_realtime() -> None:
    ctx = mujoco_context(clock="realtime")
    with MujocoCamera(None, ctx) as cam, MujocoRobot(None, ctx) as robot:
        world = shared_world(ctx)
        before = cam.read(timeout=5.0)
        q_new = robot.state().q + np.array([0.2, -0.1, 0.1, 0.15, 0.0, 0.1, 0.2])
        world.set_arm_q(q_new)
        assert cam.latest() is None  # what was captured before the teleport is gone
        after = cam.read(timeout=5.0)
        assert after.index > before.index
        shown = world.frame_truth(cam.params.camera, after.index).q
        assert np.allclose(shown, q_new, atol=1e-6)
        for _ in range(3):  # and every later frame too (none rendered from the old state slips in)
            f = cam.read(timeout=5.0)
            assert np.allclose(world.frame_truth(cam.params.camera, f.index).q, q_new, atol=1e-3)
