"""Device interfaces and backends for rgbd-servo.

Public API::

    from drivers import Camera, Robot, PositionRobot, AGV, Frame, Intrinsics, RobotLimits, PANDA_LIMITS
    from drivers import registry        # registry.resolve("camera", "sr300")
    from drivers.errors import DeviceNotFound, FrameTimeout, DeviceDisconnected

No vendor library is imported here; each backend imports its own in ``open()``.
"""

from drivers.agv import AGV
from drivers.camera import Camera, CameraCapabilities
from drivers.device import BackendContext, BackendParams, Device
from drivers.errors import (
    BackendUnavailable,
    DeviceDisconnected,
    DeviceNotFound,
    DeviceNotOpen,
    DriverError,
    FrameTimeout,
    LimitViolation,
    NotActive,
    ProtocolError,
    RobotError,
)
from drivers.robot import PositionRobot, Robot
from drivers.types import (
    DEFAULT_TARGET,
    PANDA_CARTESIAN_LIMITS,
    PANDA_JOINT_NAMES,
    PANDA_LIMITS,
    PANDA_Q_READY,
    AGVOdometry,
    AGVStatus,
    BoxTarget,
    DeviceInfo,
    Frame,
    Intrinsics,
    RobotLimits,
    RobotState,
)

__all__ = [
    "AGV",
    "DEFAULT_TARGET",
    "PANDA_CARTESIAN_LIMITS",
    "PANDA_JOINT_NAMES",
    "PANDA_LIMITS",
    "PANDA_Q_READY",
    "AGVOdometry",
    "AGVStatus",
    "BackendContext",
    "BackendParams",
    "BackendUnavailable",
    "BoxTarget",
    "Camera",
    "CameraCapabilities",
    "Device",
    "DeviceDisconnected",
    "DeviceInfo",
    "DeviceNotFound",
    "DeviceNotOpen",
    "DriverError",
    "Frame",
    "FrameTimeout",
    "Intrinsics",
    "LimitViolation",
    "NotActive",
    "PositionRobot",
    "ProtocolError",
    "Robot",
    "RobotError",
    "RobotLimits",
    "RobotState",
]
