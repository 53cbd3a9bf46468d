"""The "traditional RGB-D" baseline of paper 000 (section 4.2): colour blobs + Open3D global registration.

The best honest version of the classic pipeline, as Open3D's global registration
tutorial intends it, with the same inputs and the same acceptance as the RGB-D
estimator so that the bench compares the pose stages, not the priors:

1. **the same colour prior**: the RGB-D estimator's target cue and cold-start
   regions (``perception.rgbd.colour`` and ``perception.rgbd.regions``: the
   nominal target colour against this scene, off the support plane, in
   block-sized regions), per pixel; its ``max_candidates`` largest 8-connected
   blobs of >= ``min_area_px`` px;
2. per blob, the segmented depth -> point cloud (camera frame, metres) ->
   voxel down-sampling (``voxel_m``) -> normals and FPFH features (radius 2x
   and 5x the voxel) -> RANSAC feature matching of the block's full surface
   model (mutual filter, edge-length 0.9 and distance 1.5 voxel checkers,
   ``ransac_iterations`` and ``ransac_confidence``) -> point-to-plane ICP with a
   Huber kernel (``huber_k_m``, correspondences within ``icp_distance_voxels``
   voxels); RANSAC is randomised and a box's faces look alike to FPFH, so this
   runs ``restarts`` times (seeds ``seed``, ``seed + 1``, ...) and keeps the fit
   with the best silhouette IoU x fitness;
3. **the same model check** (``perception.rgbd.validation``,
   :mod:`~servo_app.perception.model_check`), the block size factor measured
   by the same depth + silhouette fit: the first blob that passes is the block.

No normalized cut, no tracking, no learned colour and no correction of the depth
scale: a frame is a cold start. Its latency and accuracy are measured in the same
benchmark run as ``RGBDPipeline``.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import BaseModel, Field

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame
from servo_app.params import Bool, DepthRangeParams, Float, Int, expect
from servo_app.perception.block_model import BlockModel
from servo_app.perception.cloud import backproject, to_o3d, voxel_down
from servo_app.perception.cold_regions import BlockAreas, find_regions, frame_cue
from servo_app.perception.colour_model import TargetColour
from servo_app.perception.components import largest_components
from servo_app.perception.model_check import check_block
from servo_app.perception.register import (
    Fit,
    RefineParams,
    global_ransac,
    icp,
    outer_contour,
    refine_pose_and_scale,
    silhouette_iou,
)
from servo_app.perception.rgbd_params import RegistrationParams, RGBDParams
from servo_app.perception.symmetry_choice import choose_equivalent, symmetry_reference
from servo_app.perception.types import ObjectPose, PoseQuality, SymmetryMode, guarded

if TYPE_CHECKING:
    from servo_app.perception.registry import EstimatorContext


class TraditionalParams(DepthRangeParams):
    """``perception.traditional``: the baseline's registration (m); prior and check: ``perception.rgbd``."""

    voxel_m: Float = Field(0.004, gt=0, le=0.05, description="voxel size of the blob's cloud, m")
    min_area_px: Int = Field(40, ge=1, description="smallest target-coloured blob registered, px")
    max_candidates: Int = Field(3, ge=1, le=20, description="the largest blobs registered, largest first")
    mutual_filter: Bool = Field(True, description="keep only mutual FPFH nearest neighbours (Open3D)")
    ransac_iterations: Int = Field(20000, ge=100, le=10**7, description="RANSAC iterations (Open3D)")
    ransac_confidence: Float = Field(0.999, gt=0, lt=1, description="RANSAC stops at this confidence")
    restarts: Int = Field(
        3, ge=1, le=20, description="independent RANSAC + ICP runs per blob; the best-scoring fit is checked"
    )
    icp_distance_voxels: Float = Field(
        1.0, gt=0, le=10, description="ICP correspondence distance, voxels (fine stage; coarse 2x)"
    )
    huber_k_m: Float = Field(0.002, gt=0, le=0.05, description="Huber k of the ICP, m")


class TraditionalPipeline:
    """Colour blobs + FPFH/RANSAC + ICP + the block check (see module docstring); estimator ``traditional``.

    Args:
        target: the block.
        params: ``perception.traditional``.
        seed: Open3D's RANSAC seed (reproducible runs; the config passes ``run.seed``).
        rgbd: ``perception.rgbd``, for the colour prior and the block check.
        T_cdes_object: the desired pose (4x4, m), for ``symmetry``; None: not known.
        symmetry: which equivalent pose to report (``symmetry_choice``).
    """

    Params: ClassVar[type[TraditionalParams]] = TraditionalParams
    uses_depth: ClassVar[bool] = True
    needs_depth: ClassVar[bool] = True

    def __init__(
        self,
        target: BoxTarget = DEFAULT_TARGET,
        params: TraditionalParams | None = None,
        seed: int = 0,
        rgbd: RGBDParams | None = None,
        T_cdes_object: np.ndarray | None = None,
        symmetry: SymmetryMode = "nearest_previous",
    ) -> None:
        symmetry_reference(symmetry, None, None)  # a bad mode fails here
        self.target = target
        self.symmetry: SymmetryMode = symmetry
        self.T_cdes_object = None if T_cdes_object is None else np.asarray(T_cdes_object, dtype=np.float64)
        self._prev: np.ndarray | None = None
        self.params = params or TraditionalParams()
        self.rgbd = rgbd or RGBDParams()
        self.seed = int(seed)
        self.model = BlockModel(target, spacing=0.003)
        self.areas = BlockAreas.of(target.size)
        p = self.params
        self.registration = RegistrationParams(
            huber_k_m=p.huber_k_m,
            coarse_max_correspondence_m=2 * p.icp_distance_voxels * p.voxel_m,
            fine_max_correspondence_m=p.icp_distance_voxels * p.voxel_m,
        )
        reg = self.rgbd.registration
        self.refine = RefineParams(
            iterations=reg.refine_iterations,
            huber_k=reg.huber_k_m,
            sigma_depth=reg.sigma_depth_m,
            sigma_px=reg.sigma_px,
        )

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> TraditionalPipeline:
        rgbd = expect(context.section("rgbd"), RGBDParams, "traditional's colour prior and block check")
        return cls(
            context.target,
            expect(params, TraditionalParams, "traditional"),
            context.seed,
            rgbd,
            T_cdes_object=context.T_cdes_object,
            symmetry=context.symmetry,
        )

    def reset(self) -> None:
        """Forget the previous pose (used only to choose among the block's equivalent poses)."""
        self._prev = None

    def estimate(self, frame: Frame) -> ObjectPose:
        """``T_camera_object`` or not found with a reason; never raises for a bad frame."""
        t0 = time.perf_counter()
        pose, timings = guarded("traditional baseline", lambda t: self._estimate(frame, t))
        pose = choose_equivalent(pose, self.target.size, self.symmetry, self._prev, self.T_cdes_object)
        self._prev = None if pose.T_camera_object is None else pose.T_camera_object.copy()
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return pose.with_timings(timings, frame.t_host)

    def _estimate(self, frame: Frame, timings: dict[str, float]) -> ObjectPose:
        p = self.params
        if frame.depth is None:
            return ObjectPose.not_found("no_depth: the traditional RGB-D baseline needs depth")
        if frame.color.ndim != 3:
            return ObjectPose.not_found("needs_color: the baseline's colour prior needs an RGB frame")
        K = frame.intrinsics
        t = time.perf_counter()
        with np.errstate(invalid="ignore"):
            valid = (frame.depth > p.depth_min_m) & (frame.depth < p.depth_max_m)
        if int(np.count_nonzero(valid[::4, ::4])) < 100:
            return ObjectPose.not_found(f"no_valid_depth: {int(np.count_nonzero(valid))} pixels in range")
        depth = np.where(valid, frame.depth, np.float32(np.nan)).astype(np.float32, copy=False)
        colour = TargetColour(self.target.color_rgb, self.rgbd.colour)
        cue, rgb, z = frame_cue(
            frame.color, frame.depth, K, colour, self.areas, self.rgbd.regions, (p.depth_min_m, p.depth_max_m)
        )
        cold = find_regions(cue, rgb, z, K, self.areas, self.rgbd.regions, self.rgbd.segmentation.border_px)
        near = np.zeros(depth.shape, dtype=bool)
        for region in cold.regions:  # the block-sized regions, as the RGB-D estimator's cold start
            x0, y0, x1, y1 = region.roi
            near[y0:y1, x0:x1] = True
        blobs = largest_components(cue.likely(frame.color, depth) & near, p.min_area_px, p.max_candidates)
        timings["prior"] = (time.perf_counter() - t) * 1e3
        if not blobs:
            return ObjectPose.not_found(
                cold.reason() if not cold.regions else "empty_mask: no target-coloured blob"
            )
        failures: list[tuple[int, str]] = []
        for blob in blobs:
            pose, reason, rank = self._register(frame, blob, depth, timings)
            if pose is not None:
                return pose
            failures.append((rank, reason))
        return ObjectPose.not_found(max(failures)[1])

    def _register(
        self, frame: Frame, blob: np.ndarray, depth: np.ndarray, timings: dict[str, float]
    ) -> tuple[ObjectPose | None, str, int]:
        """(pose, "", 0) when ``blob`` is the block, else (None, reason, rank of the failure)."""
        p = self.params
        K = frame.intrinsics
        t = time.perf_counter()
        pts = backproject(depth, K, blob, (p.depth_min_m, p.depth_max_m))
        scene = voxel_down(pts, p.voxel_m)
        timings["cloud"] = timings.get("cloud", 0.0) + (time.perf_counter() - t) * 1e3
        if len(scene) < 30:
            return None, f"too_few_points: {len(scene)} in the blob's cloud", 1
        ys, xs = np.nonzero(blob)
        x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
        window = blob[y0:y1, x0:x1]
        fit: Fit | None = None
        best = -1.0
        src = to_o3d(scene)
        for k in range(p.restarts):  # RANSAC is randomised: keep the best of a few runs
            t = time.perf_counter()
            T0 = global_ransac(
                scene,
                self.model,
                voxel=p.voxel_m,
                iterations=p.ransac_iterations,
                seed=self.seed + k,
                mutual_filter=p.mutual_filter,
                confidence=p.ransac_confidence,
            )
            timings["global"] = timings.get("global", 0.0) + (time.perf_counter() - t) * 1e3
            if T0 is None:
                continue
            t = time.perf_counter()
            f = icp(src, self.model, T0, self.registration)
            timings["icp"] = timings.get("icp", 0.0) + (time.perf_counter() - t) * 1e3
            if not np.all(np.isfinite(f.T_camera_object)):
                continue
            score = (
                silhouette_iou(self.model, f.T_camera_object, K, window, (x0, y0), frame.depth) * f.fitness
            )
            if score > best:
                fit, best = Fit(f.T_camera_object, f.fitness, f.rmse, f.inliers, "ransac+icp"), score
        if fit is None:
            return None, "poor_fit: global registration found nothing", 2
        t = time.perf_counter()
        contour = outer_contour(window, (x0, y0))
        _, scale, sigma = refine_pose_and_scale(
            scene, self.model, fit.T_camera_object, K, contour, self.refine
        )
        verdict = check_block(
            self.model,
            fit,
            K,
            window,
            (x0, y0),
            frame.depth,
            self.rgbd.validation,
            scale=scale,
            scale_sigma=sigma,
        )
        timings["validate"] = timings.get("validate", 0.0) + (time.perf_counter() - t) * 1e3
        if not verdict.ok:
            return None, verdict.reason, 4 + verdict.rank
        quality = PoseQuality(
            found=True,
            inliers=fit.inliers,
            fitness=fit.fitness,
            rmse=fit.rmse,
            mask_area=int(blob.sum()),
            symmetry="none",
            scale=scale,
        )
        return ObjectPose(fit.T_camera_object, quality, frame.t_host), "", 0
