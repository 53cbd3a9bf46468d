"""Fuzzy control on the pose error and its rate (paper 2's alternative to PID): zero-order Sugeno.

Paper 2 drives the gripper to the object with "a PID or a fuzzy controller" on the
Cartesian error. This law does it per component of the same features as PBVS
(``e = (c*t_c, θu)``, :mod:`servo_app.control.features`), written as a desired
feature rate like the PID (``V_c = -L_e⁻¹ u``, so that ``ė = -u``):

* **inputs** per component ``i``: the error ``e_i`` and its rate ``ė_i`` (a
  first-order low-pass of de/dt, time constant ``rate_tau_s``), normalised by
  ``error_scale`` (m, rad) and ``rate_scale`` (m/s, rad/s) and clipped to [-1, 1];
* **membership functions**: triangles on [-1, 1] centred on ``error_sets`` and
  ``rate_sets`` (sorted; each triangle reaches zero at its neighbours' centres, the
  outermost are shoulders), so every input has memberships summing to 1;
* **rules**: ``rules[a][b]`` is the consequent (a singleton in [-1, 1]) of "error is
  set a AND rate is set b" (AND = product);
* **output**: the weighted mean of the consequents (Sugeno, zero order), times
  ``output_scale`` (m/s, rad/s).

With the default sets (error NB NS ZE PS PB, rate N Z P) and rules the controller
is a proportional law near zero (slope ``0.4 / 0.5`` of ``output_scale /
error_scale``: 2.4 1/s in translation), saturating at ``output_scale`` for large
errors, and it brakes when the error is already shrinking fast (rate opposite to
the error) -- the usual PD-like rule base on an integrator plant.

Evaluation is allocation-free: every array is preallocated at construction and the
numpy calls write into it (``out=``); the two ``(6, n)`` membership tables and
the ``(6, na, nb)`` rule weights are the whole working set.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from pydantic import Field, model_validator

from servo_app.control.features import PoseFeatures, twist_from_feature_rate
from servo_app.control.law import LawParams, PoseServoLaw
from servo_app.params import Float

#: Default rule consequents, rows = error NB NS ZE PS PB, columns = rate N Z P.
DEFAULT_RULES: tuple[tuple[float, ...], ...] = (
    (-1.0, -1.0, -0.6),
    (-0.6, -0.4, -0.1),
    (-0.2, 0.0, 0.2),
    (0.1, 0.4, 0.6),
    (0.6, 1.0, 1.0),
)


def _sets(values: Sequence[float], name: str) -> tuple[float, ...]:
    v = tuple(float(x) for x in values)
    if len(v) < 2 or any(b <= a for a, b in itertools.pairwise(v)):
        raise ValueError(f"{name}: expected at least 2 strictly increasing centres, got {list(v)}")
    if v[0] < -1.0 or v[-1] > 1.0:
        raise ValueError(f"{name}: centres must lie in [-1, 1], got {list(v)}")
    return v


class FuzzyParams(LawParams):
    """``servo.fuzzy``: membership functions, rules and scales of the Sugeno controller."""

    error_scale: tuple[Float, Float] = Field(
        (0.05, 0.2), description="error at which the input saturates: translation m, rotation rad"
    )
    rate_scale: tuple[Float, Float] = Field(
        (0.1, 0.4), description="error rate at which the input saturates: m/s, rad/s"
    )
    output_scale: tuple[Float, Float] = Field(
        (0.15, 0.5), description="feature rate of a consequent of 1: m/s, rad/s"
    )
    rate_tau_s: Float = Field(
        0.05, ge=0.0, le=10.0, description="low-pass time constant of the error rate, s"
    )
    error_sets: tuple[float, ...] = Field(
        (-1.0, -0.5, 0.0, 0.5, 1.0),
        description="centres of the error's triangles on [-1, 1] (NB NS ZE PS PB)",
    )
    rate_sets: tuple[float, ...] = Field(
        (-1.0, 0.0, 1.0), description="centres of the rate's triangles (N Z P)"
    )
    rules: tuple[tuple[float, ...], ...] = Field(
        DEFAULT_RULES,
        description="consequent in [-1, 1] of each (error set, rate set) pair: one row per error set",
    )

    @model_validator(mode="after")
    def _check(self) -> FuzzyParams:
        _sets(self.error_sets, "error_sets")
        _sets(self.rate_sets, "rate_sets")
        for name in ("error_scale", "rate_scale", "output_scale"):
            if not all(x > 0 for x in getattr(self, name)):
                raise ValueError(f"{name}: expected two values > 0, got {list(getattr(self, name))}")
        rows, cols = len(self.error_sets), len(self.rate_sets)
        if len(self.rules) != rows or any(len(r) != cols for r in self.rules):
            raise ValueError(
                f"rules: expected {rows} rows (error_sets) of {cols} values (rate_sets), "
                f"got {[len(r) for r in self.rules]}"
            )
        if any(not -1.0 <= x <= 1.0 for r in self.rules for x in r):
            raise ValueError("rules: every consequent must lie in [-1, 1]")
        return self

    def describe(self) -> str:
        et, er = self.error_scale
        ut, ur = self.output_scale
        return (
            f"Sugeno {len(self.error_sets)}x{len(self.rate_sets)} rules, error scale {et:g} m / {er:g} rad, "
            f"output {ut:g} m/s / {ur:g} rad/s, {super().describe()}"
        )


class _Memberships:
    """Triangular memberships of 6 normalised inputs in preallocated tables (allocation-free)."""

    def __init__(self, centres: Sequence[float]) -> None:
        c = np.asarray(centres, dtype=np.float64)
        self.c = c[None, :]
        left = np.diff(c, prepend=c[0] - 1.0)  # width to the left neighbour (shoulders: any > 0)
        right = np.diff(c, append=c[-1] + 1.0)
        self.inv_left = (1.0 / left)[None, :]
        self.inv_right = (1.0 / right)[None, :]
        n = len(c)
        self.mu = np.zeros((6, n))
        self._d = np.zeros((6, n))
        self._t = np.zeros((6, n))
        self._lo = np.zeros((6, n), dtype=bool)
        self.first_shoulder = c[0]
        self.last_shoulder = c[-1]

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """Memberships (6, n) of ``x`` (6,), each row summing to 1 (``x`` clipped to the outer centres)."""
        d, t = self._d, self._t
        np.subtract(x[:, None], self.c, out=d)  # x - c_k
        np.less(d, 0.0, out=self._lo)
        np.multiply(d, self.inv_right, out=t)  # right side: 1 - d / right_k
        np.multiply(d, self.inv_left, out=d)  # left side: 1 + d / left_k (d < 0)
        np.negative(d, out=d)
        np.copyto(t, d, where=self._lo)  # |distance| in units of the side's width
        np.subtract(1.0, t, out=t)
        np.maximum(t, 0.0, out=self.mu)
        return self.mu


class Fuzzy(PoseServoLaw):
    """Zero-order Sugeno fuzzy control of ``(c*t_c, θu)`` on the error and its rate (module docstring)."""

    name = "fuzzy"
    Params = FuzzyParams
    params: FuzzyParams

    def __init__(
        self,
        T_cdes_object: np.ndarray,
        params: FuzzyParams | None = None,
        symmetry_group: Sequence[np.ndarray] | None = None,
    ) -> None:
        p = params or FuzzyParams()
        group = np.array([0, 0, 0, 1, 1, 1])
        self._e_scale = np.asarray(p.error_scale, dtype=np.float64)[group]
        self._r_scale = np.asarray(p.rate_scale, dtype=np.float64)[group]
        self._u_scale = np.asarray(p.output_scale, dtype=np.float64)[group]
        self._rules = np.asarray(p.rules, dtype=np.float64)  # (na, nb)
        self._mu_e = _Memberships(p.error_sets)
        self._mu_r = _Memberships(p.rate_sets)
        na, nb = self._rules.shape
        self._w = np.zeros((6, na, nb))
        self._num = np.zeros(6)
        self._den = np.zeros(6)
        self._xe = np.zeros(6)
        self._xr = np.zeros(6)
        self._u = np.zeros(6)
        super().__init__(T_cdes_object, p, symmetry_group)

    def _reset_state(self) -> None:
        self.rate = np.zeros(6)  # filtered de/dt (m/s, rad/s)
        self._e_prev: np.ndarray | None = None

    def evaluate(self, e: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """The feature rate ``u`` (6,) (m/s, rad/s) for error ``e`` (m, rad) and its rate (m/s, rad/s).

        Allocation-free: the result is an internal buffer, overwritten by the next call.
        """
        np.divide(e, self._e_scale, out=self._xe)
        np.clip(self._xe, self._mu_e.first_shoulder, self._mu_e.last_shoulder, out=self._xe)
        np.divide(rate, self._r_scale, out=self._xr)
        np.clip(self._xr, self._mu_r.first_shoulder, self._mu_r.last_shoulder, out=self._xr)
        mu_e = self._mu_e.evaluate(self._xe)
        mu_r = self._mu_r.evaluate(self._xr)
        np.multiply(mu_e[:, :, None], mu_r[:, None, :], out=self._w)  # AND = product
        np.sum(self._w, axis=(1, 2), out=self._den)
        np.multiply(self._w, self._rules, out=self._w)
        np.sum(self._w, axis=(1, 2), out=self._num)
        np.maximum(self._den, 1e-12, out=self._den)
        np.divide(self._num, self._den, out=self._u)
        np.multiply(self._u, self._u_scale, out=self._u)
        return self._u

    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        e = f.e
        if self._e_prev is not None and dt > 0.0:
            tau = self.params.rate_tau_s
            self.rate = (tau * self.rate + (e - self._e_prev)) / (tau + dt)
        self._e_prev = e
        u = self.evaluate(e, self.rate).copy()
        # the small-signal gain (1/s) on translation, for the log: slope of ZE..PS at zero rate
        return -twist_from_feature_rate(f, u), float(self._small_signal_gain())

    def _small_signal_gain(self) -> float:
        """d u / d e at e = ė = 0 on translation (1/s), from the rule table and the error sets."""
        sets = np.asarray(self.params.error_sets)
        i0 = int(np.argmin(np.abs(sets)))
        j0 = int(np.argmin(np.abs(np.asarray(self.params.rate_sets))))
        if i0 + 1 >= len(sets):
            return 0.0
        slope = (self._rules[i0 + 1, j0] - self._rules[i0, j0]) / (sets[i0 + 1] - sets[i0])
        return float(slope * self._u_scale[0] / self._e_scale[0])
