"""Eye-to-hand: a fixed camera, the board on the flange. The planner keeps the board in the fixed view
(predicted with a wrong mount guess), the rendered views are detected, and the same solver (inverted
flange poses) recovers T_base_camera with its checks and uncertainty."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.eye_to_hand import plan_eye_to_hand_poses, solve_eye_to_hand
from calibration.handeye_inputs import HandEyeInputError, HandEyeSample
from calibration.synthetic import render_board
from calibration.target import CalibrationTarget, TargetSpec
from drivers.transforms import T_from_xyz_rpy, compose, invert, make_T, pose_error
from drivers.types import PANDA_LIMITS, PANDA_Q_READY, Intrinsics
from servo_app.control.kinematics import PandaKinematics

INTR = Intrinsics(617.0, 617.0, 319.5, 239.5, 640, 480)
BOARD = TargetSpec(squares_x=5, squares_y=4, square_m=0.03, marker_m=0.022)
#: The board 4 cm out along the flange z axis, turned 90 deg about it.
Y_TRUE = T_from_xyz_rpy((-0.075, -0.06, 0.04), (0.0, 0.0, math.pi / 2))
Y_GUESS = compose(Y_TRUE, T_from_xyz_rpy((0.01, -0.008, 0.005), (0.03, 0.02, -0.03)))


@pytest.fixture(scope="module")
def rig():
    kin = PandaKinematics()
    target = CalibrationTarget(BOARD)
    q0 = np.asarray(PANDA_Q_READY, dtype=np.float64)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T_camera_target0 = make_T(R, np.array([0.0, 0.0, 0.5]) - R @ target.center)
    T_base_camera = compose(kin.fk(q0), Y_TRUE, invert(T_camera_target0))
    return kin, target, q0, T_base_camera, T_camera_target0


def _samples(rig, n: int, seed: int):
    kin, target, q0, T_base_camera, C0 = rig
    rng = np.random.default_rng(seed)
    plan = plan_eye_to_hand_poses(
        kin, q0, Y_GUESS, C0, target, INTR, n, rng, q_min=PANDA_LIMITS.q_min, q_max=PANDA_LIMITS.q_max
    )
    samples, seen = [], 0
    for k, pose in enumerate([None, *plan]):
        G = kin.fk(q0 if pose is None else pose.q)
        C_true = compose(invert(T_base_camera), G, Y_TRUE)
        det = target.detect(render_board(target, C_true, INTR, noise_std=1.0, rng=rng), INTR)
        if not det.ok:
            continue
        seen += 1
        samples.append(
            HandEyeSample(G, det.T_camera_target, det.image_points, det.object_points, f"pose {k}")
        )
    return plan, samples, seen


def test_planned_poses_keep_the_board_in_the_fixed_view(rig) -> None:
    plan, _, seen = _samples(rig, 12, seed=0)
    assert len(plan) >= 10
    assert seen == len(plan) + 1  # the start view and every planned pose show the board
    tilts = [p.tilt_deg for p in plan]
    assert min(tilts) >= 5 and max(tilts) <= 50  # tilt and roll together


def test_eye_to_hand_recovers_the_fixed_camera(rig) -> None:
    T_base_camera = rig[3]
    _, samples, _ = _samples(rig, 14, seed=1)
    res = solve_eye_to_hand(samples, intrinsics=INTR)
    assert res.ok, res.summary()
    et, er = pose_error(T_base_camera, res.T_base_camera)
    et2, er2 = pose_error(Y_TRUE, res.T_flange_target)
    print(f"eye-to-hand: T_base_camera error {et * 1e3:.3f} mm / {math.degrees(er):.4f} deg")
    assert et < 1.5e-3 and math.degrees(er) < 0.1
    assert et2 < 1.5e-3 and math.degrees(er2) < 0.1
    std = res.hand_eye.residuals()
    assert std["std_translation_mm"] > 0 and "T_base_camera" in res.summary()


def test_eye_to_hand_refuses_inverted_or_too_few_poses(rig) -> None:
    _, samples, _ = _samples(rig, 10, seed=2)
    with pytest.raises(HandEyeInputError, match="need at least 8"):
        solve_eye_to_hand(samples[:5], intrinsics=INTR)
    from dataclasses import replace

    from calibration.handeye_inputs import HandEyeError

    wrong = [replace(s, T_camera_target=invert(s.T_camera_target)) for s in samples]
    with pytest.raises(HandEyeError):
        solve_eye_to_hand(wrong, intrinsics=INTR)
