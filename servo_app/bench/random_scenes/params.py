"""What a random scene is drawn from and what a frame returns.

Holds the table families (``FAMILIES``, ``family_of``), which seeds have the block
(``has_block_for``), the generator's randomisation ranges (``RandomSceneParams``: SI
units, pixels, 8-bit digital numbers), the rendered frame and its truth
(``RandomFrame``: poses 4x4 float64 in metres, camera = OpenCV optical frame) and the
entropy words of a seed's independent random streams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.mujoco.depth_noise import DepthNoiseParams
from drivers.types import Frame

#: Table families, in the order ``family_of`` cycles through them.
FAMILIES: tuple[str, ...] = (
    "wood_brown",
    "wood_red_brown",
    "wood_pinkish",
    "wood_light",
    "grey",
    "white",
    "patterned",
)


# independent random streams of one seed (numpy SeedSequence entropy words)
_SCENE, _TEXTURE, _TRAJECTORY, _NOISE = 0x5CE9E, 0x7E87, 0x7A1EC, 0x9015E
_FIELD_SEED = 0xF1E1D


def family_of(seed: int) -> str:
    """The table family of scene ``seed`` (the families take turns: seed mod 7)."""
    return FAMILIES[int(seed) % len(FAMILIES)]


def has_block_for(seed: int, no_block_fraction: float) -> bool:
    """Whether scene ``seed`` contains the block.

    A low-discrepancy (golden-ratio) draw: any run of consecutive seeds, or of the seeds
    of one family, has very nearly ``no_block_fraction`` scenes without it.
    """
    if no_block_fraction <= 0:
        return True
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    return (int(seed) * golden + 0.5) % 1.0 >= no_block_fraction


@dataclass(frozen=True)
class RandomSceneParams:
    """Ranges of everything the generator randomises (SI units, pixels, 8-bit digital numbers).

    Defaults are the benchmark's; tests may shrink them. ``(a, b)`` pairs are uniform ranges.
    """

    width: int = 640
    height: int = 480
    fx_px: tuple[float, float] = (615.0, 620.0)  # fx; fy = fx (1 +- 0.2 %)
    principal_offset_px: float = 4.0  # cx, cy within this of the image centre
    distance_m: tuple[float, float] = (0.25, 0.6)  # camera to block centre
    max_tilt_deg: float = 35.0  # viewing direction off the table normal
    central_fraction: float = 0.7  # block centre inside the central part of the image
    border_px: int = 4  # block corners at least this far inside the image
    min_visible: float = 0.85  # visible fraction of the block's silhouette (block frames)
    no_block_fraction: float = 0.1  # scenes without the block (``has_block_for``)
    max_clutter: int = 6
    similar_probability: float = 0.6  # a scene has 1-2 objects of the block's colour
    touching_probability: float = 0.25  # one clutter object touches the block
    occluder_probability: float = 0.25  # one clutter object partly hides the block
    table_edge_probability: float = 0.15
    lights: tuple[int, int] = (1, 3)
    light_scale: tuple[float, float] = (0.4, 1.6)  # x nominal intensity
    kelvin: tuple[float, float] = (2700.0, 6500.0)
    ambient: tuple[float, float] = (0.12, 0.35)
    shadow_probability: float = 0.75  # the key light casts shadows
    awb_adaptation: tuple[float, float] = (0.6, 0.95)  # fraction of the illuminant the camera's AWB removes
    auto_exposure: tuple[float, float] = (0.6, 0.95)  # fraction of the light level auto-exposure removes
    wb_drift: float = 0.08  # per-channel white-balance gain error, uniform +-
    exposure_std: float = 0.08  # per-scene exposure gain error (log-normal std)
    exposure_frame_std: float = 0.02  # per-frame exposure wander
    vignetting: tuple[float, float] = (0.0, 0.2)  # brightness loss at the image corner
    lens_blur_px: tuple[float, float] = (0.35, 0.8)  # Gaussian sigma of the optics
    read_noise_dn: float = 2.0
    shot_noise_dn: float = 0.12  # variance per DN of signal
    blur_fraction: float = 0.3  # frames with motion blur
    blur_max_px: float = 5.0  # motion blur length in those frames, uniform 1 px..this
    step_mm: tuple[float, float] = (2.0, 6.0)  # camera translation per frame in a sequence
    step_deg: float = 0.5  # camera rotation per frame in a sequence
    fps: float = 30.0  # Frame.t_host = step / fps
    visibility_horizon: int = 4  # steps of a sequence whose visibility is checked at build time
    # axial noise, quantisation, range and the depth-edge threshold (its dropout/dilation: see below)
    depth_noise: DepthNoiseParams = field(default_factory=lambda: DepthNoiseParams(edge_threshold=0.01))
    depth_noise_scale: tuple[float, float] = (0.8, 1.6)  # x the axial noise of ``depth_noise``
    depth_scale_error: float = 0.01  # per-scene depth scale error, uniform +-
    ir_baseline_m: float = 0.03  # projector to depth camera, along camera +x
    misregistration_px: tuple[int, int] = (1, 2)  # depth image shift against colour (Chebyshev length)
    edge_holes: tuple[float, float] = (0.45, 0.75)  # fraction of the depth-edge band that is NaN
    flying: tuple[float, float] = (0.15, 0.35)  # fraction of the band with a depth between fg and bg
    dropout: tuple[float, float] = (0.001, 0.006)  # random invalid pixels
    dark_dropout: float = 0.6  # invalid probability of a black surface (falls to 0 at 12 % grey level)


@dataclass(frozen=True)
class RandomFrame:
    """One rendered frame of a random scene and its truth.

    Attributes:
        frame: colour (HxWx3 uint8 RGB) + depth (HxW float32 m, NaN invalid) + intrinsics;
            ``index`` = step, ``t_host`` = step / fps (s).
        T_camera_object: true block pose in the colour camera's optical frame (4x4, m);
            None in a no-block scene.
        mask: HxW bool, the block's visible pixels in the colour image (segmentation render).
        family: the table family.
        seed: the scene's seed (with ``step``, everything is a function of it).
        sequence: label of the sequence (the caller's numbering; default the seed).
        step: 0 for the cold-start frame, k for the k-th servo step after it.
        meta: what else a benchmark may want to know (JSON-friendly): ``has_block``,
            ``visible_fraction``, ``occluded``, ``depth_scale_error``, ``misregistration_px``
            (dx, dy: depth pixel (u, v) shows the point at colour pixel (u - dx, v - dy)),
            ``motion_blur_px``, ``lights``, ``clutter``, artefact pixel counts, ...
    """

    frame: Frame
    T_camera_object: np.ndarray | None
    mask: np.ndarray
    family: str
    seed: int
    sequence: int
    step: int
    meta: dict[str, Any]
