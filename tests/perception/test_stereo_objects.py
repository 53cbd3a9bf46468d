"""Paper 2's stereo perception of several colour classes: the MuJoCo head, four cylinders and the marker."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.transforms import invert, make_T
from servo_app.perception.stereo import projection_matrices
from servo_app.perception.stereo_objects import StereoObjectLocator, classifier_from_colours

pytestmark = pytest.mark.slow

HEAD = {"look_at": [0.46, -0.3, 0.12], "position": [0.45, -1.0, 0.65]}


@pytest.fixture(scope="module")
def world():
    from drivers.mujoco.params import WorldParams
    from drivers.mujoco.world import SimWorld

    p = WorldParams.model_validate(
        {"stereo_task": {"enabled": True}, "distractors": {"enabled": False}, "stereo": HEAD, "noise": False}
    )
    w = SimWorld(p)
    yield w
    w.close()


def _locator(world) -> tuple[StereoObjectLocator, np.ndarray]:
    st, task = world.params.stereo, world.params.stereo_task
    intr = st.intrinsics()
    K = np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])
    T_bl, T_br = st.T_base_camera("left"), st.T_base_camera("right")
    P1, P2 = projection_matrices(K, K, invert(T_br) @ T_bl)
    colours = {o.name: o.rgb for o in task.objects} | {task.marker.name: task.marker.rgb}
    return StereoObjectLocator(classifier_from_colours(colours), P1, P2), T_bl


def _gripper_above(world, name: str, height: float) -> None:
    from servo_app.control.kinematics import PandaKinematics

    kin = PandaKinematics()
    top = world.params.stereo_task.object(name).top()
    offset = np.asarray(world.params.stereo_task.marker.offset)
    R = np.diag([1.0, -1.0, -1.0])  # flange z down
    T = make_T(R, top + np.array([0.0, 0.0, height]) - R @ offset)
    sol = kin.ik(T, np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785]))
    assert sol.within(1e-4, 1e-3)
    world.set_arm_q(sol.q)


def _locate(world):
    loc, T_bl = _locator(world)
    left, _ = world.render_now("stereo_left")
    right, _ = world.render_now("stereo_right")
    scene = loc.locate(left, right)

    def base(name: str) -> np.ndarray:
        return T_bl[:3, :3] @ scene.points[name].p_left + T_bl[:3, 3]

    return scene, base


def test_the_four_objects_are_triangulated_within_a_few_mm(world) -> None:
    """Arm at home (out of the head's view): every cylinder found; the marker is named as missing."""
    world.set_arm_q(np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]))
    scene, base = _locate(world)
    for o in world.params.stereo_task.objects:
        # a cylinder silhouette's area centroid lies within a few mm of its centre
        assert np.linalg.norm(base(o.name) - world.truth.p_base_stereo_object(o.name)) < 0.006, o.name
    assert scene.missing(("marker",)) == ["marker: not in the left or the right view"]


def test_the_gripper_marker_is_triangulated_above_an_object(world) -> None:
    _gripper_above(world, "green", 0.12)
    _, base = _locate(world)
    assert np.linalg.norm(base("marker") - world.truth.p_base_marker()) < 0.006


def test_a_class_out_of_one_view_is_named_with_the_view(world) -> None:
    _gripper_above(world, "green", 0.12)
    loc, _ = _locator(world)
    left, _ = world.render_now("stereo_left")
    right, _ = world.render_now("stereo_right")
    right = right.copy()
    right[:, :] = right[5, 5]  # nothing but the floor colour in the right view
    scene = loc.locate(left, right)
    assert scene.points["red"].reason == "not in the right view"
    assert "marker: not in the right view" in scene.missing(("marker",))
