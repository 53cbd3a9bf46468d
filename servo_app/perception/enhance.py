"""Gray restoration, histogram equalisation of the target region (paper 000, eqs. 6-8), boundary.

* ``gray``: the grey image restored from the colour image (ITU-R BT.601 luma).
* ``target_histogram`` (eqs. 6-7): ``p(r_i) = n_i / N`` over the N pixels of the
  target region, sum p = 1.
* ``equalize_region`` (eq. 8): ``s_k = T[r_k] = sum_{i<=k} p(r_i)``, mapped to
  0..L-1 (L = 256) and written back only inside the target region; outside it
  the image is set to 0 (the paper "reduces the unnecessary image information
  around the periphery").
* ``boundary_pixels``: the mask's inner boundary (mask minus its 3x3 erosion),
  as (u, v) pixel coordinates, the point set T of eq. 10.
"""

from __future__ import annotations

import cv2
import numpy as np

LEVELS = 256


def gray(color: np.ndarray) -> np.ndarray:
    """uint8 grey image from RGB uint8 (or a grey image unchanged)."""
    if color.ndim == 2:
        return color
    return cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)


def target_histogram(g: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(256,) probability density p(r_i) of the grey levels inside ``mask`` (eqs. 6-7).

    All zeros if the mask is empty.
    """
    g8 = np.ascontiguousarray(g, dtype=np.uint8)
    m8 = np.ascontiguousarray(mask, dtype=bool).view(np.uint8)
    n = cv2.calcHist([g8], [0], m8, [LEVELS], [0, LEVELS]).ravel().astype(np.float64)
    total = n.sum()
    if total == 0:
        return np.zeros(LEVELS)
    return n / total


def equalization_lut(p: np.ndarray) -> np.ndarray:
    """uint8 look-up table ``round((L-1) * sum_{i<=k} p(r_i))`` (eq. 8)."""
    cdf = np.cumsum(p)
    return np.clip(np.round((LEVELS - 1) * cdf), 0, LEVELS - 1).astype(np.uint8)


def equalize_region(g: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Histogram-equalised target region (eq. 8), zero outside ``mask``."""
    g8 = np.ascontiguousarray(g, dtype=np.uint8)
    m = np.ascontiguousarray(mask, dtype=bool)
    out = cv2.LUT(g8, equalization_lut(target_histogram(g8, m)))
    out[~m] = 0
    return out


def boundary_mask(mask: np.ndarray) -> np.ndarray:
    """Inner boundary of a bool mask (pixels of the mask with a 4-neighbour outside it)."""
    m = mask.astype(np.uint8)
    er = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)), borderValue=0)
    return (m - er).astype(bool)


def boundary_pixels(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(N, 2) float64 (u, v) pixel coordinates of the mask's inner boundary (+ ``offset``)."""
    pts = cv2.findNonZero(boundary_mask(mask).view(np.uint8))  # (N, 1, 2) x, y in raster order
    if pts is None:
        return np.zeros((0, 2))
    return pts.reshape(-1, 2).astype(np.float64) + np.asarray(offset, dtype=np.float64)
