"""Binary-mask post-processing of paper 001: connected components, contour vertices, centroids.

All masks are ``H x W`` boolean (or 0/non-0) arrays; pixel coordinates are
(u, v) = (column, row) with the pixel centre at integer values.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

#: Freeman 8-direction chain code: code k <-> (du, dv) step, counter-clockwise from +u
#: (v grows downwards, so code 2 is "up" in the image).
FREEMAN_STEPS = np.array([[1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1], [0, 1], [1, 1]])


def _as_u8(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D (H x W), got shape {m.shape}")
    return (m != 0).astype(np.uint8)


def largest_component(mask: np.ndarray, min_area: int = 15) -> np.ndarray:
    """The largest 8-connected component with at least ``min_area`` px (boolean mask).

    Paper 001 rejects small areas (th = 15 px) and keeps the biggest blob.
    Returns an all-False mask when no component is large enough.
    """
    found = largest_components(mask, min_area, 1)
    return found[0] if found else np.zeros(np.shape(mask), dtype=bool)


def largest_components(mask: np.ndarray, min_area: int = 15, n: int = 3) -> list[np.ndarray]:
    """The ``n`` largest 8-connected components with at least ``min_area`` px each, largest first."""
    m = _as_u8(mask)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = np.argsort(-areas, kind="stable")[:n]
    return [labels == k + 1 for k in order if areas[k] >= min_area]


def outer_contour(mask: np.ndarray) -> np.ndarray:
    """Ordered Nx2 int (u, v) boundary pixels of the largest outer contour (every pixel), or 0x2."""
    m = _as_u8(mask)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2), dtype=np.int32)
    c = max(contours, key=cv2.contourArea)
    return c.reshape(-1, 2)


def freeman_chain(contour: np.ndarray) -> np.ndarray:
    """Freeman chain code (0..7, see ``FREEMAN_STEPS``) of a closed 8-connected pixel contour."""
    c = np.asarray(contour, dtype=np.int64).reshape(-1, 2)
    if len(c) < 2:
        return np.zeros(0, dtype=np.int8)
    step = np.roll(c, -1, axis=0) - c
    lut = {(int(du), int(dv)): k for k, (du, dv) in enumerate(FREEMAN_STEPS)}
    try:
        return np.array([lut[(int(du), int(dv))] for du, dv in step], dtype=np.int8)
    except KeyError as exc:
        raise ValueError(f"contour is not 8-connected: step {exc.args[0]}") from None


def freeman_vertices(contour: np.ndarray) -> np.ndarray:
    """Vertices of a pixel contour: points where the Freeman code changes.

    Runs of equal code (straight horizontal, vertical or diagonal pieces) are
    grouped into one segment, keeping its end points -- the compression of
    paper 001 (and of OpenCV's ``CHAIN_APPROX_SIMPLE``).
    """
    c = np.asarray(contour).reshape(-1, 2)
    if len(c) < 3:
        return c.copy()
    code = freeman_chain(c)
    change = code != np.roll(code, 1)  # point i starts a new run
    if not change.any():
        return c[:1].copy()
    return c[change]


def contour_vertices(
    mask: np.ndarray,
    method: Literal["poly", "freeman"] = "poly",
    epsilon_frac: float = 0.02,
    convex: bool = True,
) -> np.ndarray:
    """Vertices (Kx2 int, u, v) of the largest blob's outer contour.

    ``"poly"``: Douglas-Peucker (``cv2.approxPolyDP``) with tolerance
    ``epsilon_frac`` times the perimeter, on the convex hull when ``convex``
    (the block's outline is convex). ``"freeman"``: chain-code run end points
    (many vertices; exact, no tolerance). Empty (0x2) for an empty mask.
    """
    c = outer_contour(mask)
    if len(c) == 0:
        return np.zeros((0, 2), dtype=np.int32)
    if method == "freeman":
        return freeman_vertices(c)
    if method != "poly":
        raise ValueError(f"method must be 'poly' or 'freeman', got {method!r}")
    pts = cv2.convexHull(c.reshape(-1, 1, 2)) if convex else c.reshape(-1, 1, 2)
    eps = epsilon_frac * cv2.arcLength(pts, True)
    return cv2.approxPolyDP(pts, eps, True).reshape(-1, 2)


def centroid(mask: np.ndarray) -> tuple[float, float] | None:
    """Area centroid (u, v) in px from the image moments m10/m00, m01/m00; None if empty."""
    m = cv2.moments(_as_u8(mask), binaryImage=True)
    if m["m00"] <= 0:
        return None
    return (m["m10"] / m["m00"], m["m01"] / m["m00"])


def touches_border(mask: np.ndarray, margin: int = 1) -> bool:
    """True when the mask has pixels within ``margin`` px of the image border."""
    m = np.asarray(mask) != 0
    if margin <= 0:
        return False
    return bool(m[:margin].any() or m[-margin:].any() or m[:, :margin].any() or m[:, -margin:].any())
