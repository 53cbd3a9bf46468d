"""A cheap partial observation of the target: the colour blob of the block in a frame.

When the full pose cannot be estimated (the block cut by the image border, nearer than
the depth camera's minimum range, or seen by colour only) the image-based acquisition
phase (:mod:`servo_app.control.acquisition`) still needs to know where the block is in
the image. :class:`ColourBlobFinder` gives it: the pixels whose rg-chromaticity
``(R, G) / (R + G + B)`` is within ``max_chroma_distance`` of the target colour and
whose mean level is at least ``min_level``, on a grid of every ``stride``-th pixel;
their connected components; and the component that is the block -- the one nearest the
previous blob once there is one (tracking), else the largest. The result is a
:class:`~servo_app.perception.types.BlobObservation` (centroid and area in px of the
full image, bounding box, whether it touches the border, median depth in m).

It does not decide what the block is: the pose estimators do, with their model check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.types import Frame
from servo_app.perception.types import BlobObservation


@dataclass(frozen=True)
class BlobSettings:
    """How the blob is found (chromaticity in rg units, levels 0..255, px).

    Attributes:
        max_chroma_distance: largest rg-chromaticity distance of a blob pixel from the target colour.
        min_level: smallest mean grey level of a blob pixel (dark pixels have no reliable colour).
        min_area_px: smallest blob kept, px at full resolution.
        border_px: a blob within this of the image edge touches the border.
        stride: every ``stride``-th pixel of each row and column is classified.
        track_radius_px: a blob whose centroid is farther than this from the previous one is only
            taken when no blob is nearer (the previous blob is the reference while tracking).
    """

    max_chroma_distance: float = 0.04
    min_level: float = 20.0
    min_area_px: int = 40
    border_px: int = 6
    stride: int = 2
    track_radius_px: float = 120.0


class ColourBlobFinder:
    """The target's colour blob in a frame, with the previous blob as state (see module docstring).

    Args:
        target_rgb: the block's nominal colour (sRGB, 0..255).
        settings: thresholds (:class:`BlobSettings`).
    """

    def __init__(self, target_rgb: tuple[int, int, int] | np.ndarray, settings: BlobSettings | None = None):
        rgb = np.asarray(target_rgb, dtype=np.float64)
        s = float(rgb.sum())
        if rgb.shape != (3,) or s <= 0:
            raise ValueError(f"target colour must be 3 values 0..255 with a positive sum, got {target_rgb}")
        self.chroma = rgb[:2] / s
        self.settings = settings or BlobSettings()
        self._prev: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the previous blob."""
        self._prev = None

    def find(self, frame: Frame) -> BlobObservation | None:
        """The block's blob in ``frame``, or None when no blob of the target colour is large enough."""
        st = self.settings
        k = max(1, int(st.stride))
        color = frame.color
        if color.ndim != 3:  # a mono camera has no chromaticity
            return None
        rgb = color[::k, ::k].astype(np.float32)
        total = rgb.sum(axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = rgb[..., 0] / total
            g = rgb[..., 1] / total
        d2 = (r - self.chroma[0]) ** 2 + (g - self.chroma[1]) ** 2
        mask = (total >= 3.0 * st.min_level) & (d2 <= st.max_chroma_distance**2)
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        min_cells = max(1, math.ceil(st.min_area_px / (k * k)))
        candidates = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_cells]
        if not candidates:
            return None
        best = max(candidates, key=lambda i: stats[i, cv2.CC_STAT_AREA])
        if self._prev is not None:
            pu, pv = self._prev
            dist = {i: math.hypot(centroids[i][0] * k - pu, centroids[i][1] * k - pv) for i in candidates}
            near = [i for i in candidates if dist[i] <= st.track_radius_px]
            if near:
                best = max(near, key=lambda i: stats[i, cv2.CC_STAT_AREA])
        x, y, w, h, area = (int(v) for v in stats[best])
        h_img, w_img = color.shape[:2]
        bbox = (x * k, y * k, min(w_img - 1, (x + w) * k - 1), min(h_img - 1, (y + h) * k - 1))
        b = st.border_px
        touches = bbox[0] <= b or bbox[1] <= b or bbox[2] >= w_img - 1 - b or bbox[3] >= h_img - 1 - b
        depth = float("nan")
        if frame.depth is not None:
            z = frame.depth[::k, ::k][labels == best]
            z = z[np.isfinite(z) & (z > 0)]
            if z.size >= max(3, area // 4):  # most of the blob has depth
                depth = float(np.median(z))
        u, v = float(centroids[best][0] * k), float(centroids[best][1] * k)
        self._prev = (u, v)
        return BlobObservation(u, v, area * k * k, bbox, bool(touches), depth, w_img, h_img)
