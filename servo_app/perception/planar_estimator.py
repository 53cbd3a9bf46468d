"""Estimator ``planar``: the colour-only pose of the block, PnP or the paper's MHD + annealing.

``perception.planar.method`` picks :func:`~servo_app.perception.planar.estimate_planar_pnp`
or :func:`~servo_app.perception.planar_mhd.estimate_planar_mhd`; the previous
found pose (camera optical frame, metres) is the state: PnP uses it to match
corners and break symmetric ties, MHD starts its search there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import BaseModel

from drivers.types import BoxTarget, Frame
from servo_app.params import expect
from servo_app.perception.planar import PlanarParams, estimate_planar_pnp
from servo_app.perception.planar_mhd import estimate_planar_mhd
from servo_app.perception.symmetry_choice import choose_equivalent, symmetry_reference
from servo_app.perception.types import ObjectPose, SymmetryMode

if TYPE_CHECKING:
    from servo_app.perception.registry import EstimatorContext


class PlanarEstimator:
    """The planar estimators with the previous pose as state (see module docstring).

    Args:
        target: the block.
        params: ``perception.planar`` (``method`` chooses the estimator).
        seed: seed of the annealing (MHD).
        T_cdes_object: the desired pose (4x4, m), for ``symmetry``; None: not known.
        symmetry: which equivalent pose to report (``symmetry_choice``).
    """

    Params: ClassVar[type[PlanarParams]] = PlanarParams
    uses_depth: ClassVar[bool] = False
    needs_depth: ClassVar[bool] = False

    def __init__(
        self,
        target: BoxTarget,
        params: PlanarParams | None = None,
        seed: int = 0,
        T_cdes_object: np.ndarray | None = None,
        symmetry: SymmetryMode = "nearest_previous",
    ) -> None:
        symmetry_reference(symmetry, None, None)  # a bad mode fails here
        self.target = target
        self.symmetry: SymmetryMode = symmetry
        self.T_cdes_object = None if T_cdes_object is None else np.asarray(T_cdes_object, dtype=np.float64)
        self.params = params or PlanarParams()
        self.seed = int(seed)
        self._prev: np.ndarray | None = None

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> PlanarEstimator:
        return cls(
            context.target,
            expect(params, PlanarParams, "planar"),
            seed=context.seed,
            T_cdes_object=context.T_cdes_object,
            symmetry=context.symmetry,
        )

    def reset(self) -> None:
        """Forget the previous pose."""
        self._prev = None

    def estimate(self, frame: Frame) -> ObjectPose:
        """``T_camera_object`` from the colour image, or not found with a reason; never raises."""
        if self.params.method == "mhd_annealing":
            pose = estimate_planar_mhd(
                frame, self.target, init_T=self._prev, params=self.params, seed=self.seed
            )
        else:
            pose = estimate_planar_pnp(frame, self.target, prev_T=self._prev, params=self.params)
        pose = choose_equivalent(pose, self.target.size, self.symmetry, self._prev, self.T_cdes_object)
        self._prev = None if pose.T_camera_object is None else pose.T_camera_object.copy()
        if pose.t_frame == 0.0:
            pose = ObjectPose(pose.T_camera_object, pose.quality, frame.t_host)
        return pose
