"""Synthetic views of a calibration board, for tests and a hardware-free wizard.

:func:`render_board` draws the printed board (``CalibrationTarget.image``) as
a pinhole camera at ``T_camera_target`` sees it: one ``cv2.warpPerspective``
of the board texture (the homography ``K [r1 r2 t] A^-1``) at ``supersample``
times the resolution, then area-averaged down (anti-aliasing). Pixel centres
are at integer coordinates throughout, so a detector that is exact recovers
the true pose. Distortion is not rendered (the intrinsics must have none).

:class:`BoardCamera` is a ``drivers.Camera`` (no depth) whose frames are such
renders; the target pose in the camera frame comes from a callable at each
capture, e.g. ``T_camera_target = inv(X) inv(FK(robot q)) T_base_target`` for
a camera on a (mock or simulated) arm: see :class:`SyntheticRig`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from calibration.poses import orbit_poses
from calibration.target import CalibrationTarget
from drivers.camera import Camera
from drivers.device import BackendContext
from drivers.intrinsics_file import PinholeParams
from drivers.transforms import compose, invert, make_T, validate_T
from drivers.types import DeviceInfo, Frame, Intrinsics

__all__ = [
    "BoardCamera",
    "BoardCameraParams",
    "SyntheticDataset",
    "SyntheticRig",
    "random_rotation",
    "render_board",
    "synthetic_dataset",
]


def render_board(
    target: CalibrationTarget,
    T_camera_target: np.ndarray,
    intrinsics: Intrinsics,
    *,
    background: int = 90,
    black: int = 25,
    white: int = 230,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    supersample: int = 2,
    px_per_m: float = 4000.0,
    margin_m: float = 0.02,
) -> np.ndarray:
    """HxWx3 uint8 RGB image of the board at ``T_camera_target`` (m, camera optical frame).

    ``black``/``white`` are the printed grey levels, ``background`` the grey
    elsewhere, ``noise_std`` Gaussian pixel noise (grey levels).
    """
    if np.any(intrinsics.dist != 0):
        raise ValueError("render_board does not render lens distortion; use intrinsics without distortion")
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    T = validate_T(T_camera_target, "T_camera_target")
    tex, A = target.image(px_per_m, margin_m)
    tex = (black + (tex.astype(np.float32) / 255.0) * (white - black)).astype(np.uint8)
    k = supersample
    Ks = np.array(
        [
            [intrinsics.fx * k, 0.0, (intrinsics.cx + 0.5) * k - 0.5],
            [0.0, intrinsics.fy * k, (intrinsics.cy + 0.5) * k - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )
    H = Ks @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ np.linalg.inv(A)
    W, Hh = intrinsics.width * k, intrinsics.height * k
    big = cv2.warpPerspective(
        tex, H, (W, Hh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background
    )
    # Pixels whose ray hits the board plane behind the camera must stay background.
    corners = np.array([[0, 0], [W - 1, 0], [W - 1, Hh - 1], [0, Hh - 1]], dtype=np.float64)
    if np.any((np.linalg.inv(H) @ np.column_stack([corners, np.ones(4)]).T)[2] <= 0):
        mask = _in_front_mask(H, W, Hh)
        big[~mask] = background
    img = (
        cv2.resize(big, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA) if k > 1 else big
    )
    out = img.astype(np.float32)
    if noise_std > 0:
        rng = rng if rng is not None else np.random.default_rng()
        out += rng.standard_normal(out.shape).astype(np.float32) * np.float32(noise_std)
    gray = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return np.repeat(gray[:, :, None], 3, axis=2)


def _in_front_mask(H: np.ndarray, W: int, Hh: int) -> np.ndarray:
    """Pixels whose back-projection through ``H`` has positive homogeneous scale."""
    Hi = np.linalg.inv(H)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(Hh, dtype=np.float64))
    w = Hi[2, 0] * u + Hi[2, 1] * v + Hi[2, 2]
    return w > 0


class BoardCameraParams(PinholeParams):
    """A synthetic planar camera that sees only the calibration board (px, grey levels)."""

    noise_std: float = Field(1.0, ge=0, description="Gaussian pixel noise (grey levels)")
    seed: int = Field(0, description="noise seed (frame i uses default_rng([seed, i]))")
    serial: str = Field("synthetic-board-0", description="serial reported by info()")


class BoardCamera(Camera):
    """``drivers.Camera`` rendering the board at ``pose_source()`` (T_camera_target, m) per frame."""

    backend_name = "synthetic-board"
    has_depth = False
    Params = BoardCameraParams

    def __init__(
        self,
        params: BoardCameraParams | None = None,
        context: BackendContext | None = None,
        *,
        target: CalibrationTarget | None = None,
        pose_source: Callable[[], np.ndarray] | None = None,
    ) -> None:
        super().__init__(params, context)
        p: BoardCameraParams = self.params  # type: ignore[assignment]
        self._p = p
        self._intr = p.intrinsics()
        self.target = target if target is not None else CalibrationTarget()
        self.pose_source = pose_source
        self._index = 0
        #: ``T_camera_target`` of the last rendered frame (ground truth for tests).
        self.last_pose: np.ndarray | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intr

    def info(self) -> DeviceInfo:
        return DeviceInfo(backend=self.backend_name, model="Synthetic board camera", serial=self._p.serial)

    def _open(self) -> None:
        if self.pose_source is None:
            raise ValueError("BoardCamera needs a pose_source (callable returning T_camera_target)")

    def _close(self) -> None:
        pass

    def _read(self, timeout: float) -> Frame:
        assert self.pose_source is not None
        T = validate_T(self.pose_source(), "T_camera_target")
        rng = np.random.default_rng([self._p.seed, self._index])
        img = render_board(self.target, T, self._intr, noise_std=self._p.noise_std, rng=rng)
        frame = Frame(
            color=img, depth=None, intrinsics=self._intr, index=self._index, t_host=time.monotonic()
        )
        self.last_pose = T.copy()
        self._index += 1
        return frame


@dataclass
class SyntheticRig:
    """Ground truth of a simulated eye-in-hand setup: true hand-eye and board pose.

    ``T_flange_camera`` is the true camera mount (m), ``T_base_target`` the
    board's fixed pose in the robot base frame (m), ``fk`` maps joint positions
    (rad) to ``T_base_flange``.
    """

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    fk: Callable[[np.ndarray], np.ndarray]

    def T_camera_target(self, q: np.ndarray) -> np.ndarray:
        """Board pose seen by the camera at joint positions ``q``."""
        return compose(invert(self.T_flange_camera), invert(self.fk(q)), self.T_base_target)

    def camera(self, robot, params: BoardCameraParams | None = None, target: CalibrationTarget | None = None):
        """A :class:`BoardCamera` that sees the board from wherever ``robot`` (a ``drivers.Robot``) is."""
        return BoardCamera(params, target=target, pose_source=lambda: self.T_camera_target(robot.state().q))

    @classmethod
    def facing_board(
        cls,
        T_flange_camera: np.ndarray,
        q0: np.ndarray,
        fk: Callable[[np.ndarray], np.ndarray],
        target: CalibrationTarget,
        distance_m: float = 0.4,
        roll_rad: float = 0.1,
    ) -> SyntheticRig:
        """A rig whose board is centred ``distance_m`` ahead of the camera at ``q0``, facing it."""
        c, s = np.cos(roll_rad), np.sin(roll_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # board z along the optical axis
        t = np.array([0.0, 0.0, distance_m]) - R @ target.center
        T_camera_target = make_T(R, t)
        T_base_target = compose(fk(q0), T_flange_camera, T_camera_target)
        return cls(np.asarray(T_flange_camera, dtype=np.float64).copy(), T_base_target, fk)


def random_rotation(rng: np.random.Generator, max_angle_rad: float | None = None) -> np.ndarray:
    """A random rotation: uniform on SO(3), or about a uniform axis by up to ``max_angle_rad``."""
    if max_angle_rad is None:
        return Rotation.random(random_state=rng).as_matrix()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return Rotation.from_rotvec(axis * rng.uniform(0.0, max_angle_rad)).as_matrix()


@dataclass(frozen=True)
class SyntheticDataset:
    """Ground truth and noisy measurements of a simulated calibration (see :func:`synthetic_dataset`)."""

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    T_base_flange: list[np.ndarray]
    T_camera_target_true: list[np.ndarray]
    T_camera_target: list[np.ndarray]  # solvePnP on the noisy projections
    image_points: list[np.ndarray]
    object_points: list[np.ndarray]
    intrinsics: Intrinsics


def synthetic_dataset(
    rng: np.random.Generator,
    n_poses: int = 15,
    *,
    target: CalibrationTarget | None = None,
    intrinsics: Intrinsics | None = None,
    max_tilt_rad: float = np.radians(35.0),
    min_tilt_rad: float = np.radians(10.0),
    pixel_noise: float = 0.3,
    distance_m: float = 0.4,
    T_flange_camera: np.ndarray | None = None,
) -> SyntheticDataset:
    """Random ground truth (X, T_base_target) and ``n_poses`` noisy views of the board's points.

    The board's points are projected with the intrinsics, perturbed by
    Gaussian noise of ``pixel_noise`` px, and passed through solvePnP, exactly
    like a detection. No image is rendered (fast).
    """
    from calibration.target import estimate_pose

    target = target if target is not None else CalibrationTarget()
    intr = intrinsics if intrinsics is not None else Intrinsics(617.0, 617.0, 319.5, 239.5, 640, 480)
    if T_flange_camera is None:
        t = rng.uniform(-0.08, 0.08, size=3) + np.array([0.0, 0.0, 0.05])
        T_flange_camera = make_T(random_rotation(rng), t)
    X = np.asarray(T_flange_camera, dtype=np.float64)
    # First camera pose: somewhere in front of the robot, looking at the board centre.
    T_base_camera0 = make_T(random_rotation(rng), rng.uniform([0.3, -0.2, 0.3], [0.6, 0.2, 0.6]))
    R0 = Rotation.from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)]).as_matrix()
    T_camera0_target = make_T(R0, np.array([0.0, 0.0, distance_m]) - R0 @ target.center)
    T_base_target = compose(T_base_camera0, T_camera0_target)
    pivot = np.array([0.0, 0.0, distance_m])
    cams = orbit_poses(
        T_base_camera0, pivot, n_poses, rng, max_tilt_rad=max_tilt_rad, min_tilt_rad=min_tilt_rad
    )
    flange, truth, meas, img_pts, obj_pts = [], [], [], [], []
    for T_base_camera in cams:
        C = compose(invert(T_base_camera), T_base_target)
        uv = intr.project(target.points @ C[:3, :3].T + C[:3, 3])
        uv = uv + rng.normal(scale=pixel_noise, size=uv.shape)
        T_meas, _ = estimate_pose(target.points, uv, intr)
        if T_meas is None:
            raise RuntimeError("solvePnP failed on a synthetic view")
        flange.append(compose(T_base_camera, invert(X)))
        truth.append(C)
        meas.append(T_meas)
        img_pts.append(uv)
        obj_pts.append(target.points.copy())
    return SyntheticDataset(X, T_base_target, flange, truth, meas, img_pts, obj_pts, intr)
