"""Colour helpers of the scene generator: luminance, rg-chromaticity, black-body light, random colours.

Colours are sRGB triples: 0..255 for surfaces, relative linear RGB of unit luminance
(Rec. 709 weights) for lights.
"""

from __future__ import annotations

import math

import numpy as np

_SRGB_TO_Y = np.array([0.2126, 0.7152, 0.0722])


def rg_chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(..., 2) rg-chromaticity r = R/(R+G+B), g = G/(R+G+B) of (..., 3) colours (black -> 1/3, 1/3)."""
    c = np.asarray(rgb, dtype=np.float64)
    s = c.sum(axis=-1, keepdims=True)
    out = np.where(s > 0, c[..., :2] / np.maximum(s, 1e-12), 1.0 / 3.0)
    return out


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """Relative linear RGB of a black-body light at ``kelvin`` (1000-40000 K), luminance 1.

    Tanner Helland's fit of the black-body locus in sRGB, normalised to unit luminance
    (Rec. 709 weights) so that the colour temperature does not change the brightness.
    """
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = (
        99.4708025861 * math.log(t) - 161.1195681661
        if t <= 66
        else 288.1221695283 * (t - 60) ** -0.0755148492
    )
    if t >= 66:
        b = 255.0
    elif t <= 19:
        b = 0.0
    else:
        b = 138.5177312231 * math.log(t - 10) - 305.0447927307
    rgb = np.clip(np.array([r, g, b]), 0.0, 255.0) / 255.0
    return rgb / float(_SRGB_TO_Y @ rgb)


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    """A random sRGB colour (0..255) from HSV: any hue, saturation 0.15-0.85, value 0.3-0.95."""
    import colorsys

    h, s, v = rng.uniform(0, 1), rng.uniform(0.15, 0.85), rng.uniform(0.3, 0.95)
    return np.array(colorsys.hsv_to_rgb(h, s, v)) * 255.0
