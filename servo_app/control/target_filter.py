"""Estimate of the target pose ``T_base_object`` between (and from) vision measurements.

Three estimators with one interface (``reset``, ``update``, ``predict``, ``initialized``);
:func:`make_filter` builds the one ``FilterParams.model`` names:

* :class:`ManeuveringTargetFilter` (``model: imm``, the default) -- the moving-target tracking
  mode. A constant-velocity filter alone lags every start, stop and reversal of the AGV: until
  its velocity estimate has turned, the servo's feed-forward drives the camera the wrong way.
  This is an interacting-multiple-model (IMM) filter of two motion models: constant velocity
  (CV, cruise) and constant acceleration (CA, white jerk: a manoeuvre). Each axis of a block
  (position: the object origin in the base frame, m; orientation: a rotation vector, rad, base
  axes) has the state (value, rate, acceleration); the CV model holds the acceleration at 0::

      CV:  F = [[1, dt, 0], [0, 1, 0], [0, 0, 0]]       Q = q_a [[dt³/3, dt²/2, 0], [dt²/2, dt, 0], 0]
      CA:  F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]  Q = q_j [[dt⁵/20, dt⁴/8, dt³/6],
                                                                 [dt⁴/8,  dt³/3, dt²/2],
                                                                 [dt³/6,  dt²/2, dt]]

  with ``H = [1, 0, 0]``, ``R = σ²`` (``q_a`` = ``cruise_accel_psd`` m²/s³, ``q_j`` =
  ``jerk_psd`` m²/s⁵; for the orientation ``cruise_alpha_psd``, ``angular_jerk_psd`` in rad).
  At each measurement the models' states are mixed with the probabilities of a switch within
  ``dt`` (mean stays ``cruise_sojourn_s`` and ``maneuver_sojourn_s``), each model is predicted
  and corrected, and its probability is updated with the measurement's likelihood under it
  (the 3 axes of a block together: the target manoeuvres as one body). The estimate is the
  probability-weighted mean: in cruise nearly the stiff CV filter's (little noise in the
  feed-forward), in a manoeuvre the CA filter's, whose velocity turns with the target's and
  whose acceleration is extrapolated too (for at most ``accel_horizon_s``). The orientation is a
  rotation vector about a reference moved onto the estimate after every measurement. By default
  only the position has the CA model (``maneuvering_orientation`` false): the orientation is
  constant velocity with ``alpha_psd``, as in :class:`ConstantVelocityFilter` -- with the CA model
  the RGB-D orientation's noise while the camera moves fast reads as angular manoeuvres, and the
  feed-forward's rate stepped by up to 0.4 rad/s between frames after a hand-over (sim bench).
* :class:`ConstantVelocityFilter` (``model: cv``) -- a Kalman
  filter with a constant-velocity model per axis of the object position (base
  frame) and, multiplicatively, of its orientation: the orientation estimate
  ``R`` is corrected by the rotation vector of ``R_meas R_predᵀ`` (an
  error-state filter on SO(3), base-frame axes), with angular velocity ω as
  the rate state. Each of the 6 axes is a 2-state (value, rate) filter with
  the white-acceleration process model::

      F = [[1, dt], [0, 1]],  Q = q [[dt³/3, dt²/2], [dt²/2, dt]],  H = [1, 0],  R = σ²

  (``q`` = ``accel_psd`` for position in m²/s³, ``alpha_psd`` for rotation in
  rad²/s³). Because the six axes share F, Q, H and R they share one 2x2
  covariance per block (translation / rotation), which keeps ``update`` cheap.
  :meth:`predict` extrapolates the pose to any later time with the estimated
  twist, which is also the velocity feed-forward of the servo.
  :class:`ManeuveringTargetFilter` adds the estimated acceleration, used for at most
  ``accel_horizon_s`` of extrapolation (:meth:`TargetEstimate.at`).
* :class:`LastMeasurement` -- feedback only (the paper's scheme): the newest
  measurement is held unchanged and the velocity is zero.

Measurements are expected in time order (a measurement older than the last
one is ignored and reported by the return value). Symmetric targets: pass the
proper rotations of the block (``box_symmetry_group``) and each measurement is
relabelled as the equivalent pose nearest the prediction before it is fused,
so an estimator that flips between equivalent labellings cannot spin the
estimate by 180°.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar, Literal

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field

from drivers.transforms import validate_T
from servo_app.control.symmetry import align_to_reference


class FilterParams(BaseModel):
    """Motion and noise model of the target filter (SI units; see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Literal["imm", "cv"] = Field(
        "imm",
        description="imm = constant velocity and constant acceleration, interacting (tracks starts, "
        "stops and reversals); cv = constant velocity only",
    )
    position_sigma: float = Field(3e-4, gt=0, description="Measurement noise std of the position (m).")
    rotation_sigma: float = Field(2e-3, gt=0, description="Measurement noise std of the orientation (rad).")
    accel_psd: float = Field(
        5e-4, gt=0, description="White-acceleration spectral density of the position model (m²/s³)."
    )
    alpha_psd: float = Field(
        1e-4,
        gt=0,
        description="White angular-acceleration spectral density of the orientation model (rad²/s³).",
    )
    initial_velocity_sigma: float = Field(0.1, gt=0, description="Prior std of the velocity (m/s).")
    initial_omega_sigma: float = Field(0.5, gt=0, description="Prior std of the angular velocity (rad/s).")
    cruise_accel_psd: float = Field(
        2e-5,
        gt=0,
        description="imm: white-acceleration spectral density of the position's CV (cruise) model; "
        "the CA model takes the manoeuvres, so it is far below accel_psd (m²/s³).",
    )
    cruise_alpha_psd: float = Field(
        2e-5,
        gt=0,
        description="imm: white angular-acceleration spectral density of the orientation's CV (cruise) "
        "model (rad²/s³).",
    )
    jerk_psd: float = Field(
        0.3, gt=0, description="imm: white-jerk spectral density of the position's CA model (m²/s⁵)."
    )
    angular_jerk_psd: float = Field(
        1.0,
        gt=0,
        description="imm: white angular-jerk spectral density of the orientation's CA model (rad²/s⁵).",
    )
    initial_accel_sigma: float = Field(0.5, gt=0, description="imm: prior std of the acceleration (m/s²).")
    initial_alpha_sigma: float = Field(
        2.0, gt=0, description="imm: prior std of the angular acceleration (rad/s²)."
    )
    cruise_sojourn_s: float = Field(
        1.0, gt=0, description="imm: mean time the target keeps a constant velocity before it manoeuvres (s)."
    )
    maneuver_sojourn_s: float = Field(
        2.0, gt=0, description="imm: mean duration of a manoeuvre (acceleration, s)."
    )
    initial_maneuver_probability: float = Field(
        0.1, gt=0, lt=1, description="imm: probability of the CA model at a (re)start (unitless)."
    )
    maneuvering_orientation: bool = Field(
        False,
        description="imm: the orientation has the constant-acceleration model too; off (the default), it is "
        "constant velocity with alpha_psd, as in the cv filter -- the RGB-D orientation's noise while the "
        "camera moves fast is taken for angular manoeuvres, and the feed-forward's rate steps by up to "
        "0.4 rad/s between frames after a hand-over",
    )
    accel_horizon_s: float = Field(
        0.1,
        ge=0,
        description="imm: the estimated acceleration extrapolates the pose for at most this long after "
        "the estimate; beyond it the velocity is held (s; bounds the drift of an old estimate)",
    )
    gate_sigma: float = Field(
        0.0,
        ge=0,
        description="Reject a measurement whose innovation norm exceeds this many predicted stds (0 = off).",
    )
    max_rejections: int = Field(
        1, ge=0, description="Consecutive outliers rejected before the next one is fused anyway."
    )


@dataclass(frozen=True)
class TargetEstimate:
    """Target pose and twist at time ``t`` (base frame).

    Attributes:
        T_base_object: pose (4x4, m).
        v: linear velocity of the object origin (m/s, base axes).
        omega: angular velocity (rad/s, base axes).
        t: time of the estimate (s, run clock).
        t_measurement: time of the newest fused measurement (s).
        a: linear acceleration of the object origin (m/s², base axes; zero for the CV filter).
        alpha: angular acceleration (rad/s², base axes).
        accel_horizon_s: ``a`` and ``alpha`` act for at most this long after ``t`` (s); 0 = never.
    """

    T_base_object: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    t: float
    t_measurement: float
    a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_horizon_s: float = 0.0

    @property
    def age(self) -> float:
        """Seconds between the newest measurement and the estimate."""
        return self.t - self.t_measurement

    def _accel_terms(self, t: float) -> tuple[float, float, float]:
        """``(dt, h, s)``: time since the estimate (s), the part of it the acceleration acts on
        (``h = min(dt, accel_horizon_s)``, s) and its displacement factor ``∫₀^dt min(τ, h) dτ`` (s²)."""
        dt = max(0.0, float(t) - self.t)
        h = min(dt, self.accel_horizon_s)
        return dt, h, h * h / 2.0 + h * (dt - h)

    def at(self, t: float) -> np.ndarray:
        """``T_base_object`` extrapolated from this estimate to time ``t`` (s) with its twist (and its
        acceleration, for at most ``accel_horizon_s``); rotations as base-frame rotation vectors."""
        dt, _, s = self._accel_terms(t)
        if dt == 0.0:
            return self.T_base_object.copy()
        T = np.eye(4)
        T[:3, :3] = pin.exp3(self.omega * dt + self.alpha * s) @ self.T_base_object[:3, :3]
        T[:3, 3] = self.T_base_object[:3, 3] + self.v * dt + self.a * s
        return T

    def twist_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m/s) and angular (rad/s) velocity at time ``t`` (s), base axes: the estimate's
        twist plus its acceleration over at most ``accel_horizon_s``."""
        _, h, _ = self._accel_terms(t)
        return self.v + self.a * h, self.omega + self.alpha * h


class FilterOutcome(str, Enum):
    """What :meth:`TargetFilter.update` did with a measurement."""

    NONE = ""
    FUSED = "fused"
    OLD = "old"  # older than the estimate: ignored
    OUTLIER = "outlier"  # innovation beyond the gate: rejected


class TargetFilter(abc.ABC):
    """A base-frame estimate of the target pose (see module docstring); one interface, two estimators."""

    #: True when :meth:`predict` extrapolates with an estimated twist (velocity feed-forward).
    feed_forward: ClassVar[bool]
    #: Time of the last fused measurement (s); set by every subclass.
    _t: float

    def __init__(self, symmetry_group: Sequence[np.ndarray] | None = None) -> None:
        self.symmetry_group = tuple(np.asarray(S, dtype=float) for S in (symmetry_group or [np.eye(3)]))
        self.initialized = False
        self.n_updates = 0
        self.last_outcome = FilterOutcome.NONE

    def align(self, T_base_object: np.ndarray, t: float) -> np.ndarray:
        """The symmetric equivalent of a measurement nearest the estimate at ``t`` (s)."""
        if not self.initialized or len(self.symmetry_group) < 2:
            return np.asarray(T_base_object, dtype=np.float64)
        return align_to_reference(T_base_object, self.predict(t).T_base_object, self.symmetry_group)[0]

    def _begin_update(self, T_base_object: np.ndarray, t: float) -> tuple[np.ndarray, float] | bool:
        """The common start of a Kalman update: the measurement aligned to the estimate and the time
        since the last one (s), or the update's result when it ends here -- True: the first
        measurement (the filter starts from it), False: older than the last one (``"old"``).
        """
        T = validate_T(T_base_object, "T_base_object")
        t = float(t)
        if not self.initialized:
            self.reset(T, t)
            self.last_outcome = FilterOutcome.FUSED
            return True
        dt = t - self._t
        if dt < 0.0:
            self.last_outcome = FilterOutcome.OLD
            return False
        return self.align(T, t), dt

    @abc.abstractmethod
    def reset(self, T_base_object: np.ndarray | None = None, t: float = 0.0) -> None:
        """Forget everything; with a pose (4x4, m), start from it at time ``t`` (s)."""

    @abc.abstractmethod
    def update(self, T_base_object: np.ndarray, t: float) -> bool:
        """Fuse a measurement taken at ``t`` (s); False when it was not fused (see ``last_outcome``)."""

    @abc.abstractmethod
    def predict(self, t: float) -> TargetEstimate:
        """The estimate at time ``t`` (s)."""


class _Block2:
    """Shared-covariance (value, rate) Kalman filter of three axes."""

    def __init__(self, sigma: float, psd: float, rate_sigma: float) -> None:
        self.r = sigma**2
        self.psd = psd
        self.rate_var = rate_sigma**2
        self.P = np.diag([self.r, self.rate_var])

    def reset(self) -> None:
        self.P = np.diag([self.r, self.rate_var])

    def predicted(self, dt: float) -> np.ndarray:
        """Covariance after ``dt`` s of the white-acceleration model (not stored)."""
        if dt <= 0.0:
            return self.P.copy()
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.psd * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        return F @ self.P @ F.T + Q

    def innovation_std(self, P: np.ndarray) -> float:
        return float(np.sqrt(P[0, 0] + self.r))

    def correct(self, P: np.ndarray) -> np.ndarray:
        """Store the posterior of prior ``P``; returns the gain (value, rate)."""
        K = P[:, 0] / (P[0, 0] + self.r)
        P = P - np.outer(K, P[0, :])
        self.P = 0.5 * (P + P.T)
        return K


class ConstantVelocityFilter(TargetFilter):
    """Constant-velocity Kalman filter on ``T_base_object`` (see module docstring)."""

    feed_forward = True

    def __init__(
        self, params: FilterParams | None = None, symmetry_group: Sequence[np.ndarray] | None = None
    ) -> None:
        super().__init__(symmetry_group)
        self.params = params or FilterParams()
        p = self.params
        self._pos = _Block2(p.position_sigma, p.accel_psd, p.initial_velocity_sigma)
        self._rot = _Block2(p.rotation_sigma, p.alpha_psd, p.initial_omega_sigma)
        self.n_rejected = 0
        self._rejected = 0
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._R = np.eye(3)
        self._w = np.zeros(3)
        self._t = 0.0

    def reset(self, T_base_object: np.ndarray | None = None, t: float = 0.0) -> None:
        """Forget everything; with a pose, start from it at rest at time ``t`` (s)."""
        self._pos.reset()
        self._rot.reset()
        self._v = np.zeros(3)
        self._w = np.zeros(3)
        self.n_updates = 0
        self._rejected = 0
        if T_base_object is None:
            self.initialized = False
            return
        T = validate_T(T_base_object, "T_base_object")
        self._p = T[:3, 3].copy()
        self._R = T[:3, :3].copy()
        self._t = float(t)
        self.initialized = True
        self.n_updates = 1

    def update(self, T_base_object: np.ndarray, t: float) -> bool:
        """Fuse a measurement taken at time ``t`` (s); False when not fused.

        Not fused: older than the last one (``last_outcome == "old"``), or an outlier
        (``"outlier"``: innovation norm above ``gate_sigma`` times its predicted std;
        after ``max_rejections`` consecutive outliers the next one is fused anyway).
        """
        start = self._begin_update(T_base_object, t)
        if isinstance(start, bool):
            return start
        T, dt = start
        t = float(t)
        # predict
        p = self._p + self._v * dt
        R = pin.exp3(self._w * dt) @ self._R
        P_pos, P_rot = self._pos.predicted(dt), self._rot.predicted(dt)
        innov = T[:3, 3] - p
        r = pin.log3(T[:3, :3] @ R.T)  # base-frame rotation vector of the innovation
        # gate: an innovation far outside its predicted spread is an outlier (not fused)
        gate = self.params.gate_sigma
        if gate > 0 and self._rejected < self.params.max_rejections:
            d_pos = float(np.linalg.norm(innov)) / self._pos.innovation_std(P_pos)
            d_rot = float(np.linalg.norm(r)) / self._rot.innovation_std(P_rot)
            if max(d_pos, d_rot) > gate:
                self._rejected += 1
                self.n_rejected += 1
                self.last_outcome = FilterOutcome.OUTLIER
                return False
        self._rejected = 0
        # correct
        K = self._pos.correct(P_pos)
        self._p = p + K[0] * innov
        self._v = self._v + K[1] * innov
        K = self._rot.correct(P_rot)
        self._R = pin.exp3(K[0] * r) @ R
        self._w = self._w + K[1] * r
        self._t = t
        self.n_updates += 1
        self.last_outcome = FilterOutcome.FUSED
        return True

    def predict(self, t: float) -> TargetEstimate:
        """Pose and twist extrapolated to time ``t`` (s); requires :attr:`initialized`."""
        if not self.initialized:
            raise RuntimeError("the target filter has no measurement yet")
        dt = max(0.0, float(t) - self._t)
        T = np.eye(4)
        T[:3, :3] = pin.exp3(self._w * dt) @ self._R
        T[:3, 3] = self._p + self._v * dt
        return TargetEstimate(T, self._v.copy(), self._w.copy(), float(t), self._t)

    @property
    def velocity_std(self) -> tuple[float, float]:
        """Posterior std of the velocity (m/s) and angular velocity (rad/s) per axis."""
        return float(np.sqrt(self._pos.P[1, 1])), float(np.sqrt(self._rot.P[1, 1]))


class _ImmBlock:
    """IMM of a constant-velocity and a constant-acceleration model for three axes.

    State per model and axis: (value, rate, acceleration); covariances per model and axis (the
    mixing makes them differ between axes). Model 0 is CV (acceleration held at zero), model 1 CA.
    One pair of model probabilities for the three axes (one body manoeuvres).
    """

    def __init__(
        self,
        sigma: float,
        accel_psd: float,
        jerk_psd: float,
        rate_sigma: float,
        accel_sigma: float,
        sojourn_s: tuple[float, float],
        p_maneuver: float,
    ) -> None:
        self.r = sigma**2
        self.q = (accel_psd, jerk_psd)
        self.rate_var = rate_sigma**2
        self.accel_var = accel_sigma**2
        self.sojourn_s = sojourn_s
        self.p_maneuver = p_maneuver
        self.x = np.zeros((2, 3, 3))  # model, axis, (value, rate, acceleration)
        self.P = np.zeros((2, 3, 3, 3))  # model, axis, 3x3
        self.mu = np.array([1.0 - p_maneuver, p_maneuver])
        self.reset(np.zeros(3))

    def reset(self, value: np.ndarray) -> None:
        """Start at ``value`` (3,) at rest, with the prior covariances and mode probabilities."""
        self.x[:] = 0.0
        self.x[:, :, 0] = np.asarray(value, dtype=np.float64)
        self.P[0] = np.diag([self.r, self.rate_var, 0.0])
        self.P[1] = np.diag([self.r, self.rate_var, self.accel_var])
        self.mu = np.array([1.0 - self.p_maneuver, self.p_maneuver])

    @staticmethod
    def _F(dt: float) -> np.ndarray:
        """Transition matrices (2, 3, 3) of CV and CA over ``dt`` s."""
        F = np.zeros((2, 3, 3))
        F[0] = [[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]
        F[1] = [[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]
        return F

    def _Q(self, dt: float) -> np.ndarray:
        """Process noise (2, 3, 3) of CV (white acceleration) and CA (white jerk) over ``dt`` s."""
        Q = np.zeros((2, 3, 3))
        qa, qj = self.q
        Q[0, :2, :2] = qa * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        Q[1] = qj * np.array(
            [
                [dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                [dt**3 / 6.0, dt**2 / 2.0, dt],
            ]
        )
        return Q

    def combined(self, dt: float = 0.0) -> np.ndarray:
        """Probability-weighted (value, rate, acceleration) per axis (3, 3), ``dt`` s ahead (not stored)."""
        x = self.x if dt <= 0.0 else np.einsum("mij,maj->mai", self._F(dt), self.x)
        return np.einsum("m,mai->ai", self.mu, x)

    def propose(self, z: np.ndarray, dt: float) -> tuple[tuple[np.ndarray, ...], float]:
        """Mix, predict over ``dt`` s and correct with the measurement ``z`` (3,) without storing.

        Returns the posterior ``(x, P, mu)`` for :meth:`commit` and the innovation's norm over the
        mixture's predicted per-axis std (for the outlier gate).
        """
        # mixing: the probability of having been in model i given model j now
        stay = np.exp(-max(dt, 0.0) / np.asarray(self.sojourn_s))
        Pi = np.array([[stay[0], 1.0 - stay[0]], [1.0 - stay[1], stay[1]]])  # Pi[i, j] = p(i -> j)
        c = Pi.T @ self.mu
        w = Pi * self.mu[:, None] / np.maximum(c[None, :], 1e-300)  # w[i, j]
        x0 = np.einsum("ij,iak->jak", w, self.x)
        d = self.x[:, None] - x0[None]  # (i, j, axis, 3)
        P0 = np.einsum("ij,iakl->jakl", w, self.P) + np.einsum("ij,ijak,ijal->jakl", w, d, d)
        # predict each model
        F, Q = self._F(dt), self._Q(dt)
        xp = np.einsum("mij,maj->mai", F, x0)
        Pp = np.einsum("mik,makl,mjl->maij", F, P0, F) + Q[:, None]
        # correct (H = [1, 0, 0] on every axis)
        S = Pp[:, :, 0, 0] + self.r  # (model, axis)
        y = np.asarray(z, dtype=np.float64)[None, :] - xp[:, :, 0]
        K = Pp[:, :, :, 0] / S[:, :, None]  # (model, axis, 3)
        x = xp + K * y[:, :, None]
        P = Pp - K[:, :, :, None] * Pp[:, :, None, 0, :]
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        # model probabilities from the measurement's likelihood under each (log domain)
        log_l = -0.5 * np.sum(y * y / S + np.log(2.0 * np.pi * S), axis=1)
        log_p = log_l + np.log(np.maximum(c, 1e-300))
        mu = np.exp(log_p - log_p.max())
        mu = mu / mu.sum()
        # the gate: the innovation against the mixture's predicted spread
        z_hat = c @ xp[:, :, 0]
        var = c @ (S + (xp[:, :, 0] - z_hat[None]) ** 2)  # per axis
        d_gate = float(np.linalg.norm(np.asarray(z) - z_hat)) / float(np.sqrt(np.mean(var)))
        return (x, P, mu), d_gate

    def commit(self, posterior: tuple[np.ndarray, ...]) -> None:
        self.x, self.P, self.mu = posterior

    def shift(self, delta: np.ndarray) -> None:
        """Re-centre the values by ``-delta`` (3,) (the orientation's reference moved by ``delta``)."""
        self.x[:, :, 0] -= np.asarray(delta, dtype=np.float64)[None, :]

    @property
    def maneuver_probability(self) -> float:
        return float(self.mu[1])


class ManeuveringTargetFilter(TargetFilter):
    """IMM (constant velocity + constant acceleration) filter on ``T_base_object`` (module docstring).

    The position's state is the object origin in the base frame (m); the orientation's is the
    rotation vector (rad, base axes) of the orientation relative to a reference ``R_ref``, which is
    moved onto the estimate after every measurement (so the rotation vectors stay small).
    """

    feed_forward = True

    def __init__(
        self, params: FilterParams | None = None, symmetry_group: Sequence[np.ndarray] | None = None
    ) -> None:
        super().__init__(symmetry_group)
        self.params = params or FilterParams()
        p = self.params
        sojourn = (p.cruise_sojourn_s, p.maneuver_sojourn_s)
        pm = p.initial_maneuver_probability
        self._pos = _ImmBlock(
            p.position_sigma,
            p.cruise_accel_psd,
            p.jerk_psd,
            p.initial_velocity_sigma,
            p.initial_accel_sigma,
            sojourn,
            pm,
        )
        if p.maneuvering_orientation:
            self._rot = _ImmBlock(
                p.rotation_sigma,
                p.cruise_alpha_psd,
                p.angular_jerk_psd,
                p.initial_omega_sigma,
                p.initial_alpha_sigma,
                sojourn,
                pm,
            )
        else:  # constant velocity only: the CV model never leaves, the CA model is never entered
            self._rot = _ImmBlock(
                p.rotation_sigma,
                p.alpha_psd,
                p.angular_jerk_psd,
                p.initial_omega_sigma,
                p.initial_alpha_sigma,
                (math.inf, p.maneuver_sojourn_s),
                0.0,
            )
        self.n_rejected = 0
        self._rejected = 0
        self._R_ref = np.eye(3)
        self._t = 0.0

    def reset(self, T_base_object: np.ndarray | None = None, t: float = 0.0) -> None:
        """Forget everything; with a pose (4x4, m), start from it at rest at time ``t`` (s)."""
        self.n_updates = 0
        self._rejected = 0
        if T_base_object is None:
            self.initialized = False
            self._pos.reset(np.zeros(3))
            self._rot.reset(np.zeros(3))
            return
        T = validate_T(T_base_object, "T_base_object")
        self._pos.reset(T[:3, 3])
        self._rot.reset(np.zeros(3))
        self._R_ref = T[:3, :3].copy()
        self._t = float(t)
        self.initialized = True
        self.n_updates = 1

    def update(self, T_base_object: np.ndarray, t: float) -> bool:
        """Fuse a measurement taken at time ``t`` (s); False when not fused (as
        :meth:`ConstantVelocityFilter.update`: ``"old"``, or ``"outlier"`` beyond the gate)."""
        start = self._begin_update(T_base_object, t)
        if isinstance(start, bool):
            return start
        T, dt = start
        t = float(t)
        pos, d_pos = self._pos.propose(T[:3, 3], dt)
        rot, d_rot = self._rot.propose(pin.log3(T[:3, :3] @ self._R_ref.T), dt)
        gate = self.params.gate_sigma
        if gate > 0 and self._rejected < self.params.max_rejections and max(d_pos, d_rot) > gate:
            self._rejected += 1
            self.n_rejected += 1
            self.last_outcome = FilterOutcome.OUTLIER
            return False
        self._rejected = 0
        self._pos.commit(pos)
        self._rot.commit(rot)
        delta = self._rot.combined()[:, 0]  # re-centre the orientation's reference on the estimate
        self._R_ref = pin.exp3(delta) @ self._R_ref
        self._rot.shift(delta)
        self._t = t
        self.n_updates += 1
        self.last_outcome = FilterOutcome.FUSED
        return True

    def predict(self, t: float) -> TargetEstimate:
        """Pose, twist and acceleration extrapolated to time ``t`` (s); requires :attr:`initialized`."""
        if not self.initialized:
            raise RuntimeError("the target filter has no measurement yet")
        dt = max(0.0, float(t) - self._t)
        xp, xr = self._pos.combined(dt), self._rot.combined(dt)
        T = np.eye(4)
        T[:3, :3] = pin.exp3(xr[:, 0]) @ self._R_ref
        T[:3, 3] = xp[:, 0]
        return TargetEstimate(
            T,
            xp[:, 1].copy(),
            xr[:, 1].copy(),
            float(t),
            self._t,
            a=xp[:, 2].copy(),
            alpha=xr[:, 2].copy(),
            accel_horizon_s=self.params.accel_horizon_s,
        )

    @property
    def maneuver_probability(self) -> tuple[float, float]:
        """Probability of the constant-acceleration model: position, orientation (unitless)."""
        return self._pos.maneuver_probability, self._rot.maneuver_probability


class LastMeasurement(TargetFilter):
    """Feedback-only estimate: the newest measurement, held, with zero velocity."""

    feed_forward = False

    def __init__(self, symmetry_group: Sequence[np.ndarray] | None = None) -> None:
        super().__init__(symmetry_group)
        self._T = np.eye(4)
        self._t = 0.0

    def reset(self, T_base_object: np.ndarray | None = None, t: float = 0.0) -> None:
        self.n_updates = 0
        if T_base_object is None:
            self.initialized = False
            return
        self._T = validate_T(T_base_object, "T_base_object").copy()
        self._t = float(t)
        self.initialized = True
        self.n_updates = 1

    def update(self, T_base_object: np.ndarray, t: float) -> bool:
        T = validate_T(T_base_object, "T_base_object")
        if self.initialized and float(t) < self._t:
            self.last_outcome = FilterOutcome.OLD
            return False
        self.last_outcome = FilterOutcome.FUSED
        self._T = self.align(T, t).copy()
        self._t = float(t)
        self.initialized = True
        self.n_updates += 1
        return True

    def predict(self, t: float) -> TargetEstimate:
        if not self.initialized:
            raise RuntimeError("the target estimate has no measurement yet")
        return TargetEstimate(self._T.copy(), np.zeros(3), np.zeros(3), float(t), self._t)


def make_filter(
    params: FilterParams | None = None, symmetry_group: Sequence[np.ndarray] | None = None
) -> TargetFilter:
    """The feed-forward filter ``params.model`` names: ``imm`` -> :class:`ManeuveringTargetFilter`,
    ``cv`` -> :class:`ConstantVelocityFilter`."""
    params = params or FilterParams()
    if params.model == "cv":
        return ConstantVelocityFilter(params, symmetry_group)
    return ManeuveringTargetFilter(params, symmetry_group)


def camera_twist_following(
    T_base_camera: np.ndarray, T_base_object: np.ndarray, v: np.ndarray, omega: np.ndarray
) -> np.ndarray:
    """Camera twist ``[v; ω]`` (camera frame) that keeps ``T_camera_object`` constant.

    The object moves with linear velocity ``v`` (of its origin) and angular
    velocity ``omega``, both in base axes; a camera rigidly attached to it
    has origin velocity ``v + ω × (p_camera - p_object)``.
    """
    R_bc = np.asarray(T_base_camera)[:3, :3]
    lever = np.asarray(T_base_camera)[:3, 3] - np.asarray(T_base_object)[:3, 3]
    v_cam = np.asarray(v) + np.cross(omega, lever)
    return np.concatenate([R_bc.T @ v_cam, R_bc.T @ np.asarray(omega)])
