"""The paper-000 RGB-D pipeline as one object with explicit state.

``RGBDPipeline(target, params).estimate(frame) -> ObjectPose`` runs, per frame:

1. the frame's target cue (``cold_regions.frame_cue``): the support plane of a
   coarse depth grid, and the learned target colour against this scene
   (``colour_model``); then the regions of interest: in **tracking mode** (the
   target was found in the previous frame) the projection of the previous pose,
   grown by a margin; otherwise (**cold start**) the block-sized groups of
   target-like cells (``cold_regions.find_regions``);
2. per region, the eq.-5 cell features and the guided recursive normalized cut
   (``segment``), then full-resolution refinement of each candidate mask; in
   tracking mode the graph covers only the *focus* (the previous silhouette
   grown by ``focus_margin``) with ``tracking_max_nodes`` cells, so the cut is
   smaller, not skipped;
3. the mask's outline put where the colour is half-way between target and
   background (``mask_edges``); with ``keep_debug``, gray restoration +
   histogram equalisation of the target (eqs. 6-8) and its boundary, for the
   debug images;
4. the segmented depth as a point cloud (camera frame, metres, voxel down-sampled);
5. cold start: model-aware face hypotheses (dominant plane + minimum-area
   rectangle), point-to-plane ICP with a Huber kernel (eqs. 12-13, open3d),
   FPFH+RANSAC only as a fallback when every candidate fails; then, in both
   modes, Gauss-Newton steps on the exact point-to-box distance with the Huber
   loss (a correspondence-free point-to-surface ICP) plus the mask contour's
   distance to the projected block outline (the point-to-segment idea of eqs.
   10-11), which fixes the in-plane position and rotation that depth alone
   leaves weak (one visible face); the block's size factor is a seventh
   unknown, and the depth scale is measured by the block's height above its
   support (``depth_scale``) and divided out. Tracking starts these steps from
   the previous pose re-centred on the cloud and skips the open3d ICP (whose
   point-to-plane system is singular when only the top face is seen);
6. the block check (``model_check``: silhouette IoU, fitness, RMSE, depth
   support, size factor and depth scale), the mask's median colour against the
   target's, symmetry resolution (nearest the previous estimate, else the
   reference/desired pose, else canonical).

A confirmed detection teaches the colour model its pixels (``TargetColour.learn``);
``reset`` forgets it.

It never raises for a bad frame and never returns a NaN pose: anything wrong
gives ``ObjectPose.not_found(reason)``. Reasons (prefix before ":"):
``no_depth``, ``needs_color``, ``no_valid_depth``, ``empty_mask``,
``partial_mask``, ``target_leaving_image``, ``size_mismatch``,
``inconsistent_scale`` (the depth scale or the intrinsics disagree with the
block's known size), ``colour_mismatch``, ``too_few_points``, ``poor_fit``,
``ambiguous_target``, ``internal_error``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, ClassVar

import cv2
import numpy as np
from pydantic import BaseModel

from drivers.types import DEFAULT_TARGET, BoxTarget, Frame, Intrinsics
from servo_app.params import expect
from servo_app.perception import enhance
from servo_app.perception.block_model import BlockModel
from servo_app.perception.border_check import runs_off_image
from servo_app.perception.cloud import backproject, to_o3d, voxel_down
from servo_app.perception.cold_regions import (
    BlockAreas,
    Roi,
    find_regions,
    frame_cue,
    frame_support,
    grow_box,
)
from servo_app.perception.colour_model import Chroma, TargetColour, chromaticity
from servo_app.perception.depth_scale import DepthScaleMemory, depth_scale_from_height
from servo_app.perception.fast_arrays import masked_pixels, median, nonzero_yx, project
from servo_app.perception.footprint_split import footprint_pieces
from servo_app.perception.mask_edges import settle_boundary
from servo_app.perception.model_check import RANK_FIT, check_block, fit_acceptable
from servo_app.perception.ncut import NcutParams
from servo_app.perception.raised_outline import raised_contour
from servo_app.perception.register import (
    Fit,
    RefineParams,
    face_hypotheses,
    global_ransac,
    icp,
    outer_contour,
    recentre,
    refine_pose,
    refine_pose_and_scale,
    resolve_symmetry,
    silhouette_iou,
    surface_fit,
)
from servo_app.perception.rgbd_params import RGBDParams
from servo_app.perception.segment import (
    Candidate,
    SegmentParams,
    depth_components,
    occluded_contour,
    refine_masks,
    segment,
    spatial_extent,
)
from servo_app.perception.support_plane import Plane, refit_plane
from servo_app.perception.symmetry_choice import symmetry_reference
from servo_app.perception.target_cue import TargetCue
from servo_app.perception.track_mask import predicted_mask
from servo_app.perception.types import ObjectPose, PoseQuality, SymmetryMode, guarded

if TYPE_CHECKING:
    from servo_app.perception.registry import EstimatorContext

log = logging.getLogger(__name__)


@dataclass
class Debug:
    """What the last ``estimate`` saw (full-frame coordinates), for ``--debug-dir``."""

    mask: np.ndarray | None = None
    boundary: np.ndarray | None = None  # (N, 2) u, v
    equalized: np.ndarray | None = None  # uint8 full frame, 0 outside the target
    rois: list[Roi] = field(default_factory=list)
    mode: str = ""


@dataclass(frozen=True)
class _Sizes:
    """What the refinement measured of the block's size (NaN: not measured).

    ``scale``: its size factor against the nominal block, in true depth units;
    ``depth_scale``: the depth camera's scale from its height above the support.
    """

    scale: float = math.nan
    scale_sigma: float = math.nan
    depth_scale: float = math.nan  # used: this frame's measurement fused with the track's memory
    depth_scale_sigma: float = math.nan
    frame_depth_scale: float = math.nan  # this frame's own measurement (what the memory learns)
    frame_depth_scale_sigma: float = math.nan


@dataclass
class _Result:
    pose: ObjectPose | None = None  # found pose
    reason: str = ""
    rank: int = 0  # how far the candidate got (to report the most informative failure)
    fit: Fit | None = None
    iou: float = 0.0
    mask: np.ndarray | None = None
    roi: Roi | None = None
    boundary: np.ndarray | None = None
    equalized: np.ndarray | None = None
    mask_area: int = 0
    retry: Callable[[], _Result] | None = None
    occluded: float = 0.0  # fraction of the mask outline next to something nearer
    colour_distance: float = math.inf  # rg distance of the mask's median colour to the target's
    unchecked: bool = False  # not registered: the frame's registration budget was spent
    frame_depth_scale: tuple[float, float] = (math.nan, math.nan)  # this frame's own k, sigma_k
    chroma: Chroma | None = None  # chromaticity of the window of ``mask`` (``colour_model.chromaticity``)


def _index(frame: object) -> object:
    return getattr(frame, "index", "?")


def _add(t: dict[str, float], key: str, t0: float) -> float:
    now = time.perf_counter()
    t[key] = t.get(key, 0.0) + (now - t0) * 1e3
    return now


class RGBDPipeline:
    """Segmentation + registration of the target block in RGB-D frames, with tracking state.

    Registered as estimator ``rgbd``; its config section is ``perception.rgbd`` (:class:`RGBDParams`).
    """

    Params: ClassVar[type[RGBDParams]] = RGBDParams
    uses_depth: ClassVar[bool] = True
    needs_depth: ClassVar[bool] = True

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> RGBDPipeline:
        """The estimator for ``context.target``, resolving symmetry near ``context.T_cdes_object``."""
        return cls(
            context.target,
            expect(params, RGBDParams, "rgbd"),
            T_cdes_object=context.T_cdes_object,
            symmetry=context.symmetry,
        )

    def __init__(
        self,
        target: BoxTarget = DEFAULT_TARGET,
        params: RGBDParams | None = None,
        T_cdes_object: np.ndarray | None = None,
        keep_debug: bool = False,
        symmetry: SymmetryMode = "nearest_previous",
    ) -> None:
        """
        Args:
            target: the block (size, colour).
            params: pipeline parameters (defaults if None).
            T_cdes_object: the desired pose (4x4, m), used to resolve the block's
                symmetry when there is no previous estimate (None: canonical).
            keep_debug: store masks etc. of the last frame in ``self.debug``.
            symmetry: which equivalent pose to report (``symmetry_choice``).
        """
        self.target = target
        self.params = params or RGBDParams()
        p = self.params
        self.model = BlockModel(target, spacing=min(0.003, p.registration.voxel_m))
        self.colour = TargetColour(target.color_rgb, p.colour)
        self.block_areas = BlockAreas.of(target.size)
        self.seg_params = SegmentParams(
            ncut=NcutParams(
                sigma_feature=p.segmentation.feature_sigma,
                sigma_space=p.segmentation.spatial_sigma_cells,
                radius=p.segmentation.spatial_radius_cells,
                max_ncut=p.segmentation.max_ncut,
                max_segments=p.segmentation.max_segments,
            ),
            lam=p.segmentation.depth_weight,
        )
        self.refine_params = RefineParams(
            iterations=p.registration.refine_iterations,
            huber_k=p.registration.huber_k_m,
            sigma_depth=p.registration.sigma_depth_m,
            sigma_px=p.registration.sigma_px,
            resting_sigma=p.registration.resting_sigma_m,
            resting_max_tilt_deg=p.registration.resting_max_tilt_deg,
            resting_max_gap=p.registration.resting_max_gap_m,
        )
        self.refine_params_tracking = replace(
            self.refine_params,
            iterations=p.tracking.refine_iterations,
            max_points=p.tracking.refine_points,
            max_boundary=p.tracking.refine_boundary,
        )
        self.T_cdes_object = None if T_cdes_object is None else np.asarray(T_cdes_object, dtype=np.float64)
        self.keep_debug = keep_debug
        self.symmetry: SymmetryMode = symmetry
        symmetry_reference(symmetry, None, None)  # a bad mode fails here, not on the first frame
        self.debug = Debug()
        self._prev: np.ndarray | None = None
        self._prev_plane: Plane | None = None  # the support plane of the last frame with a detection
        self._frame_plane: Plane | None = None  # the support plane of this frame's last cue
        self._scaled_models: dict[float, BlockModel] = {}
        self._fits_left = self.params.validation.max_fits  # registrations left in this frame
        self.depth_scale = DepthScaleMemory(self.params.registration.depth_scale_frames)

    # -- state ---------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous pose and the learned colour: the next frame is a cold start."""
        self._prev = None
        self._prev_plane = None
        self.colour.reset()
        self.depth_scale.reset()

    @property
    def tracking(self) -> bool:
        """True when the next frame will be processed in tracking mode."""
        return self.params.tracking.enabled and self._prev is not None

    @property
    def previous(self) -> np.ndarray | None:
        """The last found ``T_camera_object`` (None after a miss or ``reset``)."""
        return None if self._prev is None else self._prev.copy()

    # -- main entry ----------------------------------------------------------
    def estimate(self, frame: Frame) -> ObjectPose:
        """Pose of the block in ``frame`` (camera optical frame), or not found with a reason."""
        t_start = time.perf_counter()
        pose, timings = guarded(
            f"RGB-D pipeline on frame {_index(frame)}", lambda t: self._estimate(frame, t)
        )
        return self._finish(frame, pose, timings, t_start)

    def estimate_with_mask(self, frame: Frame, mask: np.ndarray) -> ObjectPose:
        """Pose from a given target mask (e.g. the HSV classifier's), skipping the normalized cut.

        Runs enhancement, cloud, registration and validation as ``estimate`` does;
        tracking state is used and updated the same way. Never raises.
        """
        return self.estimate_with_masks(frame, [mask])

    def estimate_with_masks(self, frame: Frame, masks: Sequence[np.ndarray]) -> ObjectPose:
        """Pose from the first of several candidate masks that is the block (``estimate_with_mask``).

        E.g. the largest blobs of a colour classifier, largest first: a same-coloured
        object of another size or shape fails the model check and the next is tried.
        The most informative failure is reported when none is the block.
        """
        t_start = time.perf_counter()
        pose, timings = guarded(
            f"RGB-D pipeline (given masks) on frame {_index(frame)}",
            lambda t: self._estimate_masked(frame, [np.asarray(m, dtype=bool) for m in masks], t),
        )
        return self._finish(frame, pose, timings, t_start)

    def _estimate_masked(
        self, frame: Frame, masks: list[np.ndarray], timings: dict[str, float]
    ) -> ObjectPose:
        p = self.params
        self._fits_left = p.validation.max_fits
        if frame.depth is None:
            return ObjectPose.not_found("no_depth: this pipeline needs an RGB-D frame")
        T_track = self._prev if self.tracking else None
        failures: list[_Result] = []
        plane = frame_support(
            frame.depth, frame.intrinsics, self.block_areas, p.regions, (p.depth_min_m, p.depth_max_m)
        )
        for mask in masks:
            if mask.shape != frame.depth.shape:
                return ObjectPose.not_found(f"bad_mask: mask shape {mask.shape} != image {frame.depth.shape}")
            ys, xs = nonzero_yx(mask)
            if len(ys) < p.segmentation.min_mask_area_px:
                failures.append(_Result(reason=f"empty_mask: {len(ys)} px", mask_area=len(ys)))
                continue
            pad = 8  # room for the outline's background (``settle_boundary``)
            h, w = mask.shape
            x0, y0 = max(0, int(xs.min()) - pad), max(0, int(ys.min()) - pad)
            x1, y1 = min(w, int(xs.max()) + 1 + pad), min(h, int(ys.max()) + 1 + pad)
            depth = frame.depth[y0:y1, x0:x1]
            depth = np.where((depth > p.depth_min_m) & (depth < p.depth_max_m), depth, np.nan).astype(
                np.float32
            )
            r = self._pose_from_mask(
                frame, mask[y0:y1, x0:x1], (x0, y0), frame.color[y0:y1, x0:x1], depth, T_track, timings, plane
            )
            self._store_debug(r, [(x0, y0, x1, y1)], "mask", frame.color.shape[:2])
            if r.pose is not None:
                return r.pose
            failures.append(r)
        if not failures:
            return ObjectPose.not_found("empty_mask: no mask given")
        best = max(failures, key=lambda r: r.rank)
        return ObjectPose.not_found(best.reason, mask_area=best.mask_area)

    def _finish(
        self, frame: Frame, pose: ObjectPose, timings: dict[str, float], t_start: float
    ) -> ObjectPose:
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        self._prev = pose.T_camera_object.copy() if pose.found else None
        self._prev_plane = self._frame_plane if pose.found else None
        self._frame_plane = None
        return pose.with_timings(timings, getattr(frame, "t_host", 0.0))

    def _estimate(self, frame: Frame, timings: dict[str, float]) -> ObjectPose:
        p = self.params
        self._fits_left = p.validation.max_fits
        t0 = time.perf_counter()
        if frame.depth is None:
            return ObjectPose.not_found("no_depth: this pipeline needs an RGB-D frame")
        if frame.color.ndim != 3:
            return ObjectPose.not_found("needs_color: the RGB-D pipeline segments on colour")
        d_sub = frame.depth[::4, ::4]
        frac = float(np.count_nonzero((d_sub > p.depth_min_m) & (d_sub < p.depth_max_m)) / d_sub.size)
        if frac < p.min_valid_depth:
            return ObjectPose.not_found(f"no_valid_depth: {100 * frac:.1f}% valid pixels")
        t0 = _add(timings, "check", t0)
        if self.tracking:
            assert self._prev is not None
            roi = self._roi_from_pose(self._prev, frame.intrinsics)
            if roi is not None:
                window = grow_box(roi, frame.intrinsics, 0.5, 0)  # the block's surroundings
                cue = self._cue(frame, window)[0]
                t0 = _add(timings, "cue", t0)
                if p.tracking.predicted_mask:
                    res = self._track_predicted(frame, cue, roi, self._prev, timings)
                    if res.pose is not None:
                        self._confirmed(frame, res)
                        self._store_debug(res, [roi], "tracking", frame.color.shape[:2])
                        return res.pose
                    self._fits_left = p.validation.max_fits
                res = self._estimate_rois(frame, cue, [roi], self._prev, timings, mode="tracking")
                if res.pose is not None:
                    return res.pose
            t0 = time.perf_counter()
        cue, cell_rgb, cell_z = self._cue(frame, None)
        t0 = _add(timings, "cue", t0)
        cold = find_regions(
            cue, cell_rgb, cell_z, frame.intrinsics, self.block_areas, p.regions, p.segmentation.border_px
        )
        rois = _merge_overlapping([r.roi for r in cold.regions])
        t0 = _add(timings, "prior", t0)
        if not rois:
            self._store_debug(None, [], "cold", frame.color.shape[:2])
            return ObjectPose.not_found(cold.reason())
        res = self._estimate_rois(frame, cue, rois, None, timings, mode="cold")
        if res.pose is not None:
            return res.pose
        return ObjectPose.not_found(res.reason or "empty_mask", mask_area=res.mask_area)

    # -- regions of interest -------------------------------------------------
    def _roi_from_pose(self, T: np.ndarray, K: Intrinsics) -> Roi | None:
        c = self.model.silhouette_corners(T)
        if np.any(c[:, 2] <= 0.02):
            return None
        uv = project(K, c)
        x0, y0 = uv.min(axis=0)
        x1, y1 = uv.max(axis=0)
        return grow_box(
            (x0, y0, x1, y1), K, self.params.tracking.roi_margin, self.params.tracking.roi_margin_px
        )

    # -- per region ----------------------------------------------------------
    def _cell_for(self, area_px: int, nodes: int) -> int:
        """Grid cell edge (px) that divides ``area_px`` into about ``nodes`` cells."""
        return max(self.params.segmentation.min_cell_px, math.ceil(math.sqrt(max(area_px, 1) / nodes)))

    def _estimate_rois(
        self,
        frame: Frame,
        cue: TargetCue,
        rois: list[Roi],
        T_track: np.ndarray | None,
        timings: dict[str, float],
        mode: str,
    ) -> _Result:
        p = self.params
        K = frame.intrinsics
        found: list[_Result] = []
        failures: list[_Result] = []
        for roi in rois:
            x0, y0, x1, y1 = roi
            color = frame.color[y0:y1, x0:x1]
            depth = frame.depth[y0:y1, x0:x1]  # type: ignore[index]
            depth = np.where((depth > p.depth_min_m) & (depth < p.depth_max_m), depth, np.nan).astype(
                np.float32
            )
            focus = None if T_track is None else self._focus(T_track, K, roi)
            if focus is None:
                cell = self._cell_for((x1 - x0) * (y1 - y0), p.segmentation.max_nodes)
            elif p.tracking.focus_nodes:
                cell = self._cell_for(int(np.count_nonzero(focus)), p.tracking.max_nodes)
            else:
                cell = self._cell_for((x1 - x0) * (y1 - y0), p.tracking.max_nodes)
            if min(x1 - x0, y1 - y0) < 3 * cell:
                failures.append(_Result(reason="empty_mask: region too small", rank=0))
                continue
            seg = segment(
                color,
                depth,
                K,
                cue,
                self.target.size,
                cell,
                self.seg_params,
                (x0, y0),
                timings,
                focus,
                p.tracking.focus_nodes,
            )
            if not seg.candidates:
                failures.append(self._no_candidate(seg, K))
            for cand in seg.candidates[: p.validation.max_candidates]:
                r = self._pose_from_candidate(frame, cue, roi, cand, color, depth, T_track, timings)
                (found if r.pose is not None else failures).append(r)
        if not found and T_track is None and p.registration.ransac_fallback and self._fits_left > 0:
            # the candidate that looked most like the block but did not fit: FPFH + RANSAC
            fitted = [r for r in failures if r.rank == RANK_FIT and r.retry is not None]
            if fitted:
                r = max(fitted, key=lambda r: r.iou).retry()  # type: ignore[misc]
                (found if r.pose is not None else failures).append(r)
        t0 = time.perf_counter()
        found = _dedupe(found, p.validation.duplicate_m)
        if len(found) > 1:  # one block-shaped object clearly nearer the target's colour than the others
            found.sort(key=lambda r: r.colour_distance)
            if found[0].colour_distance < 0.5 * found[1].colour_distance:
                found = found[:1]
        if len(found) > 1 and T_track is not None:
            found.sort(key=lambda r: float(np.linalg.norm(r.pose.T_camera_object[:3, 3] - T_track[:3, 3])))  # type: ignore[union-attr]
            found = found[:1]
        _add(timings, "select", t0)
        unchecked = sum(r.unchecked for r in failures)
        if len(found) == 1 and unchecked and T_track is None:
            # a block was found, but a candidate that might be a second one was never checked
            self._store_debug(found[0], rois, mode, frame.color.shape[:2])
            return _Result(
                reason=f"ambiguous_target: {unchecked} more candidate(s) left unchecked "
                f"(validation.max_fits = {p.validation.max_fits})",
                rank=9,
            )
        if len(found) == 1:
            r = found[0]
            self._confirmed(frame, r)
            self._store_debug(r, rois, mode, frame.color.shape[:2])
            return r
        if len(found) > 1:
            self._store_debug(found[0], rois, mode, frame.color.shape[:2])
            return _Result(reason=f"ambiguous_target: {len(found)} blocks match the target", rank=9)
        best = max(failures, key=lambda r: r.rank) if failures else _Result(reason="empty_mask")
        self._store_debug(best, rois, mode, frame.color.shape[:2])
        return best

    def _focus(self, T: np.ndarray, K: Intrinsics, roi: Roi) -> np.ndarray:
        """Tracking: the previous silhouette in ``roi``, grown by the focus margin (bool, ROI pixels)."""
        return self._silhouette(T, K, roi, grow=True)

    def _silhouette(self, T: np.ndarray, K: Intrinsics, roi: Roi, grow: bool) -> np.ndarray:
        """The block's silhouette at ``T`` in ``roi`` (bool, ROI pixels), grown by the focus margin if asked.

        The silhouette is the convex hull of the projected corners, so its dilation by
        a square of half-width r is the hull of the corners shifted by (+-r, +-r).
        All True when a corner is behind the camera or the hull misses the ROI.
        """
        return self._silhouettes(T, K, roi, (grow,))[0]

    def _silhouettes(
        self, T: np.ndarray, K: Intrinsics, roi: Roi, grow: tuple[bool, ...]
    ) -> list[np.ndarray]:
        """``_silhouette`` for each of ``grow``, from one projection of the corners."""
        x0, y0, x1, y1 = roi
        c = self.model.silhouette_corners(T)
        if np.any(c[:, 2] <= 1e-3):
            return [np.ones((y1 - y0, x1 - x0), dtype=bool) for _ in grow]
        uv0 = project(K, c) - (x0, y0)
        out = []
        for g in grow:
            uv = uv0
            if g:
                size = float(np.max(uv.max(axis=0) - uv.min(axis=0)))
                r = int(self.params.tracking.focus_margin * size + self.params.tracking.roi_margin_px)
                uv = (uv[:, None, :] + r * np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]])).reshape(-1, 2)
            m = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
            hull = cv2.convexHull(np.round(uv * 4).astype(np.int32))
            cv2.fillConvexPoly(m, hull, 1, lineType=cv2.LINE_8, shift=2)
            out.append(m.view(bool) if m.any() else np.ones(m.shape, dtype=bool))
        return out

    def _track_predicted(
        self, frame: Frame, cue: TargetCue, roi: Roi, T_prev: np.ndarray, timings: dict[str, float]
    ) -> _Result:
        """Tracking from the mask predicted by the previous pose (``track_mask``), no normalized cut."""
        p = self.params
        K = frame.intrinsics
        t0 = time.perf_counter()
        x0, y0, x1, y1 = roi
        color = frame.color[y0:y1, x0:x1]
        depth = frame.depth[y0:y1, x0:x1]  # type: ignore[index]
        depth = np.where((depth > p.depth_min_m) & (depth < p.depth_max_m), depth, np.float32(np.nan))
        depth = depth.astype(np.float32, copy=False)
        z = self.model.silhouette_corners(T_prev)[:, 2]
        chroma = chromaticity(color)  # for the cue, the mask's colour check and the colour learning
        silhouette, focus = self._silhouettes(T_prev, K, roi, (False, True))
        mask = predicted_mask(
            cue,
            color,
            depth,
            (x0, y0),
            silhouette,
            focus,
            (float(z.min()), float(z.max())),
            p.tracking.depth_margin_m,
            chroma,
        )
        _add(timings, "predict", t0)
        return self._pose_from_mask(
            frame, mask, (x0, y0), color, depth, T_prev, timings, cue.plane, split=False, chroma=chroma
        )

    def _no_candidate(self, seg, K: Intrinsics) -> _Result:
        """Why a region gave no candidate: target colour at the image border, else nothing block-like."""
        ys, xs = nonzero_yx(seg.target_cells)
        if len(ys):
            c = seg.grid.cell
            ox, oy = seg.grid.origin
            b = self.params.segmentation.border_px + c
            if (
                ox + xs.min() * c <= b
                or oy + ys.min() * c <= b
                or ox + (xs.max() + 1) * c >= K.width - b
                or oy + (ys.max() + 1) * c >= K.height - b
            ):
                return _Result(
                    reason="target_leaving_image: target-coloured region at the image border", rank=2
                )
        return _Result(reason="empty_mask: no target-coloured segment", rank=0)

    def _pose_from_candidate(
        self,
        frame: Frame,
        cue: TargetCue,
        roi: Roi,
        cand: Candidate,
        color: np.ndarray,
        depth: np.ndarray,
        T_track: np.ndarray | None,
        timings: dict[str, float],
    ) -> _Result:
        t0 = time.perf_counter()
        masks, (wx, wy) = refine_masks(cand, color, depth, cue, self.seg_params.depth_jump)
        h, w = masks[0].shape
        _add(timings, "refine", t0)
        results = []
        for mask in masks:  # the largest piece, then a second one (two objects that nearly touch)
            r = self._pose_from_mask(
                frame,
                mask,
                (roi[0] + wx, roi[1] + wy),
                color[wy : wy + h, wx : wx + w],
                depth[wy : wy + h, wx : wx + w],
                T_track,
                timings,
                cue.plane,
            )
            if r.pose is not None:
                return r
            results.append(r)
        return max(results, key=lambda r: r.rank)

    def _pose_from_mask(
        self,
        frame: Frame,
        mask: np.ndarray,
        origin: tuple[int, int],
        wcolor: np.ndarray,
        wdepth: np.ndarray,
        T_track: np.ndarray | None,
        timings: dict[str, float],
        plane: Plane | None,
        allow_global: bool = False,
        split: bool = True,
        chroma: Chroma | None = None,
    ) -> _Result:
        """Everything after segmentation, on a window (``mask``, colour, depth) at ``origin`` (x, y).

        ``plane``: the frame's support plane (for the depth scale), None if none was found.
        ``chroma``: ``chromaticity(wcolor)`` when the caller has it already.

        ``allow_global``: try FPFH+RANSAC when the model-aware starts fail validation.
        ``split``: when the mask spans more than one block, split it at depth steps
        and try the pieces (once).
        """
        p = self.params
        K = frame.intrinsics
        ox, oy = origin
        h, w = mask.shape
        t0 = time.perf_counter()
        area = int(np.count_nonzero(mask))
        res = _Result(mask=mask, roi=(ox, oy, ox + w, oy + h), mask_area=area, chroma=chroma)

        def piece_pose(piece: np.ndarray) -> _Result:
            return self._pose_from_mask(
                frame, piece, origin, wcolor, wdepth, T_track, timings, plane, split=False, chroma=chroma
            )

        def split_retry(whole: np.ndarray, failed: _Result) -> _Result:
            footprints = []
            if plane is not None:
                local = self._local_support(plane, whole, wdepth, K, origin)
                footprints = footprint_pieces(whole, wdepth, K, origin, local, self.target.size)
            return self._split_and_retry(whole, wdepth, timings, failed, piece_pose, footprints)

        res.retry = lambda: self._pose_from_mask(  # the global fallback, if every candidate fails
            frame, mask, origin, wcolor, wdepth, T_track, timings, plane, allow_global=True, chroma=chroma
        )
        if area < p.segmentation.min_mask_area_px:
            res.reason = f"empty_mask: {area} px"
            return res
        mask = settle_boundary(np.ascontiguousarray(mask, dtype=bool), wcolor, p.segmentation.edge_band_px)
        t0 = _add(timings, "edges", t0)
        area = int(np.count_nonzero(mask))
        res.mask, res.mask_area = mask, area
        bx0, by0, bw, bh = cv2.boundingRect(mask.view(np.uint8))
        bx1, by1 = bx0 + bw, by0 + bh
        b = p.segmentation.border_px
        touches = bx0 + ox <= b or by0 + oy <= b or bx1 + ox >= K.width - b or by1 + oy >= K.height - b
        if touches or runs_off_image(
            mask,
            origin,
            frame.color,
            frame.depth,  # type: ignore[arg-type]
            K,
            plane,
            self.colour.mean,
            p.segmentation.border_gap_px,
            p.validation.max_colour_distance,
            p.regions.plane_tol_m,
        ):
            res.reason, res.rank = "target_leaving_image: mask touches the image border", 2
            if not touches:
                res.reason = "target_leaving_image: the target's colour runs on to the image border"
            if split:  # a same-coloured object at the border, touching the block in the image
                return split_retry(mask, res)
            return res
        zs = wdepth[mask]
        zs = zs[np.isfinite(zs)]
        if len(zs) < p.registration.min_points:
            res.reason, res.rank = f"too_few_points: {len(zs)} depth pixels in the mask", 1
            return res
        z_med = median(zs)
        s = sorted(self.target.size)
        px_per_m2 = K.fx * K.fy / z_med**2
        a_min = 0.5 * s[0] * s[1] * px_per_m2
        a_max = 1.4 * (s[0] * s[1] + s[0] * s[2] + s[1] * s[2]) * px_per_m2
        if area < a_min:
            res.reason, res.rank = f"partial_mask: {area} px < {a_min:.0f} px expected at {z_med:.2f} m", 3
            return res
        if area > a_max:
            res.reason, res.rank = (
                f"size_mismatch: {area} px > {a_max:.0f} px for the block at {z_med:.2f} m",
                3,
            )
            if split:  # the block and a same-coloured object touching it in the image
                return split_retry(mask, res)
            return res
        # gray restoration + equalisation + boundary (eqs. 6-8)
        if self.keep_debug:  # their outputs are for debug images, not used by the registration
            sub = mask[by0:by1, bx0:bx1]
            res.equalized = enhance.equalize_region(enhance.gray(wcolor[by0:by1, bx0:bx1]), sub)
            res.boundary = enhance.boundary_pixels(sub, (ox + bx0, oy + by0))
            t0 = _add(timings, "enhance", t0)
        # cloud
        step = max(1, int(p.registration.voxel_m * K.fx / z_med / 2))
        pts = backproject(wdepth, K, mask, (p.depth_min_m, p.depth_max_m), step=step, offset=(ox, oy))
        pts = voxel_down(pts, p.registration.voxel_m)
        t0 = _add(timings, "cloud", t0)
        if len(pts) < p.registration.min_points:
            res.reason, res.rank = f"too_few_points: {len(pts)} cloud points", 4
            return res
        max_ext = self.seg_params.extent_factor * float(np.linalg.norm(self.target.size))
        box = np.ascontiguousarray(pts.T)
        box = box.max(axis=1) - box.min(axis=1)
        # the trimmed spread along any axis is at most the diagonal of the cloud's box: measured only above it
        ext = spatial_extent(pts) if not float(np.sqrt(box @ box)) <= max_ext else 0.0
        if ext > max_ext:
            res.reason, res.rank = f"size_mismatch: segment spans {1000 * ext:.0f} mm", 4
            if split:  # e.g. a similar-coloured object in front of the block: split at depth steps
                return split_retry(mask, res)
            return res
        if self._fits_left <= 0:  # the frame's work budget: this candidate is not registered
            res.reason, res.rank = f"poor_fit: not registered ({p.validation.max_fits} fits per frame)", 4
            res.unchecked = True
            return res
        self._fits_left -= 1
        # initial poses
        if T_track is not None:
            hyps = [recentre(T_track, pts, self.model)]
        else:
            hyps = face_hypotheses(pts, self.model)[: p.registration.hypotheses]
        t0 = _add(timings, "init", t0)
        best: tuple[float, Fit, float] | None = None
        icp_pts = pts[:: max(1, math.ceil(len(pts) / p.registration.icp_max_points))]
        src = to_o3d(icp_pts) if T_track is None else None  # tracking registers by the refinement alone
        for T0 in hyps:
            if src is not None:
                fit = icp(src, self.model, T0, p.registration)
            else:  # tracking: the refinement below registers from the re-centred previous pose
                best = (1.0, Fit(T0, 0.0, math.nan, 0, "track"), 1.0)  # scored after refining
                break
            iou = silhouette_iou(self.model, fit.T_camera_object, K, mask, (ox, oy), frame.depth)
            score = iou * fit.fitness / (1.0 + fit.rmse / p.registration.huber_k_m)
            if best is None or score > best[0]:
                best = (score, fit, iou)
            if iou > 0.9 and fit.fitness > 0.9:
                break
        t0 = _add(timings, "icp" if T_track is None else "init", t0)
        if (best is None or not fit_acceptable(best[1], best[2], p.validation)) and allow_global:
            T_g = global_ransac(
                pts,
                self.model,
                voxel=max(p.registration.voxel_m, 0.004),
                iterations=p.registration.ransac_iterations,
            )
            if T_g is not None:
                fit = icp(to_o3d(icp_pts) if src is None else src, self.model, T_g, p.registration)
                fit = Fit(fit.T_camera_object, fit.fitness, fit.rmse, fit.inliers, "ransac+icp")
                iou = silhouette_iou(self.model, fit.T_camera_object, K, mask, (ox, oy), frame.depth)
                score = iou * fit.fitness / (1.0 + fit.rmse / p.registration.huber_k_m)
                if best is None or score > best[0]:
                    best = (score, fit, iou)
            t0 = _add(timings, "global", t0)
        if best is None:
            res.reason, res.rank = "poor_fit: no initial pose", 5
            return res
        _, fit, iou = best
        contour = outer_contour(mask, (ox, oy))
        occ = occluded_contour(contour - (ox, oy), mask, wdepth, p.segmentation.depth_step_m)
        res.occluded = float(occ.mean()) if len(occ) else 0.0
        sizes = _Sizes()
        if p.registration.refine_iterations > 0 or T_track is not None:
            local = None if plane is None else self._local_support(plane, mask, wdepth, K, (ox, oy))
            if local is not None and p.registration.raised_outline_m > 0:
                # the block's bottom above the plane at the fitted pose: 0 on the table, the deck's
                # height on an AGV (whose deck around the block is its support, not "raised")
                T_f = fit.T_camera_object
                floor = float(local.height(self.model.target.corners() @ T_f[:3, :3].T + T_f[:3, 3]).min())
                floor = floor if floor > 0.01 else 0.0  # on the plane itself: the fit's few mm are noise
                occ |= raised_contour(
                    contour - (ox, oy),
                    mask,
                    wdepth,
                    K,
                    local,
                    (ox, oy),
                    min_height_m=p.registration.raised_outline_m,
                    floor_m=floor,
                )
            contour = contour[~occ]  # the block's own outline: nothing nearer hides it, the table is outside
            fit, sizes, pts = self._refine(pts, fit, K, contour, T_track, local)
            t0 = _add(timings, "refine_pose", t0)
        if not np.all(np.isfinite(fit.T_camera_object)):
            res.reason, res.rank = "poor_fit: non-finite pose", 5
            return res
        k = sizes.depth_scale
        verdict = check_block(
            self._model_of_size(sizes.scale),
            fit,
            K,
            mask,
            (ox, oy),
            frame.depth,  # type: ignore[arg-type]
            p.validation,
            res.occluded,
            sizes.scale,
            sizes.scale_sigma,
            k,
            sizes.depth_scale_sigma,
            depth_unit=1.0 if math.isnan(k) else k,
        )
        res.fit, res.iou = fit, verdict.iou
        if not verdict.ok:
            res.reason, res.rank = verdict.reason, verdict.rank
            if verdict.fit_failed and split:  # the mask may hold a similar-coloured neighbour too
                return split_retry(mask, res)
            return res
        if chroma is None:
            off = self.colour.region_offset(masked_pixels(wcolor, mask))
        else:
            off = self.colour.chroma_offset(chroma, mask)
        res.colour_distance = off.distance
        v = p.validation
        why = (
            f"{off.distance:.3f} rg from the target colour"
            if off.distance > v.max_colour_distance
            else f"of another hue ({off.across:.3f} rg across the target colour's line to white)"
            if off.across > v.max_hue_shift
            else f"more saturated than the target ({-off.along:.3f} rg)"
            if -off.along > v.max_saturation_gain
            else ""
        )
        if why:
            res.reason, res.rank = f"colour_mismatch: a block-shaped object {why}", RANK_FIT + 1
            return res
        ref, ref_name = symmetry_reference(self.symmetry, T_track, self.T_cdes_object)
        T, sym = resolve_symmetry(fit.T_camera_object, self.model, ref, ref_name)
        _add(timings, "validate", t0)
        res.frame_depth_scale = (sizes.frame_depth_scale, sizes.frame_depth_scale_sigma)
        res.pose = ObjectPose(
            T,
            PoseQuality(
                found=True,
                inliers=fit.inliers,
                fitness=fit.fitness,
                rmse=fit.rmse,
                mask_area=area,
                symmetry=sym + ("" if fit.source in ("icp", "track") else f"; init {fit.source}"),
                scale=sizes.scale,
                depth_scale=sizes.depth_scale,
            ),
            frame.t_host,
        )
        return res

    def _refine(
        self,
        pts: np.ndarray,
        fit: Fit,
        K: Intrinsics,
        contour: np.ndarray,
        T_track: np.ndarray | None,
        plane: Plane | None,
    ) -> tuple[Fit, _Sizes, np.ndarray]:
        """Gauss-Newton on depth + silhouette from ``fit``; the sizes; the cloud in true depth units.

        With ``registration.estimate_scale`` (and the block at least ``scale_min_px``
        long) the block's size factor is a seventh unknown; with
        ``correct_depth_scale`` the depth scale is measured by the block's height
        above ``plane`` (``depth_scale``) and the pose and the cloud are divided by it.
        """
        p = self.params
        rp = self.refine_params if T_track is None else self.refine_params_tracking
        sizes = _Sizes()
        support = None if plane is None else (plane.n, plane.d)
        if p.registration.estimate_scale and self._image_length(fit.T_camera_object, K) >= (
            p.registration.scale_min_px
        ):
            T_r, s_fit, s_sigma = refine_pose_and_scale(
                pts, self.model, fit.T_camera_object, K, contour, rp, support
            )
        else:
            T_r, s_fit, s_sigma = (
                refine_pose(pts, self.model, fit.T_camera_object, K, contour, rp, support),
                math.nan,
                math.nan,
            )
        if not np.all(np.isfinite(T_r)) or not (math.isnan(s_fit) or 0.5 < s_fit < 2.0):
            if fit.source == "track":  # keep the unrefined start, scored now
                f0 = surface_fit(
                    pts, self.model, fit.T_camera_object, p.registration.coarse_max_correspondence_m
                )
                fit = Fit(fit.T_camera_object, f0.fitness, f0.rmse, f0.inliers, "track")
            return fit, sizes, pts
        k_frame, k_frame_sigma = math.nan, math.nan
        k, k_sigma = math.nan, math.nan
        if p.registration.correct_depth_scale:
            k_frame, k_frame_sigma = depth_scale_from_height(pts, plane, T_r, self.target.size)
            if not abs(k_frame - 1.0) <= p.validation.max_calibration_error:
                k_frame, k_frame_sigma = math.nan, math.nan
            k, k_sigma = self.depth_scale.combined(k_frame, k_frame_sigma)
        if not math.isnan(k):  # the data in true units: depth / k
            pts = pts / k
            T_r = T_r.copy()
            T_r[:3, 3] /= k
        sizes = _Sizes(
            scale=s_fit if math.isnan(k) else s_fit / k,
            scale_sigma=s_sigma,
            depth_scale=k,
            depth_scale_sigma=k_sigma,
            frame_depth_scale=k_frame,
            frame_depth_scale_sigma=k_frame_sigma,
        )
        model = self._model_of_size(sizes.scale)  # scored as the block of the fitted size
        fit_r = surface_fit(pts, model, T_r, p.registration.fine_max_correspondence_m)
        return Fit(T_r, fit_r.fitness, fit_r.rmse, fit_r.inliers, fit.source), sizes, pts

    def _split_and_retry(
        self,
        mask: np.ndarray,
        wdepth: np.ndarray,
        timings: dict[str, float],
        failed: _Result,
        pose_of: Callable[[np.ndarray], _Result],
        footprints: list[np.ndarray],
    ) -> _Result:
        """Pose from the pieces of a mask that covers more than one object.

        The pieces: ``footprints`` (the mask above one block face's footprint on the
        support plane, ``footprint_pieces``), then the depth-continuous pieces; the
        first three are registered. ``pose_of(piece)`` runs the registration on one
        piece of ``mask`` (same window).
        """
        t0 = time.perf_counter()
        pieces = footprints[:2] + depth_components(
            mask, wdepth, self.params.segmentation.depth_step_m, self.params.segmentation.min_mask_area_px
        )
        _add(timings, "split", t0)
        results = [pose_of(m) for m in pieces[:3]]
        found = [r for r in results if r.pose is not None]
        if found:
            return max(found, key=lambda r: r.iou)
        return max([failed, *results], key=lambda r: r.rank)

    def _cue(self, frame: Frame, window: Roi | None) -> tuple[TargetCue, np.ndarray, np.ndarray]:
        """The target cue of ``frame`` (or of ``window`` of it) and the coarse grid (``frame_cue``).

        In a tracking window the previous frame's support plane is reused while it
        fits (``tracking.reuse_plane``); the whole frame's is always found afresh.
        """
        p = self.params
        prior = self._prev_plane if window is not None and p.tracking.reuse_plane else None
        out = frame_cue(
            frame.color,
            frame.depth,  # type: ignore[arg-type]
            frame.intrinsics,
            self.colour,
            self.block_areas,
            p.regions,
            (p.depth_min_m, p.depth_max_m),
            window,
            prior,
        )
        self._frame_plane = out[0].plane
        return out

    def _local_support(
        self, plane: Plane, mask: np.ndarray, wdepth: np.ndarray, K: Intrinsics, origin: tuple[int, int]
    ) -> Plane:
        """The support plane refit on the window's depth around (not under) the mask (``refit_plane``).

        Every 4th pixel in u and v: a plane's least-squares fit needs far fewer points than the window has.
        """
        p = self.params
        step, r = 4, 3  # the sampling step; the ring leaves out pixels within r of the mask (7 x 7 dilation)
        h, w = mask.shape
        ring = np.zeros(mask.shape, dtype=bool)  # only the pixels ``backproject`` samples are set
        ring[::step, ::step] = True
        m8 = mask.view(np.uint8)
        bx, by, bw, bh = cv2.boundingRect(m8)  # the dilation changes only the mask's box grown by r
        x0, y0, x1, y1 = max(0, bx - r), max(0, by - r), min(w, bx + bw + r), min(h, by + bh + r)
        sx, sy = -(-x0 // step) * step, -(-y0 // step) * step  # the first sampled column and row in it
        if sx < x1 and sy < y1:
            near = cv2.dilate(m8[y0:y1, x0:x1], np.ones((2 * r + 1, 2 * r + 1), np.uint8))
            ring[sy:y1:step, sx:x1:step] = near[sy - y0 :: step, sx - x0 :: step] == 0
        pts = backproject(wdepth, K, ring, (p.depth_min_m, p.depth_max_m), step=step, offset=origin)
        return refit_plane(pts, plane, tol=p.regions.plane_tol_m)

    def _model_of_size(self, scale: float) -> BlockModel:
        """The block model at the fitted size factor (the nominal one when it is ~1 or unknown).

        The check then asks whether the data are *a* block of this shape; its size is
        judged on its own (``inconsistent_scale``), which says more than a poor IoU.
        """
        if math.isnan(scale) or abs(scale - 1.0) < 0.005 or not 0.5 < scale < 2.0:
            return self.model
        key = round(scale / 0.005) * 0.005  # models cached in steps of 0.5 %
        model = self._scaled_models.get(key)
        if model is None:
            if len(self._scaled_models) > 64:
                self._scaled_models.clear()
            model = self._scaled_models[key] = self.model.scaled(key)
        return model

    def _image_length(self, T: np.ndarray, K: Intrinsics) -> float:
        """Longest extent (px) of the block's projected silhouette at ``T`` (0 behind the camera)."""
        c = self.model.silhouette_corners(T)
        if np.any(c[:, 2] <= 1e-3):
            return 0.0
        uv = project(K, c)
        return float(np.max(uv.max(axis=0) - uv.min(axis=0)))

    def _confirmed(self, frame: Frame, r: _Result) -> None:
        """A detection is reported: the colour model and the depth-scale memory learn from it."""
        self._learn_colour(frame, r)
        self.depth_scale.commit(*r.frame_depth_scale)

    def _learn_colour(self, frame: Frame, r: _Result) -> None:
        """Move the target colour model towards the pixels of a confirmed detection."""
        if r.mask is None or r.roi is None:
            return
        x0, y0, _, _ = r.roi
        h, w = r.mask.shape
        self.colour.learn_mask(frame.color[y0 : y0 + h, x0 : x0 + w], r.mask, r.chroma)

    def _store_debug(self, r: _Result | None, rois: list[Roi], mode: str, shape: tuple[int, int]) -> None:
        if not self.keep_debug:
            return
        dbg = Debug(rois=list(rois), mode=mode)
        if r is not None and r.mask is not None and r.roi is not None:
            x0, y0, _, _ = r.roi
            h, w = r.mask.shape
            dbg.mask = np.zeros(shape, dtype=bool)
            dbg.mask[y0 : y0 + h, x0 : x0 + w] = r.mask
            dbg.boundary = r.boundary
            if r.equalized is not None and r.boundary is not None and len(r.boundary):
                dbg.equalized = np.zeros(shape, dtype=np.uint8)
                ex0, ey0 = (int(v) for v in r.boundary.min(axis=0))
                eh, ew = r.equalized.shape
                dbg.equalized[ey0 : ey0 + eh, ex0 : ex0 + ew] = r.equalized
        self.debug = dbg


def _merge_overlapping(rois: list[Roi]) -> list[Roi]:
    """Union of overlapping rectangles (keeps the order of first appearance)."""
    out = [list(r) for r in rois]
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    out[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return [tuple(r) for r in out]  # type: ignore[misc]


def _dedupe(results: list[_Result], dist: float) -> list[_Result]:
    """Drop fits of the same block found twice (translations closer than ``dist``)."""
    out: list[_Result] = []
    for r in sorted(results, key=lambda r: -r.iou):
        t = r.pose.T_camera_object[:3, 3]  # type: ignore[union-attr]
        if all(np.linalg.norm(t - o.pose.T_camera_object[:3, 3]) > dist for o in out):  # type: ignore[union-attr]
            out.append(r)
    return out
