"""``ESTIMATORS``: the pose estimators by config name (``perception.estimator``), and how one is built.

An estimator is a class with explicit state that turns a frame into an
:class:`~servo_app.perception.types.ObjectPose` (camera optical frame, metres)::

    est = ESTIMATORS.resolve("rgbd").from_config(params, context)
    pose = est.estimate(frame)        # never raises for a bad frame: "not found" with a reason
    est.reset()                       # forget tracking state: the next frame is a cold start

Each registered class declares

* ``Params``: its parameter model; the config section ``perception.<name>`` is
  validated against it (as a device's ``params`` against its backend's ``Params``);
* ``needs_depth``: it cannot work on a colour-only camera (the config refuses
  that pairing before any device opens); ``uses_depth``: it uses depth when the
  camera delivers it (the target filter's noise model follows);
* ``from_config(params, context)``: build it for the block and the desired pose
  in ``context`` (:class:`EstimatorContext`).

Adding an estimator is its own module, one line in ``ESTIMATORS`` and its tests.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

from drivers.registry import Registry
from drivers.types import BoxTarget, Frame
from servo_app.perception.types import ObjectPose, SymmetryMode


@runtime_checkable
class PoseEstimator(Protocol):
    """What the servo loop needs from a perception pipeline."""

    def estimate(self, frame: Frame) -> ObjectPose: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class EstimatorContext:
    """What an estimator is built for, besides its own parameters.

    Attributes:
        target: the block (size in m, colour).
        T_cdes_object: desired pose of the block in the camera frame (4x4, m); estimators use
            it to choose among the block's symmetric poses before they have a previous one.
        seed: seed of any randomised step (RANSAC), for reproducible runs.
        symmetry: ``target.symmetry``, which equivalent pose of the block to report
            (``servo_app.perception.symmetry_choice``).
        sections: every estimator's validated parameters by name (``perception.<name>``), for
            estimators that reuse another's stage (``hsv`` takes its pose stage from ``rgbd``).
    """

    target: BoxTarget
    T_cdes_object: np.ndarray | None = None
    seed: int = 0
    symmetry: SymmetryMode = "nearest_previous"
    sections: Mapping[str, BaseModel] = field(default_factory=dict)

    def section(self, name: str) -> BaseModel:
        """The validated ``perception.<name>`` parameters (the estimator's defaults when absent)."""
        if name in self.sections:
            return self.sections[name]
        return ESTIMATORS.resolve(name).Params()


class EstimatorClass(Protocol):
    """The class side of a registered estimator."""

    Params: ClassVar[type[BaseModel]]
    needs_depth: ClassVar[bool]
    uses_depth: ClassVar[bool]

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> PoseEstimator: ...


ESTIMATORS: Registry[EstimatorClass] = Registry(
    "estimator",
    {
        "rgbd": "servo_app.perception.rgbd_pipeline:RGBDPipeline",
        "hsv": "servo_app.perception.hsv_estimator:HsvEstimator",
        "planar": "servo_app.perception.planar_estimator:PlanarEstimator",
        "traditional": "servo_app.perception.traditional:TraditionalPipeline",
        "endpoint": "servo_app.endpoint.estimator:EndpointEstimator",
    },
)


def build_estimator(name: str, context: EstimatorContext) -> PoseEstimator:
    """The estimator registered as ``name`` with its section of ``context.sections``."""
    cls = ESTIMATORS.resolve(name)
    return cls.from_config(context.section(name), context)
