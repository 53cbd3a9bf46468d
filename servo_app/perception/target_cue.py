"""Which pixels of one frame may be the target: its colour against this scene, off its support.

A pixel (or cell) is *target-like* when

* its chromaticity passes the target's colour gate (:meth:`SceneColour.gate`),
  **and**
* either its colour is distinct from the scene's background (the likelihood
  ratio of :meth:`SceneColour.distinct`), or its depth puts it more than
  ``plane_tol_m`` above the support plane (the table or deck the block stands
  on; without a plane, any valid depth counts).

So a wood table a few hundredths of chromaticity from the block's pink is
removed by geometry, a block on a grey table keeps its pixels right down to
the table (its colour is distinct), and a pixel without depth (holes, IR
shadow) must be distinct by colour alone.

Coordinates: pixels of the full frame (``origin`` of a crop), depth in metres
(NaN: none), points in the camera optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.colour_model import Chroma, SceneColour
from servo_app.perception.support_plane import Plane


@dataclass(frozen=True)
class TargetCue:
    """The per-frame target test (see module docstring)."""

    colour: SceneColour
    plane: Plane | None
    plane_tol_m: float
    K: Intrinsics

    def above_support(self, z: np.ndarray, cell: int = 1, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
        """Bool (h, w): depth ``z`` of ``cell``-px cells (1: pixels) at ``origin`` lies above the support.

        False where there is no depth; True for every valid depth when no plane was found.
        """
        valid = np.isfinite(z)
        if self.plane is None:
            return valid
        with np.errstate(invalid="ignore"):
            return valid & (self.plane.grid_height(z, cell, self.K, origin) > self.plane_tol_m)

    def likely(
        self,
        rgb: np.ndarray,
        z: np.ndarray,
        cell: int = 1,
        origin: tuple[int, int] = (0, 0),
        chroma: Chroma | None = None,
    ) -> np.ndarray:
        """Bool (h, w): target-like cells or pixels; ``rgb`` (h, w, 3) 0..255, ``z`` (h, w) m or NaN.

        ``chroma``: ``chromaticity(rgb)`` when the caller has it already.
        """
        gate, distinct = self.colour.tests(rgb, chroma)
        return gate & (distinct | self.above_support(z, cell, origin))
