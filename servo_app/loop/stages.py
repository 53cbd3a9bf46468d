"""Wiring of the control stages from a run configuration (the adapters config -> stage params).

The config (``servo_app.config``) names keys for the user (``servo.gain.lambda0``,
``smooth_start_s``...), the control stages for the maths (``AdaptiveGain.lambda_0``,
``LawParams.smooth_start_tau``...). These functions are the one place where
one is translated into the other:

* :func:`law_from_config` -> :class:`PBVS` or :class:`PID` (``servo.law``);
* :func:`mapper_from_config` -> :class:`JointMapper` (hand-eye, Cartesian caps, DLS, joint margins);
* :func:`smoother_from_config` -> :class:`JointSmoother` (1 kHz, ``safety_factor``);
* :func:`filter_from_config` -> the target estimate (Kalman filter with feed-forward, or feedback only);
* :func:`estimator_from_config` -> the pose estimator of ``perception.pipeline``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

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


def default_filter_params(pipeline: str) -> FilterParams:
    """Noise model of the target filter for a perception pipeline.

    RGB-D (measured in the sim at the desired pose): ~0.15 mm and ~0.1 deg per axis.
    Planar PnP near the top-down desired pose alternates between two solutions
    ~10 mm / 2 deg apart (a single visible face): larger noise and an outlier gate.
    """
    if pipeline == "planar":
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


def estimator_from_config(cfg: AppConfig, pipeline: str | None = None) -> PoseEstimator:
    """The perception pipeline of ``perception.pipeline`` (or ``pipeline``) for the configured block.

    ``rgbd`` -> :class:`RGBDPipeline` (tracking mode, symmetry resolved near the desired pose);
    ``planar`` -> :class:`PlanarEstimator`.

    Raises:
        ValueError: a pipeline the servo loop cannot run.
    """
    name = pipeline or cfg.perception.pipeline
    target = cfg.target.box()
    if name == "rgbd":
        from servo_app.perception.rgbd_pipeline import RGBDPipeline

        return RGBDPipeline(target, rgbd_params_from_config(cfg), reference_T=cfg.servo.T_desired)
    if name == "planar":
        pl = cfg.perception.planar
        return PlanarEstimator(target, pl.method, pl.anneal_maxiter)
    raise ValueError(
        f"perception.pipeline {name!r} is not supported by the servo loop; use 'rgbd' or 'planar'"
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
