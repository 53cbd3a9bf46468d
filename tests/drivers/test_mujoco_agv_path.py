"""The simulated AGV follows sim.agv.path in MuJoCo (lockstep, deterministic); marked slow."""

from __future__ import annotations

import itertools
import math
import os

import pytest

from drivers.mujoco.agv_path import chassis_distance, compose_pose
from tests.fakes.mujoco_context import mujoco_context

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.slow


def _follow(kind: str, speed: float, seconds: float = 12.0, **agv):
    """Drive the path for ``seconds`` of sim time: (t, true AGV pose, reference pose) in base, every 10 ms."""
    from drivers.mujoco.agv import MujocoAGV, PathDrive
    from drivers.mujoco.world import shared_world

    ctx = mujoco_context(agv={"path": {"kind": kind}, **agv}, distractors={"enabled": False})
    out = []
    with MujocoAGV(None, ctx) as dev:
        world = shared_world(ctx)
        drive = PathDrive(dev, world.params.agv, speed)
        f = drive.follower
        for k in range(round(seconds / world.dt)):
            drive.update()
            world.step(1)
            if k % 10 == 9:
                t = world.time
                ref = f.path.point(f.profile.state(t)[0])
                out.append(
                    (
                        t,
                        world.truth.agv_pose(),
                        compose_pose(world.params.agv.start, (ref.x, ref.y, ref.heading)),
                    )
                )
        return out, drive, world.params.agv


@pytest.mark.parametrize(("kind", "speed"), [("line", 0.2), ("arc", 0.1), ("figure_eight", 0.1)])
def test_the_simulated_agv_follows_the_path_within_a_millimetre_or_two(kind, speed):
    trace, drive, agv = _follow(kind, speed)
    err = [math.hypot(p[0] - r[0], p[1] - r[1]) for t, p, r in trace if t > 0.5]
    assert max(err) < 2.5e-3, max(err)
    assert drive.stop_reason is None
    travelled = sum(math.dist(a[1][:2], b[1][:2]) for a, b in itertools.pairwise(trace))
    planned = sum(math.dist(a[2][:2], b[2][:2]) for a, b in itertools.pairwise(trace))
    assert planned > 0.4 * speed * 12.0 and travelled == pytest.approx(planned, rel=0.02)  # it really drove
    assert min(chassis_distance(p, agv.size) for _, p, _ in trace) >= agv.keepout_radius


def test_following_is_deterministic_in_lockstep():
    a, _, _ = _follow("arc", 0.1, seconds=3.0)
    b, _, _ = _follow("arc", 0.1, seconds=3.0)
    assert [p for _, p, _ in a] == [p for _, p, _ in b]
