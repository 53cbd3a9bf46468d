"""Per-pixel colour + depth feature of paper 000, eqs. 1-5.

For every scene point p_i (a pixel with valid depth)::

    p_i^c = [R, G, B]                                   (eq. 1)
    p_i^g = [z]                                         (eq. 2)
    z̄(p_i) = z / σ_z                                    (eq. 3; the paper writes σ_g)
    [R̄, Ḡ, B̄] = 3 / (σ_R + σ_G + σ_B) · [R, G, B]        (eq. 4)
    p_i^f = [R̄, Ḡ, B̄, λ z̄]                              (eq. 5, λ = 1 by default)

The standard deviations are taken over the valid pixels of the region being
segmented (the whole image, or the tracking ROI), which makes the segmentation
independent of the depth unit and of the colour contrast of the scene, as the
paper requires. Depth is metres (float32, NaN = invalid); colour RGB uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Standard deviations below this are treated as this (a flat region); avoids division by 0.
_MIN_SIGMA_COLOR = 1.0  # grey levels
_MIN_SIGMA_DEPTH = 1e-3  # metres


@dataclass(frozen=True)
class FeatureScales:
    """Normalisers of eqs. 3-4: ``sigma_rgb`` (grey levels, per channel) and ``sigma_z`` (m)."""

    sigma_rgb: tuple[float, float, float]
    sigma_z: float
    lam: float = 1.0

    @property
    def color_scale(self) -> float:
        """3 / (σR + σG + σB), eq. 4."""
        return 3.0 / max(sum(self.sigma_rgb), 3 * _MIN_SIGMA_COLOR)

    @property
    def depth_scale(self) -> float:
        """λ / σz, eqs. 3 and 5."""
        return self.lam / max(self.sigma_z, _MIN_SIGMA_DEPTH)

    @property
    def weights(self) -> np.ndarray:
        """Multipliers that turn ``[R, G, B, z]`` into the eq.-5 feature."""
        c = self.color_scale
        return np.array([c, c, c, self.depth_scale], dtype=np.float32)


def feature_scales(color: np.ndarray, depth: np.ndarray, lam: float = 1.0, step: int = 2) -> FeatureScales:
    """σ_R, σ_G, σ_B, σ_z over the pixels with valid depth (every ``step``-th pixel).

    Args:
        color: HxWx3 uint8 RGB.
        depth: HxW float32 metres, NaN invalid.
        lam: λ of eq. 5 (weight of depth against colour).
        step: subsampling stride for speed (statistics only).
    """
    z = np.ascontiguousarray(depth[::step, ::step])
    valid = np.isfinite(z)
    if not np.any(valid):
        return FeatureScales((_MIN_SIGMA_COLOR,) * 3, _MIN_SIGMA_DEPTH, lam)
    m = valid.astype(np.uint8)
    _, s_c = cv2.meanStdDev(np.ascontiguousarray(color[::step, ::step]), mask=m)
    _, s_z = cv2.meanStdDev(np.where(valid, z, 0.0).astype(np.float32), mask=m)
    s_rgb = tuple(float(max(v, _MIN_SIGMA_COLOR)) for v in s_c.ravel()[:3])
    return FeatureScales(s_rgb, float(max(s_z.ravel()[0], _MIN_SIGMA_DEPTH)), lam)  # type: ignore[arg-type]


def pixel_features(color: np.ndarray, depth: np.ndarray, scales: FeatureScales) -> np.ndarray:
    """HxWx4 float32 eq.-5 features ``[R̄, Ḡ, B̄, λ z̄]``; NaN in the last channel where depth is invalid."""
    f = np.empty((*depth.shape, 4), dtype=np.float32)
    f[..., :3] = color
    f[..., 3] = depth
    f *= scales.weights
    return f


@dataclass(frozen=True)
class CellGrid:
    """Mean eq.-5 features over a regular grid of ``cell`` x ``cell`` pixel cells.

    Attributes:
        feat: (gh, gw, 4) float32 mean features (depth mean over valid pixels only).
        valid_frac: (gh, gw) fraction of pixels with valid depth in each cell.
        rgb: (gh, gw, 3) float32 mean raw RGB (0..255) of each cell.
        z: (gh, gw) float32 mean depth (m) over valid pixels, NaN if none.
        cell: cell size in pixels; ``origin`` (x0, y0) of the grid in the full image.
    """

    feat: np.ndarray
    valid_frac: np.ndarray
    rgb: np.ndarray
    z: np.ndarray
    cell: int
    origin: tuple[int, int]

    @property
    def shape(self) -> tuple[int, int]:
        return self.feat.shape[:2]


def cell_grid(
    color: np.ndarray, depth: np.ndarray, scales: FeatureScales, cell: int, origin: tuple[int, int] = (0, 0)
) -> CellGrid:
    """Average the eq.-5 features over ``cell``-pixel cells (area averaging, NaN-aware).

    The image is cropped to a multiple of ``cell``; ``origin`` is where ``color``
    starts in the full image (for ROIs).
    """
    h, w = depth.shape
    gh, gw = h // cell, w // cell
    if gh < 1 or gw < 1:
        raise ValueError(f"region {w}x{h} px is smaller than one {cell}-px cell")
    hc, wc = gh * cell, gw * cell
    valid = np.isfinite(depth[:hc, :wc])
    z0 = np.where(valid, depth[:hc, :wc], 0.0).astype(np.float32)
    rgb = cv2.resize(color[:hc, :wc], (gw, gh), interpolation=cv2.INTER_AREA).astype(np.float32)
    vf = cv2.resize(valid.astype(np.float32), (gw, gh), interpolation=cv2.INTER_AREA)
    zs = cv2.resize(z0, (gw, gh), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(vf > 0, zs / np.maximum(vf, 1e-9), np.nan).astype(np.float32)
    feat = np.empty((gh, gw, 4), dtype=np.float32)
    feat[..., :3] = rgb
    feat[..., 3] = z
    feat *= scales.weights
    return CellGrid(feat=feat, valid_frac=vf, rgb=rgb, z=z, cell=cell, origin=origin)
