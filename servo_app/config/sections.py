"""The config sections of the app itself: devices, target, hand-eye and run.

The stages' sections (``perception``, ``servo``) are assembled from the stages'
own parameter models in :mod:`servo_app.config.perception` and
:mod:`servo_app.config.servo`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BeforeValidator,
    Field,
    PrivateAttr,
    Strict,
    StrictStr,
    ValidationInfo,
    field_validator,
    model_validator,
)

from drivers import registry
from drivers.device import BackendContext, BackendParams, Device
from drivers.types import DEFAULT_TARGET, BoxTarget
from servo_app.config.values import HandEyeMatrix, resolve_config_relative
from servo_app.params import Bool, Float, Int, StageParams
from servo_app.perception.types import SymmetryMode


# -- devices ------------------------------------------------------------------
class DeviceSection(StageParams):
    """A device: backend name from ``drivers.registry`` and its parameters.

    After :func:`parse_config`, ``params`` holds the backend's validated
    parameters with defaults filled in (as plain data) and :attr:`validated`
    the backend's ``Params`` object.
    """

    kind: ClassVar[registry.Kind]

    backend: StrictStr = Field(description="backend name in drivers.registry (e.g. mock, mujoco, sr300)")
    params: Annotated[dict[str, Any], BeforeValidator(lambda v: {} if v is None else v)] = Field(
        default_factory=dict, description="backend parameters, validated by the backend's Params model"
    )
    _validated: BackendParams | None = PrivateAttr(default=None)

    @field_validator("backend")
    @classmethod
    def _known_backend(cls, name: str) -> str:
        known = registry.names(cls.kind)
        if name not in known:
            hint = registry.suggestion(name, known)
            raise ValueError(
                f"got {name!r}; expected one of the {cls.kind} backends: {', '.join(known)}{hint}"
            )
        return name

    @property
    def validated(self) -> BackendParams:
        """The backend's ``Params`` object (available after :func:`parse_config`)."""
        if self._validated is None:
            raise RuntimeError(f"{self.kind} section was not validated; build it with parse_config()")
        return self._validated

    def backend_class(self) -> type[Device]:
        """The backend class (imports its module, never its vendor library)."""
        return registry.resolve(self.kind, self.backend)

    def create(self, context: BackendContext | None = None) -> Device:
        """Construct (not open) the backend: ``cls(validated params, context)``."""
        return self.backend_class()(self.validated, context)

    @property
    def hardware(self) -> bool:
        """True when the backend drives a real device (declared by its class)."""
        cls: Any = self.backend_class()
        if hasattr(cls, "capabilities"):
            return bool(cls.capabilities(self._validated).hardware)
        return bool(getattr(cls, "hardware", False))


class CameraSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "camera"


class RobotSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "robot"


class AGVSection(DeviceSection):
    kind: ClassVar[registry.Kind] = "agv"


# -- target -------------------------------------------------------------------
class TargetConfig(StageParams):
    """The servo target: a rectangular block (see ``drivers.types.BoxTarget``)."""

    size_m: tuple[
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
        Annotated[float, Strict(), Field(gt=0, le=1.0)],
    ] = Field(DEFAULT_TARGET.size, description="full edge lengths along object x, y, z, m")
    color_rgb: tuple[
        Annotated[int, Strict(), Field(ge=0, le=255)],
        Annotated[int, Strict(), Field(ge=0, le=255)],
        Annotated[int, Strict(), Field(ge=0, le=255)],
    ] = Field(DEFAULT_TARGET.color_rgb, description="sRGB colour of the faces, 0..255 each")
    symmetry: SymmetryMode = Field(
        "nearest_previous",
        description=(
            "which of the block's equivalent (symmetric) poses to report: the one nearest the previous "
            "estimate (falls back to the desired pose on the first frame), the one nearest the desired "
            "pose, or the raw registration result"
        ),
    )

    rests_level: bool = Field(
        False,
        description="the block rests on a level surface (table, AGV deck) with the robot base level: "
        "the tilt of each measured pose is removed (a planar camera cannot see small tilts)",
    )
    level_max_tilt_deg: Annotated[float, Strict(), Field(gt=0, le=30)] = Field(
        5.0, description="with rests_level: a measured tilt above this is kept (not resting level), deg"
    )

    def box(self) -> BoxTarget:
        """The target as a ``drivers.types.BoxTarget``."""
        return BoxTarget(size=tuple(self.size_m), color_rgb=tuple(self.color_rgb))


# -- hand-eye -----------------------------------------------------------------
class HandEyeConfig(StageParams):
    """Eye-in-hand transform ``T_flange_camera`` (camera optical frame in the flange frame, m).

    Give exactly one of ``file`` (a YAML file holding ``T_flange_camera`` plus
    any metadata; relative paths are resolved against the config file's
    directory) or an inline ``T_flange_camera``.
    """

    file: Path | None = Field(
        None,
        description="hand-eye YAML file with key T_flange_camera (4x4, m) and optional metadata; "
        "relative to the config file's directory",
    )
    T_flange_camera: HandEyeMatrix | None = Field(
        None, description="inline 4x4 pose of the camera optical frame in the flange frame, m"
    )
    _T: tuple[tuple[float, ...], ...] | None = PrivateAttr(default=None)
    _metadata: dict[str, Any] = PrivateAttr(default_factory=dict)

    @field_validator("file")
    @classmethod
    def _resolve_file(cls, value: Path | None, info: ValidationInfo) -> Path | None:
        return resolve_config_relative(value, info)

    @model_validator(mode="after")
    def _exactly_one(self) -> HandEyeConfig:
        if (self.file is None) == (self.T_flange_camera is None):
            got = "neither" if self.file is None else "both"
            raise ValueError(f"got {got} of 'file' and 'T_flange_camera'; expected exactly one of them")
        if self.T_flange_camera is not None:
            self._T = self.T_flange_camera
        return self

    @property
    def T(self) -> np.ndarray:
        """``T_flange_camera`` as a 4x4 float64 array (a fresh copy)."""
        if self._T is None:
            raise RuntimeError("hand_eye file was not loaded; build the config with parse_config()")
        return np.array(self._T, dtype=np.float64)

    @property
    def metadata(self) -> dict[str, Any]:
        """Everything else in the hand-eye file (method, residuals, date...)."""
        return dict(self._metadata)


# -- run ----------------------------------------------------------------------
class RunConfig(StageParams):
    """How a run is clocked and logged."""

    clock: Literal["lockstep", "realtime"] = Field(
        "lockstep", description="lockstep = step with the sim clock (deterministic); realtime = wall clock"
    )
    max_duration_s: Float = Field(30.0, gt=0, le=3600, description="stop the run after this time, s")
    log_dir: Path = Field(Path("runs"), description="where run logs go (relative to the working directory)")
    seed: Int = Field(0, ge=0, description="random seed (noise, initial offsets)")
    realtime_priority: Int | None = Field(
        None,
        ge=1,
        le=99,
        description="realtime clock: SCHED_FIFO priority (1..99) of the 1 kHz control thread; null = normal "
        "scheduling. Best effort: without root, CAP_SYS_NICE or an rtprio limit a warning is logged once "
        "and the run continues unprivileged",
    )
    control_spin_s: Float = Field(
        2.5e-4,
        ge=0,
        le=5e-4,
        description="realtime clock: sleep until this long before each control deadline, then busy-wait "
        "(a plain sleep wakes 50-100 us late, more under load), s; 0 = sleep only",
    )
    control_cpu: Int | None = Field(
        None,
        ge=0,
        description="realtime clock: pin the control thread to this CPU id and the perception process to "
        "the other CPUs; null = no pinning (best effort, like realtime_priority)",
    )
    freeze_gc: Bool = Field(
        True,
        description="realtime clock: exclude the objects alive at the start from the garbage collector's "
        "scans during the run (gc.freeze; a full collection of a loaded session holds the GIL ~30 ms)",
    )
    perception_restarts: Int = Field(
        2,
        ge=0,
        le=100,
        description="restarts of a dead perception process before the run ends (perception_failed)",
    )
    camera_loss_grace_s: Float = Field(
        2.0,
        ge=0,
        le=60,
        description="end the run (camera_lost) when the camera has failed or sent no frame for "
        "servo.safety.stale_frame_s + this long, s",
    )
    max_lost_fraction: Float = Field(
        0.2,
        ge=0,
        le=1,
        description="a run whose frames had no target for more than this share (0..1), or that ended "
        "with the target lost, fails (target_lost, exit status 1)",
    )
