"""Estimate of the target pose ``T_base_object`` between (and from) vision measurements.

Two estimators with one interface (``reset``, ``update``, ``predict``, ``initialized``):

* :class:`ConstantVelocityFilter` -- the moving-target tracking mode. A Kalman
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
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import ClassVar

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field

from drivers.transforms import validate_T
from servo_app.control.symmetry import align_to_reference


class FilterParams(BaseModel):
    """Noise model of :class:`ConstantVelocityFilter` (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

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
    """

    T_base_object: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    t: float
    t_measurement: float

    @property
    def age(self) -> float:
        """Seconds between the newest measurement and the estimate."""
        return self.t - self.t_measurement

    def at(self, t: float) -> np.ndarray:
        """``T_base_object`` extrapolated from this estimate to time ``t`` (s) with its twist."""
        dt = max(0.0, float(t) - self.t)
        if dt == 0.0:
            return self.T_base_object.copy()
        T = np.eye(4)
        T[:3, :3] = pin.exp3(self.omega * dt) @ self.T_base_object[:3, :3]
        T[:3, 3] = self.T_base_object[:3, 3] + self.v * dt
        return T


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
        T = self.align(T, t)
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
