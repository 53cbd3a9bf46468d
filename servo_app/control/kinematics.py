"""Panda kinematics with pinocchio (Model/Data split, finger joints locked).

``PandaKinematics`` owns one immutable ``pin.Model`` (the 7 arm joints; the two
finger joints are removed with ``pin.buildReducedModel`` at q = 0) and one
reusable ``pin.Data`` work buffer. The Data makes an instance **not thread-safe**:
give each thread its own instance, or call :meth:`PandaKinematics.clone` (it
shares the Model and creates a fresh Data).

Frames: base = ``panda_link0`` (the URDF root), flange = ``panda_link8``.
Twists are ``[v; ω]`` (linear first, pinocchio's order).

Jacobian reference (``reference=``):

* ``"local"`` (default): ``J·dq`` is the flange twist expressed in the flange
  frame -- what the joint mapping uses, since the camera twist is mapped to the
  flange through the hand-eye adjoint without involving the base.
* ``"local_world_aligned"``: the linear velocity of the flange origin and the
  angular velocity, both expressed in base-frame axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from drivers import panda_model
from drivers.transforms import invert, log6
from drivers.types import joint_vector

Reference = Literal["local", "local_world_aligned"]

_REFERENCES = {"local": pin.LOCAL, "local_world_aligned": pin.LOCAL_WORLD_ALIGNED}


class PandaKinematics:
    """Forward kinematics and frame Jacobian of the Panda flange (see module docstring).

    Args:
        urdf_path: URDF file; default ``drivers.panda_model.panda_urdf_path()``.
        frame: end frame, default ``panda_link8`` (the flange).
        model: reuse an already built reduced model (used by :meth:`clone`).
    """

    def __init__(
        self,
        urdf_path: str | Path | None = None,
        frame: str = panda_model.FLANGE_LINK,
        model: pin.Model | None = None,
    ) -> None:
        if model is None:
            model = self.build_model(urdf_path)
        if model.nq != len(panda_model.ARM_JOINTS):
            raise ValueError(f"expected a {len(panda_model.ARM_JOINTS)}-joint arm model, got nq={model.nq}")
        if not model.existFrame(frame):
            raise ValueError(f"frame {frame!r} is not in the Panda model")
        self.model: pin.Model = model
        self.data: pin.Data = model.createData()
        self.frame = frame
        self.frame_id: int = model.getFrameId(frame)

    @staticmethod
    def build_model(urdf_path: str | Path | None = None) -> pin.Model:
        """The 7-joint Panda model: URDF with the finger joints locked at 0."""
        path = str(urdf_path or panda_model.panda_urdf_path())
        full = pin.buildModelFromUrdf(path)
        lock = [full.getJointId(n) for n in panda_model.FINGER_JOINTS if full.existJointName(n)]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        names = tuple(model.names[1:])
        if names != panda_model.ARM_JOINTS:
            raise ValueError(f"unexpected joints in {path}: {names}")
        return model

    def clone(self) -> PandaKinematics:
        """Same Model, fresh Data (for use in another thread)."""
        return PandaKinematics(frame=self.frame, model=self.model)

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def q_min(self) -> np.ndarray:
        """URDF lower joint limits (rad)."""
        return np.array(self.model.lowerPositionLimit)

    @property
    def q_max(self) -> np.ndarray:
        """URDF upper joint limits (rad)."""
        return np.array(self.model.upperPositionLimit)

    def _q(self, q: np.ndarray) -> np.ndarray:
        return joint_vector(q, self.nq, "q")

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_flange`` (4x4, m) at joint positions ``q`` (rad)."""
        q = self._q(q)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.frame_id).homogeneous.copy()

    def jacobian(self, q: np.ndarray, reference: Reference = "local") -> np.ndarray:
        """6x7 frame Jacobian of the flange at ``q`` (see module docstring for ``reference``)."""
        q = self._q(q)
        ref = _REFERENCES[reference]
        return pin.computeFrameJacobian(self.model, self.data, q, self.frame_id, ref).copy()

    def ik(
        self,
        T_base_flange: np.ndarray,
        q_seed: np.ndarray,
        *,
        margin: float = 0.0,
        q_min: np.ndarray | None = None,
        q_max: np.ndarray | None = None,
        posture_gain: float = 0.0,
        damping: float = 1e-3,
        max_step: float = 0.3,
        tol: float = 1e-7,
        max_iter: int = 300,
    ) -> IKSolution:
        """Joint positions reaching ``T_base_flange`` (4x4, m, base frame), from ``q_seed`` (rad).

        Damped least squares on the flange-local Jacobian, ``dq = Jᵀ (J Jᵀ + damping² I)⁻¹ e``
        with ``e = log(T_flange_current⁻¹ · T_base_flange)`` (the local twist to the goal),
        each step capped at ``max_step`` rad on its largest joint and clamped to
        ``[q_min + margin, q_max - margin]`` (default: the URDF limits). With
        ``posture_gain`` > 0 a null-space pull towards ``q_seed`` keeps the redundant
        joint near the starting posture. Stops when both parts of ``e`` are below ``tol``.
        The caller judges the returned error (an unreachable pose returns the nearest found).
        """
        lo = (self.q_min if q_min is None else np.asarray(q_min, dtype=np.float64)) + margin
        hi = (self.q_max if q_max is None else np.asarray(q_max, dtype=np.float64)) - margin
        goal = np.asarray(T_base_flange, dtype=np.float64)
        q_ref = np.clip(self._q(q_seed).copy(), lo, hi)
        q = q_ref.copy()
        eye6, eye_n = np.eye(6), np.eye(self.nq)
        for _ in range(max_iter):
            e = log6(invert(self.fk(q)) @ goal)
            if np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol:
                break
            J = self.jacobian(q, "local")
            J_pinv = J.T @ np.linalg.inv(J @ J.T + damping**2 * eye6)
            step = J_pinv @ e
            if posture_gain > 0.0:
                step += (eye_n - J_pinv @ J) @ (posture_gain * (q_ref - q))
            peak = float(np.max(np.abs(step)))
            if peak > max_step:
                step *= max_step / peak
            q = np.clip(q + step, lo, hi)
        e = log6(invert(self.fk(q)) @ goal)
        return IKSolution(q, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])))

    def fk_and_jacobian(self, q: np.ndarray, reference: Reference = "local") -> tuple[np.ndarray, np.ndarray]:
        """(``T_base_flange``, 6x7 Jacobian) from one kinematics pass."""
        q = self._q(q)
        ref = _REFERENCES[reference]
        # computeJointJacobians runs forward kinematics too (computeFrameJacobian
        # does not update the joint placements that updateFramePlacement reads).
        pin.computeJointJacobians(self.model, self.data, q)
        T = pin.updateFramePlacement(self.model, self.data, self.frame_id).homogeneous.copy()
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id, ref).copy()
        return T, J


@dataclass(frozen=True)
class IKSolution:
    """Result of :meth:`PandaKinematics.ik`: joints (rad) and the remaining flange error (m, rad)."""

    q: np.ndarray
    translation_error: float
    rotation_error: float

    def within(self, translation_m: float, rotation_rad: float) -> bool:
        return self.translation_error <= translation_m and self.rotation_error <= rotation_rad


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa's measure ``sqrt(det(J Jᵀ))`` (0 at a singularity; mixed m/rad units)."""
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
