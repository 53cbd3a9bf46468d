"""The target's colour, learned and judged against the scene: a likelihood ratio on chromaticity.

Chromaticity ``c = (R, G) / (R + G + B)`` does not change with the shading of a
face, so the block's faces share one. The test of a pixel (or cell) is:

* **the target**: a Gaussian in chromaticity, ``N(μ, Σ)``. It starts at the
  nominal ``target.color_rgb`` with the isotropic spread ``spread`` (what white
  balance and the light's colour may do to it) and is **learned** from every
  confirmed detection (``learn``): an exponential average of the block's own
  pixels, its mean held within ``max_learned_shift`` of the nominal colour and its
  spread between a sensor-noise floor and ``spread``;
* **the background**: a histogram of the chromaticity of cells known not to be the
  block -- the support plane it stands on, when one is found, else the whole frame
  -- smoothed, with a floor (``for_scene``);
* the **gate**: within ``max_distance`` Mahalanobis units of ``μ`` and bright
  enough (``min_level``) -- what the target's colour may look like at all;
* **distinct**: the gate and ``p(c | target) / p(c | background) >=
  likelihood_ratio`` -- the colour alone tells the pixel from this scene's
  background: a pink block on a grey table is distinct, a wood table a few
  hundredths of chromaticity from the block's pink is not (its pixels then need
  the geometry of :mod:`~servo_app.perception.target_cue`).

Colour is never the only test: the RGB-D estimator also checks the support
plane, the block's size and shape, and the model fit before it reports a pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import Field

from servo_app.params import Float, Int, StageParams
from servo_app.perception.fast_arrays import median

#: Smallest chromaticity std the learned model may reach (sensor noise on a face, rg units).
MIN_SPREAD = 0.008
#: ``TargetColour.learn`` uses about this many pixels of a detection (every n-th).
LEARN_PIXELS = 2000
#: The chromaticity of white (and of grey): a washed-out colour moves towards it.
WHITE = np.array([1.0 / 3.0, 1.0 / 3.0])


@dataclass(frozen=True)
class ColourOffset:
    """A region's median chromaticity relative to the target's (rg units).

    ``along``: towards white (> 0: paler, as light, exposure and glare make a
    surface look; < 0: more saturated); ``across``: perpendicular to that line, a
    change of hue, which brightness and exposure do not cause.
    """

    distance: float
    along: float
    across: float


class ColourParams(StageParams):
    """``perception.rgbd.colour``: the target colour model (chromaticity, rg units)."""

    spread: Float = Field(
        0.05,
        gt=0,
        le=0.3,
        description="std of the target rg-chromaticity before learning (WB, light colour)",
    )
    max_distance: Float = Field(
        3.0, gt=0, le=10, description="farther from the target colour (Mahalanobis units) is never the target"
    )
    likelihood_ratio: Float = Field(
        2.0, gt=0, le=1e6, description="p(c | target) / p(c | background) a target-like pixel must reach"
    )
    min_level: Float = Field(20.0, ge=0, le=255, description="minimum mean grey level of a target pixel")
    background_bins: Int = Field(48, ge=8, le=256, description="bins per chromaticity axis of the background")
    learn_rate: Float = Field(
        0.2,
        ge=0,
        le=1,
        description="weight of a confirmed detection in the learned colour (0 = off)",
    )
    max_learned_shift: Float = Field(
        0.06, ge=0, le=0.3, description="the learned mean stays this close to the nominal colour (rg units)"
    )


#: (r, g, S) per pixel, as :func:`chromaticity` returns them: float32 arrays of one shape.
Chroma = tuple[np.ndarray, np.ndarray, np.ndarray]


def chromaticity(rgb: np.ndarray) -> Chroma:
    """(r, g, S) per pixel of ``rgb[..., 3]``: chromaticity (float32) and S = R + G + B (black: 1/3, 1/3)."""
    if rgb.ndim == 3 and rgb.dtype == np.uint8:
        packed = rgb.strides[1:] == (3, 1)  # rows of packed pixels (a window of a frame): split as it is
        R, G, B = (p.astype(np.float32) for p in cv2.split(rgb if packed else np.ascontiguousarray(rgb)))
    else:
        f = np.asarray(rgb, dtype=np.float32)
        R, G, B = (np.array(f[..., i]) for i in range(3))
    s = R + G + B
    black = s <= 0
    inv: np.ndarray
    if black.any():
        inv = 1.0 / np.where(black, np.float32(3), s)
        R[black], G[black] = 1.0, 1.0
    else:
        inv = 1.0 / s
    return R * inv, G * inv, s


def _pixel_column(rgb_pixels: np.ndarray) -> np.ndarray:
    """Pixels (N, 3) as an (N, 1, 3) image for :func:`chromaticity` (uint8 kept: its fast path)."""
    a = np.asarray(rgb_pixels)
    if a.dtype != np.uint8:
        a = a.astype(np.float32)
    return np.ascontiguousarray(a.reshape(-1, 1, 3))


class SceneColour:
    """The colour tests of one frame: the target model against this scene's background (module doc)."""

    def __init__(
        self, mean: np.ndarray, cov: np.ndarray, log_ratio: np.ndarray, params: ColourParams
    ) -> None:
        self.mean = mean
        self.inv_cov = np.linalg.inv(cov)
        self._log_ratio = log_ratio  # (bins, bins): log p(target) - log p(background) per bin
        self.params = params
        self._log_tau = float(np.log(params.likelihood_ratio))
        self._distinct_bins = (log_ratio >= self._log_tau).ravel()  # the ratio test per bin

    def _scores(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(squared Mahalanobis distance to the target, log likelihood ratio, S) per pixel, float32."""
        r, g, s = chromaticity(rgb)
        f32 = np.float32
        dr, dg = r - f32(self.mean[0]), g - f32(self.mean[1])
        a, b, c = (f32(v) for v in (self.inv_cov[0, 0], 2 * self.inv_cov[0, 1], self.inv_cov[1, 1]))
        m2 = (a * dr + b * dg) * dr + c * (dg * dg)
        n = self._log_ratio.shape[0]
        ir = np.minimum(r * f32(n), f32(n - 1)).astype(np.int32)  # r, g in [0, 1]
        ig = np.minimum(g * f32(n), f32(n - 1)).astype(np.int32)
        return m2, np.take(self._log_ratio, ir * n + ig), s

    def tests(self, rgb: np.ndarray, chroma: Chroma | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(gate, distinct) bools over ``rgb[..., 3]`` (0..255, uint8 or float).

        ``gate``: within ``max_distance`` of the target colour and at least ``min_level``
        bright; ``distinct``: ``gate`` and ``p(c | target) / p(c | background) >=
        likelihood_ratio`` -- the colour alone tells the pixel from this scene's background.
        ``chroma``: ``chromaticity(rgb)`` when the caller has it already.
        """
        r, g, s = chromaticity(rgb) if chroma is None else chroma
        f32 = np.float32
        dr, dg = r - f32(self.mean[0]), g - f32(self.mean[1])
        a, b, c = (f32(v) for v in (self.inv_cov[0, 0], 2 * self.inv_cov[0, 1], self.inv_cov[1, 1]))
        m2 = (a * dr + b * dg) * dr + c * (dg * dg)
        p = self.params
        gate = (m2 <= p.max_distance**2) & (s >= 3.0 * p.min_level)
        # the likelihood ratio (the bins of ``_scores``) of every pixel, kept where the gate passes:
        # elementwise over the whole array costs less than gathering the gated pixels
        n = self._log_ratio.shape[0]
        ir = np.minimum(r * f32(n), f32(n - 1)).astype(np.int32)
        ig = np.minimum(g * f32(n), f32(n - 1)).astype(np.int32)
        ir *= n
        ir += ig
        distinct = np.take(self._distinct_bins, ir, mode="wrap")
        distinct &= gate
        return gate, distinct

    def gate(self, rgb: np.ndarray) -> np.ndarray:
        """Bool over ``rgb[..., 3]``: could be the target by colour (see :meth:`tests`)."""
        return self.tests(rgb)[0]

    def distance(self, rgb: np.ndarray) -> np.ndarray:
        """Mahalanobis distance of each colour to the target's (chromaticity units of its spread)."""
        return np.sqrt(self._scores(rgb)[0])


class TargetColour:
    """The target's chromaticity model, with the state learned from confirmed detections (see module doc)."""

    def __init__(self, rgb: tuple[int, int, int], params: ColourParams | None = None) -> None:
        self.params = params or ColourParams()
        r, g, _ = chromaticity(np.asarray([[rgb]], dtype=np.float32))
        self.nominal = np.array([float(r[0, 0]), float(g[0, 0])])
        self.reset()

    def reset(self) -> None:
        """Forget what was learned: back to the nominal colour and spread."""
        self.mean = self.nominal.copy()
        self.cov = np.eye(2) * self.params.spread**2
        self.n_learned = 0

    def learn(self, rgb_pixels: np.ndarray) -> None:
        """Move the model towards a confirmed detection's pixels (N, 3), within the configured bounds."""
        p = self.params
        if p.learn_rate <= 0 or len(rgb_pixels) < 20:
            return
        step = max(1, len(rgb_pixels) // LEARN_PIXELS)  # a couple of thousand pixels say as much as all
        self._learn_chroma(chromaticity(_pixel_column(rgb_pixels[::step])))

    def _learn_chroma(self, chroma: Chroma) -> None:
        """``learn`` from the chromaticity of the pixels it uses."""
        p = self.params
        r, g, s = chroma
        ok = (s >= 3.0 * p.min_level).ravel()
        if ok.sum() < 20:
            return
        c = np.stack([r.ravel()[ok], g.ravel()[ok]]).astype(np.float64)  # (2, N): rows r, g
        m = np.array([median(c[0]), median(c[1])])
        a = p.learn_rate
        mean = (1 - a) * self.mean + a * m
        shift = mean - self.nominal
        norm = float(np.linalg.norm(shift))
        if norm > p.max_learned_shift:
            mean = self.nominal + shift * (p.max_learned_shift / norm)
        d = c - (c.sum(axis=1) / c.shape[1])[:, None]
        cov = (1 - a) * self.cov + a * ((d @ d.T) / (c.shape[1] - 1))  # the sample covariance
        w, v = np.linalg.eigh(cov)
        w = np.clip(w, MIN_SPREAD**2, p.spread**2)
        self.mean, self.cov = mean, (v * w) @ v.T
        self.n_learned += 1

    def learn_mask(self, rgb: np.ndarray, mask: np.ndarray, chroma: Chroma | None = None) -> None:
        """``learn`` from the pixels of ``rgb`` (h, w, 3) under the bool ``mask`` (h, w).

        Only the pixels ``learn`` would use are gathered: every ``step``-th in row-major
        order, as ``learn(rgb[mask])`` takes them. ``chroma``: ``chromaticity(rgb)`` when
        the caller has it already (then ``rgb`` is not read).
        """
        idx = np.flatnonzero(mask)
        step = max(1, len(idx) // LEARN_PIXELS)
        if chroma is None:
            self.learn(np.ascontiguousarray(rgb).reshape(-1, 3)[idx[::step]])
        else:  # what ``learn`` does with those pixels
            pick = idx[::step]
            if self.params.learn_rate <= 0 or len(pick) < 20:
                return
            pick = pick[:: max(1, len(pick) // LEARN_PIXELS)]
            r, g, s = (np.ravel(c)[pick] for c in chroma)
            self._learn_chroma((r, g, s))

    def region_distance(self, rgb_pixels: np.ndarray) -> float:
        """rg distance of the median chromaticity of ``rgb_pixels`` (N, 3) to the model's mean (inf: none)."""
        return self.region_offset(rgb_pixels).distance

    def region_offset(self, rgb_pixels: np.ndarray) -> ColourOffset:
        """Where the median chromaticity of ``rgb_pixels`` (N, 3) lies from the model's mean (rg units).

        A region-level test: the median of hundreds of pixels is far steadier than
        any one of them, so it can be held much closer to the target than the
        per-pixel gate. Pixels darker than ``min_level`` are ignored; with fewer
        than 10 left every component is inf.
        """
        return self.chroma_offset(chromaticity(_pixel_column(rgb_pixels)))

    def chroma_offset(self, chroma: Chroma, mask: np.ndarray | None = None) -> ColourOffset:
        """``region_offset`` of pixels given by their chromaticity (``chromaticity``'s (r, g, S)).

        ``mask`` (bool, the shape of the arrays): only those pixels (``region_offset(rgb[mask])``).
        """
        r, g, s = chroma
        ok = s >= 3.0 * self.params.min_level
        if mask is not None:
            ok &= mask
        if int(np.count_nonzero(ok)) < 10:
            return ColourOffset(math.inf, math.inf, math.inf)
        o = np.array([median(r[ok]), median(g[ok])]) - self.mean
        u = WHITE - self.mean
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        return ColourOffset(
            distance=float(np.linalg.norm(o)),
            along=float(o @ u),
            across=float(abs(o[0] * u[1] - o[1] * u[0])),
        )

    def for_scene(self, cell_rgb: np.ndarray, support: np.ndarray | None = None) -> SceneColour:
        """The test for one frame from its cell-mean colours (gh, gw, 3) and its support-plane cells.

        ``support`` (gh, gw) bool marks the cells of the plane the block stands on: when
        there are enough of them they are the background sample, else the whole frame is.
        """
        p = self.params
        r, g, s = chromaticity(np.ascontiguousarray(cell_rgb, dtype=np.float32))
        valid = s >= 3.0 * p.min_level
        sample = valid
        if support is not None and int((valid & support).sum()) >= 50:
            sample = valid & support
        n = p.background_bins
        ir = np.minimum(np.maximum((r[sample] * n).astype(np.int64), 0), n - 1)  # (np.clip is slower)
        ig = np.minimum(np.maximum((g[sample] * n).astype(np.int64), 0), n - 1)
        counts = np.bincount(ir * n + ig, minlength=n * n).reshape(n, n).astype(np.float32)
        hist = cv2.GaussianBlur(counts, (5, 5), 1.0)
        total = max(float(hist.sum()), 1.0)
        area = 1.0 / (n * n)
        floor = 0.05 / 0.5  # 5 % of the mass spread over the chromaticity triangle (area 1/2)
        p_bg = hist / (total * area) + floor
        centres = (np.arange(n) + 0.5) / n
        dr = (centres - self.mean[0])[:, None]  # bin (i, j): r of bin i, g of bin j
        dg = (centres - self.mean[1])[None, :]
        inv = np.linalg.inv(self.cov)
        m2 = inv[0, 0] * dr * dr + (inv[0, 1] + inv[1, 0]) * dr * dg + inv[1, 1] * dg * dg
        log_pt = -0.5 * m2 - np.log(2 * np.pi * np.sqrt(np.linalg.det(self.cov)))
        log_ratio = (log_pt - np.log(p_bg)).astype(np.float32)
        return SceneColour(self.mean.copy(), self.cov.copy(), log_ratio, p)
