"""Estimator ``hsv``: paper 2's H-S colour segmentation, then this project's pose stages.

Per frame (camera optical frame, metres):

1. target masks = the largest connected components (>= ``min_area_px`` px) of
   the class mask of the classifier in ``model_file`` (class ``class_name``,
   default its first), or -- without a model file -- of a circle around
   ``target.color_rgb`` in H-S (:func:`~servo_app.perception.hsv.segment_candidates_with_reason`):
   the ``candidates`` largest with depth, the largest without;
2. pose: with depth, the RGB-D estimator's registration of the masked cloud
   (``RGBDPipeline.estimate_with_masks``, with the ``perception.rgbd``
   parameters and its tracking state): the first blob that passes its model
   check -- size, shape, depth and silhouette -- is the block, so a larger
   object of the block's colour is rejected, not reported; without depth (a
   colour-only camera or frame), planar PnP on the largest blob's outline
   (``perception.planar``) with the previous pose as tie-breaker.

Never raises for a bad frame: an empty mask or a failed registration is a "not
found" ``ObjectPose`` with a reason. ``quality.timings_ms`` adds ``hsv_segment``
to the pose stage's timings; ``total`` covers both.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from drivers.types import BoxTarget, Frame
from servo_app.params import Float, Int, StageParams, expect
from servo_app.perception.hsv import (
    ClassifierFileError,
    HSClassifier,
    SegmentMethod,
    load_classifier_file,
    segment_candidates_with_reason,
)
from servo_app.perception.planar import DEFAULT_PLANAR_PARAMS, PlanarParams, estimate_planar_pnp
from servo_app.perception.rgbd_params import RGBDParams
from servo_app.perception.rgbd_pipeline import RGBDPipeline
from servo_app.perception.symmetry_choice import choose_equivalent
from servo_app.perception.types import ObjectPose, SymmetryMode, guarded

if TYPE_CHECKING:
    from servo_app.perception.registry import EstimatorContext


class HsvParams(StageParams):
    """``perception.hsv``: the H-S classifier of paper 2 (``samples_per_class``/``coverage``: ``hsv-train``).

    A relative ``model_file`` is resolved against the config file's directory; the
    file is read and checked when the config is validated, before any device opens.
    """

    model_file: Path | None = Field(
        None,
        description="H-S classifier JSON written by 'rgbd-servo hsv-train'; null = a circle around "
        "target.color_rgb",
    )
    class_name: str | None = Field(
        None, description="colour class of the model that is the target; null = the model's first class"
    )
    min_area_px: Int = Field(15, ge=1, description="smallest connected component kept as the target, px")
    candidates: Int = Field(
        3,
        ge=1,
        le=20,
        description="with depth: the largest blobs tried by the pose stage, largest first (paper 2: 1)",
    )
    samples_per_class: Int = Field(
        100, ge=1, le=100000, description="hsv-train default: random labelled samples per colour class"
    )
    coverage: Float = Field(
        0.97, gt=0, le=1, description="hsv-train default: fraction of a class's samples its circle covers"
    )
    _classifier: HSClassifier | None = PrivateAttr(default=None)

    @field_validator("model_file")
    @classmethod
    def _readable_model(cls, value: Path | None) -> Path | None:
        if value is not None:
            try:
                _classifier_at(value)
            except ClassifierFileError as exc:
                raise ValueError(
                    f"got {str(value)!r}: {'; '.join(exc.problems)}; expected an H-S classifier JSON "
                    "written by 'rgbd-servo hsv-train' (relative paths: from the config file's directory)"
                ) from None
        return value

    @field_validator("class_name")
    @classmethod
    def _class_of_the_model(cls, value: str | None, info: ValidationInfo) -> str | None:
        if value is None:
            return None
        model_file = info.data.get("model_file")
        if model_file is None:
            if "model_file" in info.data:  # not a failed model_file: there is none
                raise ValueError(
                    f"got {value!r} without model_file; expected a model_file whose classes include it "
                    "(or no class_name: the target-colour circle is used)"
                )
            return value
        names = _classifier_at(model_file).names
        if value not in names:
            raise ValueError(
                f"got {value!r}; expected one of the classes of {model_file}: {', '.join(names)}"
            )
        return value

    @model_validator(mode="after")
    def _load_model(self) -> HsvParams:
        self._classifier = None if self.model_file is None else _classifier_at(self.model_file)
        return self

    @property
    def classifier(self) -> HSClassifier | None:
        """The classifier of ``model_file`` (None without one)."""
        return self._classifier


def _classifier_at(path: Path) -> HSClassifier:
    """The classifier in ``path``, read once per file version (re-validating a config reuses it)."""
    st = path.stat() if path.is_file() else None
    return _read_classifier(str(path), None if st is None else (st.st_mtime_ns, st.st_size))


@functools.lru_cache(maxsize=16)
def _read_classifier(path: str, version: tuple[int, int] | None) -> HSClassifier:
    return load_classifier_file(path)


class HsvEstimator:
    """See the module docstring; the previous pose is its state.

    Args:
        target: the block (size for the pose, colour for the fallback circle).
        classifier: a fitted ``HSClassifier``; None = the target-colour circle.
        class_name: the classifier's target class (None = its first class).
        min_area: smallest component kept as the target (px).
        candidates: with depth, how many of the largest components the pose stage tries.
        rgbd_params: parameters of the depth pose stage (defaults if None).
        T_cdes_object: desired ``T_camera_object`` for the symmetry choice.
        planar_params: parameters of the colour-only pose stage (defaults if None).
        symmetry: which equivalent pose to report (``symmetry_choice``).
    """

    Params: ClassVar[type[HsvParams]] = HsvParams
    uses_depth: ClassVar[bool] = True
    needs_depth: ClassVar[bool] = False

    def __init__(
        self,
        target: BoxTarget,
        classifier: HSClassifier | None = None,
        class_name: str | None = None,
        min_area: int = 15,
        candidates: int = 3,
        rgbd_params: RGBDParams | None = None,
        T_cdes_object: np.ndarray | None = None,
        planar_params: PlanarParams | None = None,
        symmetry: SymmetryMode = "nearest_previous",
    ) -> None:
        if min_area < 1:
            raise ValueError(f"min_area must be >= 1 px, got {min_area}")
        if classifier is not None and class_name is not None and class_name not in classifier.names:
            raise ValueError(f"class_name {class_name!r} is not a class of the classifier {classifier.names}")
        self.target = target
        self.classifier = classifier
        self.class_name = class_name
        self.method: SegmentMethod = "hsv" if classifier is not None else "threshold"
        self.min_area = int(min_area)
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.candidates = int(candidates)
        self.planar_params = planar_params or DEFAULT_PLANAR_PARAMS
        self.rgbd = RGBDPipeline(target, rgbd_params, T_cdes_object=T_cdes_object, symmetry=symmetry)
        self.symmetry: SymmetryMode = symmetry
        self.T_cdes_object = self.rgbd.T_cdes_object
        self._prev: np.ndarray | None = None

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> HsvEstimator:
        """``perception.hsv`` for the mask, ``perception.rgbd`` and ``perception.planar`` for the pose."""
        params = expect(params, HsvParams, "hsv")
        rgbd = expect(context.section("rgbd"), RGBDParams, "hsv's pose stage")
        planar = expect(context.section("planar"), PlanarParams, "hsv's colour-only pose stage")
        return cls(
            context.target,
            params.classifier,
            params.class_name,
            params.min_area_px,
            params.candidates,
            rgbd,
            T_cdes_object=context.T_cdes_object,
            planar_params=planar,
            symmetry=context.symmetry,
        )

    def reset(self) -> None:
        """Forget the previous pose (both stages): the next frame is a cold start."""
        self._prev = None
        self.rgbd.reset()

    def estimate(self, frame: Frame) -> ObjectPose:
        """``T_camera_object`` of the block in ``frame``, or not found with a reason."""
        t0 = time.perf_counter()
        pose, timings = guarded("hsv estimator", lambda t: self._estimate(frame, t))
        if not pose.found:
            self.reset()
        else:
            self._prev = None if pose.T_camera_object is None else pose.T_camera_object.copy()
        timings = {**pose.quality.timings_ms, **timings, "total": (time.perf_counter() - t0) * 1e3}
        return pose.with_timings(timings, _t_host(frame))

    def _estimate(self, frame: Frame, timings: dict[str, float]) -> ObjectPose:
        t0 = time.perf_counter()
        masks, why = segment_candidates_with_reason(
            frame,
            self.target,
            method=self.method,
            classifier=self.classifier,
            class_name=self.class_name,
            min_area=self.min_area,
            n=self.candidates if frame.depth is not None else 1,
        )
        timings["hsv_segment"] = round((time.perf_counter() - t0) * 1e3, 3)
        if why:
            return ObjectPose.not_found(why)
        if frame.depth is not None:
            return self.rgbd.estimate_with_masks(frame, masks)
        self.rgbd.reset()  # its tracking pose would be stale when depth returns
        pose = estimate_planar_pnp(
            frame, self.target, mask=masks[0], prev_T=self._prev, params=self.planar_params
        )
        return choose_equivalent(pose, self.target.size, self.symmetry, self._prev, self.T_cdes_object)


def _t_host(frame: object) -> float:
    """``frame.t_host`` (s), 0 when a bad frame has none."""
    try:
        return float(getattr(frame, "t_host", 0.0))
    except (TypeError, ValueError):
        return 0.0
