"""Value types shared by all device backends.

Conventions (project-wide):

* ``T_a_b`` is the pose of frame *b* expressed in frame *a*, a 4x4 float64
  homogeneous matrix.
* SI units: metres, radians, seconds. Depth images are float32 metres with
  invalid pixels set to NaN (never 0).
* Image arrays are row-major ``H x W`` (colour ``H x W x 3`` RGB uint8, or
  ``H x W`` uint8 for mono cameras).
* The camera optical frame is OpenCV's: +X right, +Y down, +Z forward (out of
  the lens).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

DistortionModel = Literal["none", "brown_conrady", "inverse_brown_conrady", "plumb_bob"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image stream.

    ``fx, fy, cx, cy`` are in pixels; ``width, height`` in pixels. The
    distortion coefficients follow OpenCV's order (k1, k2, p1, p2, k3).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    model: DistortionModel = "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be > 0 px, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """Distortion coefficients as a float64 array (OpenCV order)."""
        return np.asarray(self.coeffs, dtype=np.float64)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the same lens at another resolution (pixel-centre aware)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
            model=self.model,
            coeffs=self.coeffs,
        )

    def project(self, p_camera: np.ndarray) -> np.ndarray:
        """Project Nx3 points (metres, camera frame) to Nx2 pixels (no distortion)."""
        p = np.atleast_2d(np.asarray(p_camera, dtype=np.float64))
        z = p[:, 2]
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)


@dataclass(frozen=True)
class DeviceInfo:
    """Identity of an attached (or emulated) device."""

    backend: str
    model: str
    serial: str
    firmware: str = ""
    extra: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Frame:
    """One synchronised capture.

    Attributes:
        color: ``H x W x 3`` uint8 RGB, or ``H x W`` uint8 for a mono camera.
        depth: ``H x W`` float32 metres aligned to ``color``; NaN where invalid;
            ``None`` for cameras without depth.
        intrinsics: intrinsics of ``color`` (and of ``depth``, which is aligned).
        index: frame counter from the device (monotonic, may skip on drops).
        t_host: host ``time.monotonic()`` in seconds at arrival.
        t_device: device timestamp in seconds (its own clock; may be 0 if none).
    """

    color: np.ndarray
    depth: np.ndarray | None
    intrinsics: Intrinsics
    index: int
    t_host: float
    t_device: float = 0.0

    def __post_init__(self) -> None:
        h, w = self.color.shape[:2]
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"colour is {w}x{h} but intrinsics say {self.intrinsics.width}x{self.intrinsics.height}"
            )
        if self.color.dtype != np.uint8:
            raise ValueError(f"colour must be uint8, got {self.color.dtype}")
        if self.depth is not None:
            if self.depth.shape != (h, w):
                raise ValueError(f"depth shape {self.depth.shape} != colour shape {(h, w)}")
            if self.depth.dtype != np.float32:
                raise ValueError(f"depth must be float32 metres, got {self.depth.dtype}")

    @property
    def is_mono(self) -> bool:
        return self.color.ndim == 2

    def age(self, now: float) -> float:
        """Seconds since the frame arrived, given host ``time.monotonic()``."""
        return now - self.t_host


@dataclass(frozen=True)
class StereoFrame(Frame):
    """Both images of a stereo head from one instant: ``color`` is the left view.

    Attributes (besides :class:`Frame`'s, which describe the left camera):
        right_color: ``H x W x 3`` uint8 RGB of the right camera, captured at the same time.
        right_intrinsics: intrinsics of ``right_color`` (px).
        T_left_right: pose of the right optical frame in the left optical frame (4x4, m): the
            rig's extrinsic calibration.
    """

    right_color: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3), np.uint8))
    right_intrinsics: Intrinsics | None = None
    T_left_right: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.right_intrinsics is None:
            raise ValueError("a StereoFrame needs right_intrinsics")
        h, w = self.right_color.shape[:2]
        if (w, h) != (self.right_intrinsics.width, self.right_intrinsics.height):
            raise ValueError(
                f"right colour is {w}x{h} but its intrinsics say "
                f"{self.right_intrinsics.width}x{self.right_intrinsics.height}"
            )
        if self.right_color.dtype != np.uint8:
            raise ValueError(f"right colour must be uint8, got {self.right_color.dtype}")
        if np.shape(self.T_left_right) != (4, 4) or not np.all(np.isfinite(self.T_left_right)):
            raise ValueError("T_left_right must be a finite 4x4 matrix")


@dataclass(frozen=True)
class RobotLimits:
    """Per-joint limits, all arrays of length n_joints, SI units (rad, rad/s...)."""

    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.q_min)
        for name in ("q_max", "dq_max", "ddq_max", "dddq_max"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"RobotLimits.{name} has {len(getattr(self, name))} entries, expected {n}")
        if np.any(np.asarray(self.q_min) >= np.asarray(self.q_max)):
            raise ValueError("RobotLimits: every q_min must be < q_max")
        for name in ("dq_max", "ddq_max", "dddq_max"):
            if np.any(np.asarray(getattr(self, name)) <= 0):
                raise ValueError(f"RobotLimits.{name} must be > 0")

    @property
    def n(self) -> int:
        return len(self.q_min)

    def scaled(self, factor: float) -> RobotLimits:
        """Velocity/acceleration/jerk limits multiplied by ``factor`` (0, 1]."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"safety factor must be in (0, 1], got {factor}")
        return RobotLimits(
            q_min=np.asarray(self.q_min, dtype=float).copy(),
            q_max=np.asarray(self.q_max, dtype=float).copy(),
            dq_max=np.asarray(self.dq_max, dtype=float) * factor,
            ddq_max=np.asarray(self.ddq_max, dtype=float) * factor,
            dddq_max=np.asarray(self.dddq_max, dtype=float) * factor,
        )


#: Franka Emika Panda (FER) joint limits, J1..J7, from Franka's documentation.
def joint_vector(x: object, n: int, name: str = "q") -> np.ndarray:
    """``x`` as a finite float64 vector of ``n`` joint values (rad, rad/s...).

    Raises:
        ValueError: naming ``name``, the expected shape, or the non-finite values.
    """
    v = np.asarray(x, dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name} must be finite, got {v}")
    return v


PANDA_LIMITS = RobotLimits(
    q_min=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
    q_max=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
    dq_max=np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]),
    ddq_max=np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]),
    dddq_max=np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]),
)

PANDA_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))

#: A comfortable "ready" configuration of the Panda (rad), well inside limits.
PANDA_Q_READY = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])

#: Panda Cartesian limits of the flange: (linear m/s, m/s^2, m/s^3), (angular rad/s, ...).
PANDA_CARTESIAN_LIMITS = {
    "v_max": 1.7,
    "a_max": 13.0,
    "j_max": 6500.0,
    "omega_max": 2.5,
    "alpha_max": 25.0,
    "jerk_rot_max": 12500.0,
}


@dataclass(frozen=True)
class RobotState:
    """Measured arm state: joint positions (rad), velocities (rad/s), host time (s)."""

    q: np.ndarray
    dq: np.ndarray
    t: float
    error: str | None = None


@dataclass(frozen=True)
class AGVOdometry:
    """Planar pose and twist of the AGV in its odometry frame (m, rad, m/s, rad/s, s)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float
    t: float

    @property
    def T_odom_agv(self) -> np.ndarray:
        """Pose of the AGV in the odometry frame as a 4x4 matrix (z = 0)."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T


@dataclass(frozen=True)
class PlanarMotion:
    """Planar pose and twist of a differential-drive base at time ``t`` (AGV-side state and telemetry).

    ``t`` (s, on the clock of whoever produced it), ``x``, ``y`` (m) and heading
    ``theta`` (rad) in the odometry frame, forward speed ``v`` (m/s) and yaw rate
    ``omega`` (rad/s). Subclasses (the ``$ODO`` message, simulator states) add
    their own fields after these. ``AGVOdometry`` is what the ``AGV`` interface
    returns (the same quantities, ``t`` last).
    """

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


@dataclass(frozen=True)
class AGVStatus:
    """AGV health: battery voltage (V) and fraction, active faults, link health."""

    battery_v: float | None
    battery_frac: float | None
    faults: tuple[str, ...]
    link_ok: bool
    last_rx_age: float | None = None  # seconds since the last valid message


@dataclass(frozen=True)
class BoxTarget:
    """The servo target: a rectangular block (the paper's pink wooden block).

    The object frame is at the block's centre with axes along its edges;
    ``size`` is the full edge length along object x, y, z in metres. The block
    rests on its x-y face, so object +z points up when it lies on the AGV.
    ``color_rgb`` is the sRGB colour of its faces.
    """

    size: tuple[float, float, float] = (0.08, 0.05, 0.04)
    color_rgb: tuple[int, int, int] = (235, 110, 170)

    def __post_init__(self) -> None:
        if len(self.size) != 3 or not all(s > 0 for s in self.size):
            raise ValueError(f"box size must be three positive lengths in metres, got {self.size}")

    def corners(self) -> np.ndarray:
        """8x3 corners in the object frame (m), ordered by the sign pattern of (x, y, z)."""
        h = np.asarray(self.size, dtype=float) / 2
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return signs * h


#: Default target: 80 x 50 x 40 mm pink block.
DEFAULT_TARGET = BoxTarget()
