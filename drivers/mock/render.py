"""Exact ray-cast renderer of boxes on a plane, for the mock RGB-D camera.

Every pixel centre ``(u, v)`` (OpenCV convention: integer coordinates are
pixel centres, the same as ``Intrinsics.project``) casts the ray
``d = ((u - cx) / fx, (v - cy) / fy, 1)`` from the camera origin, in the
camera optical frame. Because ``d_z = 1`` the ray parameter at a hit *is* the
z-depth in metres. Boxes are intersected with the slab method in their own
frame, the plane analytically; a z-buffer keeps the nearest hit. No
distortion, no anti-aliasing: a pixel belongs to the nearest surface its
centre ray hits, so silhouettes are exact at pixel centres.

Shading is Lambertian with one directional light fixed in the camera frame
plus ambient: ``shade(n) = ambient + (1 - ambient) * max(0, n . l)`` where
``n`` is the unit outward normal (camera frame) and ``l`` the unit direction
towards the light; a surface's pixel colour is ``round(color * shade(n))``.
Box faces have different normals, so they come out in distinguishable
shades of the same hue.

Box face ids: ``2 * axis + (1 if the face is on the + side else 0)``, axis
0/1/2 = object x/y/z; e.g. face 5 is the object's +z ("top") face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.types import Intrinsics

RGB = tuple[int, int, int]

#: Default direction towards the light, camera frame: up-left, behind the camera.
DEFAULT_LIGHT_DIR = (-0.3, -0.5, -1.0)
DEFAULT_AMBIENT = 0.35

#: ``labels`` values of pixels hitting nothing / the plane; box ``i`` is ``FIRST_BOX_LABEL + i``.
LABEL_NONE = -1
LABEL_PLANE = 0
FIRST_BOX_LABEL = 1


@dataclass(frozen=True)
class SceneBox:
    """A box of full edge lengths ``size`` (m) with its centre frame at ``T_camera_box``."""

    size: tuple[float, float, float]
    color: RGB
    T_camera_box: np.ndarray


@dataclass(frozen=True)
class ScenePlane:
    """The plane z = 0 of ``T_camera_plane`` (normal = its +z axis).

    ``extent`` = full lengths (m) along plane x and y centred on the frame
    origin; ``None`` = infinite.
    """

    T_camera_plane: np.ndarray
    color: RGB
    extent: tuple[float, float] | None = None


@dataclass(frozen=True)
class Scene:
    """What the camera sees: boxes (index 0 is the target), an optional plane, a background colour."""

    boxes: tuple[SceneBox, ...]
    plane: ScenePlane | None = None
    background: RGB = (40, 40, 40)


@dataclass(frozen=True)
class Render:
    """Noise-free render.

    Attributes:
        color: ``H x W x 3`` uint8 RGB.
        depth: ``H x W`` float32 z-depth (m); NaN where no surface is hit.
        labels: ``H x W`` int16: ``LABEL_NONE``, ``LABEL_PLANE`` or ``FIRST_BOX_LABEL + i``.
        face: ``H x W`` int8 box face id at box pixels, -1 elsewhere.
    """

    color: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    face: np.ndarray

    def mask(self, box: int = 0) -> np.ndarray:
        """Boolean mask of the visible pixels of box ``box``."""
        return self.labels == FIRST_BOX_LABEL + box


def shade_color(color: RGB, normal: np.ndarray, light_dir: np.ndarray, ambient: float) -> np.ndarray:
    """``round(color * shade(normal))`` as uint8 (see module doc); vectors in the camera frame."""
    n = np.asarray(normal, dtype=np.float64)
    l_hat = np.asarray(light_dir, dtype=np.float64)
    cos_incidence = float(n @ l_hat) / (np.linalg.norm(n) * np.linalg.norm(l_hat))
    s = ambient + (1.0 - ambient) * max(0.0, float(cos_incidence))
    return np.clip(np.rint(np.asarray(color, dtype=np.float64) * s), 0, 255).astype(np.uint8)


class BoxRenderer:
    """Ray-caster for one set of intrinsics (rays precomputed once)."""

    def __init__(
        self,
        intrinsics: Intrinsics,
        light_dir: tuple[float, float, float] = DEFAULT_LIGHT_DIR,
        ambient: float = DEFAULT_AMBIENT,
    ) -> None:
        if intrinsics.model != "none" and any(c != 0 for c in intrinsics.coeffs):
            raise ValueError("BoxRenderer renders undistorted images; use intrinsics with model 'none'")
        if not 0.0 <= ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {ambient}")
        ld = np.asarray(light_dir, dtype=np.float64)
        if ld.shape != (3,) or not np.all(np.isfinite(ld)) or np.linalg.norm(ld) == 0:
            raise ValueError(f"light_dir must be a non-zero 3-vector, got {light_dir}")
        self.intrinsics = intrinsics
        self.light_dir = ld / np.linalg.norm(ld)
        self.ambient = float(ambient)
        k = intrinsics
        # Ray direction components per column / row (d_z = 1).
        self._x = ((np.arange(k.width) - k.cx) / k.fx).astype(np.float64)
        self._y = ((np.arange(k.height) - k.cy) / k.fy).astype(np.float64)

    def shade(self, color: RGB, normal_camera: np.ndarray) -> np.ndarray:
        """Pixel colour (uint8 RGB) of a surface of ``color`` with outward normal ``normal_camera``."""
        return shade_color(color, normal_camera, self.light_dir, self.ambient)

    # -- rendering -----------------------------------------------------------
    def render(self, scene: Scene) -> Render:
        """Render ``scene`` (poses in the camera optical frame, metres)."""
        k = self.intrinsics
        h, w = k.height, k.width
        zbuf = np.full((h, w), np.inf)
        # palette index: 0 background, 1 plane, 2 + 6 * i + face for box i
        pal_idx = np.zeros((h, w), dtype=np.int16)
        palette = [np.asarray(scene.background, dtype=np.uint8)]
        palette.append(np.zeros(3, dtype=np.uint8))
        if scene.plane is not None:
            palette[1] = self._render_plane(scene.plane, zbuf, pal_idx)
        for i, box in enumerate(scene.boxes):
            palette.extend(self._render_box(box, 2 + 6 * i, zbuf, pal_idx))
        color = np.stack(palette)[pal_idx]
        depth = np.where(np.isfinite(zbuf), zbuf, np.nan).astype(np.float32)
        labels = np.full((h, w), LABEL_NONE, dtype=np.int16)
        labels[pal_idx == 1] = LABEL_PLANE
        boxes = pal_idx >= 2
        labels[boxes] = FIRST_BOX_LABEL + (pal_idx[boxes] - 2) // 6
        face = np.full((h, w), -1, dtype=np.int8)
        face[boxes] = (pal_idx[boxes] - 2) % 6
        return Render(color=color, depth=depth, labels=labels, face=face)

    def _render_plane(self, plane: ScenePlane, zbuf: np.ndarray, pal_idx: np.ndarray) -> np.ndarray:
        T = np.asarray(plane.T_camera_plane, dtype=np.float64)
        n, p0 = T[:3, 2], T[:3, 3]
        x, y = self._x[None, :], self._y[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float(n @ p0) / (n[0] * x + n[1] * y + n[2])
        hit = t > 0
        if plane.extent is not None:
            ex, ey = plane.extent
            ax, ay = T[:3, 0], T[:3, 1]
            # in-plane coordinates of the hit point t * d relative to p0
            a = t * (ax[0] * x + ax[1] * y + ax[2]) - ax @ p0
            b = t * (ay[0] * x + ay[1] * y + ay[2]) - ay @ p0
            hit &= (np.abs(a) <= ex / 2) & (np.abs(b) <= ey / 2)
        hit &= t < zbuf
        zbuf[hit] = t[hit]
        pal_idx[hit] = 1
        # normal facing the camera (the camera sits at the origin)
        n_vis = n if n @ p0 < 0 else -n
        return self.shade(plane.color, n_vis)

    def _box_roi(self, box: SceneBox) -> tuple[slice, slice] | None:
        """Image rows/cols that can contain the box, or None if it is entirely behind the camera."""
        k = self.intrinsics
        T = np.asarray(box.T_camera_box, dtype=np.float64)
        half = np.asarray(box.size, dtype=np.float64) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        pts = (signs * half) @ T[:3, :3].T + T[:3, 3]
        z = pts[:, 2]
        if np.all(z <= 0):
            return None
        if np.any(z <= 1e-6):  # straddles the camera plane: no finite bounding box
            return slice(0, k.height), slice(0, k.width)
        uv = k.project(pts)
        c0 = int(np.clip(np.floor(uv[:, 0].min()) - 1, 0, k.width))
        c1 = int(np.clip(np.ceil(uv[:, 0].max()) + 2, 0, k.width))
        r0 = int(np.clip(np.floor(uv[:, 1].min()) - 1, 0, k.height))
        r1 = int(np.clip(np.ceil(uv[:, 1].max()) + 2, 0, k.height))
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _render_box(
        self, box: SceneBox, pal0: int, zbuf: np.ndarray, pal_idx: np.ndarray
    ) -> list[np.ndarray]:
        """Z-buffer one box into ``zbuf``/``pal_idx``; return its 6 face colours (face-id order)."""
        T = np.asarray(box.T_camera_box, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        face_colors = [self.shade(box.color, R[:, f // 2] * (1.0 if f % 2 else -1.0)) for f in range(6)]
        roi = self._box_roi(box)
        if roi is None:
            return face_colors
        rows, cols = roi
        x, y = self._x[cols][None, :], self._y[rows][:, None]
        half = np.asarray(box.size, dtype=np.float64) / 2
        o = -R.T @ t  # camera origin in the box frame
        near = np.full((y.shape[0], x.shape[1]), -np.inf)
        far = np.full_like(near, np.inf)
        axis = np.zeros(near.shape, dtype=np.int16)
        d_all = []
        with np.errstate(divide="ignore", invalid="ignore"):
            for a in range(3):
                d = R[0, a] * x + R[1, a] * y + R[2, a]  # ray direction, box frame, component a
                d_all.append(d)
                inv = 1.0 / d
                t1 = (-half[a] - o[a]) * inv
                t2 = (half[a] - o[a]) * inv
                tn = np.fmin(t1, t2)
                tf = np.fmax(t1, t2)
                better = tn > near
                near = np.where(better, tn, near)
                axis[better] = a
                far = np.fmin(far, tf)
        z_roi = zbuf[rows, cols]
        hit = (near <= far) & (near > 0) & (near < z_roi)
        # entry face: on the - side of the axis if the ray travels towards +
        d_axis = np.choose(axis, d_all)
        face = 2 * axis + (d_axis < 0)
        z_roi[hit] = near[hit]
        zbuf[rows, cols] = z_roi
        p_roi = pal_idx[rows, cols]
        p_roi[hit] = pal0 + face[hit]
        pal_idx[rows, cols] = p_roi
        return face_colors
