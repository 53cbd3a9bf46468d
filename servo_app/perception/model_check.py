"""The block check: a fitted pose is reported only if the block model explains the data.

Given a fit (``T_camera_object``, fitness and RMSE of the segmented cloud
against the block surface), the target mask and the depth image, in order:

1. **fit**: silhouette IoU of the projected block against the mask >=
   ``min_iou``, fitness >= ``min_fitness``, inlier RMSE <= ``max_rmse_m``;
2. **view**: >= ``min_visible`` of the fitted silhouette inside the image and
   unoccluded, and at most ``max_occluded_outline`` of the mask outline next
   to something nearer (the mask is not the whole block);
3. **depth support**: >= ``min_support`` of the block's visible surface samples
   confirmed by the measured depth (a smaller or flatter object of the block's
   colour leaves model faces over free space);
4. **size**: the depth scale ``k`` measured by the block's height above its
   support (:mod:`~servo_app.perception.depth_scale`) and the block size factor
   ``s`` of the depth + silhouette refinement, in true depth units (either
   NaN when not measured): ``|k - 1| > max_scale_error + 3 sigma_k`` is a
   depth-scale error, ``|s - 1| > max_calibration_error`` another object
   (``size_mismatch``) and ``|s - 1| > max_scale_error + 3 sigma_s`` a
   calibration error -- the intrinsics (or the depth scale) disagree with the
   block's known size (both ``inconsistent_scale``).

``model`` is the block at the size the refinement fitted, so tests 1-3 ask
whether the data are a block of this shape and test 4 whether it has the
block's size. Frames: camera optical frame, metres; the mask is a window of the full frame at
``origin`` (x, y) pixels; ``depth`` is the full frame (m, NaN invalid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.block_model import BlockModel
from servo_app.perception.register import Fit, depth_support, silhouette_scores
from servo_app.perception.rgbd_params import ValidationParams

#: ``Verdict.rank`` of each failure: how far the candidate got (the most informative failure is reported).
RANK_FIT, RANK_SUPPORT, RANK_SCALE = 6, 7, 8


@dataclass(frozen=True)
class Verdict:
    """The outcome of :func:`check_block`: ``ok``, or a ``reason`` (prefix before ":") and its rank."""

    ok: bool
    reason: str = ""
    rank: int = 0
    iou: float = 0.0
    fit_failed: bool = False  # the first test failed: the mask may hold more than the block

    @property
    def kind(self) -> str:
        return self.reason.split(":", 1)[0]


def fit_acceptable(fit: Fit, iou: float, params: ValidationParams) -> bool:
    """Test 1 of the module docstring: silhouette IoU, fitness and RMSE."""
    return iou >= params.min_iou and fit.fitness >= params.min_fitness and fit.rmse <= params.max_rmse_m


def check_block(
    model: BlockModel,
    fit: Fit,
    K: Intrinsics,
    mask: np.ndarray,
    origin: tuple[int, int],
    depth: np.ndarray,
    params: ValidationParams,
    occluded: float = 0.0,
    scale: float = math.nan,
    scale_sigma: float = 0.0,
    depth_scale: float = math.nan,
    depth_scale_sigma: float = 0.0,
    depth_unit: float = 1.0,
) -> Verdict:
    """The checks of the module docstring on one fit; ``occluded``: fraction of the mask outline hidden.

    ``depth_unit``: ``depth`` reads this times the true depth (e.g. the measured depth
    scale ``k`` when the fit is in true units); it is divided where it is read, not
    over the whole frame.
    """
    T = fit.T_camera_object
    iou, visible = silhouette_scores(model, T, K, mask, origin, depth, depth_unit=depth_unit)
    if not fit_acceptable(fit, iou, params):
        kind = "partial_mask" if iou < params.min_iou and fit.fitness >= params.min_fitness else "poor_fit"
        return Verdict(
            False,
            f"{kind}: silhouette IoU {iou:.2f}, fitness {fit.fitness:.2f}, rmse {1000 * fit.rmse:.1f} mm",
            RANK_FIT,
            iou,
            fit_failed=True,
        )
    if visible < params.min_visible or occluded > params.max_occluded_outline:
        return Verdict(
            False,
            f"partial_mask: {100 * visible:.0f}% of the fitted silhouette visible, "
            f"{100 * occluded:.0f}% of the outline behind something nearer",
            RANK_FIT,
            iou,
        )
    support, n_checked = depth_support(
        model, T, K, depth, params.support_tol_m, mask=mask, offset=origin, depth_unit=depth_unit
    )
    if support < params.min_support:
        return Verdict(
            False,
            f"size_mismatch: depth confirms {100 * support:.0f}% of the block's visible faces "
            f"({n_checked} samples): another object",
            RANK_SUPPORT,
            iou,
        )
    if abs(depth_scale - 1.0) > params.max_scale_error + 3.0 * depth_scale_sigma:  # NaN passes
        return Verdict(
            False,
            f"inconsistent_scale: the depth reads {depth_scale:.3f} x the block's known height: "
            "check the depth scale",
            RANK_SCALE,
            iou,
        )
    error = abs(scale - 1.0)  # NaN (not estimated) passes both tests
    if error > params.max_calibration_error:
        return Verdict(False, f"size_mismatch: an object {scale:.2f} x the block's size", RANK_SUPPORT, iou)
    if error > params.max_scale_error + 3.0 * scale_sigma:
        return Verdict(
            False,
            f"inconsistent_scale: the data fit a block {scale:.3f} x its known size: "
            "check the intrinsics and the depth scale (or it is another object)",
            RANK_SCALE,
            iou,
        )
    return Verdict(True, iou=iou)
