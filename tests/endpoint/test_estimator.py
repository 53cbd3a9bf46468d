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
    prism_points,
    tilt_to,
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
    """Paint the convex hull of the projected points, sampled at the pixel centres (no anti-aliasing,
    like the simulator's renderer)."""
    p = (pts_base - T_base_cam[:3, 3]) @ T_base_cam[:3, :3]
    uv = np.column_stack([INTR.fx * p[:, 0] / p[:, 2] + INTR.cx, INTR.fy * p[:, 1] / p[:, 2] + INTR.cy])
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    x0, y0 = np.floor(hull.min(axis=0)).astype(int)
    x1, y1 = np.ceil(hull.max(axis=0)).astype(int) + 1
    xs, ys = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
    inside = np.full(xs.shape, True)
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        cross = (b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])
        inside &= cross * _orientation(hull) >= 0
    img[ys[inside], xs[inside]] = rgb


def _orientation(poly: np.ndarray) -> float:
    """+1 for a polygon whose signed area (image axes) is positive, else -1."""
    x, y = poly[:, 0], poly[:, 1]
    return 1.0 if float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum()) > 0 else -1.0


def _pair(
    params: EndpointParams, marker: np.ndarray | None = MARKER, hide_marker_right: bool = False
) -> StereoFrame:
    """Left and right images of the true head (``T_BASE_LEFT``), whatever ``params`` believes."""
    T_br = T_BASE_LEFT @ T_LEFT_RIGHT
    views = []
    for T, side in ((T_BASE_LEFT, "left"), (T_br, "right")):
        img = np.full((480, 640, 3), 90, np.uint8)
        solids = [(np.array([*OBJECTS[o.name], o.height / 2]), _cylinder(o), o.rgb) for o in params.objects]
        if marker is not None and not (hide_marker_right and side == "right"):
            solids.append((marker, params.marker.radius * _SPHERE, params.marker.rgb))
        # far to near: a nearer solid hides a farther one
        for c, shape, rgb in sorted(solids, key=lambda s: -float(np.linalg.norm(s[0] - T[:3, 3]))):
            _draw(img, T, c + shape, rgb)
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
    # within the table normal's tilt (fitted from three whole objects here: the marker hides cyan)
    np.testing.assert_allclose(pose.base_offset[:3, 3], _true_offset(p, est), atol=1.5e-3)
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
    assert errs["objects"] < 1.5e-3 and errs["objects"] < 0.3 * errs["calibration"]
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


def _solo_pair(params: EndpointParams, name: str, centre: np.ndarray) -> StereoFrame:
    """Both views of object ``name`` alone, centred at ``centre`` (base frame, m), and the marker."""
    o = next(o for o in params.objects if o.name == name)
    views = []
    for T in (T_BASE_LEFT, T_BASE_LEFT @ T_LEFT_RIGHT):
        img = np.full((480, 640, 3), 90, np.uint8)
        _draw(img, T, centre + _cylinder(o), o.rgb)
        _draw(img, T, MARKER + params.marker.radius * _SPHERE, params.marker.rgb)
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


def test_the_outline_fit_removes_the_pixel_grid_bias_of_a_cylinder_seen_face_on() -> None:
    """A cylinder in the middle column has vertical sides: its area centroid moves in steps of the pixel
    grid (~2 mm along the viewing ray); the fitted outline follows it to a fraction of that."""
    errors: dict[str, list[float]] = {"centroid": [], "outline": []}
    left = T_BASE_LEFT[:3, 3]
    for fit in errors:
        p = _params(up="calibration", silhouette_fit=fit)
        for dx in np.linspace(0.0, 1.4e-3, 8, endpoint=False):  # one pixel is ~1.3 mm here
            c = np.array([left[0] + 0.002 + dx, -0.30, 0.04])
            est = EndpointEstimator(p)
            est.estimate(_solo_pair(p, "green", c))
            found = est.centre("green")
            assert found is not None
            ray = (c - left) / np.linalg.norm(c - left)
            errors[fit].append(abs(float((found - c) @ ray)))
    assert max(errors["centroid"]) > 1e-3
    assert max(errors["outline"]) < 0.7e-3 and max(errors["outline"]) < 0.4 * max(errors["centroid"])


def test_each_view_of_a_static_object_is_fitted_once(monkeypatch: pytest.MonkeyPatch) -> None:
    p = _params()
    est = EndpointEstimator(p)
    fits: list[int] = []
    real = est.centre_left

    def counted(loc, cp, shape, *args):  # type: ignore[no-untyped-def]
        fits.append(cp.name != p.marker.name)
        return real(loc, cp, shape, *args)

    monkeypatch.setattr(est, "centre_left", counted)
    frame = _pair(p)
    first = est.estimate(frame)
    n_first = sum(fits)
    assert n_first >= 4  # every whole object, and again while the normal they give settles
    fits.clear()
    again = est.estimate(frame)
    assert fits == [False]  # the marker only
    assert first.base_offset is not None and again.base_offset is not None
    np.testing.assert_allclose(again.base_offset, first.base_offset, atol=1e-12)


def test_a_prism_stands_along_the_normal_it_is_tilted_to() -> None:
    pts = prism_points(0.025, 0.08, 28)
    assert pts.shape == (56, 3)
    np.testing.assert_allclose(pts[0], [0.025, 0.0, -0.04])  # a vertex on +x
    np.testing.assert_allclose(np.linalg.norm(pts[:, :2], axis=1), 0.025)
    assert prism_points(0.025, 0.08, None).shape == (128, 3)
    up = np.array([0.02, -0.03, 1.0]) / np.linalg.norm([0.02, -0.03, 1.0])
    R = tilt_to(up)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], up, atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert (R @ [1.0, 0.0, 0.0])[0] > 0.999  # x stays along the base x
    np.testing.assert_allclose(tilt_to(np.array([0.0, 0.0, 1.0])), np.eye(3))


def test_the_views_kept_per_object_are_bounded_and_the_most_hidden_go_first(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from servo_app.endpoint import estimator as mod
    from servo_app.perception.stereo_objects import ClassPoint

    est = EndpointEstimator(_params())
    monkeypatch.setattr(est, "centre_left", lambda loc, cp, *a: np.array([0.0, 0.0, float(cp.area_px[0])]))
    up = np.array([0.0, 0.0, 1.0])
    for a in range(1000, 1000 + 2 * mod.MAX_VIEWS):  # ever larger blobs: every one is fitted
        cp = ClassPoint("green", np.zeros(3), "", (float(a), 0.0), (float(a), 0.0), (a, a))
        est._remember(None, cp, up)  # type: ignore[arg-type]
    views = est._seen["green"]
    assert len(views) == mod.MAX_VIEWS
    assert min(v.areas[0] for v in views) == 1000 + mod.MAX_VIEWS  # the smallest were dropped
    centre = est.centre("green")
    assert centre is not None
    # the average is over the views with at least FULL_AREA_FRACTION of the largest blob
    largest = 1000 + 2 * mod.MAX_VIEWS - 1
    full = [a for a in range(1000 + mod.MAX_VIEWS, largest + 1) if a >= mod.FULL_AREA_FRACTION * largest]
    np.testing.assert_allclose(centre, est.to_base(np.array([0.0, 0.0, np.mean(full)])), atol=1e-9)
