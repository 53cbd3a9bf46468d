"""``perception.rgbd``: the parameters of the paper's RGB-D estimator (``RGBDPipeline``), by stage.

One model per stage of the pipeline, in frame order (units in each key's name or
description; pixels of the full frame):

* :class:`~servo_app.perception.colour_model.ColourParams` (``colour``): the
  target's colour model, learned from confirmed detections;
* :class:`~servo_app.perception.cold_regions.RegionParams` (``regions``): the
  cold-start search for block-sized target-like regions off the support plane;
* :class:`SegmentationParams` (``segmentation``): the eq.-5 features and the
  normalized cut (eqs 1-5), and the masks it may return;
* :class:`RegistrationParams` (``registration``): the cloud, the Huber ICP (eqs
  12-13) and the refinement on depth and silhouette;
* :class:`TrackingParams` (``tracking``): reuse of the previous pose and region;
* :class:`ValidationParams` (``validation``): when a fit is accepted as the block.
"""

from __future__ import annotations

from pydantic import Field

from servo_app.params import Bool, DepthRangeParams, Float, Int, StageParams
from servo_app.perception.cold_regions import RegionParams
from servo_app.perception.colour_model import ColourParams


class SegmentationParams(StageParams):
    """The eq.-5 feature graph and the recursive normalized cut."""

    depth_weight: Float = Field(
        1.0, ge=0, le=100, description="λ of eq. 5: weight of the normalised depth against colour"
    )
    feature_sigma: Float = Field(0.6, gt=0, le=100, description="affinity scale in eq.-5 feature units")
    spatial_sigma_cells: Float = Field(3.0, gt=0, le=100, description="affinity spatial scale, cells")
    spatial_radius_cells: Int = Field(3, ge=1, le=20, description="graph edges join cells closer than this")
    max_ncut: Float = Field(0.25, gt=0, le=2, description="stop splitting when the best Ncut exceeds this")
    max_segments: Int = Field(10, ge=2, le=100, description="at most this many leaves per region")
    max_nodes: Int = Field(500, ge=50, le=20000, description="target graph nodes (cells) per region")
    min_cell_px: Int = Field(4, ge=1, le=64, description="smallest cell edge, px")
    min_mask_area_px: Int = Field(40, ge=1, description="smaller target masks are 'empty', px")
    border_px: Int = Field(
        2, ge=0, le=100, description="a mask this close to the border is leaving the view, px"
    )
    border_gap_px: Int = Field(
        12,
        ge=0,
        le=200,
        description="a mask this close to the border is leaving the view too when the target's colour "
        "fills the gap, px (0 = off)",
    )
    edge_band_px: Int = Field(
        1,
        ge=0,
        le=5,
        description="outline pixels re-decided by their target/background colour mix, px (0 = off)",
    )
    depth_step_m: Float = Field(
        0.02, gt=0, le=1, description="neighbour pixels farther apart in depth are on different surfaces, m"
    )


class RegistrationParams(StageParams):
    """Block model registration: cloud, Huber ICP, Gauss-Newton refinement, RANSAC fallback."""

    voxel_m: Float = Field(0.003, gt=0, le=0.05, description="voxel size of the scene cloud, m")
    huber_k_m: Float = Field(0.002, gt=0, le=0.05, description="Huber threshold k of eq. 12, m")
    coarse_max_correspondence_m: Float = Field(
        0.012, gt=0, le=0.2, description="ICP correspondence distance, coarse stage, m"
    )
    fine_max_correspondence_m: Float = Field(
        0.004, gt=0, le=0.2, description="ICP correspondence distance, fine stage, m"
    )
    icp_iterations: Int = Field(12, ge=1, le=1000, description="ICP iterations per stage (two stages)")
    icp_max_points: Int = Field(700, ge=50, le=100000, description="scene points used by ICP (subsampled)")
    hypotheses: Int = Field(2, ge=1, le=64, description="cold start: face hypotheses refined by ICP")
    refine_iterations: Int = Field(
        6, ge=0, le=100, description="Gauss-Newton iterations on depth + silhouette after ICP (0 = off)"
    )
    estimate_scale: Bool = Field(
        True,
        description="the refinement also fits the block's size factor s (checked against "
        "validation.max_scale_error)",
    )
    correct_depth_scale: Bool = Field(
        True,
        description="measure the depth scale by the block's height above its support plane and divide the "
        "pose by it (see validation.max_scale_error)",
    )
    depth_scale_frames: Int = Field(
        30,
        ge=0,
        le=100000,
        description="the depth scale is a camera property: fuse each frame's measurement with those of the "
        "track's confirmed detections, forgetting over about this many frames (0 = each frame alone)",
    )
    scale_min_px: Float = Field(
        60.0,
        ge=0,
        le=10000,
        description="fit s only when the block is at least this long in the image, px (1 px < 2 %)",
    )
    sigma_px: Float = Field(0.75, gt=0, le=100, description="silhouette residual scale of the refinement, px")
    sigma_depth_m: Float = Field(0.001, gt=0, le=1, description="depth residual scale of the refinement, m")
    resting_sigma_m: Float = Field(
        0.0001,
        ge=0,
        le=0.05,
        description="resting prior: the block lies on its support plane, bottom-corner heights at this "
        "scale in the refinement, m (0 = off)",
    )
    resting_max_tilt_deg: Float = Field(
        10.0,
        gt=0,
        le=45,
        description="resting prior only when a block axis is this close to the plane normal, deg",
    )
    resting_max_gap_m: Float = Field(
        0.004, gt=0, le=0.05, description="... and the block's bottom face this close to the plane, m"
    )
    raised_outline_m: Float = Field(
        0.006,
        ge=0,
        le=0.2,
        description="mask outline whose outside stands this far above the support plane (a dark side face, "
        "a touching object) is not the silhouette's edge and not fitted, m (0 = off)",
    )
    min_points: Int = Field(30, ge=4, description="fewer cloud points: 'too_few_points'")
    ransac_fallback: Bool = Field(
        False, description="FPFH + RANSAC when every model-aware start fails (slow; rescued no tuning frame)"
    )
    ransac_iterations: Int = Field(5000, ge=100, le=10**7, description="RANSAC iterations of the fallback")


class TrackingParams(StageParams):
    """Tracking mode: the previous pose gives the region and the start of the refinement."""

    enabled: Bool = Field(True, description="use the previous pose when the target was just seen")
    roi_margin: Float = Field(0.2, ge=0, le=5, description="region growth, fraction of the projected block")
    roi_margin_px: Int = Field(10, ge=0, le=2000, description="extra region growth, px")
    predicted_mask: Bool = Field(
        True,
        description="mask: the colour cue inside the previous silhouette (normalized cut if it fails)",
    )
    depth_margin_m: Float = Field(
        0.02, gt=0, le=1, description="predicted mask: allowed depth change since the previous frame, m"
    )
    reuse_plane: Bool = Field(
        True,
        description="the support plane of the tracking window: the previous frame's, refit by least squares "
        "while most of the window's depth cells lie on it (RANSAC otherwise)",
    )
    focus_nodes: Bool = Field(True, description="graph nodes only around the previous silhouette")
    focus_margin: Float = Field(
        0.15, ge=0, le=5, description="growth of the focus, fraction of the projected block"
    )
    max_nodes: Int = Field(300, ge=50, le=20000, description="target number of graph nodes in the focus")
    refine_iterations: Int = Field(4, ge=1, le=100, description="Gauss-Newton steps from the previous pose")
    refine_points: Int = Field(
        300, ge=20, le=100000, description="scene points used by the refinement from the previous pose"
    )
    refine_boundary: Int = Field(
        120, ge=12, le=100000, description="mask contour points in the refinement from the previous pose"
    )


class ValidationParams(StageParams):
    """A fit is the block only if the model explains the data."""

    min_iou: Float = Field(0.85, ge=0, le=1, description="silhouette IoU of the fit against the mask")
    min_fitness: Float = Field(0.8, ge=0, le=1, description="fraction of scene points on the block")
    min_visible: Float = Field(0.6, ge=0, le=1, description="visible fraction of the fitted silhouette")
    max_occluded_outline: Float = Field(
        0.28, ge=0, le=1, description="largest fraction of the mask outline next to a nearer occluder"
    )
    min_support: Float = Field(
        0.85, ge=0, le=1, description="fraction of the visible model faces confirmed by the depth"
    )
    support_tol_m: Float = Field(0.008, gt=0, le=0.1, description="depth agreement of the support test, m")
    max_rmse_m: Float = Field(0.004, gt=0, le=0.1, description="largest ICP inlier RMSE, m")
    max_scale_error: Float = Field(
        0.03,
        gt=0,
        le=1,
        description="a block size factor s with |s - 1| above this (+ 3 std of s): 'inconsistent_scale'",
    )
    max_calibration_error: Float = Field(
        0.15,
        gt=0,
        le=1,
        description="|s - 1| above this is another object ('size_mismatch'), not a calibration error",
    )
    max_colour_distance: Float = Field(
        0.1,
        gt=0,
        le=1,
        description="the mask's median rg-chromaticity at most this far from the (learned) target colour",
    )
    max_hue_shift: Float = Field(
        0.032,
        gt=0,
        le=1,
        description="... and at most this far across the line from the target colour to white (a change "
        "of hue: light and exposure make the block paler, not another hue), rg units",
    )
    max_saturation_gain: Float = Field(
        0.06,
        gt=0,
        le=1,
        description="... and at most this far from the target colour away from white (more saturated), "
        "rg units",
    )
    duplicate_m: Float = Field(0.015, gt=0, le=1, description="two fits closer than this are one block, m")
    max_candidates: Int = Field(3, ge=1, le=64, description="candidates evaluated per region")
    max_fits: Int = Field(
        6,
        ge=1,
        le=100,
        description="registrations per frame, over all regions, pieces and the RANSAC fallback",
    )


class RGBDParams(DepthRangeParams):
    """``perception.rgbd``: the whole RGB-D estimator (see the module docstring for the stages)."""

    min_valid_depth: Float = Field(0.01, ge=0, le=1, description="fraction of valid depth pixels required")
    colour: ColourParams = Field(default_factory=ColourParams)
    regions: RegionParams = Field(default_factory=RegionParams)
    segmentation: SegmentationParams = Field(default_factory=SegmentationParams)
    registration: RegistrationParams = Field(default_factory=RegistrationParams)
    tracking: TrackingParams = Field(default_factory=TrackingParams)
    validation: ValidationParams = Field(default_factory=ValidationParams)
