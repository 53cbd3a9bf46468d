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


#: 30 deg about the block centre from the desired view: the block centred at the desired range, seen
#: obliquely (the image phase's old equilibrium: nothing left for it to do).
OBLIQUE = (0.0, 0.15, 0.0402, 30.0, 0.0, 0.0)


class _TopDownOnly:
    """The simulator's true pose, but only from within ``max_tilt_deg`` of a top-down view: an
    estimator that cannot fit the block from an oblique view of its side faces (a poor fit)."""

    def __init__(self, inner, truth, max_tilt_deg: float = 12.0) -> None:
        self.inner, self.truth, self.max_tilt = inner, truth, np.radians(max_tilt_deg)

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, frame):
        from servo_app.perception.types import ObjectPose

        T = self.truth(frame)
        if T is not None and np.arccos(min(1.0, abs(float(T[2, 2])))) > self.max_tilt:
            return ObjectPose.not_found("poor_fit: oblique view (test estimator)")
        return self.inner.estimate(frame)


@pytest.mark.parametrize("view_axis", [(0.0, 0.0, -1.0), None])
def test_an_oblique_start_is_circled_to_the_view_where_the_estimator_fits(view_axis):
    from servo_app.config import apply_overrides

    cfg = apply_overrides(sim_config(width=320, height=240), {"servo.acquisition.view_axis": view_axis})
    opts = RunOptions(write_log=False, offset=OBLIQUE, max_time_s=8.0, estimator="truth")
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, opts)
        session.worker.estimator = _TopDownOnly(session.estimator, session.scene.truth)
        summary = run_lockstep(session)
    acq = summary["acquisition"]
    assert acq["image_phase"]
    if view_axis is None:  # the old image phase: centred at range, it stays at the oblique view
        assert not acq["handed_over"] and not summary["converged"]
        return
    assert acq["handed_over"] and summary["converged"], summary["terminal"]
    assert summary["true_error_at_convergence"]["within_tolerance"]
    stream = session.stream()
    assert check_stream(stream, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []
