"""Typed run configuration loaded from YAML (``config/*.yaml``): one tree, from the file to the stages.

One YAML file describes a whole run: the device backends and their parameters,
the target block, the hand-eye transform, the perception and servo stages'
parameters and the run settings. The ``perception`` and ``servo`` sections are
the stages' own parameter models (an estimator's ``Params``, a law's ``Params``,
``JointMappingParams``...), so a key in the file is the attribute the stage
reads. Everything is validated before any device opens; any problem raises one
:class:`ConfigError` naming the file, the key path, the line, the value and what
is expected. Units are SI (m, rad, s, Hz); keys carry the unit where it is not
obvious (``rotation_tol_rad``, ``stale_frame_s``).

Usage::

    cfg = load_config("config/lab.yaml")
    camera = cfg.camera.create(context)          # SR300Camera(validated params, context)
    T_flange_camera = cfg.hand_eye.T             # 4x4 float64
    gain = cfg.servo.pbvs.gain                   # servo_app.control.gain.Gain, 1/s
    rgbd = cfg.perception.rgbd                   # servo_app.perception.rgbd_params.RGBDParams

Modules: :mod:`.errors` (Problem, ConfigError), :mod:`.yaml_source` (YAML with
line numbers), :mod:`.values` (pose and path values), :mod:`.problems` (pydantic
errors as problems), :mod:`.sections` (devices, target, hand-eye, run),
:mod:`.perception` and :mod:`.servo` (assembled from the registries),
:mod:`.app` (AppConfig), :mod:`.loader` (parse, load, dump, overrides), :mod:`.log_dir`
(whether the run record can be written; ``config check`` and ``run``).
"""

from servo_app.config.app import AppConfig
from servo_app.config.errors import ConfigError, Problem
from servo_app.config.loader import (
    RENAMED,
    SIM_PARAMS_TARGETS,
    apply_overrides,
    config_dir,
    config_path_or_name,
    default_config_path,
    dump_config,
    load_config,
    parse_config,
    parse_override,
    resolve_config_arg,
)
from servo_app.config.log_dir import check_log_dir, writable_dir_problem
from servo_app.config.perception import PerceptionConfig
from servo_app.config.sections import (
    AGVSection,
    CameraSection,
    DeviceSection,
    HandEyeConfig,
    RobotSection,
    RunConfig,
    TargetConfig,
)
from servo_app.config.servo import ServoConfig
from servo_app.config.values import rigid_transform_problem
from servo_app.config.yaml_source import load_yaml

__all__ = [
    "RENAMED",
    "SIM_PARAMS_TARGETS",
    "AGVSection",
    "AppConfig",
    "CameraSection",
    "ConfigError",
    "DeviceSection",
    "HandEyeConfig",
    "PerceptionConfig",
    "Problem",
    "RobotSection",
    "RunConfig",
    "ServoConfig",
    "TargetConfig",
    "apply_overrides",
    "check_log_dir",
    "config_dir",
    "config_path_or_name",
    "default_config_path",
    "dump_config",
    "load_config",
    "load_yaml",
    "parse_config",
    "parse_override",
    "resolve_config_arg",
    "rigid_transform_problem",
    "writable_dir_problem",
]
