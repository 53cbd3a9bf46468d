"""Synthetic RGB-D frames for the perception tests, rendered by the mock camera's ray-caster.

``drivers.mock.render.BoxRenderer`` renders boxes on a plane exactly (camera
optical frame, metres); this module adds sensor-like noise (axial depth noise
growing with z^2, random dropouts, colour read noise) and builds the poses.
"""

from __future__ import annotations

import numpy as np

from drivers.mock.render import BoxRenderer, Scene, SceneBox, ScenePlane
from drivers.transforms import R_from_euler_paper, make_T
from drivers.types import DEFAULT_TARGET, BoxTarget, Frame, Intrinsics

K = Intrinsics(fx=617.2, fy=617.2, cx=318.4, cy=241.6, width=640, height=480)
TABLE_RGB = (120, 125, 118)
_RENDERERS: dict[Intrinsics, BoxRenderer] = {}


def box_pose(
    z: float,
    xy: tuple[float, float] = (0.0, 0.0),
    yaw: float = 0.3,
    tilt: tuple[float, float] = (0.0, 0.0),
    size: tuple[float, float, float] = DEFAULT_TARGET.size,
) -> np.ndarray:
    """``T_camera_object`` of a block lying on a table ``z`` m below the camera (top face toward it).

    ``yaw`` turns the block about its vertical axis, ``tilt`` (rad about camera x,
    y) tilts the table (and block) about the block's centre.
    """
    R = (
        R_from_euler_paper(tilt[0], tilt[1], 0.0)
        @ np.diag([1.0, -1.0, -1.0])
        @ R_from_euler_paper(0.0, 0.0, yaw)
    )
    return make_T(R, [xy[0], xy[1], z - size[2] / 2])


def table_under(T_camera_object: np.ndarray, size: tuple[float, float, float]) -> np.ndarray:
    """``T_camera_plane`` of the table plane through the block's bottom face (normal = object +z)."""
    T = T_camera_object.copy()
    T[:3, 3] = T_camera_object[:3, 3] - T_camera_object[:3, 2] * size[2] / 2
    return T


def render_frame(
    T_camera_object: np.ndarray,
    target: BoxTarget = DEFAULT_TARGET,
    distractors: tuple[SceneBox, ...] = (),
    *,
    table: bool = True,
    seed: int = 0,
    depth_noise: bool = True,
    intrinsics: Intrinsics = K,
) -> tuple[Frame, np.ndarray]:
    """(noisy Frame, truth target mask) of the block (box 0) on a table plus ``distractors``."""
    r = _RENDERERS.setdefault(intrinsics, BoxRenderer(intrinsics))
    plane = ScenePlane(table_under(T_camera_object, target.size), TABLE_RGB) if table else None
    out = r.render(
        Scene(boxes=(SceneBox(target.size, target.color_rgb, T_camera_object), *distractors), plane=plane)
    )
    rng = np.random.default_rng(seed)
    z = out.depth.astype(np.float64)
    if depth_noise:
        z = z + rng.standard_normal(z.shape) * (0.0005 + 0.0025 * np.nan_to_num(z) ** 2)
        z[rng.random(z.shape) < 0.002] = np.nan
    col = np.clip(out.color + rng.normal(0.0, 2.0, out.color.shape), 0, 255).astype(np.uint8)
    frame = Frame(
        color=col, depth=z.astype(np.float32), intrinsics=intrinsics, index=seed, t_host=float(seed)
    )
    return frame, out.mask(0)


def distractor_beside(
    T_camera_object: np.ndarray,
    size: tuple[float, float, float],
    rgb: tuple[int, int, int],
    offset: tuple[float, float],
    lift: float = 0.0,
    target_size: tuple[float, float, float] = DEFAULT_TARGET.size,
) -> SceneBox:
    """A box resting on the block's table (or ``lift`` m above it), ``offset`` (m) along the table axes."""
    T = table_under(T_camera_object, target_size) @ make_T(
        np.eye(3), [offset[0], offset[1], size[2] / 2 + lift]
    )
    return SceneBox(size, rgb, T)
