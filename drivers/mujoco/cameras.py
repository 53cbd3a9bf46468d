"""Camera models of the simulator and the pinhole <-> MuJoCo camera mapping.

Models (numbers documented on each class):

* ``sr300``: Intel RealSense SR300-like RGB-D camera, eye-in-hand. Colour
  640x480 at 30 Hz with fx = fy = 617.2 px, cx = 318.4 px, cy = 241.6 px
  (OpenCV convention). A real SR300 colour stream reports fx ~ 616-618 px at
  640x480 (e.g. 308.2 px at 320x240, as reported by librealsense users) and no
  distortion; the principal point is set a few px off-centre as on a real
  unit so that a wrong pixel-centre convention would show. Depth is aligned
  to colour (same intrinsics), metric, with the noise of ``depth_noise``.
* ``basler``: Basler acA640-90gc-like planar camera (Sony ICX424, 7.4 um
  pixels, 659x494) with a configurable lens, default 6 mm -> fx = fy = 810.8
  px; principal point at the image centre; colour or mono; no depth. It is
  mounted at the same ``T_flange_camera`` as the SR300 (one physical mount).
  Each pixel integrates over its area as the CCD does (``pixel_samples``,
  default 4: multisample anti-aliasing).
* ``stereo_left`` / ``stereo_right``: a fixed binocular head (paper 2) of two
  rectified 640x480 planar cameras, fx = fy = 700 px, baseline 6.35 cm along
  the left camera's +x axis, looking from ``position`` at ``look_at``.

MuJoCo cameras look down their -Z axis with +Y up, whereas our optical frame
is OpenCV's (+Z forward, +Y down): ``R_mujoco = R_optical @ diag(1, -1, -1)``.
Intrinsics are given to MuJoCo exactly (``cam_sensorsize``/``cam_intrinsic``,
so fx != fy and an off-centre principal point are honoured, no ``fovy``
rounding): with a pixel pitch ``p``, MuJoCo's frustum is
``left = -(W/2 - px)/fx_len``, ``top = (H/2 - py)/fy_len`` (at unit depth),
and the OpenCV pixel (u, v) has its centre at GL window x = u + 0.5, so the
principal offset is ``px = p * ((W - 1)/2 - cx)`` and ``py = p * ((H - 1)/2 - cy)``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field

from drivers.device import BackendParams
from drivers.intrinsics_file import PinholeParams
from drivers.mujoco.depth_noise import ColorNoiseParams, DepthNoiseParams
from drivers.transforms import quat_xyzw_from_R
from drivers.types import Intrinsics

CameraName = Literal["sr300", "basler", "stereo_left", "stereo_right"]
CAMERA_NAMES: tuple[str, ...] = ("sr300", "basler", "stereo_left", "stereo_right")

#: Rotation from the MuJoCo camera frame (-Z forward, +Y up) to the optical frame.
R_OPTICAL_MUJOCO = np.diag([1.0, -1.0, -1.0])

#: Pixel pitch used to express pixel intrinsics in MuJoCo's length units (m/px);
#: any value works, only ratios matter.
_PITCH = 1e-5


class SR300Model(PinholeParams):
    """SR300-like RGB-D camera (colour + aligned metric depth); pinhole keys as ``PinholeParams``."""

    fps: float = Field(30.0, gt=0, description="frame rate (Hz)")
    depth_noise: DepthNoiseParams = Field(default_factory=DepthNoiseParams, description="depth noise model")
    color_noise: ColorNoiseParams = Field(default_factory=ColorNoiseParams, description="colour noise model")


class BaslerModel(BackendParams):
    """Basler acA640-like planar camera on the hand (no depth)."""

    width: int = Field(659, gt=0, description="image width (px); acA640-90gc: 659")
    height: int = Field(494, gt=0, description="image height (px); acA640-90gc: 494")
    pixel_size: float = Field(7.4e-6, gt=0, description="sensor pixel pitch (m); ICX424: 7.4 um")
    focal_length: float = Field(0.006, gt=0, description="lens focal length (m)")
    mono: bool = Field(False, description="deliver HxW uint8 mono instead of RGB")
    fps: float = Field(30.0, gt=0, description="frame rate (Hz)")
    color_noise: ColorNoiseParams = Field(default_factory=ColorNoiseParams, description="colour noise model")
    pixel_samples: int = Field(
        4,
        ge=0,
        le=16,
        description="multisample anti-aliasing samples per pixel: a pixel cut by an edge mixes the colours "
        "on both sides, as a CCD pixel integrates the light over its area, so the edge's sub-pixel "
        "position shows in the image; 0 = one sample at the pixel centre (every edge on whole pixels). "
        "The GL driver may grant fewer (Mesa's llvmpipe: at most 4); ``supersampling`` adds more",
    )
    supersampling: int = Field(
        2,
        ge=1,
        le=4,
        description="render the colour at k times the resolution and give each pixel the mean of its "
        "k x k sub-pixels: k² x pixel_samples samples per pixel. With 4 samples alone an edge "
        "nearly parallel to a pixel row falls on quarter-pixel steps along its whole length, a "
        "coherent error a CCD does not have; k = 2 makes it sixteenth-pixel steps. Costs about k² "
        "x the render",
    )

    def intrinsics(self) -> Intrinsics:
        f = self.focal_length / self.pixel_size
        return Intrinsics(f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height)


class StereoModel(BackendParams):
    """Fixed binocular head: two rectified planar cameras (paper 2)."""

    width: int = Field(640, gt=0, description="image width of each camera (px)")
    height: int = Field(480, gt=0, description="image height of each camera (px)")
    focal_px: float = Field(700.0, gt=0, description="focal length fx = fy (px)")
    baseline: float = Field(0.0635, gt=0, description="distance between the optical centres (m)")
    position: tuple[float, float, float] = Field(
        (0.40, -0.90, 0.70), description="midpoint of the two optical centres in the base frame (m)"
    )
    look_at: tuple[float, float, float] = Field(
        (0.45, 0.0, 0.1), description="point the head looks at, base frame (m)"
    )
    fps: float = Field(25.0, gt=0, description="frame rate (Hz); paper 2 acquires at 25 Hz")
    color_noise: ColorNoiseParams = Field(default_factory=ColorNoiseParams, description="colour noise model")

    def intrinsics(self) -> Intrinsics:
        f = self.focal_px
        return Intrinsics(f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height)

    def T_base_head(self) -> np.ndarray:
        """Head frame (optical axes, centred between the cameras) in the base frame."""
        return look_at_T(np.asarray(self.position, float), np.asarray(self.look_at, float))

    def T_base_camera(self, side: Literal["left", "right"]) -> np.ndarray:
        """Optical frame of the left (x = -b/2) or right (x = +b/2) camera in the base frame."""
        T = self.T_base_head()
        offset = -0.5 * self.baseline if side == "left" else 0.5 * self.baseline
        out = T.copy()
        out[:3, 3] = T[:3, 3] + offset * T[:3, 0]
        return out


def look_at_T(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Optical frame (z toward ``target``, y down w.r.t. ``up``) at ``eye``, as a 4x4 pose."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = z / n
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def fovy_deg(intr: Intrinsics) -> float:
    """Vertical field of view (deg) of ``intr`` (exact for a centred principal point)."""
    return math.degrees(2.0 * math.atan(intr.height / (2.0 * intr.fy)))


def intrinsics_from_fovy(fovy: float, width: int, height: int) -> Intrinsics:
    """Intrinsics of a MuJoCo ``fovy`` (deg) camera: square pixels, centred principal point."""
    f = height / (2.0 * math.tan(math.radians(fovy) / 2.0))
    return Intrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)


def mujoco_intrinsic_arrays(
    intr: Intrinsics,
) -> tuple[tuple[int, int], tuple[float, float], tuple[float, ...]]:
    """(resolution px, sensorsize m, [fx, fy, px, py] m) for MuJoCo's camera model."""
    p = _PITCH
    res = (intr.width, intr.height)
    sensor = (intr.width * p, intr.height * p)
    px = p * ((intr.width - 1) / 2.0 - intr.cx)
    py = p * ((intr.height - 1) / 2.0 - intr.cy)
    return res, sensor, (intr.fx * p, intr.fy * p, px, py)


def apply_intrinsics(model, cam_id: int, intr: Intrinsics) -> None:
    """Make MuJoCo camera ``cam_id`` of ``model`` render with pinhole ``intr`` exactly."""
    res, sensor, k = mujoco_intrinsic_arrays(intr)
    model.cam_resolution[cam_id] = res
    model.cam_sensorsize[cam_id] = sensor
    model.cam_intrinsic[cam_id] = k
    model.cam_fovy[cam_id] = fovy_deg(intr)


def mujoco_cam_pose(T_parent_optical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pos, quat wxyz) of a MuJoCo camera whose optical frame is ``T_parent_optical``."""
    R = T_parent_optical[:3, :3] @ R_OPTICAL_MUJOCO
    return T_parent_optical[:3, 3].copy(), quat_wxyz_from_R(R)


def quat_wxyz_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (MuJoCo order)."""
    x, y, z, w = quat_xyzw_from_R(R)
    return np.array([w, x, y, z])
