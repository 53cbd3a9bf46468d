"""Position-based visual servo law (paper 000 section 3.5, eqs 18-21).

Features ``s = (c*t_c, θu)`` of the pose of the current camera in the desired
camera frame (Chaumette & Hutchinson 2006, Part I, PBVS first variant; see
:mod:`servo_app.control.features`). The law ``V_c = -λ L_e⁺ e`` reduces to
``v = -λ Rᵀ c*t_c``, ``ω = -λ θu`` so that, with perfect measurements and a
camera that follows the twist, ``e(t) = e(0)·exp(-λ t)`` component-wise.

Gain: constant λ, or adaptive (ViSP's ``vpAdaptiveGain``)::

    λ(‖e‖) = (λ0 - λ∞)·exp(-λ'0 ‖e‖ / (λ0 - λ∞)) + λ∞

with λ0 = gain at ‖e‖ = 0, λ∞ = gain for large errors and λ'0 = slope of λ at 0
(in absolute value). ‖e‖ is the Euclidean norm of the 6-vector (m and rad).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from servo_app.control.features import PoseFeatures
from servo_app.control.law import LawParams, PoseServoLaw


class AdaptiveGain(BaseModel):
    """λ(x) = (λ0-λ∞)·exp(-λ'0·x/(λ0-λ∞)) + λ∞, all gains in 1/s."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    lambda_0: float = Field(4.0, gt=0.0, description="Gain at zero error (1/s).")
    lambda_inf: float = Field(0.4, gt=0.0, description="Gain for very large errors (1/s).")
    slope_0: float = Field(30.0, gt=0.0, description="λ'0: |dλ/d‖e‖| at zero error (1/s per unit of ‖e‖).")

    @model_validator(mode="after")
    def _check(self) -> AdaptiveGain:
        if self.lambda_0 < self.lambda_inf:
            raise ValueError(
                f"adaptive gain needs lambda_0 >= lambda_inf, got {self.lambda_0} < {self.lambda_inf}"
            )
        return self

    def __call__(self, norm_e: float) -> float:
        """λ for an error of norm ``norm_e``."""
        d = self.lambda_0 - self.lambda_inf
        if d == 0.0:
            return self.lambda_inf
        return d * math.exp(-self.slope_0 * norm_e / d) + self.lambda_inf


class PBVSParams(LawParams):
    """PBVS law parameters: constant ``gain`` unless ``adaptive`` is given."""

    gain: float = Field(0.5, gt=0.0, description="Constant gain λ (1/s), used when 'adaptive' is null.")
    adaptive: AdaptiveGain | None = Field(None, description="Adaptive gain λ(‖e‖); overrides 'gain'.")

    def gain_at(self, norm_e: float) -> float:
        """λ (1/s) for an error of norm ``norm_e``."""
        return self.adaptive(norm_e) if self.adaptive is not None else self.gain


class PBVS(PoseServoLaw):
    """PBVS ``V_c = -λ L_e⁺ e`` with constant or adaptive gain (see module docstring)."""

    name = "pbvs"

    def __init__(
        self,
        T_cdes_object: np.ndarray,
        params: PBVSParams | None = None,
        symmetry_group: Sequence[np.ndarray] | None = None,
    ) -> None:
        super().__init__(T_cdes_object, params or PBVSParams(), symmetry_group)
        self.params: PBVSParams

    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        lam = self.params.gain_at(float(np.linalg.norm(f.e)))
        v = np.empty(6)
        v[:3] = -lam * (f.T_cdes_c[:3, :3].T @ f.t)  # -λ Rᵀ c*t_c
        v[3:] = -lam * f.thetau  # -λ L_θu⁻¹ θu = -λ θu
        return v, lam
