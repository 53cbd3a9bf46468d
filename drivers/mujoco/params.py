"""Configuration of the simulated world (the ``sim:`` YAML section); no MuJoCo import.

Frames: the world frame IS the robot base frame ``panda_link0`` (z up, x
forward over the table). The table top is the plane z = 0 on which the arm
stands. Units: m, rad, s, kg; colours sRGB 0..255.

``WorldParams`` is re-exported by ``drivers.mujoco.world`` (the config loader
validates ``sim:`` against ``drivers.mujoco.world.WorldParams``).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from drivers.device import BackendParams
from drivers.mujoco.cameras import BaslerModel, SR300Model, StereoModel
from drivers.mujoco.flange_board import FlangeBoardParams
from drivers.mujoco.stereo_task import StereoTaskParams
from drivers.transforms import T_from_xyz_rpy, validate_T
from drivers.types import DEFAULT_TARGET, PANDA_LIMITS, PANDA_Q_READY

Matrix4 = tuple[tuple[float, float, float, float], ...]

_S = math.sqrt(0.5)
#: Default eye-in-hand mount (optical frame in panda_link8): 70 mm off the
#: flange axis along the hand's +x axis (the hand is yawed -45 deg from the
#: flange, so that is (+49.5, -49.5) mm in flange x, y), 40 mm out along the
#: flange z axis, optical axis parallel to flange z, image x along the finger
#: axis (hand y), image "down" towards the gripper: R = Rz(+45 deg).
DEFAULT_T_FLANGE_CAMERA: Matrix4 = (
    (_S, -_S, 0.0, 0.07 * _S),
    (_S, _S, 0.0, -0.07 * _S),
    (0.0, 0.0, 1.0, 0.04),
    (0.0, 0.0, 0.0, 1.0),
)


def _as_matrix4(value: Any, name: str) -> Matrix4:
    """Accept a 4x4 nested list/array or ``{xyz: [..], rpy: [..]}`` (m, rad, R = Rz Ry Rx)."""
    if isinstance(value, dict):
        unknown = set(value) - {"xyz", "rpy"}
        if unknown or "xyz" not in value:
            raise ValueError(f"{name}: expected a 4x4 matrix or {{xyz: [x, y, z], rpy: [r, p, y]}}")
        T = T_from_xyz_rpy(value["xyz"], value.get("rpy", (0.0, 0.0, 0.0)))
    else:
        T = np.asarray(value, dtype=np.float64)
    T = validate_T(T, name)
    return tuple((float(row[0]), float(row[1]), float(row[2]), float(row[3])) for row in T)


class ArmParams(BackendParams):
    """Simulated Panda: initial state and joint servo gains."""

    q0: tuple[float, ...] = Field(tuple(float(v) for v in PANDA_Q_READY), description="initial joints (rad)")
    kv: tuple[float, ...] = Field(
        (100.0, 100.0, 100.0, 100.0, 20.0, 20.0, 10.0),
        description="velocity-servo gains per joint (N m s/rad); stable with the implicitfast integrator",
    )
    kp: tuple[float, ...] = Field(
        (2000.0, 2000.0, 2000.0, 2000.0, 400.0, 400.0, 200.0),
        description="position-servo gains on the integrated reference, per joint (N m/rad); 0 = off",
    )
    feedforward: bool = Field(
        True, description="add computed-torque feedforward M(q) ddq_cmd + Coriolis to the joint servos"
    )
    armature: tuple[float, ...] = Field((0.1,) * 7, description="reflected rotor inertia per joint (kg m^2)")
    finger_opening: float = Field(0.04, ge=0, le=0.04, description="each finger's opening (m), welded")
    collisions: bool = Field(True, description="arm collides with the block and the AGV (not the table)")

    @field_validator("q0", "kv", "kp", "armature")
    @classmethod
    def _seven(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) != 7:
            raise ValueError(f"expected 7 values (one per joint), got {len(v)}")
        return v

    @model_validator(mode="after")
    def _q0_in_limits(self) -> ArmParams:
        q = np.asarray(self.q0)
        if np.any(q < PANDA_LIMITS.q_min) or np.any(q > PANDA_LIMITS.q_max):
            raise ValueError(f"arm.q0 {list(self.q0)} is outside the Panda joint limits")
        if any(k <= 0 for k in self.kv) or any(k < 0 for k in self.kp):
            raise ValueError("arm.kv must be > 0 and arm.kp >= 0")
        return self


class TargetParams(BackendParams):
    """The pink block (object frame at its centre, z up) resting on the AGV deck."""

    size: tuple[float, float, float] = Field(DEFAULT_TARGET.size, description="edge lengths x, y, z (m)")
    color_rgb: tuple[int, int, int] = Field(DEFAULT_TARGET.color_rgb, description="face colour (sRGB 0..255)")
    mass: float = Field(0.1, gt=0, description="block mass (kg); 80x50x40 mm of pine ~ 0.1 kg")
    friction: float = Field(0.9, gt=0, description="sliding friction coefficient with the deck")
    xy_on_agv: tuple[float, float] = Field((0.0, 0.0), description="block centre on the deck, AGV frame (m)")
    yaw_on_agv: float = Field(0.3, description="block yaw relative to the AGV (rad)")

    @field_validator("size")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(s > 0 for s in v):
            raise ValueError(f"block size must be positive lengths (m), got {v}")
        return v


class AGVPathParams(BackendParams):
    """``sim.agv.path``: what the AGV drives on a moving-target run (``drivers.mujoco.agv_path``).

    The path is given in the AGV's odometry frame (its start pose ``sim.agv.start``):
    it passes through the start along the start heading. Keys a kind does not use
    are ignored.
    """

    kind: Literal["line", "arc", "figure_eight"] = Field(
        "line",
        description="line: shuttle on a segment centred on the start; arc: shuttle on a circular arc "
        "centred on the start; figure_eight: laps of a figure-eight crossing at the start",
    )
    speed: float = Field(0.05, gt=0, description="cruise speed along the path (m/s); --speed overrides it")
    accel: float = Field(
        0.25, gt=0, description="peak acceleration of the raised-cosine speed ramps at the ends (m/s^2)"
    )
    length: float | None = Field(
        None,
        gt=0,
        description="line: segment length; figure_eight: tip to tip (m); "
        "null = 0.24 (line), 0.36 (figure_eight)",
    )
    radius: float = Field(0.40, description="arc: radius (m), > 0 curves left, < 0 right")
    sweep: float = Field(
        0.6, gt=0, lt=2 * math.pi, description="arc: angle swept, centred on the start (rad)"
    )
    k_along: float = Field(2.0, ge=0, description="tracking gain on the error along the heading (1/s)")
    k_lateral: float = Field(400.0, ge=0, description="tracking gain on the lateral error (1/m^2)")
    k_heading: float = Field(4.0, ge=0, description="tracking gain on the heading error (1/s)")
    period: float = Field(
        0.01, gt=0, le=0.1, description="controller period: each command is held this long (s)"
    )

    @field_validator("radius")
    @classmethod
    def _radius(cls, v: float) -> float:
        if v == 0:
            raise ValueError("expected a non-zero radius (m): > 0 curves left, < 0 right")
        return v


class AGVParams(BackendParams):
    """Differential-drive platform on the table: geometry, start pose, limits, moving-target path."""

    start: tuple[float, float, float] = Field(
        (0.45, 0.05, 0.0), description="start pose x (m), y (m), heading theta (rad) in the base frame"
    )
    size: tuple[float, float] = Field((0.30, 0.22), description="chassis length x width (m)")
    deck_height: float = Field(0.08, gt=0.02, description="deck top above the table (m)")
    mass: float = Field(8.0, gt=0, description="platform mass (kg)")
    v_max: float = Field(0.5, gt=0, description="largest |v| accepted (m/s)")
    omega_max: float = Field(2.0, gt=0, description="largest |omega| accepted (rad/s)")
    accel_max: float = Field(0.5, gt=0, description="linear acceleration limit (m/s^2)")
    alpha_max: float = Field(2.0, gt=0, description="angular acceleration limit (rad/s^2)")
    servo_bandwidth: float = Field(200.0, gt=0, description="wheel-speed servo bandwidth kv/m (1/s)")
    keepout_radius: float = Field(
        0.15,
        ge=0,
        description="no part of the chassis may come closer than this to the robot base (m, table plane): "
        "a path that would is refused, and the AGV stops if it would anyway",
    )
    path: AGVPathParams = Field(default_factory=AGVPathParams, description="moving-target path")

    @field_validator("path")
    @classmethod
    def _path_fits(cls, path: AGVPathParams, info: ValidationInfo) -> AGVPathParams:
        """The path against the limits and the keep-out (keys validated before ``path``)."""
        from drivers.mujoco.agv_path import keepout_violation, yaw_rate_violation

        d = info.data
        if "v_max" in d and path.speed > d["v_max"]:
            raise ValueError(
                f"got path.speed {path.speed} m/s; expected at most sim.agv.v_max {d['v_max']} m/s"
            )
        if "accel_max" in d and path.accel > d["accel_max"]:
            raise ValueError(
                f"got path.accel {path.accel} m/s^2; "
                f"expected at most sim.agv.accel_max {d['accel_max']} m/s^2"
            )
        if "omega_max" in d:
            problem = yaw_rate_violation(path, path.speed, d["omega_max"])
            if problem is not None:
                raise ValueError(problem)
        if all(k in d for k in ("start", "size", "keepout_radius")):
            problem = keepout_violation(d["start"], d["size"], d["keepout_radius"], path)
            if problem is not None:
                raise ValueError(problem)
        return path


class DistractorParams(BackendParams):
    """Static clutter on the table (never collides)."""

    enabled: bool = Field(True, description="place distractor objects")
    similar_color: bool = Field(True, description="include pink/magenta objects (low-contrast case)")
    other_depths: bool = Field(True, description="include objects on stands / far away (depth clutter)")


class LightingParams(BackendParams):
    """Lights: a directional key light, a fill light and the camera headlight."""

    level: float = Field(1.0, ge=0, description="overall light intensity multiplier (1 = nominal)")
    variation: float = Field(
        0.0,
        ge=0,
        description="std of a seeded per-world random change of level (fraction) and key direction (rad)",
    )
    shadows: bool = Field(False, description="cast shadows (5x slower rendering)")


class WorldParams(BackendParams):
    """Everything about the simulated world (``sim:`` section). See module doc for frames."""

    seed: int = Field(0, description="seed of every random draw (noise, lighting variation)")
    clock: Literal["lockstep", "realtime"] = Field(
        "lockstep",
        description="lockstep: time moves only when stepped; realtime: physics thread on wall clock",
    )
    timestep: float = Field(0.001, gt=0, le=0.005, description="physics step (s)")
    T_flange_camera: Matrix4 = Field(
        DEFAULT_T_FLANGE_CAMERA,
        description="ground-truth hand-eye: camera optical frame in panda_link8 (4x4, or {xyz, rpy})",
    )
    eye_in_hand: Literal["sr300", "basler"] = Field(
        "sr300", description="housing drawn at the mount (both cameras render from T_flange_camera)"
    )
    sr300: SR300Model = Field(default_factory=SR300Model, description="SR300-like RGB-D camera")
    basler: BaslerModel = Field(default_factory=BaslerModel, description="Basler-like planar camera")
    stereo: StereoModel = Field(default_factory=StereoModel, description="fixed stereo head")
    noise: bool = Field(True, description="master switch: False disables all depth and colour noise")
    arm: ArmParams = Field(default_factory=ArmParams, description="simulated Panda")
    target: TargetParams = Field(default_factory=TargetParams, description="the pink block")
    agv: AGVParams = Field(default_factory=AGVParams, description="the AGV carrying the block")
    distractors: DistractorParams = Field(default_factory=DistractorParams, description="clutter")
    lighting: LightingParams = Field(default_factory=LightingParams, description="lights")
    stereo_task: StereoTaskParams = Field(
        default_factory=StereoTaskParams, description="paper 2's coloured cylinders and gripper marker"
    )
    flange_board: FlangeBoardParams = Field(
        default_factory=FlangeBoardParams, description="a printed board on the flange (eye-to-hand)"
    )

    @field_validator("T_flange_camera", mode="before")
    @classmethod
    def _parse_mount(cls, v: Any) -> Matrix4:
        return _as_matrix4(v, "T_flange_camera")

    def T_flange_camera_array(self) -> np.ndarray:
        """``T_flange_camera`` as a 4x4 float64 array."""
        return np.array(self.T_flange_camera, dtype=np.float64)
