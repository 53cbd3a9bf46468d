"""PID on the 6-D pose error (the alternative law of paper 001).

Paper 001 only names "a PID scheme" on the 3-D pose error; this is a standard
discrete PID on the same features as PBVS (``e = (c*t_c, θu)``, see
:mod:`servo_app.control.features`), written as a desired feature rate::

    u = Kp·e + Ki·∫e dt + Kd·D,    V_c = -L_e⁻¹ u      (so that ė = -u)

With ``Ki = Kd = 0`` and ``Kp = λ`` it is exactly PBVS with constant gain.

The plant: with the predictive servo update the law sees the camera pose from
``FK(q)``, and the commanded twist realises ``ė = -u`` up to the smoother's
jerk-limited response (tens of ms), so the loop is an integrator per component.

The defaults (a PI with integral separation) are tuned for paper 2's case, a PID
on the Cartesian pose error, and shown by the ``step`` section of
``rgbd-servo bench servo`` (:mod:`servo_app.bench.servo_step`):

* ``kp = 3`` 1/s: six times the constant gain 0.5 the former defaults reproduced
  (time constant 0.33 s); a 5 cm / 10 deg step asks 0.15 m/s and 0.52 rad/s, at
  the default caps ``servo.mapping.v_max`` / ``omega_max``, and it amplifies pose
  noise less than PBVS's default adaptive gain at zero error (λ0 = 4 1/s).
* ``ki = 1.5`` 1/s²: near the goal the loop is ``s² + kp·s + ki``, damping ratio
  ``kp/(2·sqrt(ki)) ≈ 1.22`` (poles -0.63 and -2.37 1/s): no oscillation, and a
  smaller undershoot than critical damping (``ki = kp²/4``) for a slightly slower tail.
* ``integral_zone`` 3 mm / 0.01 rad: the integral only runs while ``|e_i|`` is within
  it (integral separation), so the transient is the proportional law's exponential
  and the integral never winds up on the way. The overshoot is that of the PI loop
  started at the zone's edge: about 10 % of the zone per component (0.3 mm,
  0.06 deg), under 1 % of a 5 cm / 10 deg step and within the convergence
  tolerance (0.5 mm, 0.5 deg) in norm.
* ``integral_limit`` = ``kp × integral_zone`` (9 mm/s, 0.03 rad/s): anti-windup. A
  constant disturbance ``b`` (a velocity or calibration bias, a slow drift without
  feed-forward) leaves the proportional law an error ``b/kp``; while that is within
  the zone the integral cancels it, up to ``|b| <= integral_limit``.
* ``kd = 0``: on an integrator plant derivative action adds no damping
  (``(1 + kd)·ė = -(kp·e + ki·∫e)`` only divides the gains by ``1 + kd``) and it
  amplifies the pose noise.

* Derivative filtering: ``D`` is de/dt through a first-order low-pass of time
  constant ``derivative_tau_s`` (backward Euler), and it starts at 0 on the first
  call (no derivative kick).
* Anti-windup: the integral term is clamped to ``|Ki·∫e| <= integral_limit``; with
  ``integral_zone`` a component is integrated only while ``|e_i| <= integral_zone_i``
  (its integral is held outside); and when ``output_limit`` is set a component
  whose output is saturated in the direction of its error is not integrated
  (conditional integration).
* Gains are scalars or 6-vectors ``[x, y, z, θux, θuy, θuz]`` (1/s, 1/s², 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, Field, Strict

from servo_app.control.features import PoseFeatures, twist_from_feature_rate
from servo_app.control.law import LawParams, PoseServoLaw
from servo_app.params import Float


def _broadcast6(value: Any) -> Any:
    """A scalar means the same value on all 6 components ``[x, y, z, θux, θuy, θuz]``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not value >= 0:  # also catches NaN
            raise ValueError(f"got {value}; expected a value >= 0 (or a list of 6 values >= 0)")
        return (value,) * 6
    return value


NonNeg = Annotated[float, Strict(), Field(ge=0)]
#: Six non-negative values (a scalar in YAML is broadcast to all six).
Vector6 = Annotated[tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg], BeforeValidator(_broadcast6)]


class PIDParams(LawParams):
    """``servo.pid``: gains and filters on the pose error (a scalar or 6 values ``[x, y, z, θu]``)."""

    kp: Vector6 = Field(3.0, validate_default=True, description="proportional gains, 1/s")
    ki: Vector6 = Field(1.5, validate_default=True, description="integral gains, 1/s²")
    kd: Vector6 = Field(0.0, validate_default=True, description="derivative gains, unitless")
    derivative_tau_s: Float = Field(0.05, ge=0.0, le=10.0, description="derivative low-pass time constant, s")
    integral_limit: Vector6 = Field(
        (0.009, 0.009, 0.009, 0.03, 0.03, 0.03),
        validate_default=True,
        description="anti-windup: max |ki·∫e| per component, m/s (x, y, z) or rad/s (θu)",
    )
    integral_zone: Vector6 | None = Field(
        (0.003, 0.003, 0.003, 0.01, 0.01, 0.01),
        description="integrate a component only while |e_i| is within this, m (x, y, z) or rad (θu); "
        "null = always",
    )
    output_limit: Vector6 | None = Field(
        None, description="optional max |u| per component (m/s, rad/s); enables conditional integration"
    )

    def describe(self) -> str:
        def fmt(v: tuple[float, ...]) -> str:
            return f"{v[0]:g}" if len(set(v)) == 1 else "[" + " ".join(f"{x:g}" for x in v) + "]"

        return f"kp {fmt(self.kp)}, ki {fmt(self.ki)}, kd {fmt(self.kd)}, {super().describe()}"


def _vec6(v: float | Sequence[float]) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (6,)).copy()


class PID(PoseServoLaw):
    """PID on ``(c*t_c, θu)`` with anti-windup and a filtered derivative (see module docstring)."""

    name = "pid"
    Params = PIDParams
    params: PIDParams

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
        self._zone = None if p.integral_zone is None else _vec6(p.integral_zone)
        super().__init__(T_cdes_object, p, symmetry_group)

    def _reset_state(self) -> None:
        self.integral = np.zeros(6)  # ∫e dt (m·s, rad·s)
        self.derivative = np.zeros(6)  # filtered de/dt (m/s, rad/s)
        self._e_prev: np.ndarray | None = None

    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        e = f.e
        if self._e_prev is not None and dt > 0.0:
            tau = self.params.derivative_tau_s
            self.derivative = (tau * self.derivative + (e - self._e_prev)) / (tau + dt)
            candidate = self.integral + e * dt
            if self._zone is not None:
                candidate = np.where(np.abs(e) <= self._zone, candidate, self.integral)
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
