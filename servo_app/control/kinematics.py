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

from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from drivers import panda_model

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
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.nq,):
            raise ValueError(f"q must have shape ({self.nq},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"q must be finite, got {q}")
        return q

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


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa's measure ``sqrt(det(J Jᵀ))`` (0 at a singularity; mixed m/rad units)."""
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
