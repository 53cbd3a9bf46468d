"""``AppConfig``: one typed tree for a whole run, from the YAML file to the stages.

Sections: ``camera``/``robot``/``agv`` (a backend and its ``params``), ``sim``
(the MuJoCo world), ``target``, ``hand_eye``, ``perception`` and ``servo`` (the
stages' own parameter models), ``run``. Build it with
:func:`servo_app.config.load_config` or :func:`servo_app.config.parse_config`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr, StrictStr, model_validator

from servo_app.config import sections
from servo_app.config.perception import PerceptionConfig
from servo_app.config.servo import ServoConfig
from servo_app.params import StageParams
from servo_app.perception.registry import EstimatorContext

_DEFAULTED_SECTIONS = frozenset({"target", "perception", "servo", "run"})


class AppConfig(StageParams):
    """A whole run configuration (see module docstring)."""

    description: StrictStr = Field("", description="free text shown by 'config check'")
    camera: sections.CameraSection = Field(description="camera device")
    robot: sections.RobotSection = Field(description="arm device")
    agv: sections.AGVSection | None = Field(None, description="target carrier (omit for a static target)")
    sim: dict[str, Any] | None = Field(
        None, description="MuJoCo world parameters (drivers.mujoco WorldParams)"
    )
    target: sections.TargetConfig = Field(default_factory=sections.TargetConfig)
    hand_eye: sections.HandEyeConfig | None = Field(
        None, description="eye-in-hand calibration (required for a real robot)"
    )
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)  # type: ignore[valid-type]
    servo: ServoConfig = Field(default_factory=ServoConfig)  # type: ignore[valid-type]
    run: sections.RunConfig = Field(default_factory=sections.RunConfig)

    _source: str = PrivateAttr(default="<config>")
    _sim_params: BaseModel | None = PrivateAttr(default=None)

    @model_validator(mode="before")
    @classmethod
    def _empty_sections(cls, data: Any) -> Any:
        """An empty section (``perception:`` with nothing under it) means its defaults."""
        if isinstance(data, Mapping):
            data = {k: v for k, v in data.items() if not (v is None and k in _DEFAULTED_SECTIONS)}
        return data

    def __eq__(self, other: object) -> bool:
        """Configs are equal when they describe the same run (their source name does not matter)."""
        if not isinstance(other, AppConfig):
            return NotImplemented
        from servo_app.config.loader import dump_config

        return dump_config(self) == dump_config(other)

    __hash__ = None  # type: ignore[assignment]  # holds dicts; not hashable

    @property
    def source(self) -> str:
        """Where this config came from (file path or a name)."""
        return self._source

    @property
    def sim_params(self) -> BaseModel | None:
        """The validated ``WorldParams`` when a ``sim`` section is present."""
        return self._sim_params

    def devices(self) -> dict[str, sections.DeviceSection]:
        """The configured device sections by kind (``agv`` only when present)."""
        out: dict[str, sections.DeviceSection] = {"camera": self.camera, "robot": self.robot}
        if self.agv is not None:
            out["agv"] = self.agv
        return out

    def hand_eye_T(self) -> np.ndarray | None:
        """``T_flange_camera`` to use: the configured one, else the simulator's mount, else None."""
        if self.hand_eye is not None:
            return self.hand_eye.T
        mount = getattr(self._sim_params, "T_flange_camera", None)
        return None if mount is None else np.array(mount, dtype=np.float64)

    @property
    def real_robot(self) -> bool:
        """True when the arm backend drives real hardware (declared by the backend class)."""
        return self.robot.hardware

    def estimator_context(self) -> EstimatorContext:
        """The block, the desired pose and the seed every estimator is built for."""
        return self.perception.context(
            self.target.box(), self.servo.T_cdes_object, self.run.seed, self.target.symmetry
        )
