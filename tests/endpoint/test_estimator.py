"""The stereo end-point estimator on synthetic pairs: flat-coloured silhouettes drawn at known 3-D points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.mujoco.cameras import look_at_T
from drivers.transforms import invert
from drivers.types import Frame, Intrinsics, StereoFrame
from servo_app.endpoint.estimator import (
    _SPHERE,
    EndpointEstimator,
    EndpointParams,
    _cylinder,
)

INTR = Intrinsics(700.0, 700.0, 319.5, 239.5, 640, 480)
BASELINE = 0.0635
HEAD = look_at_T(np.array([0.45, -1.0, 0.65]), np.array([0.46, -0.3, 0.12]))
T_BASE_LEFT = HEAD.copy()
T_BASE_LEFT[:3, 3] -= 0.5 * BASELINE * HEAD[:3, 0]
T_LEFT_RIGHT = np.eye(4)
T_LEFT_RIGHT[0, 3] = BASELINE
OBJECTS = {"red": (0.34, -0.32), "green": (0.46, -0.38), "blue": (0.58, -0.32), "cyan": (0.46, -0.24)}
MARKER = np.array([0.40, -0.50, 0.15])  # the marker's centre, base frame (m)


def _params(**kw) -> EndpointParams:
    T = tuple(tuple(float(v) for v in row) for row in T_BASE_LEFT)
    return EndpointParams.model_validate({"object": "green", "T_base_left": T, **kw})


def _draw(img: np.ndarray, T_base_cam: np.ndarray, pts_base: np.ndarray, rgb) -> None:
    p = (pts_base - T_base_cam[:3, 3]) @ T_base_cam[:3, :3]
    uv = np.column_stack([INTR.fx * p[:, 0] / p[:, 2] + INTR.cx, INTR.fy * p[:, 1] / p[:, 2] + INTR.cy])
    hull = cv2.convexHull((uv * 16).round().astype(np.int32))
    cv2.fillConvexPoly(img, hull, tuple(int(c) for c in rgb), lineType=cv2.LINE_8, shift=4)


def _pair(
    params: EndpointParams, marker: np.ndarray | None = MARKER, hide_marker_right: bool = False
) -> StereoFrame:
    """Left and right images of the true head (``T_BASE_LEFT``), whatever ``params`` believes."""
    T_br = T_BASE_LEFT @ T_LEFT_RIGHT
    views = []
    for T, side in ((T_BASE_LEFT, "left"), (T_br, "right")):
        img = np.full((480, 640, 3), 90, np.uint8)
        for o in params.objects:
            c = np.array([*OBJECTS[o.name], o.height / 2])
            _draw(img, T, c + _cylinder(o), o.rgb)
        if marker is not None and not (hide_marker_right and side == "right"):
            _draw(img, T, marker + params.marker.radius * _SPHERE, params.marker.rgb)
        views.append(img)
    return StereoFrame(
        color=views[0],
        depth=None,
        intrinsics=INTR,
        index=0,
        t_host=0.0,
        right_color=views[1],
        right_intrinsics=INTR,
        T_left_right=T_LEFT_RIGHT,
    )


def _true_offset(params: EndpointParams, est: EndpointEstimator) -> np.ndarray:
    top = np.array([*OBJECTS["green"], 0.08])
    goal = top + np.array([0.0, 0.0, params.pregrasp_height_m])
    return goal - MARKER + params.R_goal() @ est.T_cdes_object[:3, 3]


def test_the_offset_is_the_pre_grasp_point_relative_to_the_marker() -> None:
    p = _params()
    est = EndpointEstimator(
        p, T_cdes_object=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.1], [0, 0, 0, 1.0]])
    )
    pose = est.estimate(_pair(p))
    assert pose.found, pose.quality.reason
    assert pose.base_offset is not None
    # within the table normal's tilt (fitted from three whole objects here: cyan is behind green)
    np.testing.assert_allclose(pose.base_offset[:3, 3], _true_offset(p, est), atol=5e-3)
    np.testing.assert_allclose(pose.base_offset[:3, :3], p.R_goal(), atol=1e-12)


def test_a_head_translation_error_cancels_in_the_offset() -> None:
    exact = EndpointEstimator(_params()).estimate(_pair(_params()))
    p = _params(head_error=(0.02, -0.02, 0.02, 0.0, 0.0, 0.0))
    pose = EndpointEstimator(p).estimate(_pair(p))
    assert pose.found and pose.base_offset is not None and exact.base_offset is not None
    np.testing.assert_allclose(pose.base_offset, exact.base_offset, atol=1e-9)


def test_a_head_rotation_error_is_taken_out_by_the_objects_table_normal() -> None:
    """2 deg of head rotation tilts the measured 0.14 m offset by 4.9 mm; the objects' plane follows."""
    errs = {}
    for up in ("objects", "calibration"):
        p = _params(head_error=(0.0, 0.0, 0.0, 2.0, 0.0, 0.0), up=up)
        est = EndpointEstimator(p)
        # the marker where the loop puts it: at the pre-grasp point, where the measured offset is zero
        marker = np.array([*OBJECTS["green"], 0.08 + p.pregrasp_height_m])
        pose = est.estimate(_pair(p, marker))
        assert pose.found and pose.base_offset is not None
        errs[up] = float(np.linalg.norm(pose.base_offset[:3, 3]))
    assert errs["objects"] < 0.5 * errs["calibration"]
    assert errs["calibration"] > 3e-3


def test_a_marker_missing_from_one_view_is_not_found_naming_the_view() -> None:
    p = _params()
    pose = EndpointEstimator(p).estimate(_pair(p, hide_marker_right=True))
    assert not pose.found
    assert "marker: not in the right view" in pose.quality.reason


def test_a_single_image_is_refused_with_the_reason() -> None:
    p = _params()
    f = Frame(np.zeros((480, 640, 3), np.uint8), None, INTR, 0, 0.0)
    assert "stereo pair" in EndpointEstimator(p).estimate(f).quality.reason


def test_an_unknown_object_is_a_parameter_error() -> None:
    with pytest.raises(ValueError, match="not one of the objects"):
        _params(object="purple")


def test_the_head_pose_given_is_the_one_used() -> None:
    p = _params(head_error=(0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    d = invert(T_BASE_LEFT) @ p.head()
    np.testing.assert_allclose(d[:3, 3], [0.01, 0.0, 0.0], atol=1e-12)
