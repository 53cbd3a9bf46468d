"""Images served by pylon's camera emulator in the Basler tests (``basler_rgb_dir`` fixture)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

W, H = 64, 48


def rgb_images(k: int) -> list[np.ndarray]:
    """``k`` seeded random ``H x W x 3`` uint8 RGB images."""
    rng = np.random.default_rng(3)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(k)]


def write_rgb_pngs(folder: Path, imgs: list[np.ndarray]) -> None:
    """Write ``imgs`` as ``img00.png``, ``img01.png``, ... (names sort in serving order)."""
    for i, img in enumerate(imgs):
        assert cv2.imwrite(str(folder / f"img{i:02d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
