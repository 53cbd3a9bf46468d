"""The level-support prior: the tilt is removed, the yaw and the position are kept, large tilts untouched."""

from __future__ import annotations

import math

import numpy as np

from drivers.transforms import R_from_euler_paper, R_from_thetau, make_T
from servo_app.control.level_support import level_object


def test_a_small_tilt_is_removed_and_the_yaw_kept() -> None:
    yaw = 0.7
    level = make_T(R_from_euler_paper(0.0, 0.0, yaw), [0.5, -0.1, 0.03])
    tilted = level.copy()
    tilted[:3, :3] = R_from_thetau([0.004, -0.003, 0.0]) @ level[:3, :3]  # 0.29 deg
    T, tilt = level_object(tilted, math.radians(5.0))
    assert abs(tilt - np.hypot(0.004, 0.003)) < 1e-6
    np.testing.assert_allclose(T, level, atol=1e-6)


def test_any_face_down_and_upside_down_axes_are_levelled() -> None:
    R = R_from_euler_paper(math.pi / 2, 0.0, 0.3)  # lying on another face: object y is vertical
    T0 = make_T(R_from_thetau([0.0, 0.01, 0.0]) @ R, [0.4, 0.0, 0.05])
    T, tilt = level_object(T0, math.radians(5.0))
    c = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert abs(tilt - 0.01) < 1e-9 and np.max(np.abs(c)) > 1 - 1e-12
    np.testing.assert_allclose(T[:3, 3], T0[:3, 3])


def test_a_block_tilted_beyond_the_limit_is_left_alone() -> None:
    T0 = make_T(R_from_thetau([math.radians(12.0), 0.0, 0.0]), [0.4, 0.0, 0.05])
    T, tilt = level_object(T0, math.radians(5.0))
    assert math.degrees(tilt) > 11.9
    np.testing.assert_array_equal(T, T0)
