"""The solve on data like a real arm's: noisy robot poses, repeated poses, gross outliers, honest 1 sigma.

Synthetic data (calibration.synthetic.synthetic_dataset, 0.3 px image noise) whose FK
poses carry 0.5 mm / 0.05 deg of error per axis; OpenCV's methods run on the same data in
the same test, so the comparison holds whatever the seed's difficulty.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from calibration.handeye import HandEyeInputError, HandEyeSample, solve_hand_eye
from calibration.synthetic import SyntheticDataset, synthetic_dataset
from drivers.transforms import T_from_xyz_rpy, make_T, pose_error
from servo_app.bench.calibration import OPENCV_METHODS, _gross, _perturb


def _noisy(seed: int, n: int = 15, mm: float = 0.5) -> tuple[SyntheticDataset, list[HandEyeSample]]:
    rng = np.random.default_rng(seed)
    ds = synthetic_dataset(rng, n)
    G = [_perturb(g, rng, mm * 1e-3, math.radians(0.1 * mm)) for g in ds.T_base_flange]
    samples = [
        HandEyeSample(g, c, u, o, f"p{k}")
        for k, (g, c, u, o) in enumerate(
            zip(G, ds.T_camera_target, ds.image_points, ds.object_points, strict=True)
        )
    ]
    return ds, samples


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    t, r = pose_error(A, B)
    return t * 1e3, math.degrees(r)


def _opencv_errors(ds: SyntheticDataset, samples: list[HandEyeSample]) -> dict[str, tuple[float, float]]:
    G = [s.T_base_flange for s in samples]
    C = [s.T_camera_target for s in samples]
    out = {}
    for name in OPENCV_METHODS:
        R, t = cv2.calibrateHandEye(
            [T[:3, :3] for T in G],
            [T[:3, 3] for T in G],
            [T[:3, :3] for T in C],
            [T[:3, 3] for T in C],
            method=getattr(cv2, f"CALIB_HAND_EYE_{name}"),
        )
        out[name] = _err(ds.T_flange_camera, make_T(R, np.ravel(t)))
    return out


def test_joint_estimate_beats_the_best_opencv_method_on_noisy_robot_poses() -> None:
    proj, cv = [], []
    for seed in (101, 102, 103, 104, 105, 106):
        ds, samples = _noisy(seed)
        r = solve_hand_eye(samples, intrinsics=ds.intrinsics)
        assert r.ok, r.summary()
        proj.append(_err(ds.T_flange_camera, r.T_flange_camera))
        cv.append(_opencv_errors(ds, samples))
    p_t, p_r = np.median([e[0] for e in proj]), np.median([e[1] for e in proj])
    best_t = min(np.median([c[m][0] for c in cv]) for m in OPENCV_METHODS)
    best_r = min(np.median([c[m][1] for c in cv]) for m in OPENCV_METHODS)
    print(
        f"median error: project {p_t:.3f} mm / {p_r:.4f} deg, best OpenCV {best_t:.3f} mm / {best_r:.4f} deg"
    )
    assert p_t <= best_t and p_r <= best_r


def test_never_worse_than_the_best_linear_method_left_one_out() -> None:
    ds, samples = _noisy(7)
    r = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    assert r.loo_error_mm <= r.loo_linear_mm
    assert "joint estimate" in r.method


def test_repeated_poses_count_once() -> None:
    ds, samples = _noisy(3, n=15)
    three = [samples[k] for k in (0, 5, 10)]
    repeated = [
        HandEyeSample(s.T_base_flange, s.T_camera_target, s.image_points, s.object_points, f"{s.label}-{i}")
        for s in three
        for i in range(5)
    ]
    with pytest.raises(HandEyeInputError, match="only 3 distinct poses; need at least 8") as info:
        solve_hand_eye(repeated, intrinsics=ds.intrinsics)
    assert "12 repeated pose(s) counted once" in str(info.value)
    # Among enough distinct poses, repeats are excluded and named, not counted.
    more = [*samples, HandEyeSample(*_fields(samples[2]), "again")]
    r = solve_hand_eye(more, intrinsics=ds.intrinsics)
    assert r.n_poses == 15 and r.per_pose[-1].excluded and "repeats pose p2" in r.per_pose[-1].note


def _fields(s: HandEyeSample) -> tuple:
    return s.T_base_flange, s.T_camera_target, s.image_points, s.object_points


def test_a_gross_robot_outlier_is_dropped_and_named() -> None:
    ds, samples = _noisy(11)
    bad = list(samples)
    g, c, u, o = _fields(bad[7])
    bad[7] = HandEyeSample(_gross(g, np.random.default_rng(0)), c, u, o, "p7")
    r = solve_hand_eye(bad, intrinsics=ds.intrinsics)
    assert r.excluded == ("p7",) and r.n_poses == 14, r.summary()
    assert len(r.dropped) == 1 and r.dropped[0].startswith("pose p7: ") and r.dropped[0].endswith("dropped")
    assert "dropped: pose p7" in r.summary()
    clean = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    et, er = _err(ds.T_flange_camera, r.T_flange_camera)
    ct, cr = _err(ds.T_flange_camera, clean.T_flange_camera)
    assert et < ct + 1.0 and er < cr + 0.1


def test_a_swapped_image_is_dropped_and_named() -> None:
    ds, samples = _noisy(12)
    bad = list(samples)
    g4, g9 = bad[4].T_base_flange, bad[9].T_base_flange
    bad[4] = HandEyeSample(g4, *_fields(samples[9])[1:], "p4")
    bad[9] = HandEyeSample(g9, *_fields(samples[4])[1:], "p9")
    r = solve_hand_eye(bad, intrinsics=ds.intrinsics)
    assert set(r.excluded) == {"p4", "p9"}, r.summary()
    assert all("rotation mismatch" in d and "dropped" in d for d in r.dropped)


def test_a_small_outlier_is_caught_by_its_robot_correction() -> None:
    ds, samples = _noisy(13)
    g, c, u, o = _fields(samples[6])
    samples[6] = HandEyeSample(
        g @ T_from_xyz_rpy((0.004, 0.0, 0.0), (0.0, 0.0, math.radians(0.5))), c, u, o, "p6"
    )
    r = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    assert r.excluded == ("p6",) and "sigma" in r.dropped[0], r.summary()


def test_thresholds_scale_with_the_noise_model_and_the_poses() -> None:
    from calibration.handeye_inputs import NoiseModel

    ds, samples = _noisy(14, n=20)
    tight = solve_hand_eye(samples, intrinsics=ds.intrinsics, noise=NoiseModel.from_mm_deg(0.1, 0.02))
    loose = solve_hand_eye(samples, intrinsics=ds.intrinsics, noise=NoiseModel.from_mm_deg(2.0, 0.4))
    assert tight.consistency_limit_mm < loose.consistency_limit_mm
    few = solve_hand_eye(samples[:8], intrinsics=ds.intrinsics)
    many = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    assert few.consistency_limit_mm > many.consistency_limit_mm  # the chi-square bound tightens with n
    # Poses far noisier than the configured model are reported, with the estimated noise.
    assert any("disagree with the images" in p for p in tight.problems), tight.summary()


def test_reported_one_sigma_covers_the_true_error() -> None:
    hits_t, hits_r = [], []
    for seed in range(200, 230):
        ds, samples = _noisy(seed, n=10)
        r = solve_hand_eye(samples, intrinsics=ds.intrinsics)
        et, er = _err(ds.T_flange_camera, r.T_flange_camera)
        hits_t.append(et <= r.std_translation_mm)
        hits_r.append(er <= r.std_rotation_deg)
    print(f"1-sigma coverage: translation {np.mean(hits_t):.2f}, rotation {np.mean(hits_r):.2f}")
    assert np.mean(hits_t) >= 0.5 and np.mean(hits_r) >= 0.5


def test_the_focal_length_sigma_is_part_of_the_reported_uncertainty() -> None:
    """A focal-length error biases X by more than the leave-one-out spread shows: its share is added."""
    from dataclasses import replace

    from calibration.handeye_inputs import NoiseModel

    ds, samples = _noisy(21)
    off = replace(ds.intrinsics, fx=ds.intrinsics.fx * 1.005, fy=ds.intrinsics.fy * 1.005)  # 0.5 % off
    exact = solve_hand_eye(samples, intrinsics=off, noise=NoiseModel.from_mm_deg(0.5, 0.05, focal_sigma=0.0))
    r = solve_hand_eye(samples, intrinsics=off, noise=NoiseModel.from_mm_deg(0.5, 0.05, focal_sigma=0.003))
    assert exact.focal_translation_mm == 0.0 and exact.focal_rotation_deg == 0.0
    assert r.focal_translation_mm > 0.0
    # the 1 sigma grows by the focal share (root sum of squares), the solution itself does not move
    assert r.std_translation_mm == pytest.approx(math.hypot(exact.std_translation_mm, r.focal_translation_mm))
    assert np.allclose(r.T_flange_camera, exact.T_flange_camera)
    # the bias of a 0.5 % focal error is within 2 sigma with it, not without it
    t_err, _ = _err(r.T_flange_camera, ds.T_flange_camera)
    assert t_err <= 2.0 * r.std_translation_mm, (t_err, r.std_translation_mm)
    # the "add poses" gate looks at the part more poses can shrink, so it is the same for both
    assert [p for p in r.problems if "add poses" in p] == [p for p in exact.problems if "add poses" in p]
    with pytest.raises(ValueError, match="focal_sigma"):
        NoiseModel.from_mm_deg(0.5, 0.05, focal_sigma=0.2)
