"""Sub-pixel sides of the block's outline from the colour image: where the target's colour ends.

A mask is binary: each pixel is in or out, so a side fitted to mask pixels is only known to
about a third of a pixel, and when the side runs along a pixel row (the block square to the
image, as at the desired pose) all of its pixels are cut at the same phase and the fit cannot
average the error out. A near top-down view of the block's top face gets its tilt from the
perspective shortening of opposite sides -- 0.8 px per degree at 0.3 m -- so a third of a pixel
is about half a degree of tilt, which the servo turns into millimetres at the camera.

The image knows more than the mask: a camera pixel integrates the light over its area (and the
optics blur a little more), so a pixel cut by the edge mixes the block's colour and the
background's in proportion to the area on each side. Along each fitted side this module samples
the image on the side's normal (bilinear), maps each sample to the *target share*

    s(o) = clip((c(o) - c_out) . (c_in - c_out) / |c_in - c_out|^2, 0, 1)

with ``c_in`` / ``c_out`` the colours at the inner and outer ends of that profile (local, so a
lighting gradient along the side does not matter), and puts the edge where the area under
``s`` says it is: ``o* = -h + integral of s(o) do`` over ``[-h, h]`` -- exact for an
area-integrated step edge, whatever its sub-pixel phase. A total-least-squares line through
the edge points of one side, with those farther than ``outlier_px`` from a first fit dropped,
replaces the mask's line when enough points agree and it moved by less than ``max_shift_px``.

Frames and units: image pixels (u right, v down, pixel centres at integers), of the image as
delivered (distorted, if the camera has distortion).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["Line", "fit_line", "intersect_sides", "refine_sides"]

Line = tuple[np.ndarray, np.ndarray]  # (point, unit direction), pixels

#: Fewer colour levels than this between the inner and the outer end of a profile: no edge there.
MIN_CONTRAST = 12.0


def _share_profiles(
    image: np.ndarray, points: np.ndarray, normal: np.ndarray, offsets: np.ndarray
) -> np.ndarray:
    """Target share (N x M, in [0, 1]) of the float32 ``image`` at ``points`` (N x 2 px) +
    ``offsets`` (M, px) x ``normal``; rows without contrast are NaN."""
    xy = points[:, None, :] + offsets[None, :, None] * normal[None, None, :]
    map_x = np.ascontiguousarray(xy[..., 0], dtype=np.float32)
    map_y = np.ascontiguousarray(xy[..., 1], dtype=np.float32)
    c = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if c.ndim == 2:
        c = c[..., None]
    c_in, c_out = c[:, 0, :], c[:, -1, :]
    delta = c_in - c_out
    norm2 = np.einsum("nk,nk->n", delta, delta)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.einsum("nmk,nk->nm", c - c_out[:, None, :], delta) / norm2[:, None]
    s = np.clip(s, 0.0, 1.0)
    s[norm2 < MIN_CONTRAST**2] = np.nan
    return s


def _edge_offsets(share: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Edge position (px along the normal) of each profile: ``offsets[0]`` + the area under it."""
    area = np.trapezoid(share, offsets, axis=1)
    return offsets[0] + area


def fit_line(pts: np.ndarray) -> Line | None:
    """Total-least-squares line (point, unit direction) through N x 2 points (px); None for < 3."""
    if len(pts) < 3:
        return None
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[0]


def refine_sides(
    image: np.ndarray,
    corners: np.ndarray,
    sides: list[Line | None],
    *,
    half_width_px: float = 3.0,
    sample_step_px: float = 1.0,
    trim_frac: float = 0.15,
    min_points: int = 8,
    outlier_px: float = 0.5,
    max_shift_px: float = 1.5,
) -> list[Line | None]:
    """Each side of the outline moved onto the image's sub-pixel edge (see the module docstring).

    Args:
        image: HxWx3 (or HxW) colour image, any numeric dtype.
        corners: K x 2 outline corners (px) in contour order; side i joins corner i and i+1.
        sides: the K sides fitted to the mask (point, unit direction), or None where there is none.
        half_width_px: the profile on each side's normal spans +- this (px).
        sample_step_px: spacing of the profiles along a side (px).
        trim_frac: share of the side left out at each end (near a corner the profile crosses
            the next side).
        min_points: a side keeps its mask line with fewer agreeing edge points.
        outlier_px: edge points farther than this from the first fit are dropped (px).
        max_shift_px: a refined side farther than this from the mask's line (at its middle) is
            not trusted; the mask's line is kept.

    Returns the sides, each refined or as given.
    """
    k = len(corners)
    out: list[Line | None] = list(sides)
    if k < 3 or len(sides) != k:
        return out
    centre = corners.mean(0)
    offsets = np.arange(-half_width_px, half_width_px + 1e-9, 0.5)
    img = np.asarray(image, dtype=np.float32)  # once per frame: remap interpolates without rounding
    for i, side in enumerate(sides):
        if side is None:
            continue
        p, d = side
        a, b = corners[i], corners[(i + 1) % k]
        length = float(np.linalg.norm(b - a))
        if length < 4.0 * sample_step_px:
            continue
        normal = np.array([-d[1], d[0]])
        if normal @ (p - centre) < 0:
            normal = -normal  # outwards
        t0 = (a - p) @ d
        t1 = (b - p) @ d
        lo, hi = sorted((t0, t1))
        span = hi - lo
        ts = np.arange(lo + trim_frac * span, hi - trim_frac * span + 1e-9, sample_step_px)
        if len(ts) < min_points:
            continue
        base = p[None, :] + ts[:, None] * d[None, :]
        share = _share_profiles(img, base, normal, offsets)
        ok = np.all(np.isfinite(share), axis=1)
        if ok.sum() < min_points:
            continue
        o = _edge_offsets(share[ok], offsets)
        pts = base[ok] + o[:, None] * normal[None, :]
        first = fit_line(pts)
        if first is None:
            continue
        c, u = first
        n = np.array([-u[1], u[0]])
        keep = np.abs((pts - c) @ n) <= outlier_px
        line = fit_line(pts[keep]) if keep.sum() >= min_points else None
        if line is None:
            continue
        c, u = line
        if u @ d < 0:
            u = -u
        mid = p + 0.5 * (t0 + t1) * d
        shift = abs(float((mid - c) @ np.array([-u[1], u[0]])))
        if shift <= max_shift_px:
            out[i] = (c, u)
    return out


def intersect_sides(sides: list[Line | None], corners: np.ndarray, max_move_px: float = 4.0) -> np.ndarray:
    """Corners re-placed where neighbouring sides cross (corner i joins side i-1 and side i).

    A corner keeps its position where a side is missing, the sides are within 5 deg of parallel,
    or the crossing is farther than ``max_move_px`` from it.
    """
    out = np.array(corners, dtype=np.float64, copy=True)
    for i in range(len(out)):
        a, b = sides[i - 1], sides[i]
        if a is None or b is None:
            continue
        (p1, d1), (p2, d2) = a, b
        cross = d1[0] * d2[1] - d1[1] * d2[0]
        if abs(cross) < np.sin(np.radians(5.0)):
            continue
        s = ((p2 - p1)[0] * d2[1] - (p2 - p1)[1] * d2[0]) / cross
        x = p1 + s * d1
        if np.linalg.norm(x - corners[i]) < max_move_px:
            out[i] = x
    return out
