"""The shared pre-drawn standard-normal fields that a frame's sensor noise is cut from.

Two read-only float32 fields per generator, ``_PAD`` px larger than the image each way
(rows x columns, and rows x columns x 3 for colour), drawn once from fixed seeds;
``WindowBank`` serves windows of one at offsets drawn from the frame's generator.
"""

from __future__ import annotations

import numpy as np

from drivers.mujoco.depth_noise import NormalBank
from servo_app.bench.random_scenes.params import _FIELD_SEED

_PAD = NormalBank.PAD


class WindowBank(NormalBank):
    """A ``NormalBank`` serving windows of one shared pre-drawn field at offsets from ``rng``.

    The field (standard normals, 64 px larger than the image each way) is drawn once per
    generator from a fixed seed; only the offsets come from the frame's generator, so a
    frame's noise is a function of its seed and step and costs no fresh Gaussian draws.
    """

    def __init__(self, field: np.ndarray, rng: np.random.Generator) -> None:
        super().__init__(rng)
        self.field = field

    def sample(self, shape: tuple[int, ...]) -> np.ndarray:
        """A read-only (H, W[, C]) window of standard normals (float32); C as the field's."""
        h, w = shape[0], shape[1]
        dy, dx = (int(v) for v in self._rng.integers(0, _PAD + 1, size=2))
        return self.field[dy : dy + h, dx : dx + w]


def _noise_fields(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The read-only fields for a ``width`` x ``height`` image: (H+PAD, W+PAD) and (H+PAD, W+PAD, 3)."""
    field = np.random.default_rng(_FIELD_SEED).standard_normal(
        (height + _PAD, width + _PAD), dtype=np.float32
    )
    field.setflags(write=False)
    field3 = np.random.default_rng(_FIELD_SEED + 1).standard_normal(
        (height + _PAD, width + _PAD, 3), dtype=np.float32
    )
    field3.setflags(write=False)
    return field, field3
