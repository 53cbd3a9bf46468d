"""Shared machinery of the pose-error servo laws (PBVS, PID).

A law is an object with explicit state, used as::

    law = PBVS(T_cdes_object, PBVS.Params(gain=0.5), symmetry_group=box_symmetry_group(size))
    cmd = law.compute(T_camera_object, t)      # once per vision frame
    cmd.v_c                                    # camera twist [v; ω] in the camera frame

The base class owns what every law needs: input validation, the choice of the
equivalent desired pose of a symmetric block at the start (and frame-to-frame
relabelling of the measurement), the smooth start factor and the convergence
test. Subclasses only map the features to a twist (:meth:`PoseServoLaw._control`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from pydantic import Field

from drivers.transforms import validate_T
from servo_app.control.features import PoseFeatures, pose_features
from servo_app.control.symmetry import (
    DEFAULT_ROTATION_WEIGHT,
    SymmetryChoice,
    align_to_reference,
    choose_desired,
    describe_rotation,
)
from servo_app.params import Bool, Float, StageParams


class LawParams(StageParams):
    """Parameters common to every pose servo law (``servo.<law>`` keys; SI units)."""

    smooth_start_s: Float = Field(
        0.1,
        ge=0.0,
        le=10.0,
        description="smooth start time constant τ, s: the twist is multiplied by 1-exp(-(t-t0)/τ), "
        "so the first command is 0; 0 disables it",
    )
    symmetry_rotation_weight: Float = Field(
        DEFAULT_ROTATION_WEIGHT,
        gt=0.0,
        description="weight (m/rad) of rotation against translation when choosing the nearest equivalent "
        "desired pose of a symmetric block",
    )
    track_symmetry: Bool = Field(
        True,
        description="relabel every measurement as the symmetric equivalent nearest the previous one "
        "(protects against an estimator flipping between equivalent poses)",
    )

    def describe(self) -> str:
        """One line for summaries (laws add their gains)."""
        return f"smooth start {self.smooth_start_s:g} s"


@dataclass(frozen=True)
class TwistCommand:
    """Output of a servo law for one measurement.

    Attributes:
        v_c: camera twist ``[v (m/s); ω (rad/s)]`` expressed in the current camera frame.
        features: the pose error ``(c*t_c, θu)`` it was computed from.
        gain: the law's effective gain (λ for PBVS, kp-norm for PID), 1/s.
        smooth_factor: smooth start factor in [0, 1] already applied to ``v_c``.
        t: time of the measurement (s).
        law: "pbvs" or "pid".
        symmetry: a log line when a symmetric-equivalent choice was made on this call, else "".
    """

    v_c: np.ndarray
    features: PoseFeatures
    gain: float
    smooth_factor: float
    t: float
    law: str
    symmetry: str = ""

    @property
    def e(self) -> np.ndarray:
        """Error 6-vector ``[c*t_c (m); θu (rad)]``."""
        return self.features.e

    @property
    def translation_error(self) -> float:
        return self.features.translation_error

    @property
    def rotation_error(self) -> float:
        return self.features.rotation_error


class PoseServoLaw(abc.ABC):
    """Base of the laws driving the camera to ``T_cdes_object`` (see module docstring).

    Args:
        T_cdes_object: desired pose of the object in the desired camera frame (4x4, m).
        params: law parameters (an instance of the law's ``Params``; defaults if None).
        symmetry_group: proper rotations (3x3, object frame) under which the target looks
            the same (see :func:`servo_app.control.symmetry.box_symmetry_group`); ``None`` = none.
    """

    name: ClassVar[str] = "law"
    #: The law's parameter model: the ``servo.<name>`` section of a config is validated against it.
    Params: ClassVar[type[LawParams]] = LawParams

    def __init__(
        self,
        T_cdes_object: np.ndarray,
        params: LawParams | None = None,
        symmetry_group: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.T_cdes_object_nominal = validate_T(T_cdes_object, "T_cdes_object").copy()
        if params is None:
            params = self.Params()
        if not isinstance(params, self.Params):
            raise TypeError(
                f"{type(self).__name__} takes {self.Params.__name__}, got {type(params).__name__}"
            )
        self.params = params
        group = [np.asarray(S, dtype=float) for S in (symmetry_group or [np.eye(3)])]
        if not group or not np.allclose(group[0], np.eye(3)):
            group = [np.eye(3), *[S for S in group if not np.allclose(S, np.eye(3))]]
        self.symmetry_group: tuple[np.ndarray, ...] = tuple(group)
        self.reset()

    # -- state ------------------------------------------------------------
    def reset(self) -> None:
        """Forget the run: the next :meth:`compute` (or :meth:`start`) starts afresh."""
        self.T_cdes_object = self.T_cdes_object_nominal.copy()
        self.symmetry_choice: SymmetryChoice | None = None
        self.t0: float | None = None
        self._t_prev: float | None = None
        self._T_prev: np.ndarray | None = None
        self._relabel_index = 0
        self._reset_state()

    @property
    def started(self) -> bool:
        return self.t0 is not None

    def start(self, T_camera_object: np.ndarray, t: float) -> SymmetryChoice:
        """Begin a run at time ``t`` (s): choose the equivalent desired pose nearest the current one."""
        T = validate_T(T_camera_object, "T_camera_object")
        self.reset()
        self.symmetry_choice = choose_desired(
            self.T_cdes_object_nominal, T, self.symmetry_group, self.params.symmetry_rotation_weight
        )
        self.T_cdes_object = self.symmetry_choice.T_cdes_object
        self.t0 = float(t)
        return self.symmetry_choice

    def compute(self, T_camera_object: np.ndarray, t: float) -> TwistCommand:
        """Camera twist for the measurement ``T_camera_object`` taken at time ``t`` (s).

        Raises:
            ValueError: ``T_camera_object`` is not a finite rigid 4x4, or ``t`` goes backwards.
        """
        T = validate_T(T_camera_object, "T_camera_object")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        note = ""
        if self.t0 is None:
            note = self.start(T, t).message
        elif self._t_prev is not None and t < self._t_prev:
            raise ValueError(f"time went backwards: {t} < {self._t_prev}")
        if self.params.track_symmetry and len(self.symmetry_group) > 1 and self._T_prev is not None:
            T, idx = align_to_reference(T, self._T_prev, self.symmetry_group)
            if idx != self._relabel_index:
                note = (
                    f"symmetry: measurement relabelled by {describe_rotation(self.symmetry_group[idx])} "
                    "to stay continuous with the previous frame"
                )
                self._relabel_index = idx
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        self._t_prev, self._T_prev = t, T

        f = pose_features(self.T_cdes_object, T)
        v_c, gain = self._control(f, dt)
        tau = self.params.smooth_start_s
        factor = 1.0 if tau == 0.0 else 1.0 - math.exp(-(t - self.t0) / tau)  # type: ignore[operator]
        return TwistCommand(v_c * factor, f, gain, factor, t, self.name, note)

    # -- for subclasses -----------------------------------------------------
    def _reset_state(self) -> None:  # noqa: B027 - optional hook
        """Clear the subclass' own state (integrators, filters)."""

    @abc.abstractmethod
    def _control(self, f: PoseFeatures, dt: float) -> tuple[np.ndarray, float]:
        """Return (camera twist before the smooth start factor, effective gain) for features ``f``.

        ``dt`` is the time since the previous call (s), 0 on the first call.
        """
