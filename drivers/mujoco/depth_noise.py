"""Sensor noise of the simulated cameras: depth (SR300-like) and colour.

Depth model (applied to MuJoCo's metric z-depth, metres, in this order):

1. **Axial noise**: additive Gaussian with std ``sigma(z) = sigma_0 + k * z**2``
   (structured-light sensors' error grows with the square of the distance;
   defaults 0.5 mm + 2.5e-3 /m * z^2 give ~1.1 mm at 0.5 m, 3 mm at 1 m,
   6.1 mm at 1.5 m, in line with the SR300's published ~1 % at 0.5-1 m).
2. **Quantisation** to the depth unit (SR300 Z16 unit: 1/8 mm = 0.000125 m).
3. **Depth edges** invalid: a pixel whose true depth differs from any
   4-neighbour by more than ``edge_threshold`` (m) is NaN, and the invalid
   band is widened by ``edge_dilate_px`` pixels (mimics the projector/camera
   occlusion shadows and flying pixels of a real sensor).
4. **Dropout**: a fraction ``dropout`` of random pixels is NaN.
5. **Range**: depth outside ``[min_range, max_range]`` (SR300: 0.2-1.5 m) is NaN.

Edges and range are evaluated on the noise-free depth, so the masks are
deterministic given the scene. Colour model: a per-frame exposure gain
``N(1, exposure_std)`` (auto-exposure wander), then additive Gaussian read
noise ``N(0, read_noise)`` (in 8-bit digital numbers), clipped to 0..255.

Every random draw comes from the ``numpy.random.Generator`` passed in, which
the simulator seeds per camera from ``WorldParams.seed``: same seed, same noise.
For speed, per-pixel Gaussian fields are windows at random offsets into a
``NormalBank`` (a pre-drawn field 64 px larger than the image in each
direction): i.i.d. within a frame, ~10x cheaper than fresh draws per frame.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
from pydantic import Field

from drivers.device import BackendParams

#: SR300 depth unit (m): librealsense's default depth scale for the SR300.
SR300_DEPTH_UNIT = 0.000125


class DepthNoiseParams(BackendParams):
    """Depth noise of an RGB-D camera (metres)."""

    enabled: bool = Field(True, description="apply the noise model; False = exact metric depth (m)")
    sigma_0: float = Field(0.0005, ge=0, description="distance-independent axial noise std (m)")
    sigma_k: float = Field(0.0025, ge=0, description="axial noise std growth: sigma = sigma_0 + k z^2 (1/m)")
    unit: float = Field(SR300_DEPTH_UNIT, ge=0, description="quantisation step (m); 0 = none")
    edge_threshold: float = Field(
        0.02, gt=0, description="neighbour depth jump (m) above which a pixel is invalid"
    )
    edge_dilate_px: int = Field(1, ge=0, description="widen the invalid band at edges by this many px")
    dropout: float = Field(0.002, ge=0, le=1, description="fraction of random invalid pixels")
    min_range: float = Field(0.2, ge=0, description="nearest valid depth (m)")
    max_range: float = Field(1.5, gt=0, description="farthest valid depth (m)")


class ColorNoiseParams(BackendParams):
    """Colour noise of a camera (8-bit digital numbers)."""

    enabled: bool = Field(True, description="apply colour noise; False = exact rendered colour")
    read_noise: float = Field(2.0, ge=0, description="additive Gaussian noise std (DN, 0..255 scale)")
    exposure_std: float = Field(0.02, ge=0, description="per-frame exposure gain std (fraction of 1)")


class NormalBank:
    """Pre-drawn noise fields served as windows at random offsets (one field per shape).

    ``sample(shape)``: standard normals (float32). ``color_offsets(shape, sigma)``:
    the same idea for 8-bit read noise, as saturating (add, subtract) uint8 pairs.
    """

    PAD = 64

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._fields: dict[tuple[int, ...], np.ndarray] = {}
        self._color: dict[tuple[tuple[int, ...], float], tuple[np.ndarray, np.ndarray]] = {}

    def _offset(self) -> tuple[int, int]:
        dy, dx = self._rng.integers(0, self.PAD + 1, size=2)
        return int(dy), int(dx)

    def _field(self, shape: tuple[int, ...]) -> np.ndarray:
        field = self._fields.get(shape)
        if field is None:
            big = (shape[0] + self.PAD, shape[1] + self.PAD, *shape[2:])
            field = self._rng.standard_normal(big, dtype=np.float32)
            field.setflags(write=False)
            self._fields[shape] = field
        return field

    def sample(self, shape: tuple[int, ...]) -> np.ndarray:
        """A read-only ``shape`` (H, W[, C]) window of standard normals (float32)."""
        field = self._field(shape)
        dy, dx = self._offset()
        return field[dy : dy + shape[0], dx : dx + shape[1]]

    def color_offsets(self, shape: tuple[int, ...], sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """(add, subtract) uint8 windows whose difference is ``round(sigma * N(0, 1))``."""
        key = (shape, float(sigma))
        pair = self._color.get(key)
        if pair is None:
            q = np.clip(np.rint(self._field(shape) * np.float32(sigma)), -255, 255).astype(np.int16)
            pair = (np.maximum(q, 0).astype(np.uint8), np.maximum(-q, 0).astype(np.uint8))
            self._color[key] = pair
        dy, dx = self._offset()
        h, w = shape[0], shape[1]
        return (
            np.ascontiguousarray(pair[0][dy : dy + h, dx : dx + w]),
            np.ascontiguousarray(pair[1][dy : dy + h, dx : dx + w]),
        )


def edge_mask(depth: np.ndarray, threshold: float, dilate_px: int = 0) -> np.ndarray:
    """Boolean HxW mask of pixels at a depth discontinuity (> ``threshold`` m to a 4-neighbour)."""
    z = np.asarray(depth, dtype=np.float32)
    mask = np.zeros(z.shape, dtype=bool)
    dy = np.abs(np.diff(z, axis=0)) > threshold
    dx = np.abs(np.diff(z, axis=1)) > threshold
    mask[1:, :] |= dy
    mask[:-1, :] |= dy
    mask[:, 1:] |= dx
    mask[:, :-1] |= dx
    for _ in range(dilate_px):
        grown = mask.copy()
        grown[1:, :] |= mask[:-1, :]
        grown[:-1, :] |= mask[1:, :]
        grown[:, 1:] |= mask[:, :-1]
        grown[:, :-1] |= mask[:, 1:]
        mask = grown
    return mask


def apply_depth_noise(
    depth: np.ndarray, p: DepthNoiseParams, rng: np.random.Generator, bank: NormalBank | None = None
) -> np.ndarray:
    """Noisy float32 depth (m, NaN invalid) from exact metric depth ``depth`` (HxW, m).

    With ``p.enabled`` False only the range limits are applied. ``bank``
    (optional) supplies the Gaussian field; otherwise it is drawn from ``rng``.
    """
    z = np.asarray(depth, dtype=np.float32)
    invalid = ~((z >= p.min_range) & (z <= p.max_range))  # NaN compares False -> invalid
    if not p.enabled:
        out = z.copy()
        out[invalid] = np.nan
        return out
    normals = bank.sample(z.shape) if bank is not None else rng.standard_normal(z.shape, dtype=np.float32)
    out = np.square(z)
    out *= np.float32(p.sigma_k)
    out += np.float32(p.sigma_0)
    out *= normals
    out += z
    if p.unit > 0:
        out *= np.float32(1.0 / p.unit)
        np.rint(out, out=out)
        out *= np.float32(p.unit)
    invalid |= edge_mask(z, p.edge_threshold, p.edge_dilate_px)
    if p.dropout > 0:
        if bank is not None:
            threshold = NormalDist().inv_cdf(1.0 - p.dropout) if p.dropout < 1 else -np.inf
            invalid |= bank.sample(z.shape) > threshold
        else:
            invalid |= rng.random(z.shape, dtype=np.float32) < p.dropout
    out[invalid] = np.nan
    return out


def apply_color_noise(
    image: np.ndarray, p: ColorNoiseParams, rng: np.random.Generator, bank: NormalBank | None = None
) -> np.ndarray:
    """Noisy uint8 image (HxWx3 or HxW) from a rendered one; unchanged when disabled."""
    if not p.enabled or (p.read_noise == 0 and p.exposure_std == 0):
        return image
    import cv2

    out = np.ascontiguousarray(image)
    if p.exposure_std > 0:
        gain = max(0.0, 1.0 + p.exposure_std * float(rng.standard_normal()))
        out = cv2.convertScaleAbs(out, alpha=gain, beta=0.0)
    if p.read_noise > 0:
        if bank is not None:
            add, sub = bank.color_offsets(tuple(out.shape), p.read_noise)
            out = cv2.subtract(cv2.add(out, add), sub)
        else:
            noisy = out.astype(np.float32) + np.float32(p.read_noise) * rng.standard_normal(
                out.shape, dtype=np.float32
            )
            out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return out
