"""The synthetic SR300 recording used by the librealsense playback tests (``sr300_scene`` fixture).

Eight 640x480 framesets of a plane at 0.5 m with a box face moving closer by
1 mm per frame, plus pixels that must come back invalid (NaN): a strip nearer
than the backend's ``depth_min_m`` (0.2 m), a strip farther than
``depth_max_m`` (1.5 m), a run of zero-depth ("no return") pixels and the
three corner holes of ``plane_with_box``. Colour is seeded random noise, so a
frame is identified pixel-exactly.
"""

from __future__ import annotations

import numpy as np

from drivers.realsense_synth import plane_with_box
from drivers.types import Intrinsics

W, H, N, FPS = 640, 480, 8, 30
# float32-exact values, so a round trip through librealsense's float intrinsics is exact
INTR = Intrinsics(fx=617.0, fy=617.5, cx=319.5, cy=239.25, width=W, height=H, model="brown_conrady")
BOX = (200, 150, 440, 330)  # x0, y0, x1, y1 (px)
#: (row, column) pixels whose depth is invalid in every frame: near strip, far strip, zero depth.
INVALID_PX = ((240, 0), (240, W - 1), (400, 300))


def sr300_scene_frames() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Plane at 0.5 m, box moving closer by 1 mm per frame, near/far strips, a few holes."""
    rng = np.random.default_rng(7)
    depth, color = [], []
    for k in range(N):
        d, _ = plane_with_box(INTR, 1, plane_m=0.5, box_m=0.45 - 0.001 * k, box_px=BOX)
        d = d[0]
        d[:, :10] = 0.1  # nearer than depth_min_m = 0.2 -> NaN
        d[:, -10:] = 2.0  # farther than depth_max_m = 1.5 -> NaN
        d[400, 300:305] = 0.0  # no return -> NaN
        depth.append(d)
        color.append(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return depth, color
