"""Wiring of the control stages from a run configuration (the adapters config -> stage params).

The config (``servo_app.config``) names keys for the user (``servo.gain.lambda0``,
``smooth_start_s``...), the control stages for the maths (``AdaptiveGain.lambda_0``,
``LawParams.smooth_start_tau``...). These functions are the one place where
one is translated into the other:

* :func:`law_from_config` -> :class:`PBVS` or :class:`PID` (``servo.law``);
* :func:`mapper_from_config` -> :class:`JointMapper` (hand-eye, Cartesian caps, DLS, joint margins);
* :func:`smoother_from_config` -> :class:`JointSmoother` (1 kHz, ``safety_factor``);
* :func:`filter_from_config` -> the target estimate (Kalman filter with feed-forward, or feedback only);
* :func:`estimator_from_config` -> the pose estimator of ``perception.pipeline``
  (:class:`HsvEstimator` for ``hsv``: ``perception.hsv`` -> segmentation).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from drivers.types import PANDA_LIMITS, BoxTarget, Frame, RobotLimits
from servo_app.config import AppConfig
from servo_app.control import (
    PBVS,
    PID,
    AdaptiveGain,
    JointMapper,
    JointMappingParams,
    JointSmoother,
    PandaKinematics,
    PBVSParams,
    PIDParams,
    PoseServoLaw,
    box_symmetry_group,
)
from servo_app.loop.target_filter import ConstantVelocityFilter, FilterParams, LastMeasurement, TargetFilter
from servo_app.perception.types import ObjectPose

if TYPE_CHECKING:
    from servo_app.perception.hsv import HSClassifier
    from servo_app.perception.planar import PlanarParams
    from servo_app.perception.rgbd_pipeline import RGBDParams


class PoseEstimator(Protocol):
    """What the vision worker needs from a perception pipeline."""

    def estimate(self, frame: Frame) -> ObjectPose: ...

    def reset(self) -> None: ...


def symmetry_group_from_config(cfg: AppConfig) -> tuple[np.ndarray, ...]:
    """Proper rotations of the target block (identity only with ``target.symmetry: none``)."""
    if cfg.target.symmetry == "none":
        return (np.eye(3),)
    return box_symmetry_group(cfg.target.size_m)


def law_from_config(cfg: AppConfig) -> PoseServoLaw:
    """The servo law of ``servo.law`` with the configured gains, thresholds and smooth start."""
    s = cfg.servo
    common = {
        "smooth_start_tau": s.smooth_start_s,
        "converged_translation": s.translation_tol_m,
        "converged_rotation": s.rotation_tol_rad,
    }
    group = symmetry_group_from_config(cfg)
    if s.law == "pid":
        p = s.pid
        params = PIDParams(
            kp=tuple(p.kp),
            ki=tuple(p.ki),
            kd=tuple(p.kd),
            derivative_tau=p.derivative_tau_s,
            integral_limit=p.integral_limit,
            **common,
        )
        return PID(s.T_desired, params, group)
    g = s.gain
    adaptive = None
    if g.mode == "adaptive":
        adaptive = AdaptiveGain(lambda_0=g.lambda0, lambda_inf=g.lambda_inf, slope_0=g.slope)
    return PBVS(s.T_desired, PBVSParams(gain=g.lam, adaptive=adaptive, **common), group)


def hand_eye_from_config(cfg: AppConfig) -> np.ndarray:
    """``T_flange_camera`` the servo uses (configured, else the simulator's mount).

    Raises:
        ValueError: neither the config nor the sim section gives one.
    """
    T = cfg.hand_eye_T()
    if T is None:
        raise ValueError(
            f"{cfg.source}: no hand-eye transform: give hand_eye.file or hand_eye.T_flange_camera "
            "(or a sim section, whose camera mount is used)"
        )
    return T


def mapper_from_config(
    cfg: AppConfig,
    kin: PandaKinematics,
    limits: RobotLimits = PANDA_LIMITS,
    T_flange_camera: np.ndarray | None = None,
) -> JointMapper:
    """Joint mapping with the config's caps, damping and joint margins.

    The mapping may use ``servo.safety_factor`` of the joint velocity limits,
    the same fraction the smoother enforces.
    """
    s = cfg.servo
    params = JointMappingParams(
        v_max=s.v_max,
        omega_max=s.omega_max,
        damping_max=s.dls_damping,
        manipulability_threshold=s.manipulability_threshold,
        limit_margin=s.joint_margin_rad,
        limit_horizon=s.limit_horizon_s,
        velocity_scale=s.safety_factor,
    )
    X = hand_eye_from_config(cfg) if T_flange_camera is None else T_flange_camera
    return JointMapper(kin, X, limits, params)


def smoother_from_config(
    cfg: AppConfig,
    limits: RobotLimits = PANDA_LIMITS,
    q0: np.ndarray | None = None,
    *,
    stopped_value: float = 0.0,
    synchronization: str = "time",
) -> JointSmoother:
    """The 1 kHz smoother at ``servo.control_rate_hz`` within ``safety_factor`` x ``limits``."""
    s = cfg.servo
    return JointSmoother(
        limits,
        dt=1.0 / s.control_rate_hz,
        safety_factor=s.safety_factor,
        position_margin=min(0.01, s.joint_margin_rad) if s.joint_margin_rad > 0 else 0.0,
        synchronization=synchronization,
        stopped_value=stopped_value,
        q0=q0,
    )


def default_filter_params(pipeline: str, has_depth: bool = True) -> FilterParams:
    """Noise model of the target filter for a perception pipeline on a camera with/without depth.

    RGB-D (measured in the sim at the desired pose): ~0.15 mm and ~0.1 deg per axis.
    Planar PnP near the top-down desired pose alternates between two solutions
    ~10 mm / 2 deg apart (a single visible face): larger noise and an outlier gate.
    That is also what ``hsv`` gives on a colour-only camera (HS mask -> PnP).
    """
    if pipeline == "planar" or not has_depth:
        return FilterParams(position_sigma=1e-3, rotation_sigma=5e-3, gate_sigma=4.0, max_rejections=1)
    return FilterParams()


def filter_from_config(
    cfg: AppConfig, params: FilterParams | None = None, feed_forward: bool | None = None
) -> TargetFilter:
    """Kalman filter with velocity feed-forward (``servo.feed_forward``) or feedback-only hold."""
    ff = cfg.servo.feed_forward if feed_forward is None else feed_forward
    group = symmetry_group_from_config(cfg)
    if params is None:
        params = default_filter_params(cfg.perception.pipeline)
    return ConstantVelocityFilter(params, group) if ff else LastMeasurement(group)


# -- perception --------------------------------------------------------------------------------
class PlanarEstimator:
    """The colour-only estimators (``perception.planar.method``) with the previous pose as state."""

    def __init__(self, target: BoxTarget, method: str = "pnp", anneal_maxiter: int = 60) -> None:
        from servo_app.perception.planar import PlanarParams

        self.target = target
        self.method = method
        self.params = PlanarParams(anneal_maxiter=anneal_maxiter)
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def estimate(self, frame: Frame) -> ObjectPose:
        from servo_app.perception.planar import estimate_planar_mhd, estimate_planar_pnp

        if self.method == "mhd_annealing":
            pose = estimate_planar_mhd(frame, self.target, init_T=self._prev, params=self.params)
        else:
            pose = estimate_planar_pnp(frame, self.target, prev_T=self._prev, params=self.params)
        self._prev = pose.T_camera_object.copy() if pose.found else None
        if pose.t_frame == 0.0:
            pose = ObjectPose(pose.T_camera_object, pose.quality, frame.t_host)
        return pose


def rgbd_params_from_config(cfg: AppConfig):
    """``RGBDParams`` from ``perception`` (only the keys with a direct counterpart are mapped)."""
    from servo_app.perception.rgbd_pipeline import RGBDParams

    p = cfg.perception
    seg, icp = p.segmentation, p.icp
    kw = {
        "lam": seg.depth_weight,
        "sigma_feature": seg.feature_sigma,
        "radius": seg.spatial_radius_cells,
        "max_ncut": seg.max_ncut,
        "huber_k_m": icp.huber_k_m,
        "global_fallback": icp.ransac_fallback,
        "tracking": p.tracking.enabled,
        "z_min_m": max(p.depth_min_m, 1e-3),
        "z_max_m": p.depth_max_m,
    }
    if icp.voxel_m > 0:
        kw["voxel_m"] = icp.voxel_m
    return RGBDParams(**kw)


def traditional_params_from_config(cfg: AppConfig):
    """``TraditionalParams`` of the full-scene baseline from ``perception`` and ``run.seed``.

    Mapped: the depth range, the ICP's Huber k and the RANSAC seed. The baseline keeps
    its own 5 mm scene voxel (``perception.icp.voxel_m`` is the RGB-D pipeline's
    model-sized voxel; its FPFH radii are tuned to 5 mm, see the perception benchmark).
    """
    from servo_app.perception.traditional import TraditionalParams

    p = cfg.perception
    return TraditionalParams(
        z_min_m=max(p.depth_min_m, 1e-3),
        z_max_m=p.depth_max_m,
        huber_k_m=p.icp.huber_k_m,
        seed=cfg.run.seed,
    )


class HsvEstimator:
    """Paper 2's colour segmentation, then this project's pose stages; the previous pose as state.

    Per frame (camera optical frame, metres):

    1. target mask = the largest connected component (>= ``min_area`` px) of the
       class mask of ``classifier`` (class ``class_name``, default its first), or
       -- without a classifier -- of a circle around ``target.color_rgb`` in H-S
       (``segment_target_with_reason``);
    2. pose: with depth, ``RGBDPipeline.estimate_with_mask`` (registration of the
       masked cloud, its tracking state); without depth (a colour-only camera or
       frame), planar PnP on the mask's outline (``estimate_planar_pnp``) with the
       previous pose as tie-breaker.

    Never raises: a bad frame, an empty mask or a failed registration is a "not
    found" ``ObjectPose`` with a reason. ``quality.timings_ms`` adds
    ``hsv_segment`` to the pose stage's timings; ``total`` covers both.
    """

    def __init__(
        self,
        target: BoxTarget,
        classifier: HSClassifier | None = None,
        class_name: str | None = None,
        min_area: int = 15,
        rgbd_params: RGBDParams | None = None,
        reference_T: np.ndarray | None = None,
        planar_params: PlanarParams | None = None,
    ) -> None:
        """
        Args:
            target: the block (size for the pose, colour for the fallback circle).
            classifier: a fitted ``HSClassifier``; None = the target-colour circle.
            class_name: the classifier's target class (None = its first class).
            min_area: smallest component kept as the target (px).
            rgbd_params: ``RGBDParams`` of the depth stage (defaults if None).
            reference_T: desired ``T_camera_object`` for the depth stage's symmetry choice.
            planar_params: ``PlanarParams`` of the colour-only stage (defaults if None).
        """
        from servo_app.perception.planar import DEFAULT_PLANAR_PARAMS
        from servo_app.perception.rgbd_pipeline import RGBDPipeline

        if min_area < 1:
            raise ValueError(f"min_area must be >= 1 px, got {min_area}")
        if classifier is not None and class_name is not None and class_name not in classifier.names:
            raise ValueError(f"class_name {class_name!r} is not a class of the classifier {classifier.names}")
        self.target = target
        self.classifier = classifier
        self.class_name = class_name
        self.method = "hsv" if classifier is not None else "threshold"
        self.min_area = int(min_area)
        self.planar_params = planar_params or DEFAULT_PLANAR_PARAMS
        self.rgbd = RGBDPipeline(target, rgbd_params, reference_T=reference_T)
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous pose (both stages): the next frame is a cold start."""
        self._prev = None
        self.rgbd.reset()

    def estimate(self, frame: Frame) -> ObjectPose:
        """``T_camera_object`` of the block in ``frame``, or not found with a reason."""
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        try:
            pose = self._estimate(frame, timings)
        except Exception as exc:  # never let a bad frame escape into a control loop
            pose = ObjectPose.not_found(f"internal_error: {type(exc).__name__}: {exc}")
        if not pose.found:
            self.reset()
        else:
            self._prev = pose.T_camera_object.copy()
        timings = {**pose.quality.timings_ms, **timings, "total": (time.perf_counter() - t0) * 1e3}
        return pose.with_timings(timings, _t_host(frame))

    def _estimate(self, frame: Frame, timings: dict[str, float]) -> ObjectPose:
        from servo_app.perception.hsv import segment_target_with_reason
        from servo_app.perception.planar import estimate_planar_pnp

        t0 = time.perf_counter()
        mask, why = segment_target_with_reason(
            frame,
            self.target,
            method=self.method,
            classifier=self.classifier,
            class_name=self.class_name,
            min_area=self.min_area,
        )
        timings["hsv_segment"] = round((time.perf_counter() - t0) * 1e3, 3)
        if why:
            return ObjectPose.not_found(why)
        if frame.depth is not None:
            return self.rgbd.estimate_with_mask(frame, mask)
        self.rgbd.reset()  # its tracking pose would be stale when depth returns
        return estimate_planar_pnp(
            frame, self.target, mask=mask, prev_T=self._prev, params=self.planar_params
        )


def _t_host(frame: object) -> float:
    """``frame.t_host`` (s), 0 when a bad frame has none."""
    try:
        return float(getattr(frame, "t_host", 0.0))
    except (TypeError, ValueError):
        return 0.0


def hsv_classifier_from_config(cfg: AppConfig) -> HSClassifier | None:
    """The ``HSClassifier`` of ``perception.hsv.model_file`` (None without one).

    Raises:
        ConfigError: the model file is missing or invalid (``parse_config`` already checked it).
    """
    data = cfg.perception.hsv.classifier_data()
    if data is None:
        return None
    from servo_app.perception.hsv import HSClassifier

    return HSClassifier.from_dict(data)


def hsv_estimator_from_config(cfg: AppConfig) -> HsvEstimator:
    """:class:`HsvEstimator` of ``perception.hsv`` (model file, class, minimum area) and the RGB-D keys."""
    h = cfg.perception.hsv
    return HsvEstimator(
        cfg.target.box(),
        hsv_classifier_from_config(cfg),
        h.class_name,
        h.min_area_px,
        rgbd_params_from_config(cfg),
        reference_T=cfg.servo.T_desired,
    )


def estimator_from_config(cfg: AppConfig, pipeline: str | None = None) -> PoseEstimator:
    """The perception pipeline of ``perception.pipeline`` (or ``pipeline``) for the configured block.

    ``rgbd`` -> :class:`RGBDPipeline` (tracking mode, symmetry resolved near the desired pose);
    ``planar`` -> :class:`PlanarEstimator`;
    ``hsv`` -> :class:`HsvEstimator` (paper 2's HS classifier, then RGB-D registration or PnP);
    ``traditional`` -> ``TraditionalPipeline`` (paper 000's full-scene baseline: global registration
    of the whole cloud every frame, no ROI or tracking -- slow, and unreliable on a box).

    Raises:
        ValueError: an unknown pipeline name (``ConfigError``, a ``ValueError``, for a bad
            ``perception.hsv.model_file``).
    """
    name = pipeline or cfg.perception.pipeline
    target = cfg.target.box()
    if name == "rgbd":
        from servo_app.perception.rgbd_pipeline import RGBDPipeline

        return RGBDPipeline(target, rgbd_params_from_config(cfg), reference_T=cfg.servo.T_desired)
    if name == "planar":
        pl = cfg.perception.planar
        return PlanarEstimator(target, pl.method, pl.anneal_maxiter)
    if name == "hsv":
        return hsv_estimator_from_config(cfg)
    if name == "traditional":
        from servo_app.perception.traditional import TraditionalPipeline

        return TraditionalPipeline(target, traditional_params_from_config(cfg))
    raise ValueError(
        f"perception.pipeline {name!r} is not supported by the servo loop; "
        "use 'rgbd', 'planar', 'hsv' or 'traditional'"
    )


def symmetric_pose_error(
    T_a: np.ndarray, T_b: np.ndarray, group: Sequence[np.ndarray]
) -> tuple[float, float]:
    """(m, rad) between two object poses, minimised over the block's symmetries (``T_b @ S``)."""
    from drivers.transforms import pose_error

    best = (float("inf"), float("inf"))
    for S in group:
        Tb = np.array(T_b, dtype=float)
        Tb[:3, :3] = Tb[:3, :3] @ S
        e = pose_error(T_a, Tb)
        if e[1] < best[1]:
            best = e
    return best
