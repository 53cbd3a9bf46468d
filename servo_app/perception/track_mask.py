"""Tracking without a normalized cut: the target mask predicted from the previous pose.

While the block is tracked, its silhouette in the new frame is close to the
previous pose's. The mask is then the pixels that

* pass the frame's target test (:class:`TargetCue`: the target's colour against
  the scene, off the support plane),
* lie inside the previous silhouette grown by the motion allowance (``focus``),
* and whose depth is within the previous pose's depth range (+- ``depth_margin_m``)
  or missing (holes at edges),

reduced to the connected component that overlaps the previous silhouette most,
with its holes filled. The pipeline then settles its outline and registers it as
it does any mask, and the block check decides; when the check fails the
pipeline falls back to the normalized cut (eqs 1-5). Image coordinates are
pixels of the region of interest; depth in metres.
"""

from __future__ import annotations

import cv2
import numpy as np

from servo_app.perception.colour_model import Chroma
from servo_app.perception.target_cue import TargetCue


def predicted_mask(
    cue: TargetCue,
    color: np.ndarray,
    depth: np.ndarray,
    origin: tuple[int, int],
    silhouette: np.ndarray,
    focus: np.ndarray,
    z_range: tuple[float, float],
    depth_margin_m: float,
    chroma: Chroma | None = None,
) -> np.ndarray:
    """Bool mask (h, w) of the tracked block in the region ``color``/``depth`` at ``origin`` (x, y).

    Args:
        cue: the frame's target test.
        color: (h, w, 3) uint8 RGB of the region.
        depth: (h, w) float32 depth of the region, m (NaN: none).
        origin: the region's top-left pixel in the image.
        silhouette: (h, w) bool, the previous pose's silhouette in the region.
        focus: (h, w) bool, ``silhouette`` grown by the motion allowance.
        z_range: nearest and farthest depth of the block at the previous pose, m.
        depth_margin_m: allowed change of depth since the previous frame, m.
        chroma: ``chromaticity(color)`` when the caller has it already.

    Returns:
        The mask, all False when nothing target-like overlaps the silhouette.
    """
    like = np.zeros(focus.shape, dtype=bool)  # the cue is evaluated on the focus's box only
    fx, fy, fw, fh = cv2.boundingRect(focus.view(np.uint8))
    box = (slice(fy, fy + fh), slice(fx, fx + fw))
    part = None if chroma is None else (chroma[0][box], chroma[1][box], chroma[2][box])
    like[box] = cue.likely(color[box], depth[box], 1, (origin[0] + fx, origin[1] + fy), part) & focus[box]
    with np.errstate(invalid="ignore"):
        far = (depth < z_range[0] - depth_margin_m) | (depth > z_range[1] + depth_margin_m)
    m = cv2.morphologyEx((like & ~far).view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels = cv2.connectedComponents(m, connectivity=4)
    if n <= 1:
        return np.zeros(m.shape, dtype=bool)
    overlap = np.bincount(labels[silhouette], minlength=n)
    overlap[0] = 0
    best = int(np.argmax(overlap))
    if overlap[best] == 0:
        return np.zeros(m.shape, dtype=bool)
    keep = (labels == best).astype(np.uint8)
    contours, _ = cv2.findContours(keep, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(keep, contours, -1, 1, thickness=cv2.FILLED)  # holes: glints, depth-hole colour
    return keep.view(bool)
