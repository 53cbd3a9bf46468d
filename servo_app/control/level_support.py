"""The block rests on a level surface: its vertical axis is the base frame's z (a prior on tilt).

A block lying on a table or on an AGV deck parallel to the floor has one of its
edge axes along the base frame's vertical, when the robot's base is level. A
planar camera looking down cannot see small tilts of the top face (a 0.3° tilt
reads as about 0°: the outline of a slightly tilted rectangle is nearly the
same), so a servo on that estimate settles tilted by the unseen angle, a
millimetre or more off at 0.3 m. ``level_object`` removes the tilt from a
measured ``T_base_object``: it rotates the object by the smallest rotation that
puts its axis nearest the vertical onto ±z, keeping the yaw and the position.
A measurement tilted by more than ``max_tilt_rad`` is left as it is (the block
is not resting level: held, leaning, on a slope).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.transforms import R_from_thetau

UP = np.array([0.0, 0.0, 1.0])


def level_object(T_base_object: np.ndarray, max_tilt_rad: float) -> tuple[np.ndarray, float]:
    """(``T_base_object`` with its nearest-vertical axis on ±z, the tilt removed in rad).

    Frames: base z up (m, rad). Returns the input unchanged (and its tilt) when the
    tilt exceeds ``max_tilt_rad``.
    """
    R = np.asarray(T_base_object, dtype=np.float64)[:3, :3]
    c = R.T @ UP  # base vertical in the object frame
    k = int(np.argmax(np.abs(c)))
    axis = R[:, k] * math.copysign(1.0, c[k])  # that object axis, pointing up
    tilt = math.acos(min(1.0, abs(float(c[k]))))
    if tilt > max_tilt_rad or tilt < 1e-12:
        return np.asarray(T_base_object, dtype=np.float64), tilt
    w = np.cross(axis, UP)
    w *= tilt / np.linalg.norm(w)  # the rotation taking the axis onto z, in the base frame
    T = np.array(T_base_object, dtype=np.float64, copy=True)
    T[:3, :3] = R_from_thetau(w) @ R
    return T, tilt
