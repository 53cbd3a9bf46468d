"""Faster equivalents of a few numpy routines on the pipeline's per-frame arrays.

The RGB-D pipeline runs them on image windows of a few tens of thousands of
pixels and on clouds of a few thousand points, every frame, where numpy's
general routines are slow for reasons of their own:

* ``np.nonzero`` of a 2-D mask is ~8x slower than ``np.flatnonzero`` and a
  division, and a boolean index of a 3-channel image (``color[mask]``) ~20x slower
  than a flat index of its rows of pixels;
* ``np.median`` spends about half its time outside the selection itself (NaN
  checks, the mean of the middle elements);
* ``np.mean(axis=0)`` of an (N, 3) point array runs a 3-element inner loop N
  times, ~10x slower than summing three contiguous rows;
* ``np.clip`` and ``Intrinsics.project`` spend more on argument handling than on
  the few values they get here.

Each helper returns what the numpy expression it replaces returns (the means up
to rounding: a pairwise instead of a sequential sum). Units are those of the input.
"""

from __future__ import annotations

import numpy as np

from drivers.types import Intrinsics


def nonzero_yx(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of the nonzero pixels of a 2-D ``mask``, row-major: ``np.nonzero(mask)``."""
    w = mask.shape[1]
    flat = np.flatnonzero(mask)
    ys = flat // w
    return ys, flat - ys * w


def masked_pixels(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N, C) pixels of ``image`` (h, w, C) under the bool ``mask`` (h, w), row-major: ``image[mask]``."""
    flat = np.ascontiguousarray(image).reshape(-1, image.shape[2])
    return flat[np.flatnonzero(mask)]


def project(K: Intrinsics, points: np.ndarray) -> np.ndarray:
    """(N, 2) pixels (u, v) of camera-frame points (N, 3) float64 (m), as ``K.project(points)``."""
    z = points[:, 2]
    uv = np.empty((len(points), 2))
    uv[:, 0] = K.fx * points[:, 0] / z + K.cx
    uv[:, 1] = K.fy * points[:, 1] / z + K.cy
    return uv


def median(x: np.ndarray) -> float:
    """Median of the 1-D array ``x`` of finite values (NaN when empty), as ``np.median``.

    The middle element for an odd count, else the mean of the two middle ones, in
    ``x``'s dtype (float32 values sum in float32, as ``np.median`` does).
    """
    n = len(x)
    if n == 0:
        return float("nan")
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    part = np.partition(x, (h - 1, h))
    return float((part[h - 1] + part[h]) / 2)


def rows_mean(points: np.ndarray) -> np.ndarray:
    """Mean of the rows of ``points`` (N, k) (k,), e.g. the centroid of an (N, 3) cloud (m).

    Sums each coordinate along a contiguous row (numpy's pairwise sum); NaN when N = 0.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.full(p.shape[1:], np.nan)
    return np.ascontiguousarray(p.T).sum(axis=1) / len(p)
