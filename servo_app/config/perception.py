"""``perception``: which estimator runs, and one section per registered estimator.

The section is assembled from the registry: ``perception.estimator`` names an
entry of :data:`~servo_app.perception.registry.ESTIMATORS`, and
``perception.<name>`` is validated against that estimator's own ``Params`` (its
defaults when absent), exactly as a device's ``params`` are validated against its
backend's. Every estimator's section is kept, so ``run --estimator`` (or a
benchmark comparing estimators) switches with one config.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel

from drivers.types import BoxTarget
from servo_app.config.values import registry_sections
from servo_app.params import StageParams
from servo_app.perception.registry import ESTIMATORS, EstimatorClass, EstimatorContext
from servo_app.perception.types import SymmetryMode


class PerceptionBase(StageParams):
    """Methods of the assembled ``PerceptionConfig`` (its fields come from the registry)."""

    estimator: str

    def sections(self) -> dict[str, BaseModel]:
        """Every estimator's validated parameters by name."""
        return {name: getattr(self, name) for name in ESTIMATORS.names()}

    def params(self, name: str | None = None) -> BaseModel:
        """``perception.<name>`` (default: the configured estimator's)."""
        return getattr(self, name or self.estimator)

    def estimator_class(self, name: str | None = None) -> EstimatorClass:
        return ESTIMATORS.resolve(name or self.estimator)

    def context(
        self, target: BoxTarget, T_cdes_object: Any, seed: int, symmetry: SymmetryMode = "nearest_previous"
    ) -> EstimatorContext:
        """What :meth:`EstimatorClass.from_config` needs besides its own section."""
        return EstimatorContext(
            target, np.asarray(T_cdes_object, dtype=np.float64), int(seed), symmetry, self.sections()
        )


def build_perception_model() -> type[PerceptionBase]:
    """The ``perception`` model of the estimators registered now (imports each estimator module)."""
    return registry_sections(
        "PerceptionConfig", PerceptionBase, ESTIMATORS.classes(), "estimator", "rgbd", "estimator"
    )


PerceptionConfig = build_perception_model()
