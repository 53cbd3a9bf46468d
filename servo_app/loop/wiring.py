"""Building the stages of a run from its config: each stage gets its own config section, unchanged.

The config's ``perception.<estimator>`` and ``servo.*`` sections *are* the
stages' parameter models, so these functions only pick the section and add what
spans sections (the hand-eye transform, the arm's limits scaled by
``servo.smoother.safety_factor``, the block's symmetry group):

* :func:`build_estimator` -> the estimator of ``perception.estimator`` (``ESTIMATORS``);
* :func:`build_law` -> the law of ``servo.law`` (``LAWS``);
* :func:`build_mapper` -> :class:`JointMapper` (``servo.mapping``, the smoother's scaled limits);
* :func:`build_smoother` -> :class:`JointSmoother` (``servo.smoother``);
* :func:`build_filter` -> the target estimate (feed-forward: the IMM of constant velocity and
  constant acceleration, or the constant-velocity Kalman filter; or feedback only).
"""

from __future__ import annotations

import numpy as np

from drivers.types import PANDA_LIMITS, RobotLimits
from servo_app.config import AppConfig
from servo_app.control import JointMapper, JointSmoother, PandaKinematics, PoseServoLaw, box_symmetry_group
from servo_app.control.target_filter import FilterParams, LastMeasurement, TargetFilter, make_filter
from servo_app.perception.registry import ESTIMATORS, PoseEstimator


def symmetry_group(cfg: AppConfig) -> tuple[np.ndarray, ...]:
    """Proper rotations of the target block (identity only with ``target.symmetry: none``)."""
    if cfg.target.symmetry == "none":
        return (np.eye(3),)
    return box_symmetry_group(cfg.target.size_m)


def hand_eye(cfg: AppConfig) -> np.ndarray:
    """``T_flange_camera`` the servo uses (configured, else the simulator's mount), 4x4, m.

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


def build_estimator(cfg: AppConfig, name: str | None = None) -> PoseEstimator:
    """The estimator ``name`` (default ``perception.estimator``) with its ``perception.<name>`` section.

    An estimator class with a ``params_for_config(params, cfg)`` classmethod completes its section
    from the rest of the config first (``endpoint``: the head calibration of the sim section).

    Raises:
        UnknownBackend: no estimator of that name (the message lists the known ones).
        ValueError: the section cannot be completed (e.g. no head calibration).
    """
    name = name or cfg.perception.estimator
    cls = ESTIMATORS.resolve(name)
    params = cfg.perception.params(name)
    complete = getattr(cls, "params_for_config", None)
    if complete is not None:  # an estimator whose section may take a default from elsewhere in the config
        params = complete(params, cfg)
    return cls.from_config(params, cfg.estimator_context())


def build_law(cfg: AppConfig) -> PoseServoLaw:
    """The law of ``servo.law`` with its ``servo.<law>`` section, driving to ``servo.T_cdes_object``."""
    s = cfg.servo
    return s.law_class()(s.T_cdes_object, s.law_params(), symmetry_group(cfg))


def build_smoother(
    cfg: AppConfig,
    limits: RobotLimits = PANDA_LIMITS,
    q0: np.ndarray | None = None,
    *,
    stopped_value: float = 0.0,
    synchronization: str = "time",
) -> JointSmoother:
    """The 1 kHz smoother of ``servo.smoother`` for an arm with (unscaled) ``limits``.

    Its position guard keeps ``servo.mapping.joint_margin_rad`` inside the limits, the margin
    the mapping's targets respect: the targets alone cannot hold it, because the smoother
    reaches a lower target only after a jerk-limited (and joint-synchronised) delay.
    """
    return JointSmoother.from_params(
        limits,
        cfg.servo.smoother,
        position_margin=cfg.servo.mapping.joint_margin_rad,
        q0=q0,
        stopped_value=stopped_value,
        synchronization=synchronization,
    )


def build_mapper(
    cfg: AppConfig,
    kin: PandaKinematics,
    limits: RobotLimits = PANDA_LIMITS,
    T_flange_camera: np.ndarray | None = None,
) -> JointMapper:
    """Joint mapping of ``servo.mapping`` within the same scaled limits as the smoother."""
    X = hand_eye(cfg) if T_flange_camera is None else T_flange_camera
    return JointMapper(kin, X, cfg.servo.smoother.limits(limits), cfg.servo.mapping)


#: Estimators whose measurement noise is the default noise model's (``FilterParams()``, measured on
#: the RGB-D pipeline): the target filter is the IMM there. Elsewhere the noise is larger than that
#: model says -- the ``hsv`` circle's orientation moves by 1-2 deg from frame to frame on a static
#: block -- and the IMM's constant-acceleration model, whose predicted spread is the wider, then
#: wins every likelihood: the estimate follows the noise with a spurious twist (0.07 rad/s at
#: declared convergence in the mock, 1.3 deg true error), so those keep the constant-velocity model.
IMM_ESTIMATORS = frozenset({"rgbd"})


def default_filter_params(estimator: str, has_depth: bool = True) -> FilterParams:
    """Motion and noise model of the target filter for an estimator on a camera with or without depth.

    RGB-D (measured in the sim at the desired pose): ~0.15 mm and ~0.1 deg per axis: the IMM
    (constant velocity + constant acceleration; ``IMM_ESTIMATORS``).
    Planar PnP near the top-down desired pose alternates between two solutions
    ~10 mm / 2 deg apart (a single visible face): larger noise, an outlier gate, and the
    constant-velocity model only -- the IMM's acceleration model would take the flips for
    manoeuvres and the feed-forward would chase them. That is what any estimator gives that
    does not use depth here (``uses_depth`` false, or a colour-only camera: ``hsv`` then falls
    back to PnP). Other estimators with depth: the default noise model with constant velocity.
    """
    if not (has_depth and ESTIMATORS.resolve(estimator).uses_depth):
        return FilterParams(
            model="cv", position_sigma=1e-3, rotation_sigma=5e-3, gate_sigma=4.0, max_rejections=1
        )
    return FilterParams(model="imm" if estimator in IMM_ESTIMATORS else "cv")


def build_filter(
    cfg: AppConfig, params: FilterParams | None = None, feed_forward: bool | None = None
) -> TargetFilter:
    """The filter ``params.model`` names, with velocity feed-forward (``servo.feed_forward``), or the
    feedback-only hold (:func:`~servo_app.control.target_filter.make_filter`)."""
    ff = cfg.servo.feed_forward if feed_forward is None else feed_forward
    group = symmetry_group(cfg)
    if params is None:
        params = default_filter_params(cfg.perception.estimator)
    return make_filter(params, group) if ff else LastMeasurement(group)
