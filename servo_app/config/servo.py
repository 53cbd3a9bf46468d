"""``servo``: the control law and every control stage's section, each validated by the stage's own model.

``servo.law`` names an entry of :data:`~servo_app.control.registry.LAWS` and
``servo.<law>`` is validated against that law's ``Params`` (every law's section is
kept). The other sections are the stages' models: ``mapping``
(:class:`~servo_app.control.joint_mapping.JointMappingParams`), ``smoother``
(:class:`~servo_app.control.smoother.SmootherParams`), ``safety`` and
``convergence`` (:mod:`servo_app.control.supervision`), ``acquisition``
(:class:`~servo_app.control.acquisition.AcquisitionParams`).
"""

from __future__ import annotations

from pydantic import Field

from servo_app.config.values import DEFAULT_T_CDES_OBJECT, DesiredPoseMatrix, registry_sections
from servo_app.control.acquisition import AcquisitionParams
from servo_app.control.joint_mapping import JointMappingParams
from servo_app.control.latency import LatencyParams
from servo_app.control.law import LawParams, PoseServoLaw
from servo_app.control.registry import LAWS
from servo_app.control.smoother import SmootherParams
from servo_app.control.supervision import ConvergenceParams, SafetyParams
from servo_app.params import Bool, StageParams


class ServoBase(StageParams):
    """The law-independent part of ``servo`` (the law sections come from the registry)."""

    law: str
    T_cdes_object: DesiredPoseMatrix = Field(
        DEFAULT_T_CDES_OBJECT,
        description="desired pose of the block in the desired camera frame c*, 4x4, m (default: 0.3 m "
        "ahead, top face towards the camera)",
    )
    convergence: ConvergenceParams = Field(default_factory=ConvergenceParams)
    acquisition: AcquisitionParams = Field(default_factory=AcquisitionParams)
    safety: SafetyParams = Field(default_factory=SafetyParams)
    latency: LatencyParams = Field(default_factory=LatencyParams)
    mapping: JointMappingParams = Field(default_factory=JointMappingParams)
    smoother: SmootherParams = Field(default_factory=SmootherParams)
    feed_forward: Bool = Field(True, description="add the estimated target velocity (moving target)")

    def law_params(self, name: str | None = None) -> LawParams:
        """``servo.<name>`` (default: the configured law's)."""
        params: LawParams = getattr(self, name or self.law)
        return params

    def law_class(self, name: str | None = None) -> type[PoseServoLaw]:
        return LAWS.resolve(name or self.law)


def build_servo_model() -> type[ServoBase]:
    """The ``servo`` model of the laws registered now."""
    return registry_sections("ServoConfig", ServoBase, LAWS.classes(), "law", "pbvs", "law")


ServoConfig = build_servo_model()
