"""The servo law evaluated at the control rate on a latency-compensated pose ("predictive" update).

Vision measures ``T_camera_object`` at the capture time of a frame and delivers
it tens of milliseconds later, while the camera keeps moving. Expressed in the
robot base frame the measurement does not go stale that way: the object pose
``T_base_object = T_base_flange(q_frame) · T_flange_camera · T_camera_object``
only changes when the object moves (which the target filter models), and the
camera pose *now* is known exactly from the joint positions. So at every
servo update (each control tick, or every ``servo_every`` ticks)::

    T_base_camera(t)   = FK(q(t)) · T_flange_camera
    T_base_object(t)   = target estimate extrapolated to t (filter: velocity, and acceleration
                         over at most its horizon)
    T_camera_object(t) = T_base_camera(t)⁻¹ · T_base_object(t)       "virtual measurement"
    v_c                = law(T_camera_object(t), t)                   PBVS / PID, unchanged
                         + feed-forward twist of the moving target    (tracking mode; the estimate's
                                                                      twist at t)
    v_c                <- approach cap (optional, see ApproachCap)
    T_base_cdes        = T_base_camera(t) · T_cdes_c⁻¹                JointMapper.check_goal: reach, workspace
    v_c                <- (1 − s)·v_image + s·v_c                     acquisition (optional, see below)
    dq_target          = JointMapper(v_c, q(t))                       -> smoother.set_target

With an image-based acquisition stage (:mod:`servo_app.control.acquisition`) the twist
comes from it until the full pose is there: ``v_image`` drives the block's centre (from
its colour blob, base frame) into the desired view, the law's share ``s`` rises from 0
to 1 over the hand-over, and the goal check starts with the law -- or earlier, on a pose of
the whole block from no farther than the desired view (``ImageAcquisition.trusts_range``). Both
twists go through the same mapping, workspace guard, joint margins and smoother.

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
from servo_app.control.acquisition import AcquisitionPhase, ImageAcquisition
from servo_app.control.symmetry import choose_desired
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
        command: the law's output (features, gain, converged flag...); None while the image-based
            acquisition phase alone drives the camera.
        joint: the mapping's output (dq and what was limited).
        T_camera_object: the virtual measurement the law saw (4x4, m); None without a pose estimate.
        phase: the acquisition phase of this update (``"law"`` without an acquisition stage).
        law_weight: the law's share of ``v_c`` (0 image phase .. 1 law).
    """

    dq: np.ndarray
    v_c: np.ndarray
    feed_forward: np.ndarray
    command: TwistCommand | None
    joint: JointCommand
    T_camera_object: np.ndarray | None
    phase: str = "law"
    law_weight: float = 1.0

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
        acquisition: the image-based acquisition stage (None = the law from the first pose on).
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
        acquisition: ImageAcquisition | None = None,
    ) -> None:
        self.law = law
        self.acquisition = acquisition
        self.mapper = mapper
        self.kin = kin
        self.X = np.asarray(T_flange_camera, dtype=np.float64).copy()
        self.feed_forward = feed_forward
        self.approach = approach or ApproachCap()
        self.last: ServoOutput | None = None

    def reset(self) -> None:
        """Restart the law (smooth start, symmetry choice, integrators) and the image phase's start ramp."""
        self.law.reset()
        if self.acquisition is not None:
            self.acquisition.restart()
        self.last = None

    def ready(self, estimate: TargetEstimate | None) -> bool:
        """Whether an update can be computed now: a target estimate, or the image phase's blob point."""
        acq = self.acquisition
        if acq is None or acq.phase is AcquisitionPhase.LAW:
            return estimate is not None
        if acq.phase is AcquisitionPhase.HANDOVER:
            return estimate is not None
        return acq.phase is AcquisitionPhase.IMAGE and acq.p_base is not None

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """``T_base_camera`` at joint positions ``q``."""
        return self.kin.fk(q) @ self.X

    def update(self, q: np.ndarray, t: float, estimate: TargetEstimate | None) -> ServoOutput:
        """Joint-velocity target at time ``t`` (s) for joint positions ``q`` (rad).

        ``estimate`` may be None only in the image phase of the acquisition stage (:meth:`ready`).
        """
        acq = self.acquisition
        if acq is not None:
            acq.advance(t)
        T_base_camera = self.camera_pose(q)
        if acq is None or acq.phase is AcquisitionPhase.LAW:
            if estimate is None:
                raise ValueError("the pose law needs a target estimate")
            v_c, ff, cmd, T_camera_object = self._law_twist(T_base_camera, t, estimate)
            phase, s = "law", 1.0
        else:
            v_image = acq.twist(T_base_camera, t)
            s = acq.law_weight(t) if estimate is not None else 0.0
            phase = str(acq.phase)
            if s > 0.0:
                assert estimate is not None
                v_law, ff_law, cmd, T_camera_object = self._law_twist(T_base_camera, t, estimate)
                v_c, ff = (1.0 - s) * v_image + s * v_law, s * ff_law
            else:
                v_c, ff, cmd, T_camera_object = v_image, np.zeros(6), None, None
                if estimate is not None and acq.in_view:
                    T_base_object = estimate.at(t)
                    if acq.trusts_range((invert(T_base_camera) @ T_base_object)[2, 3]):
                        # a pose of the whole block already: the goal must be reachable from the start
                        # (a pose fitted to a block cut by the border, or seen from farther than the
                        # desired view, may be wrong: it ends nothing; the law checks again)
                        self._check_goal_of(T_base_camera, T_base_object)
        joint = self.mapper.map(v_c, q)
        out = ServoOutput(joint.dq, v_c, ff, cmd, joint, T_camera_object, phase, s)
        self.last = out
        return out

    def _check_goal_of(self, T_base_camera: np.ndarray, T_base_object: np.ndarray) -> None:
        """Reach and workspace of the desired camera pose for the object at ``T_base_object`` (4x4, m):
        the equivalent desired pose the law would choose from the camera at ``T_base_camera``."""
        law = self.law
        choice = choose_desired(
            law.T_cdes_object_nominal,
            invert(T_base_camera) @ T_base_object,
            law.symmetry_group,
            law.params.symmetry_rotation_weight,
        )
        self.mapper.check_goal(T_base_object @ invert(choice.T_cdes_object))

    def _law_twist(
        self, T_base_camera: np.ndarray, t: float, estimate: TargetEstimate
    ) -> tuple[np.ndarray, np.ndarray, TwistCommand, np.ndarray]:
        """The law's camera twist with feed-forward and approach cap: (v_c, feed-forward, command,
        T_camera_object); checks the goal (reach, workspace) first."""
        T_base_object = estimate.at(t)
        T_camera_object = invert(T_base_camera) @ T_base_object
        cmd = self.law.compute(T_camera_object, t)
        # the desired camera pose c* in the base frame must be reachable and inside the workspace
        self.mapper.check_goal(T_base_camera @ invert(cmd.features.T_cdes_c))
        ff = np.zeros(6)
        if self.feed_forward:
            v, omega = estimate.twist_at(t)  # with the estimated acceleration, if any
            if np.any(v) or np.any(omega):
                ff = camera_twist_following(T_base_camera, T_base_object, v, omega)
        v_c = cmd.v_c
        k = self.approach.factor(v_c, cmd.translation_error, cmd.rotation_error)
        return v_c * k + ff, ff, cmd, T_camera_object
