"""Control stages of the servo: law -> joint mapping -> 1 kHz smoother, and the loop's watchdog parameters.

Each stage is a small object with explicit state (like pinocchio's Model/Data
and ruckig's Input -> update() -> Output), testable on its own, and owns its
parameter model (the config's ``servo.*`` sections are these models):

* laws (:data:`LAWS`: :class:`PBVS`, :class:`PID`; ``Params`` each): pose measurement
  ``T_camera_object`` -> camera twist (:class:`TwistCommand`); the gain is a :class:`Gain`;
* :class:`JointMapper` (:class:`JointMappingParams`): camera twist -> joint velocities
  (:class:`JointCommand`), on :class:`PandaKinematics`, with the Cartesian workspace guard
  (:class:`WorkspaceGuard`, :class:`WorkspaceParams`);
* :class:`JointSmoother` (:class:`SmootherParams`): joint-velocity target -> jerk-limited
  1 kHz stream (:func:`check_stream` verifies one);
* :func:`~servo_app.control.target_filter.make_filter`: the target's motion in the base frame
  (feed-forward): :class:`~servo_app.control.target_filter.ManeuveringTargetFilter` (constant
  velocity and constant acceleration, interacting) or
  :class:`~servo_app.control.target_filter.ConstantVelocityFilter`;
* :class:`SafetyParams`, :class:`ConvergenceParams`: when the loop holds, stops or is done;
* :func:`time_optimal`: the time-optimal bound used by the servo benchmark.
"""

from servo_app.control.features import PoseFeatures, interaction_matrix, pose_features
from servo_app.control.gain import Gain
from servo_app.control.joint_mapping import JointCommand, JointMapper, JointMappingParams, MappingReport
from servo_app.control.kinematics import IKSolution, PandaKinematics, manipulability
from servo_app.control.law import LawParams, PoseServoLaw, TwistCommand
from servo_app.control.pbvs import PBVS, PBVSParams
from servo_app.control.pid import PID, PIDParams
from servo_app.control.registry import LAWS
from servo_app.control.smoother import (
    JointSmoother,
    SmootherError,
    SmootherMode,
    SmootherParams,
    Violation,
    check_stream,
)
from servo_app.control.supervision import ConvergenceParams, SafetyParams
from servo_app.control.symmetry import SymmetryChoice, box_symmetry_group, choose_desired
from servo_app.control.time_optimal import TimeOptimal, time_optimal, time_optimal_duration
from servo_app.control.workspace import UnreachableGoal, WorkspaceGuard, WorkspaceParams

__all__ = [
    "LAWS",
    "PBVS",
    "PID",
    "ConvergenceParams",
    "Gain",
    "IKSolution",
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
    "SafetyParams",
    "SmootherError",
    "SmootherMode",
    "SmootherParams",
    "SymmetryChoice",
    "TimeOptimal",
    "TwistCommand",
    "UnreachableGoal",
    "Violation",
    "WorkspaceGuard",
    "WorkspaceParams",
    "box_symmetry_group",
    "check_stream",
    "choose_desired",
    "interaction_matrix",
    "manipulability",
    "pose_features",
    "time_optimal",
    "time_optimal_duration",
]
