"""Control stages of the servo: law -> joint mapping -> 1 kHz smoother.

Each stage is a small object with explicit state (like pinocchio's Model/Data
and ruckig's Input -> update() -> Output), testable on its own; the servo loop
wires them together:

* :class:`PBVS` / :class:`PID`: pose measurement ``T_camera_object`` -> camera twist (:class:`TwistCommand`).
* :class:`JointMapper`: camera twist -> joint velocities (:class:`JointCommand`), on :class:`PandaKinematics`.
* :class:`JointSmoother`: joint-velocity target -> jerk-limited 1 kHz stream
  (:func:`check_stream` verifies one).
* :func:`time_optimal`: the time-optimal bound used by the servo benchmark.
"""

from servo_app.control.features import PoseFeatures, interaction_matrix, pose_features
from servo_app.control.joint_mapping import JointCommand, JointMapper, JointMappingParams, MappingReport
from servo_app.control.kinematics import PandaKinematics, manipulability
from servo_app.control.law import LawParams, PoseServoLaw, TwistCommand
from servo_app.control.pbvs import PBVS, AdaptiveGain, PBVSParams
from servo_app.control.pid import PID, PIDParams
from servo_app.control.smoother import JointSmoother, SmootherError, SmootherMode, Violation, check_stream
from servo_app.control.symmetry import SymmetryChoice, box_symmetry_group, choose_desired
from servo_app.control.time_optimal import TimeOptimal, time_optimal, time_optimal_duration

__all__ = [
    "PBVS",
    "PID",
    "AdaptiveGain",
    "JointCommand",
    "JointMapper",
    "JointMappingParams",
    "JointSmoother",
    "LawParams",
    "MappingReport",
    "PBVSParams",
    "PIDParams",
    "PandaKinematics",
    "PoseFeatures",
    "PoseServoLaw",
    "SmootherError",
    "SmootherMode",
    "SymmetryChoice",
    "TimeOptimal",
    "TwistCommand",
    "Violation",
    "box_symmetry_group",
    "check_stream",
    "choose_desired",
    "interaction_matrix",
    "manipulability",
    "pose_features",
    "time_optimal",
    "time_optimal_duration",
]
