"""Position-based visual servo law (paper 000 section 3.5, eqs 18-21).

Features ``s = (c*t_c, θu)`` of the pose of the current camera in the desired
camera frame (Chaumette & Hutchinson 2006, Part I, PBVS first variant; see
:mod:`servo_app.control.features`). The law ``V_c = -λ L_e⁺ e`` reduces to
``v = -λ Rᵀ c*t_c``, ``ω = -λ θu`` so that, with perfect measurements and a
camera that follows the twist, ``e(t) = e(0)·exp(-λ t)`` component-wise.

The gain λ is a :class:`~servo_app.control.gain.Gain`: constant, or adaptive
(ViSP's ``vpAdaptiveGain``) evaluated on ``‖e‖₂``.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from drivers.transforms import vector_norm
from servo_app.control.features import PoseFeatures
from servo_app.control.gain import Gain
from servo_app.control.law import LawParams, PoseServoLaw


class PBVSParams(LawParams):
    """``servo.pbvs``: the gain (a number = constant λ in 1/s, or ``{lambda_0, lambda_inf, slope_0}``)."""

    gain: Gain = Field(default_factory=Gain, description="λ(‖e‖), 1/s: constant or adaptive")

    def describe(self) -> str:
        return f"{self.gain.describe()}, {super().describe()}"


class PBVS(PoseServoLaw):
    """PBVS ``V_c = -λ L_e⁺ e`` with constant or adaptive gain (see module docstring)."""

    name = "pbvs"
    Params = PBVSParams
    params: PBVSParams

    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        lam = self.params.gain(vector_norm(f.e))
        v = np.empty(6)
        v[:3] = -lam * (f.T_cdes_c[:3, :3].T @ f.t)  # -λ Rᵀ c*t_c
        v[3:] = -lam * f.thetau  # -λ L_θu⁻¹ θu = -λ θu
        return v, lam
