"""The colour camera: its per-scene draw (white balance, exposure, vignetting, optics) and image model.

Works on the renderer's HxWx3 uint8 RGB (the radiance reaching the sensor, already
exposure-scaled and clipped at saturation) and returns the camera's uint8 RGB; pixel
coordinates are those of the image (u right, v down), gains are relative, noise levels
in 8-bit digital numbers (DN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from drivers.types import Intrinsics
from servo_app.bench.random_scenes.colour import _SRGB_TO_Y
from servo_app.bench.random_scenes.noise_field import WindowBank
from servo_app.bench.random_scenes.params import RandomSceneParams

if TYPE_CHECKING:
    from servo_app.bench.random_scenes.lighting import _Light


@dataclass(frozen=True)
class ColourDraw:
    """The colour camera's per-scene draw: gains (incl. vignetting), optics, noise levels."""

    gain_map: np.ndarray  # HxWx3 float32: auto white balance, white-balance drift, vignetting
    lens_sigma_px: float
    read_noise_dn: float
    shot_noise_dn: float
    exposure_frame_std: float


def _draw_colour(
    p: RandomSceneParams,
    rng: np.random.Generator,
    K: Intrinsics,
    level: float,
    lights: list[_Light],
    ambient: float,
) -> tuple[ColourDraw, dict, float]:
    """The colour camera's draw: partial auto white balance of the (mixed) illuminant, white
    balance drift, vignetting, lens blur; and the exposure gain (partial auto-exposure of the
    light ``level`` with an error), which the caller folds into the lights."""
    illum = sum(lt.diffuse for lt in lights) + ambient
    illum = illum / float(_SRGB_TO_Y @ illum)
    adapt = rng.uniform(*p.awb_adaptation)
    awb = illum ** (-adapt)
    wb = 1.0 + rng.uniform(-p.wb_drift, p.wb_drift, 3)
    ae = rng.uniform(*p.auto_exposure)
    exposure = level ** (-ae) * math.exp(p.exposure_std * rng.standard_normal())
    gains = (awb * wb).astype(np.float32)
    vig = rng.uniform(*p.vignetting)
    dx2 = np.square(np.arange(K.width, dtype=np.float32) - np.float32(K.cx))
    dy2 = np.square(np.arange(K.height, dtype=np.float32) - np.float32(K.cy))
    r2 = (dy2[:, None] + dx2[None, :]) * np.float32(1.0 / (K.cx**2 + K.cy**2))
    gain_map = (1.0 - np.float32(vig) * r2)[..., None] * gains[None, None, :]
    draw = ColourDraw(
        gain_map=gain_map.astype(np.float32),
        lens_sigma_px=rng.uniform(*p.lens_blur_px),
        read_noise_dn=p.read_noise_dn,
        shot_noise_dn=p.shot_noise_dn,
        exposure_frame_std=p.exposure_frame_std,
    )
    meta = {
        "awb_adaptation": round(adapt, 3),
        "wb_gains": [round(float(x), 4) for x in wb],
        "exposure_gain": round(exposure, 4),
        "channel_gains": [round(float(x), 4) for x in gains],
        "vignetting": round(vig, 3),
        "light_level": round(level, 3),
    }
    return draw, meta, exposure


def motion_blur_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """Normalised float32 kernel of a linear motion blur ``length_px`` long (>= 1 px) at ``angle_rad``."""
    n = math.ceil(length_px) | 1
    k = np.zeros((n, n), np.float32)
    c = (n - 1) / 2.0
    dx, dy = 0.5 * length_px * math.cos(angle_rad), 0.5 * length_px * math.sin(angle_rad)
    cv2.line(
        k,
        (round(4 * (c - dx)), round(4 * (c - dy))),
        (round(4 * (c + dx)), round(4 * (c + dy))),
        1.0,
        1,
        cv2.LINE_AA,
        shift=2,
    )
    s = float(k.sum())
    if s <= 0:
        k[int(c), int(c)] = 1.0
        s = 1.0
    return k / s


def camera_colour(
    rgb: np.ndarray,
    draw: ColourDraw,
    rng: np.random.Generator,
    bank: WindowBank,
    blur: tuple[float, float] | None,
) -> tuple[np.ndarray, float]:
    """Camera-processed uint8 RGB from the renderer's ``rgb`` (HxWx3 uint8); (image, exposure wander).

    ``rgb`` is the radiance reaching the sensor, already exposure-scaled and clipped at
    saturation by the renderer. In the order of a real camera: lens blur and motion blur
    ``blur`` = (length px, angle rad) or None; shot + read noise; channel gains
    (``draw.gain_map``: white balance, vignetting) x a per-frame exposure wander; YUY2
    chroma subsampling (Cr, Cb averaged over horizontal pixel pairs); 8-bit rounding.
    """
    h, w = rgb.shape[:2]
    img: np.ndarray = rgb.astype(np.float32)
    if draw.lens_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), draw.lens_sigma_px)
    if blur is not None and blur[0] >= 1.0:
        img = cv2.filter2D(img, -1, motion_blur_kernel(*blur), borderType=cv2.BORDER_REFLECT)
    sigma = img * np.float32(draw.shot_noise_dn)
    sigma += np.float32(draw.read_noise_dn**2)
    np.sqrt(sigma, out=sigma)
    sigma *= bank.sample((h, w, 3))
    img += sigma
    wander = float(np.exp(draw.exposure_frame_std * rng.standard_normal()))
    img *= draw.gain_map
    img *= np.float32(wander / 255.0)
    np.clip(img, 0.0, 1.0, out=img)
    y, cr, cb = cv2.split(cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb))
    w2 = (w // 2) * 2
    for c in (cr, cb):
        pairs = c[:, :w2].reshape(h, w2 // 2, 2)
        mean = pairs[..., 0] + pairs[..., 1]
        mean *= np.float32(0.5)
        c[:, 0:w2:2] = mean
        c[:, 1:w2:2] = mean
    rgb_out = np.asarray(cv2.cvtColor(cv2.merge([y, cr, cb]), cv2.COLOR_YCrCb2RGB), dtype=np.float32)
    rgb_out *= np.float32(255.0)
    np.clip(rgb_out, 0.0, 255.0, out=rgb_out)
    return cv2.convertScaleAbs(rgb_out), wander
