"""Synthetic frames of blocks with exact ground truth (for tests and benchmarks).

A tiny ray caster (``wireframe.raycast_box``) renders Lambert-shaded blocks on
a textured table with optional similar-colour distractors, lighting changes
(gain, light direction, colour tint) and sensor noise. It needs neither
MuJoCo nor a GPU, so the planar/HSV/stereo estimators can be tested anywhere;
the MuJoCo world is the second, independent data source.

Frames: camera optical frame (OpenCV), metres, colour RGB uint8, depth float32
metres with NaN off-object only where nothing was rendered (the table is at a
finite depth when ``table_depth`` is given).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.types import BoxTarget, Frame, Intrinsics
from servo_app.perception.wireframe import (
    FACE_NORMALS,
    Z_MIN,
    box_corners,
    project,
    raycast_box,
    transform_points,
)


@dataclass(frozen=True)
class Lighting:
    """Scene lighting: directional light (camera frame, pointing *from* the light) + ambient.

    ``gain`` scales all radiance (exposure / lamp power), ``tint`` multiplies
    R, G, B (colour temperature).
    """

    direction: tuple[float, float, float] = (0.5, 0.7, 0.5)
    ambient: float = 0.45
    diffuse: float = 0.55
    gain: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class SceneBox:
    """One block in the scene: pose in the camera frame, size (m) and sRGB albedo."""

    T_camera_object: np.ndarray
    size: tuple[float, float, float]
    color_rgb: tuple[int, int, int]


@dataclass
class RenderedScene:
    """A rendered frame and its truth: per-box masks (visible pixels) and depths."""

    frame: Frame
    masks: list[np.ndarray] = field(default_factory=list)
    depth_boxes: np.ndarray | None = None


def _face_shading(T_camera_object: np.ndarray, lighting: Lighting) -> np.ndarray:
    """Lambert factor per face (6,) for a light direction given in the camera frame."""
    light = -np.asarray(lighting.direction, dtype=np.float64)
    light /= np.linalg.norm(light)
    n_c = FACE_NORMALS @ T_camera_object[:3, :3].T
    return lighting.ambient + lighting.diffuse * np.clip(n_c @ light, 0.0, None)


def table_texture(height: int, width: int, rng: np.random.Generator, base=(150, 140, 125)) -> np.ndarray:
    """Low-frequency wood-like background, HxWx3 float32 in [0, 255]."""
    small = rng.normal(0.0, 1.0, size=(max(height // 16, 2), max(width // 16, 2), 1)).astype(np.float32)
    smooth = cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)[..., None]
    grain = np.sin(np.linspace(0, 40 * np.pi, width, dtype=np.float32))[None, :, None] * 5.0
    tone = np.asarray(base, np.float32) / max(base)
    return np.clip(np.asarray(base, np.float32) + (14.0 * smooth + grain) * tone, 0, 255)


def render_scene(
    intrinsics: Intrinsics,
    boxes: list[SceneBox],
    *,
    lighting: Lighting | None = None,
    rng: np.random.Generator | None = None,
    noise_std: float = 2.0,
    supersample: int = 3,
    background: np.ndarray | None = None,
    index: int = 0,
) -> RenderedScene:
    """Render boxes (the first is the target) over a background, anti-aliased by supersampling.

    Returns the frame (colour only, ``depth=None``) plus, per box, the truth mask
    of its *visible* pixels (pixel centre on the box and not occluded) and the
    combined z-depth of all boxes (NaN elsewhere).
    """
    lighting = lighting or Lighting()
    rng = rng or np.random.default_rng(0)
    H, W = intrinsics.height, intrinsics.width
    ss = max(int(supersample), 1)
    bg = background if background is not None else table_texture(H, W, rng)
    img = bg.astype(np.float32).copy()
    owner_full = np.full((H, W), -1, dtype=np.int16)
    z_full = np.full((H, W), np.inf, dtype=np.float32)
    roi = _union_roi(intrinsics, boxes)
    if roi is not None:
        x0, y0, x1, y1 = roi
        crop = Intrinsics(
            fx=intrinsics.fx,
            fy=intrinsics.fy,
            cx=intrinsics.cx - x0,
            cy=intrinsics.cy - y0,
            width=x1 - x0,
            height=y1 - y0,
        )
        size_ss = (crop.width * ss, crop.height * ss)
        sub = cv2.resize(img[y0:y1, x0:x1], size_ss, interpolation=cv2.INTER_NEAREST)
        zbuf = np.full(sub.shape[:2], np.inf, dtype=np.float32)
        owner = np.full(sub.shape[:2], -1, dtype=np.int16)
        tint = np.asarray(lighting.tint, np.float32)
        for k, box in enumerate(boxes):
            depth, face = raycast_box(box.T_camera_object, box.size, crop, supersample=ss)
            hit = np.isfinite(depth) & (depth < zbuf)
            if not hit.any():
                continue
            shade = _face_shading(box.T_camera_object, lighting).astype(np.float32)
            colour = np.asarray(box.color_rgb, np.float32) * tint
            sub[hit] = shade[face[hit]][:, None] * colour[None, :]
            zbuf[hit] = depth[hit]
            owner[hit] = k
        img[y0:y1, x0:x1] = cv2.resize(sub, (crop.width, crop.height), interpolation=cv2.INTER_AREA)
        c = ss // 2  # truth at pixel centres: the centre sub-sample of each ss x ss block
        owner_full[y0:y1, x0:x1] = owner[c::ss, c::ss]
        z_full[y0:y1, x0:x1] = zbuf[c::ss, c::ss]
    img *= lighting.gain
    if noise_std > 0:
        img = img + rng.normal(0.0, noise_std, size=img.shape).astype(np.float32)
    color = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    owner_c, z_c = owner_full, z_full
    masks = [owner_c == k for k in range(len(boxes))]
    depth_boxes = np.where(np.isfinite(z_c), z_c, np.nan).astype(np.float32)
    frame = Frame(color=color, depth=None, intrinsics=intrinsics, index=index, t_host=0.0)
    return RenderedScene(frame=frame, masks=masks, depth_boxes=depth_boxes)


def _union_roi(intrinsics: Intrinsics, boxes: list[SceneBox]) -> tuple[int, int, int, int] | None:
    """Pixel bounding box (x0, y0, x1, y1) of all boxes in front of the camera, clipped."""
    pts = []
    for box in boxes:
        c = transform_points(box.T_camera_object, box_corners(box.size))
        if np.all(c[:, 2] > Z_MIN):
            pts.append(project(intrinsics.K, c))
    if not pts:
        return None
    p = np.concatenate(pts)
    x0 = int(np.clip(np.floor(p[:, 0].min()) - 2, 0, intrinsics.width))
    x1 = int(np.clip(np.ceil(p[:, 0].max()) + 3, 0, intrinsics.width))
    y0 = int(np.clip(np.floor(p[:, 1].min()) - 2, 0, intrinsics.height))
    y1 = int(np.clip(np.ceil(p[:, 1].max()) + 3, 0, intrinsics.height))
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def look_at_box_pose(
    distance: float,
    rng: np.random.Generator,
    max_tilt_deg: float = 50.0,
    max_offset: float = 0.04,
) -> np.ndarray:
    """A random ``T_camera_object`` with the block ~``distance`` m in front of the camera.

    The block's top (+z) is tilted at most ``max_tilt_deg`` from facing the
    camera and spun freely about its own z; its centre is offset laterally by
    up to ``max_offset`` m.
    """
    from scipy.spatial.transform import Rotation

    # object +z towards the camera (camera -z), then tilt and spin
    R_face = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    tilt_axis = rng.normal(size=3)
    tilt_axis[2] = 0.0
    tilt_axis /= np.linalg.norm(tilt_axis)
    tilt = np.deg2rad(rng.uniform(10.0, max_tilt_deg))
    R = Rotation.from_rotvec(tilt * tilt_axis).as_matrix() @ R_face
    R = R @ Rotation.from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [rng.uniform(-max_offset, max_offset), rng.uniform(-max_offset, max_offset), distance]
    return T


def target_scene(
    intrinsics: Intrinsics,
    T_camera_object: np.ndarray,
    target: BoxTarget,
    *,
    distractors: list[SceneBox] | None = None,
    lighting: Lighting | None = None,
    seed: int = 0,
    noise_std: float = 2.0,
) -> RenderedScene:
    """The target block (first box) plus distractors, rendered with ``render_scene``."""
    boxes = [SceneBox(T_camera_object, target.size, target.color_rgb), *(distractors or [])]
    return render_scene(
        intrinsics, boxes, lighting=lighting, rng=np.random.default_rng(seed), noise_std=noise_std
    )
