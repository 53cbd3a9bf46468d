"""Servo gain λ: one type, adaptive in general, constant as its degenerate case; ViSP's ``vpAdaptiveGain``.

::

    λ(x) = (λ0 − λ∞) · exp(−λ'0 · x / (λ0 − λ∞)) + λ∞

with ``λ0`` the gain at zero error, ``λ∞`` the gain for very large errors and
``λ'0`` the slope of λ at zero (in absolute value). λ0 = λ∞ (or λ'0 = 0) is a
constant gain; in YAML a bare number means exactly that (``gain: 0.5``).

The norm ``x`` it is evaluated on is the Euclidean norm of the pose error,
``x = ‖e‖₂`` with ``e = (c*t_c [m], θu [rad])`` (see :mod:`servo_app.control.features`).
For this PBVS the task Jacobian's pseudo-inverse is an isometry (``L⁺e = (Rᵀ c*t_c, θu)``),
so ``‖e‖₂ = ‖L⁺e‖₂``: the gain depends on how far the camera is from its goal, not on
how that error splits over the camera's axes. ViSP evaluates the same formula on
``‖L⁺e‖∞`` (its largest component), which is up to √6 smaller for the same error, so a
ViSP tuning gives larger gains here at large errors unless ``slope_0`` is scaled down.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Gain(BaseModel):
    """λ(‖e‖) in 1/s (see module docstring); ``Gain.constant(λ)`` or a bare number is a constant gain."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    lambda_0: float = Field(4.0, gt=0, le=100, description="gain at zero error λ0, 1/s")
    lambda_inf: float = Field(0.4, gt=0, le=100, description="gain for very large errors λ∞, 1/s")
    slope_0: float = Field(
        30.0, ge=0, le=10000, description="λ'0: slope |dλ/d‖e‖| at zero error, 1/s per unit of ‖e‖₂"
    )

    @model_validator(mode="before")
    @classmethod
    def _scalar_is_constant(cls, data: Any) -> Any:
        if isinstance(data, (int, float)) and not isinstance(data, bool):
            return {"lambda_0": data, "lambda_inf": data, "slope_0": 0.0}
        return data

    @model_validator(mode="after")
    def _ordered(self) -> Gain:
        if self.lambda_0 < self.lambda_inf:
            raise ValueError(
                f"got lambda_0 = {self.lambda_0} < lambda_inf = {self.lambda_inf}; expected "
                "lambda_0 >= lambda_inf (the gain grows as the error shrinks), or one number for a "
                "constant gain"
            )
        return self

    @classmethod
    def constant(cls, lam: float) -> Gain:
        """A constant gain λ (1/s)."""
        return cls.model_validate(float(lam))

    @property
    def is_constant(self) -> bool:
        return self.lambda_0 == self.lambda_inf or self.slope_0 == 0.0

    def __call__(self, error_norm: float) -> float:
        """λ (1/s) for an error of Euclidean norm ``error_norm`` (m and rad stacked)."""
        span = self.lambda_0 - self.lambda_inf
        if span == 0.0:
            return self.lambda_inf
        return span * math.exp(-self.slope_0 * float(error_norm) / span) + self.lambda_inf

    def describe(self) -> str:
        """``"λ = 0.5 1/s"`` or ``"λ0 = 4, λ∞ = 0.4, λ'0 = 30"`` (for summaries)."""
        if self.is_constant:
            return f"λ = {self.lambda_0:g} 1/s"
        return f"adaptive λ0 = {self.lambda_0:g}, λ∞ = {self.lambda_inf:g}, λ'0 = {self.slope_0:g} (1/s)"
