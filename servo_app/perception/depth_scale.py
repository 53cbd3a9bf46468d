"""The depth camera's scale, measured on the block: its height above the plane it rests on.

A structured-light sensor's depth scale drifts by about a percent (temperature,
projector ageing): every depth reads ``k`` times the truth, the point cloud is
the true one scaled by ``k`` about the camera centre and a depth-only pose is off
by ``(k - 1) z`` -- 4 mm at 0.4 m for 1 %. The block's height above the surface
it rests on (table, AGV deck) is one of its known edge lengths and is measured
by depth alone: the distance between two parallel planes, which scales by ``k``
too. So

    k = (median height of the block's top face above the support plane) / (its edge length),

from the hundreds of depth pixels of the top face at least ``inset`` from its
edges (not the sides, not the mixed pixels at the edges): about 0.2 % on an SR300 at 0.5 m, independent of
the colour image (whose blurred outline cannot measure size that well).

The block must rest on the plane: the fitted pose's axis closest to the plane
normal within ``max_tilt_deg``, its centre at half that edge's height (within
``contact_tol``, relative). Otherwise there is no estimate (NaN).

Frames: camera optical frame, metres (the pose and the points as measured, i.e.
in the sensor's depth units).
"""

from __future__ import annotations

import math

import numpy as np

from servo_app.perception.fast_arrays import median
from servo_app.perception.support_plane import Plane


def depth_scale_from_height(
    points: np.ndarray,
    plane: Plane | None,
    T_camera_object: np.ndarray,
    size: tuple[float, float, float],
    *,
    max_tilt_deg: float = 8.0,
    contact_tol: float = 0.2,
    inset: float = 0.004,
    min_points: int = 30,
) -> tuple[float, float]:
    """(k, sigma_k): the depth scale and its standard deviation, or (NaN, NaN) (see module docstring).

    ``points`` (N, 3) are the block's cloud and ``T_camera_object`` its fitted pose,
    both in measured units.
    """
    if plane is None or len(points) < min_points:
        return math.nan, math.nan
    R, t = T_camera_object[:3, :3], T_camera_object[:3, 3]
    cos = np.abs(R.T @ plane.n)
    axis = int(np.argmax(cos))
    if cos[axis] < math.cos(math.radians(max_tilt_deg)):
        return math.nan, math.nan
    edge = float(size[axis])
    centre = float(plane.height(t))
    if abs(centre / (edge / 2) - 1.0) > contact_tol:
        return math.nan, math.nan  # not resting on this plane (a deck, a hand, another object)
    pts = np.asarray(points, dtype=np.float64)
    local = (pts - t) @ R  # object frame (measured units)
    up = 1.0 if (R[:, axis] @ plane.n) > 0 else -1.0
    in_plane = [a for a in range(3) if a != axis]
    top = up * local[:, axis] > 0  # the upper half of the block: its top face, not the sides
    for a in in_plane:  # away from the top face's edges (mixed and side-face pixels)
        top &= np.abs(local[:, a]) < size[a] / 2 - inset
    heights = plane.height(pts[top])
    h = 2.0 * centre  # the top face, as a first guess
    sel = np.zeros(len(heights), dtype=bool)
    for tol in (0.25 * edge, 0.004, 0.0025):  # trimmed medians around the top face
        sel = np.abs(heights - h) < tol
        if int(sel.sum()) < min_points:
            return math.nan, math.nan
        h = median(heights[sel])
    n = int(sel.sum())
    kept = heights[sel]
    dev = kept - np.add.reduce(kept) / n
    spread = math.sqrt(float(np.add.reduce(dev * dev)) / n)  # np.std, without its overhead
    sigma = math.hypot(1.25 * spread / math.sqrt(n), 0.0001) / edge  # + the plane's own uncertainty
    return h / edge, sigma


class DepthScaleMemory:
    """The depth scale ``k`` over the confirmed detections of a track (camera property, unitless).

    A depth camera's scale error is a property of the sensor (its temperature, its
    calibration), the same in every frame, while one frame measures it only to
    about 0.15 % -- 0.6 mm at 0.4 m. The memory keeps an exponentially weighted,
    inverse-variance mean of the measurements of confirmed detections (weight
    ``1 / sigma_k^2``, forgetting factor ``1 - 1 / frames``, so it follows a slow
    drift), and ``combined`` fuses it with the current frame's measurement.
    ``frames`` = 0 turns it off (each frame's own measurement). ``reset`` forgets it.
    """

    def __init__(self, frames: int) -> None:
        self.frames = int(frames)
        self.reset()

    def reset(self) -> None:
        self._w = 0.0  # sum of weights, 1 / unit^2
        self._s = 0.0  # weighted sum of k

    @property
    def empty(self) -> bool:
        return self._w <= 0.0

    def combined(self, k: float, sigma: float) -> tuple[float, float]:
        """(k, sigma_k) of the memory and this frame's measurement ``k`` +- ``sigma`` (NaN: none)."""
        w, s = self._w, self._s
        if not (math.isnan(k) or math.isnan(sigma)) and sigma > 0:
            w, s = w + 1.0 / sigma**2, s + k / sigma**2
        if w <= 0.0:
            return math.nan, math.nan
        return s / w, 1.0 / math.sqrt(w)

    def commit(self, k: float, sigma: float) -> None:
        """Add a confirmed detection's own measurement (ignored when NaN, or when off)."""
        if self.frames <= 0 or math.isnan(k) or math.isnan(sigma) or sigma <= 0:
            return
        keep = 1.0 - 1.0 / self.frames
        self._w = self._w * keep + 1.0 / sigma**2
        self._s = self._s * keep + k / sigma**2
