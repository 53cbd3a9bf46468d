"""Servo from a partial view in the MuJoCo world (lockstep): the image-based acquisition phase brings
the block into view and hands over to PBVS; a start with no part of the block in view is refused.
Nothing here depends on wall-clock rates: the runs are on the simulation clock and the checks are
on events and counts."""

from __future__ import annotations

import os

import numpy as np
import pytest

from drivers.mujoco.scene import camera_intrinsics
from drivers.transforms import invert
from servo_app.control import check_stream
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.scene import SceneError, block_view, offset_transform
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.status import EventKind
from tests.fakes.configs import sim_config

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.slow

#: 0.23 m / 31 deg from the desired pose: 4 of the 8 block corners outside the image.
PARTIAL = (-0.1516, 0.1499, 0.0866, -3.21, 20.24, -24.28)
#: 0.15 m / 40 deg: no part of the block in the image.
UNSEEN = (0.0005, 0.11, -0.1009, -19.76, -35.01, 8.56)
#: turned away: the block behind the camera.
BEHIND = (0.0, 0.0, 0.0, 0.0, 180.0, 0.0)


def test_a_start_with_corners_outside_the_image_converges_through_a_handover():
    cfg = sim_config()
    intr = camera_intrinsics(cfg.sim_params, "sr300")
    view = block_view(intr, invert(offset_transform(PARTIAL)) @ cfg.servo.T_cdes_object, cfg.target.size_m)
    assert view.corners_inside < 8 and not view.refusal
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, RunOptions(write_log=False, offset=PARTIAL, max_time_s=12.0))
        summary = run_lockstep(session)
    kinds = [e.kind for e in session.core.events]
    assert EventKind.ACQUIRING in kinds and EventKind.HANDOVER in kinds and EventKind.ACQUIRED in kinds
    assert (
        kinds.index(EventKind.ACQUIRING) < kinds.index(EventKind.HANDOVER) < kinds.index(EventKind.ACQUIRED)
    )
    assert summary["converged"], summary["terminal"]
    assert kinds.index(EventKind.ACQUIRED) < kinds.index(EventKind.CONVERGED)
    acq = summary["acquisition"]
    assert acq["image_phase"] and acq["handed_over"] and acq["partial_frames"] > 0
    assert summary["setup"]["view"]["corners_inside"] == view.corners_inside
    assert summary["true_error_at_convergence"] is not None
    # the phase column: image rows, then hand-over rows, then the law's
    phases = [r["phase"] for r in session.log.rows]
    assert phases[0] == "image" and "handover" in phases and phases[-1] == "law"
    first_law = phases.index("law")
    assert all(p == "law" for p in phases[first_law:])
    stream = session.stream()
    assert check_stream(stream, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []
    assert summary["joint_limits"]["margin_held"]


@pytest.mark.parametrize(
    ("offset", "reason"),
    [(UNSEEN, "no part of the block would be in the image"), (BEHIND, "behind the camera")],
)
def test_a_start_with_no_part_of_the_block_in_view_is_refused_with_the_reason(offset, reason):
    cfg = sim_config()
    with open_devices(cfg) as dev:
        q0 = dev.robot.state().q.copy()
        with pytest.raises(SceneError, match=reason):
            ServoSession(cfg, dev, RunOptions(write_log=False, offset=offset))
        assert np.allclose(dev.robot.state().q, q0)  # refused before the arm was placed
