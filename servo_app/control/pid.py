"""PID on the 6-D pose error (the alternative law of paper 001).

Paper 001 only names "a PID scheme" on the 3-D pose error; this is a standard
discrete PID on the same features as PBVS (``e = (c*t_c, θu)``, see
:mod:`servo_app.control.features`), written as a desired feature rate::

    u = Kp·e + Ki·∫e dt + Kd·D,    V_c = -L_e⁻¹ u      (so that ė = -u)

With ``Ki = Kd = 0`` and ``Kp = λ`` it is exactly PBVS with constant gain.

* Derivative filtering: ``D`` is de/dt through a first-order low-pass of time
  constant ``derivative_tau`` (backward Euler), and it starts at 0 on the first
  call (no derivative kick).
* Anti-windup: the integral term is clamped to ``|Ki·∫e| <= integral_limit``, and
  when ``output_limit`` is set a component whose output is saturated in the
  direction of its error is not integrated (conditional integration).
* Gains are scalars or 6-vectors ``[x, y, z, θux, θuy, θuz]`` (1/s, 1/s², 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field, field_validator

from servo_app.control.features import PoseFeatures, twist_from_feature_rate
from servo_app.control.law import LawParams, PoseServoLaw

Gain6 = float | tuple[float, float, float, float, float, float]


class PIDParams(LawParams):
    """PID gains and filters on the pose error (SI units; see module docstring)."""

    kp: Gain6 = Field(0.5, description="Proportional gain (1/s), scalar or 6 values.")
    ki: Gain6 = Field(0.0, description="Integral gain (1/s²), scalar or 6 values.")
    kd: Gain6 = Field(0.0, description="Derivative gain (dimensionless), scalar or 6 values.")
    derivative_tau: float = Field(0.05, ge=0.0, description="Derivative low-pass time constant (s).")
    integral_limit: Gain6 = Field(
        0.05, description="Max |Ki·∫e| per component (m/s for x,y,z; rad/s for θu)."
    )
    output_limit: Gain6 | None = Field(
        None, description="Optional max |u| per component (m/s, rad/s); enables conditional integration."
    )
    smooth_start_tau: float = Field(0.0, ge=0.0, description="Smooth start τ (s); 0 = off for PID.")

    @field_validator("kp", "ki", "kd", "integral_limit", "output_limit")
    @classmethod
    def _non_negative(cls, v: Gain6 | None) -> Gain6 | None:
        if v is not None and np.any(np.asarray(v, dtype=float) < 0):
            raise ValueError(f"gains and limits must be >= 0, got {v}")
        return v


def _vec6(v: Gain6) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (6,)).copy()


class PID(PoseServoLaw):
    """PID on ``(c*t_c, θu)`` with anti-windup and a filtered derivative (see module docstring)."""

    name = "pid"

    def __init__(
        self,
        T_cdes_object: np.ndarray,
        params: PIDParams | None = None,
        symmetry_group: Sequence[np.ndarray] | None = None,
    ) -> None:
        p = params or PIDParams()
        self._kp, self._ki, self._kd = _vec6(p.kp), _vec6(p.ki), _vec6(p.kd)
        self._i_lim = _vec6(p.integral_limit)
        self._u_lim = None if p.output_limit is None else _vec6(p.output_limit)
        super().__init__(T_cdes_object, p, symmetry_group)
        self.params: PIDParams

    def _reset_state(self) -> None:
        self.integral = np.zeros(6)  # ∫e dt (m·s, rad·s)
        self.derivative = np.zeros(6)  # filtered de/dt (m/s, rad/s)
        self._e_prev: np.ndarray | None = None

    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        e = f.e
        if self._e_prev is not None and dt > 0.0:
            tau = self.params.derivative_tau
            self.derivative = (tau * self.derivative + (e - self._e_prev)) / (tau + dt)
            candidate = self.integral + e * dt
            if self._u_lim is not None:
                u_try = self._kp * e + self._ki * candidate + self._kd * self.derivative
                saturated = (np.abs(u_try) > self._u_lim) & (np.sign(u_try) == np.sign(e))
                candidate = np.where(saturated, self.integral, candidate)
            self.integral = candidate
        self._e_prev = e
        # Clamp the integral so that |Ki·I| <= integral_limit.
        with np.errstate(divide="ignore", invalid="ignore"):
            i_max = np.where(self._ki > 0, self._i_lim / self._ki, 0.0)
        self.integral = np.clip(self.integral, -i_max, i_max)
        u = self._kp * e + self._ki * self.integral + self._kd * self.derivative
        if self._u_lim is not None:
            u = np.clip(u, -self._u_lim, self._u_lim)
        return -twist_from_feature_rate(f, u), float(np.linalg.norm(self._kp) / np.sqrt(6.0))
