"""The "traditional RGB-D" baseline of paper 000 (section 4.2): no image segmentation.

Per frame: the whole depth image -> point cloud (camera frame, metres) ->
voxel down-sampling -> removal of up to ``max_planes`` support planes much
larger than a block face (RANSAC; the table, the AGV deck: without it global
registration of an 8 cm block in a table-sized cloud hardly ever succeeds)
-> FPFH features + RANSAC feature matching of the block's full surface model
against the scene -> point-to-plane ICP with a Huber kernel.
No colour, no ROI, no tracking. Its latency and accuracy are measured in the
same benchmark run as ``RGBDPipeline`` for the speed ratio.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import BaseModel, Field

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.params import Bool, DepthRangeParams, Float, Int, expect
from servo_app.perception.block_model import BlockModel
from servo_app.perception.cloud import backproject, open3d, to_o3d
from servo_app.perception.register import global_ransac, icp
from servo_app.perception.rgbd_params import RegistrationParams
from servo_app.perception.types import ObjectPose, PoseQuality, guarded

if TYPE_CHECKING:
    from servo_app.perception.registry import EstimatorContext


class TraditionalParams(DepthRangeParams):
    """``perception.traditional``: parameters of the baseline (metres)."""

    voxel_m: Float = Field(0.005, gt=0, le=0.05, description="voxel size of the scene cloud, m")
    remove_plane: Bool = Field(True, description="remove the dominant plane before registration")
    plane_dist_m: Float = Field(0.004, gt=0, le=0.1, description="plane inlier distance, m")
    max_planes: Int = Field(
        2, ge=0, le=10, description="remove up to this many support planes (larger than the block)"
    )
    ransac_iterations: Int = Field(5000, ge=100, le=10**7, description="RANSAC iterations (open3d)")
    huber_k_m: Float = Field(0.002, gt=0, le=0.05, description="Huber k of the ICP, m")
    min_fitness: Float = Field(0.2, ge=0, le=1, description="fraction of model points matched to accept")


class TraditionalPipeline:
    """Full-scene global registration + ICP (see module docstring); estimator ``traditional``.

    Args:
        target: the block.
        params: ``perception.traditional``.
        seed: open3d's RANSAC seed (reproducible runs; the config passes ``run.seed``).
    """

    Params: ClassVar[type[TraditionalParams]] = TraditionalParams
    uses_depth: ClassVar[bool] = True
    needs_depth: ClassVar[bool] = True

    def __init__(
        self, target: BoxTarget = DEFAULT_TARGET, params: TraditionalParams | None = None, seed: int = 0
    ) -> None:
        self.target = target
        self.params = params or TraditionalParams()
        self.seed = int(seed)
        self.model = BlockModel(target, spacing=0.003)
        p = self.params
        # the RGB-D estimator's registration stage, at this baseline's scene resolution
        self.registration = RegistrationParams(
            huber_k_m=p.huber_k_m,
            coarse_max_correspondence_m=2 * p.voxel_m,
            fine_max_correspondence_m=p.voxel_m,
        )

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> TraditionalPipeline:
        return cls(context.target, expect(params, TraditionalParams, "traditional"), seed=context.seed)

    def reset(self) -> None:
        """No state (present for interface parity with ``RGBDPipeline``)."""

    def estimate(self, frame: Frame) -> ObjectPose:
        """``T_camera_object`` or not found with a reason; never raises for a bad frame."""
        t0 = time.perf_counter()
        pose, timings = guarded("traditional baseline", lambda t: self._estimate(frame, t))
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return pose.with_timings(timings, frame.t_host)

    def _estimate(self, frame: Frame, timings: dict[str, float]) -> ObjectPose:
        p = self.params
        if frame.depth is None:
            return ObjectPose.not_found("no_depth: the traditional RGB-D baseline needs depth")
        t = time.perf_counter()
        pts = backproject(frame.depth, frame.intrinsics, None, (p.depth_min_m, p.depth_max_m))
        timings["cloud"] = (time.perf_counter() - t) * 1e3
        if len(pts) < 100:
            return ObjectPose.not_found(f"no_valid_depth: {len(pts)} points")
        t = time.perf_counter()
        pc = to_o3d(pts).voxel_down_sample(p.voxel_m)
        timings["voxel"] = (time.perf_counter() - t) * 1e3
        if p.remove_plane and len(pc.points) > 50:
            t = time.perf_counter()
            open3d().utility.random.seed(self.seed)
            block_face = max(s * t for s, t in ((a, b) for a in self.target.size for b in self.target.size))
            for _ in range(p.max_planes):
                if len(pc.points) < 50:
                    break
                _, inl = pc.segment_plane(p.plane_dist_m, 3, 200)
                # a plane much larger than any block face is support (table, AGV deck), not the block
                if len(inl) * p.voxel_m**2 < 2.0 * block_face:
                    break
                pc = pc.select_by_index(inl, invert=True)
            timings["plane"] = (time.perf_counter() - t) * 1e3
        scene = np.asarray(pc.points)
        if len(scene) < 30:
            return ObjectPose.not_found(f"too_few_points: {len(scene)} after plane removal")
        t = time.perf_counter()
        T0 = global_ransac(scene, self.model, voxel=p.voxel_m, iterations=p.ransac_iterations, seed=self.seed)
        timings["global"] = (time.perf_counter() - t) * 1e3
        if T0 is None:
            return ObjectPose.not_found("poor_fit: global registration found nothing")
        t = time.perf_counter()
        # ICP of the scene onto the model near the RANSAC pose: keep scene points within
        # the block's reach so the rest of the scene does not drag it.
        c = T0[:3, 3]
        near = scene[np.linalg.norm(scene - c, axis=1) < 0.75 * float(np.linalg.norm(self.target.size))]
        if len(near) < 20:
            return ObjectPose.not_found("poor_fit: no scene points near the global estimate")
        fit = icp(near, self.model, T0, self.registration)
        timings["icp"] = (time.perf_counter() - t) * 1e3
        if not np.all(np.isfinite(fit.T_camera_object)) or fit.fitness < p.min_fitness:
            return ObjectPose.not_found(f"poor_fit: ICP fitness {fit.fitness:.2f}")
        return ObjectPose(
            fit.T_camera_object,
            PoseQuality(found=True, inliers=fit.inliers, fitness=fit.fitness, rmse=fit.rmse, symmetry="none"),
            frame.t_host,
        )
