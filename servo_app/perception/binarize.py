"""The "conventional binarization" baseline of paper 000, Fig. 4a.

Otsu's threshold on a single channel, no depth, no graph: either the grey
level (``channel="gray"``) or, when the target colour is known, the similarity
to it in rg-chromaticity (``channel="target"``, the fairest colour-only
baseline). Small speckles are left in on purpose: the comparison is about what
plain thresholding gives.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from servo_app.perception.colour_model import chromaticity


def otsu_threshold(values: np.ndarray) -> int:
    """Otsu's threshold (0..255) of uint8 ``values``."""
    t, _ = cv2.threshold(
        np.ascontiguousarray(values.reshape(-1, 1)), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU
    )
    return int(t)


def target_similarity(color: np.ndarray, target_rgb: tuple[int, int, int]) -> np.ndarray:
    """uint8 image, 255 where the rg-chromaticity equals the target's, falling off with distance."""
    r, g, _ = chromaticity(color)
    r0, g0, _ = chromaticity(np.asarray([[target_rgb]], np.float32))
    d = np.hypot(r - r0[0, 0], g - g0[0, 0])
    return np.clip(255.0 * (1.0 - d / 0.5), 0, 255).astype(np.uint8)


def binarize(
    color: np.ndarray,
    channel: Literal["gray", "target"] = "target",
    target_rgb: tuple[int, int, int] | None = None,
) -> np.ndarray:
    """Bool foreground mask by Otsu thresholding.

    Args:
        color: HxWx3 uint8 RGB (or HxW grey).
        channel: ``"target"`` (similarity to ``target_rgb``; foreground = similar) or
            ``"gray"`` (foreground = brighter than the threshold).
        target_rgb: required for ``channel="target"``.
    """
    if channel == "target":
        if target_rgb is None or color.ndim != 3:
            raise ValueError("channel='target' needs an RGB image and target_rgb")
        img = target_similarity(color, target_rgb)
    elif channel == "gray":
        img = color if color.ndim == 2 else cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    else:
        raise ValueError(f"unknown channel {channel!r}; use 'gray' or 'target'")
    return img > otsu_threshold(img)
