"""Seeded procedural RGB-D scenes rendered with MuJoCo: the perception benchmark's held-out world.

Every scene is drawn from one integer ``seed`` and built as its own ``mujoco.MjSpec``
(compiled in a few ms): a table plane with a procedural texture, the target block,
0-6 clutter primitives, 1-3 lights and a free camera (a world-body camera whose pose
and exact pinhole intrinsics are set per frame). Nothing here uses the estimators'
code or parameters: the truth comes from the renderer (segmentation render, the
block's pose) and the sensor effects model what a real SR300 and a real room do.

Frames (all poses are 4x4 float64, metres; ``T_a_b`` = pose of frame b in frame a):

* world: the table frame, z up, table top at z = 0; the block (or, in a no-block
  scene, the spot where it would be) rests near the origin;
* camera: the colour camera's optical frame (OpenCV: x right, y down, z forward);
  depth is "aligned" to it (same intrinsics) up to the misregistration below;
* object: the block's centre, axes along its edges (``drivers.types.BoxTarget``).

Randomised per scene (see :class:`RandomSceneParams` for the ranges):

* **family** = the table (``FAMILIES``; ``family_of(seed)`` cycles through them):
  four procedural woods (rings warped by low-frequency noise, fine streaks, knots,
  per-plank hue/brightness jitter, plank joints), ``wood_pinkish`` chosen within
  ~0.05-0.08 rg-chromaticity of the default block colour (the hard case), plain
  ``grey`` and ``white`` with mottling, and ``patterned`` (checker, stripes or tiles
  in random colours). Sometimes the table edge is in view (a floor far below).
* **block** resting on one of its faces at a random yaw (absent in a configurable
  fraction of scenes: any pose reported there is a phantom);
* **clutter**: boxes, cylinders, spheres of random sizes/colours, often including
  objects of the block's colour but of other shapes and sizes (an exact-colour
  cylinder, a smaller and a larger box, a plate, a ball), boxes of the block's size
  in other colours, sometimes touching the block, sometimes partly hiding it (a tall
  object beside it, or an overhead bar such as a cable or a gripper finger); the
  block stays >= ``min_visible`` visible (checked on segmentation renders);
* **light**: 1-3 directional or spot lights at 0.4-1.6 x nominal intensity, random
  direction, colour temperature 2700-6500 K, ambient level, shadows of the key light;
  auto-exposure compensates the light level only partly (its gain scales the lights,
  so the render saturates like a sensor), auto white balance compensates the
  illuminant only partly, then exposure drift and per-channel white-balance drift
  (+-8 %) are applied;
* **camera**: 640x480, fx = fy ~ 615-620 px, principal point a few px off centre;
  0.25-0.6 m from the block, up to 35 deg off the table normal, random roll, block
  centre anywhere in the central 70 % of the image, block fully inside the image.

Per frame, on MuJoCo's exact metric depth (``sr300_depth``): a per-scene depth scale
error (uniform in +-1 %), holes and flying pixels at depth edges, the IR projector's
shadow (``ir_shadow_mask``: an invalid band beside foreground objects on the side away
from the projector, baseline 0.03 m along camera +x), axial noise growing with z^2
(``drivers.mujoco.depth_noise``), 1/8 mm quantisation, random and dark-surface dropout,
the 0.2-1.5 m range, then a 1-2 px shift of the depth image against the colour image
(misregistration). Colour (``camera_colour``): lens blur, a linear motion blur of 1-5 px
in 30 % of the frames, shot and read noise, white-balance gains, vignetting and
exposure wander, YUY2 chroma subsampling.

Cost: a scene (texture, compile, GL upload, visibility checks) takes a few tens of ms,
each frame a few tens of ms more (one colour + depth render, one or two segmentation
renders, the sensor models); one GL context serves all scenes.

Sequences: frame 0 is a cold start; each further frame moves the camera by a
servo-like step (a few mm and ~0.5 deg, roughly constant over the sequence), the scene
is the same and re-rendered, the sensor noise is redrawn. A frame depends only on
``(seed, step)`` and the generator's parameters (same seed, same pixels, same truth),
never on the sequence length asked for or on what was rendered before.

Rendering needs a headless GL (``MUJOCO_GL=egl`` or ``osmesa``); a generator owns one
GL context, current on the thread that created it: use it from that thread only.

Modules (the names below are re-exported here; the underscored helpers stay in their module):

* ``params``: ``FAMILIES``, ``family_of``, ``has_block_for``, ``RandomSceneParams``,
  ``RandomFrame`` and the seed's random streams;
* ``colour``: ``rg_chromaticity``, ``kelvin_to_rgb``, random surface colours;
* ``textures``: ``table_texture`` and the wood, plain and patterned tiles, ``periodic_noise``;
* ``lighting``: the lights' draw; ``geometry``: rotations, look-at, ``block_corners_px``;
* ``camera_path``: intrinsics, first camera pose, servo-like trajectory;
* ``clutter``: the clutter primitives and their placement (touching, occluding);
* ``planner``: a scene's plan from its seed (pure numpy);
* ``depth_sensor``: ``sr300_depth``, ``ir_shadow_mask``, ``DepthDraw``;
* ``colour_camera``: ``camera_colour``, ``motion_blur_kernel``, ``ColourDraw``;
* ``noise_field``: ``WindowBank`` and the shared noise fields;
* ``mjscene``: the MuJoCo model and its renders; ``visibility``: the block's visible fraction;
* ``generator``: ``RandomSceneGenerator``.
"""

from servo_app.bench.random_scenes.colour import kelvin_to_rgb, rg_chromaticity
from servo_app.bench.random_scenes.colour_camera import ColourDraw, camera_colour, motion_blur_kernel
from servo_app.bench.random_scenes.depth_sensor import DepthDraw, ir_shadow_mask, sr300_depth
from servo_app.bench.random_scenes.generator import RandomSceneGenerator
from servo_app.bench.random_scenes.geometry import block_corners_px
from servo_app.bench.random_scenes.mjscene import GROUP_BLOCK, GROUP_CLUTTER, GROUP_HIDDEN, GROUP_TABLE
from servo_app.bench.random_scenes.noise_field import WindowBank
from servo_app.bench.random_scenes.params import (
    FAMILIES,
    RandomFrame,
    RandomSceneParams,
    family_of,
    has_block_for,
)
from servo_app.bench.random_scenes.textures import (
    TEXTURE_M,
    TEXTURE_PX,
    WOOD_PALETTES,
    patterned_texture,
    periodic_noise,
    plain_texture,
    table_texture,
    wood_texture,
)

__all__ = [
    "FAMILIES",
    "GROUP_BLOCK",
    "GROUP_CLUTTER",
    "GROUP_HIDDEN",
    "GROUP_TABLE",
    "TEXTURE_M",
    "TEXTURE_PX",
    "WOOD_PALETTES",
    "ColourDraw",
    "DepthDraw",
    "RandomFrame",
    "RandomSceneGenerator",
    "RandomSceneParams",
    "WindowBank",
    "block_corners_px",
    "camera_colour",
    "family_of",
    "has_block_for",
    "ir_shadow_mask",
    "kelvin_to_rgb",
    "motion_blur_kernel",
    "patterned_texture",
    "periodic_noise",
    "plain_texture",
    "rg_chromaticity",
    "sr300_depth",
    "table_texture",
    "wood_texture",
]
