"""A Panda whose kinematic parameters differ from the nominal model: forward-kinematics error in simulation.

A real arm's FK is off by its kinematic errors: joint zero offsets and link
lengths/angles that differ from the URDF by a fraction of a millimetre or degree.
:func:`perturbed_kinematics` draws such a model, to *render* a simulated scene (the
board camera of :class:`calibration.synthetic.SyntheticRig`) while the solver is given
the nominal FK, so that the simulation shows what real data shows: correlated robot
pose errors the solve must tolerate.

Frames: ``T_base_flange`` (4x4, m) of ``panda_link8`` in ``panda_link0``; joints in rad.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["PerturbedKinematics", "perturbed_kinematics"]


@dataclass
class PerturbedKinematics:
    """FK (and IK) of a Panda with other kinematic parameters: ``fk(q) = FK_model(q + joint_offsets)``.

    ``model_kinematics``: a ``PandaKinematics`` built on the perturbed pinocchio model;
    ``joint_offsets``: joint zero offsets (rad, 7).
    """

    model_kinematics: Any
    joint_offsets: np.ndarray

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_flange`` (4x4, m) of the perturbed arm at joint positions ``q`` (rad)."""
        return self.model_kinematics.fk(np.asarray(q, dtype=np.float64) + self.joint_offsets)

    def ik(
        self,
        T_base_flange: np.ndarray,
        q_seed: np.ndarray,
        *,
        q_min: np.ndarray | None = None,
        q_max: np.ndarray | None = None,
        **options: Any,
    ) -> Any:
        """IK of this arm (``PandaKinematics.ik`` of the perturbed model, joints shifted by the zero
        offsets): joints (rad) whose :meth:`fk` reaches ``T_base_flange`` (4x4, m), within
        ``[q_min, q_max]`` (rad; default the model's limits)."""
        off = self.joint_offsets
        kin = self.model_kinematics
        lo = (kin.q_min if q_min is None else np.asarray(q_min, dtype=np.float64)) + off
        hi = (kin.q_max if q_max is None else np.asarray(q_max, dtype=np.float64)) + off
        sol = kin.ik(T_base_flange, np.asarray(q_seed, dtype=np.float64) + off, q_min=lo, q_max=hi, **options)
        return replace(sol, q=sol.q - off)


def perturbed_kinematics(
    nominal: Any,
    rng: np.random.Generator,
    *,
    joint_offset_rad: float = np.radians(0.1),
    link_m: float = 0.0005,
    link_rad: float = np.radians(0.05),
) -> PerturbedKinematics:
    """A copy of ``nominal`` (a ``PandaKinematics``) with every joint placement perturbed.

    Each joint's placement in its parent gets a translation error (per axis, 1 sigma
    ``link_m``: link lengths and offsets) and a rotation error (``link_rad``: axis
    misalignment); each joint a zero offset (``joint_offset_rad``).
    """
    import pinocchio as pin

    model = pin.Model(nominal.model)
    for j in range(1, model.njoints):
        M = model.jointPlacements[j]
        dR = Rotation.from_rotvec(rng.normal(scale=link_rad, size=3)).as_matrix()
        model.jointPlacements[j] = pin.SE3(M.rotation @ dR, M.translation + rng.normal(scale=link_m, size=3))
    kin = type(nominal)(frame=nominal.frame, model=model)
    return PerturbedKinematics(kin, rng.normal(scale=joint_offset_rad, size=model.nq))
