"""The scene's lights: directional or spot lights of random direction, intensity and colour temperature.

World frame (table, z up, m): a light's ``direction`` points from it toward the table,
``pos`` is where a spot light sits; ``diffuse`` is linear RGB (the camera's exposure gain
is folded in later by the planner), colour temperatures in kelvin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servo_app.bench.random_scenes.colour import kelvin_to_rgb
from servo_app.bench.random_scenes.params import RandomSceneParams


@dataclass
class _Light:
    """A light: world direction and position (m), diffuse RGB (exposure folded in), colour temperature K."""

    kind: str  # directional | spot
    direction: np.ndarray
    pos: np.ndarray
    diffuse: np.ndarray
    specular: float
    castshadow: bool
    kelvin: float
    scale: float
    cutoff_deg: float = 0.0
    exponent: float = 0.0


def _draw_lights(p: RandomSceneParams, rng: np.random.Generator) -> tuple[list[_Light], float, float, float]:
    """1-3 lights (key, fill, third), the ambient level, the light level relative to the nominal
    rig and the mean colour temperature (K, weighted by nominal intensity)."""
    n = int(rng.integers(p.lights[0], p.lights[1] + 1))
    nominal = [0.5, 0.25, 0.18]  # key, fill, third light (diffuse, at scale 1)
    shadows = rng.random() < p.shadow_probability
    out = []
    weights = []
    for i in range(n):
        el = math.radians(rng.uniform(35.0, 90.0))
        az = rng.uniform(-np.pi, np.pi)
        direction = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        kelvin = rng.uniform(*p.kelvin)
        scale = rng.uniform(*p.light_scale)
        spot = rng.random() < 0.3
        dist = rng.uniform(0.8, 1.6)
        out.append(
            _Light(
                kind="spot" if spot else "directional",
                direction=direction,
                pos=-direction * dist,
                diffuse=nominal[i] * scale * kelvin_to_rgb(kelvin) * (1.6 if spot else 1.0),
                specular=rng.uniform(0.1, 0.4) * scale,
                castshadow=shadows and i == 0,
                kelvin=kelvin,
                scale=scale,
                cutoff_deg=rng.uniform(40.0, 70.0) if spot else 0.0,
                exponent=rng.uniform(1.0, 8.0) if spot else 0.0,
            )
        )
        weights.append(nominal[i])
    ambient = rng.uniform(*p.ambient)
    # light reaching an upward face relative to the nominal rig (key 0.5 + ambient 0.25)
    level = (sum(w * lt.scale for w, lt in zip(weights, out, strict=True)) + ambient) / 0.75
    kelvin_mean = float(np.average([lt.kelvin for lt in out], weights=weights))
    return out, ambient, level, kelvin_mean
