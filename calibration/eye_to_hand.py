"""Eye-to-hand calibration: a camera fixed in the world, the board on the flange.

Unknowns: ``T_base_camera`` (the fixed camera's optical frame in the robot base
frame, 4x4, m) and ``T_flange_target`` (the board on the flange). For every
pose ``i``, with ``G_i = T_base_flange`` (FK) and ``C_i = T_camera_target``
(solvePnP)::

    G_i T_flange_target = T_base_camera C_i
    =>  inv(G_i) T_base_camera C_i = T_flange_target   (the same for every i)

which is the eye-in-hand equation ``G'_i X C_i = const`` with ``G'_i =
inv(G_i) = T_flange_base``, ``X = T_base_camera`` and the constant
``T_flange_target`` -- AX = XB with the roles of base and flange swapped. So
:func:`solve_eye_to_hand` hands the inverted flange poses to
:func:`calibration.handeye.solve_hand_eye` and gets the same checks
(distinct poses, units, rotation spread, AX = XB invariants), outlier
handling, joint estimate, jackknife uncertainty and verdict. Only the
plausibility limit of X changes: a fixed camera may stand metres from the
base (``max_camera_distance_m``). The robot pose noise of the joint estimate
acts on ``inv(G_i)``; its sigma is re-estimated from the data as for eye-in-hand.

:func:`plan_eye_to_hand_poses` proposes flange poses that turn the board in
front of the fixed camera (tilts about different axes, rolls, a little
translation) and keep it whole in the image, predicted with the guess of the
board mount ``T_flange_target`` and the start view.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.handeye import DEFAULT_METHODS, HandEyeResult, solve_hand_eye
from calibration.handeye_inputs import HandEyeSample, NoiseModel, Thresholds
from calibration.poses import PlannedPose, _board_visible, _near, describe_move, orbit_poses
from calibration.target import CalibrationTarget
from drivers.transforms import compose, invert
from drivers.types import Intrinsics

__all__ = ["EyeToHandResult", "plan_eye_to_hand_poses", "solve_eye_to_hand"]

#: Farthest plausible fixed camera from the robot base (m).
MAX_CAMERA_DISTANCE_M = 3.0

_RENAME = (("T_flange_camera", "T_base_camera"), ("T_base_target", "T_flange_target"))


@dataclass(frozen=True)
class EyeToHandResult:
    """``T_base_camera`` and ``T_flange_target`` (4x4, m) with the solver's full result behind them.

    ``hand_eye`` is the eye-in-hand result of the swapped problem: its ``T_flange_camera`` is
    ``T_base_camera``, its ``T_base_target`` is ``T_flange_target``; residuals, per-pose values,
    1-sigma, warnings, problems and ``ok`` apply unchanged.
    """

    hand_eye: HandEyeResult

    @property
    def T_base_camera(self) -> np.ndarray:
        return self.hand_eye.T_flange_camera

    @property
    def T_flange_target(self) -> np.ndarray:
        return self.hand_eye.T_base_target

    @property
    def ok(self) -> bool:
        return self.hand_eye.ok

    def summary(self) -> str:
        text = self.hand_eye.summary()
        for a, b in _RENAME:
            text = text.replace(a, b)
        return "eye-to-hand (fixed camera, board on the flange)\n" + text


def solve_eye_to_hand(
    samples: Sequence[HandEyeSample],
    *,
    intrinsics: Intrinsics | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    thresholds: Thresholds | None = None,
    noise: NoiseModel | None = None,
    refine: bool = True,
    drop_outliers: bool = True,
    max_camera_distance_m: float = MAX_CAMERA_DISTANCE_M,
) -> EyeToHandResult:
    """Solve for ``T_base_camera`` (see the module doc).

    ``samples``: ``T_base_flange`` from FK and ``T_camera_target`` of the board on the flange seen
    by the fixed camera (with image and object points for the joint estimate). Raises the
    ``HandEyeError`` subclasses of :func:`calibration.handeye.solve_hand_eye`.
    """
    th = replace(thresholds or Thresholds(), max_hand_eye_translation_m=max_camera_distance_m)
    swapped = [replace(s, T_base_flange=invert(s.T_base_flange)) for s in samples]
    result = solve_hand_eye(
        swapped,
        intrinsics=intrinsics,
        methods=methods,
        thresholds=th,
        noise=noise,
        refine=refine,
        drop_outliers=drop_outliers,
    )
    return EyeToHandResult(result)


def plan_eye_to_hand_poses(
    kinematics,
    q0: np.ndarray,
    T_flange_target_guess: np.ndarray,
    T_camera_target0: np.ndarray,
    target: CalibrationTarget,
    intrinsics: Intrinsics,
    n: int,
    rng: np.random.Generator,
    *,
    q_min: np.ndarray,
    q_max: np.ndarray,
    min_tilt_deg: float = 10.0,
    max_tilt_deg: float = 35.0,
    max_roll_deg: float = 30.0,
    joint_margin_rad: float = 0.1,
    max_joint_travel_rad: float = 1.5,
    image_margin: float = 0.03,
    max_candidates_factor: int = 6,
    avoid: Sequence[np.ndarray] = (),
) -> list[PlannedPose]:
    """Up to ``n`` reachable flange poses that keep the board (on the flange) whole in the fixed view.

    ``T_camera_target0``: the board seen at the start pose ``q0``; with the mount guess
    ``T_flange_target_guess`` (4x4, m) it places the camera: ``T_base_camera = FK(q0)
    T_flange_target inv(T_camera_target0)``. Each candidate is the start view turned as if the
    camera orbited the board (:func:`calibration.poses.orbit_poses`), so the board turns in place
    in front of the camera. ``PlannedPose.T_base_camera`` holds the predicted ``T_camera_target``
    (board in the camera frame) of the pose; ``tilt_deg`` the board's turn from the start view.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    Y = np.asarray(T_flange_target_guess, dtype=np.float64)
    lo, hi = np.asarray(q_min) + joint_margin_rad, np.asarray(q_max) - joint_margin_rad
    T_base_camera = compose(kinematics.fk(q0), Y, invert(T_camera_target0))
    pivot = T_camera_target0[:3, :3] @ target.center + T_camera_target0[:3, 3]
    virtual = orbit_poses(
        T_base_camera,
        pivot,
        n * max_candidates_factor,
        rng,
        max_tilt_rad=np.radians(max_tilt_deg),
        min_tilt_rad=np.radians(min_tilt_deg),
        max_roll_rad=np.radians(max_roll_deg),
    )
    found: list[PlannedPose] = []
    for T_base_virtual in virtual:
        delta = compose(invert(T_base_camera), T_base_virtual)  # the camera's orbit step ...
        T_camera_target = compose(invert(delta), T_camera_target0)  # ... is the board's inverse turn
        goal = compose(T_base_camera, T_camera_target, invert(Y))
        sol = kinematics.ik(
            goal, q0, q_min=lo, q_max=hi, posture_gain=0.1, damping=0.05, max_step=0.2, tol=1e-6, max_iter=200
        )
        q = sol.q
        if sol.translation_error > 1e-3 or sol.rotation_error > np.radians(0.5):
            continue
        if np.max(np.abs(q - q0)) > max_joint_travel_rad:
            continue
        T_bf = kinematics.fk(q)
        if _near(T_bf, [*avoid, *(p.T_base_flange for p in found)], 10.0, 3.0):
            continue
        T_ct = compose(invert(T_base_camera), T_bf, Y)
        if not _board_visible(T_ct, target, intrinsics, image_margin):
            continue
        turn = compose(invert(T_camera_target0), T_ct)
        tilt = float(np.degrees(np.linalg.norm(Rotation.from_matrix(turn[:3, :3]).as_rotvec())))
        found.append(PlannedPose(q, T_bf, T_ct, tilt, "turn the board: " + describe_move(invert(delta))))
        if len(found) == n:
            break
    ordered, current, rest = [], q0, list(found)
    while rest:
        k = int(np.argmin([np.max(np.abs(p.q - current)) for p in rest]))
        current = rest[k].q
        ordered.append(rest.pop(k))
    return ordered
