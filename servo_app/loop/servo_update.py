"""The servo law evaluated at the control rate on a latency-compensated pose ("predictive" update).

Vision measures ``T_camera_object`` at the capture time of a frame and delivers
it tens of milliseconds later, while the camera keeps moving. Expressed in the
robot base frame the measurement does not go stale that way: the object pose
``T_base_object = T_base_flange(q_frame) · T_flange_camera · T_camera_object``
only changes when the object moves (which the target filter models), and the
camera pose *now* is known exactly from the joint positions. So at every
servo update (each control tick, or every ``servo_every`` ticks)::

    T_base_camera(t)   = FK(q(t)) · T_flange_camera
    T_base_object(t)   = target estimate extrapolated to t (filter, constant velocity)
    T_camera_object(t) = T_base_camera(t)⁻¹ · T_base_object(t)       "virtual measurement"
    v_c                = law(T_camera_object(t), t)                   PBVS / PID, unchanged
                         + feed-forward twist of the moving target    (tracking mode)
    v_c                <- approach cap (optional, see ApproachCap)
    T_base_cdes        = T_base_camera(t) · T_cdes_c⁻¹                JointMapper.check_goal: reach, workspace
    dq_target          = JointMapper(v_c, q(t))                       -> smoother.set_target

The PBVS error is then continuous in time (no 33 ms staircase, no latency in
the loop), which is what allows a high gain without the overshoot a delayed,
sampled loop gets. The classic scheme (law on each frame's pose, held until the
next frame) is kept as the "per_frame" mode of :class:`servo_app.loop.vision.VisionWorker`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from drivers.transforms import invert
from servo_app.control import JointCommand, JointMapper, PandaKinematics, PoseServoLaw, TwistCommand
from servo_app.control.target_filter import TargetEstimate, camera_twist_following


class ApproachCap(BaseModel):
    """Braking-distance cap on the camera twist (off when both accelerations are 0).

    The twist is scaled (direction kept) so that ``‖v‖ <= sqrt(2·a·‖c*t_c‖)`` and
    ``‖ω‖ <= sqrt(2·α·θ)``: the speed at which the remaining error could still be
    braked away with deceleration ``a`` / ``α``. With a high gain this turns the
    exponential approach into a near time-optimal accelerate-cruise-brake one,
    while the exponential law still acts close to the goal.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    linear_accel: float = Field(
        0.0, ge=0, description="Braking deceleration of the camera origin (m/s²); 0 = off."
    )
    angular_accel: float = Field(0.0, ge=0, description="Braking angular deceleration (rad/s²); 0 = off.")

    @staticmethod
    def add_argument(parser: argparse.ArgumentParser, default: tuple[float, float] | None) -> None:
        """The command-line option ``--approach-accel A ALPHA`` (m/s², rad/s²; ``0 0`` = off)."""
        parser.add_argument(
            "--approach-accel",
            type=float,
            nargs=2,
            default=default,
            metavar=("A", "ALPHA"),
            help="braking-distance cap on the camera twist: linear (m/s²) and angular (rad/s²) deceleration; "
            f"0 0 = off (default {'off' if default is None else ' '.join(map(str, default))})",
        )

    def factor(self, v_c: np.ndarray, t_err: float, r_err: float) -> float:
        k = 1.0
        nv, nw = float(np.linalg.norm(v_c[:3])), float(np.linalg.norm(v_c[3:]))
        if self.linear_accel > 0 and nv > 0:
            k = min(k, np.sqrt(2 * self.linear_accel * t_err) / nv)
        if self.angular_accel > 0 and nw > 0:
            k = min(k, np.sqrt(2 * self.angular_accel * r_err) / nw)
        return float(k)


@dataclass(frozen=True)
class ServoOutput:
    """One servo update.

    Attributes:
        dq: joint-velocity target (rad/s) for the smoother.
        v_c: camera twist sent to the mapping (camera frame, m/s and rad/s), after feed-forward and caps.
        feed_forward: the feed-forward part of ``v_c`` (camera frame).
        command: the law's output (features, gain, converged flag...).
        joint: the mapping's output (dq and what was limited).
        T_camera_object: the virtual measurement the law saw (4x4, m).
    """

    dq: np.ndarray
    v_c: np.ndarray
    feed_forward: np.ndarray
    command: TwistCommand
    joint: JointCommand
    T_camera_object: np.ndarray

    @property
    def v_c_capped(self) -> np.ndarray:
        """``v_c`` after the caps ``servo.mapping.v_max``/``omega_max`` (camera frame, m/s, rad/s)."""
        return self.v_c * self.joint.report.cartesian_scale


class ServoUpdate:
    """Law + feed-forward + mapping on the FK-predicted pose (see module docstring).

    Args:
        law: PBVS or PID (its state -- symmetry choice, smooth start, PID integrals -- lives there).
        mapper: joint mapping (owns a kinematics Data: use this object from one thread only).
        kin: kinematics used for the camera pose (may be the mapper's own).
        T_flange_camera: hand-eye transform (4x4, m).
        feed_forward: add the target's estimated twist.
        approach: optional braking-distance cap.
    """

    def __init__(
        self,
        law: PoseServoLaw,
        mapper: JointMapper,
        kin: PandaKinematics,
        T_flange_camera: np.ndarray,
        *,
        feed_forward: bool = True,
        approach: ApproachCap | None = None,
    ) -> None:
        self.law = law
        self.mapper = mapper
        self.kin = kin
        self.X = np.asarray(T_flange_camera, dtype=np.float64).copy()
        self.feed_forward = feed_forward
        self.approach = approach or ApproachCap()
        self.last: ServoOutput | None = None

    def reset(self) -> None:
        """Restart the law (smooth start, symmetry choice, integrators)."""
        self.law.reset()
        self.last = None

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """``T_base_camera`` at joint positions ``q``."""
        return self.kin.fk(q) @ self.X

    def update(self, q: np.ndarray, t: float, estimate: TargetEstimate) -> ServoOutput:
        """Joint-velocity target at time ``t`` (s) for joint positions ``q`` (rad)."""
        T_base_camera = self.camera_pose(q)
        T_base_object = estimate.at(t)
        T_camera_object = invert(T_base_camera) @ T_base_object
        cmd = self.law.compute(T_camera_object, t)
        # the desired camera pose c* in the base frame must be reachable and inside the workspace
        self.mapper.check_goal(T_base_camera @ invert(cmd.features.T_cdes_c))
        ff = np.zeros(6)
        if self.feed_forward and (np.any(estimate.v) or np.any(estimate.omega)):
            ff = camera_twist_following(T_base_camera, T_base_object, estimate.v, estimate.omega)
        v_c = cmd.v_c
        k = self.approach.factor(v_c, cmd.translation_error, cmd.rotation_error)
        v_c = v_c * k + ff
        joint = self.mapper.map(v_c, q)
        out = ServoOutput(joint.dq, v_c, ff, cmd, joint, T_camera_object)
        self.last = out
        return out
