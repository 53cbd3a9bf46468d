"""Hand-eye AX = XB solver: accuracy on synthetic ground truth, and every documented failure mode.

Synthetic data (calibration.synthetic.synthetic_dataset): random X and board
pose, 15 camera poses tilted 10-35 deg around the board, board corners
projected with known intrinsics + 0.3 px noise, then solvePnP -- exactly the
inputs the wizard produces.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import calibration.handeye as he
from calibration.handeye import (
    HandEyeConsistencyError,
    HandEyeError,
    HandEyeInputError,
    HandEyeSample,
    Thresholds,
    consistency,
    motion_stats,
    solve_hand_eye,
    solve_linear,
)
from calibration.synthetic import SyntheticDataset, synthetic_dataset
from drivers.transforms import T_from_xyz_rpy, compose, invert, make_T, pose_error


def _samples(ds: SyntheticDataset, *, G=None, C=None, points: bool = True) -> list[HandEyeSample]:
    G = ds.T_base_flange if G is None else G
    C = ds.T_camera_target if C is None else C
    return [
        HandEyeSample(g, c, u if points else None, o if points else None, f"p{k}")
        for k, (g, c, u, o) in enumerate(zip(G, C, ds.image_points, ds.object_points, strict=True))
    ]


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    t, r = pose_error(A, B)
    return t * 1e3, math.degrees(r)


@pytest.fixture(scope="module")
def ds() -> SyntheticDataset:
    return synthetic_dataset(np.random.default_rng(0))


def test_recovers_ground_truth_and_refinement_helps() -> None:
    lin_t, lin_r, ref_t, ref_r = [], [], [], []
    for seed in range(4):
        ds = synthetic_dataset(np.random.default_rng(seed), pixel_noise=0.3)
        r = solve_hand_eye(_samples(ds), intrinsics=ds.intrinsics)
        assert r.ok, r.summary()
        assert r.refined and r.n_poses == 15 and not r.excluded
        lin = next(m for m in r.methods if m.name == r.linear_method)
        et, er = _err(ds.T_flange_camera, lin.T_flange_camera)
        ft, fr = _err(ds.T_flange_camera, r.T_flange_camera)
        print(
            f"seed {seed}: {r.linear_method} {et:.3f} mm / {er:.4f} deg -> "
            f"refined {ft:.3f} mm / {fr:.4f} deg "
            f"(1-sigma {r.std_translation_mm:.3f} mm / {r.std_rotation_deg:.4f} deg), "
            f"consistency {r.consistency.rms_mm:.3f} mm, reprojection {r.reprojection_rms_px:.3f} px"
        )
        lin_t.append(et), lin_r.append(er), ref_t.append(ft), ref_r.append(fr)
        # Reported uncertainty is honest (error within 4 sigma), reprojection ~ noise * sqrt(2).
        assert ft < 4 * r.std_translation_mm + 0.05 and fr < 4 * r.std_rotation_deg + 0.01
        assert 0.3 < r.reprojection_rms_px < 0.6
        assert r.consistency.rms_mm < 1.5
    assert max(lin_t) < 2.5 and max(lin_r) < 0.3  # linear: ~1 mm / ~0.1 deg
    assert max(ref_t) < 0.8 and max(ref_r) < 0.12  # refined: a few tenths of a mm
    assert np.mean(ref_t) < np.mean(lin_t) and np.mean(ref_r) < np.mean(lin_r)


def test_without_points_no_refinement_but_still_accurate(ds: SyntheticDataset) -> None:
    r = solve_hand_eye(_samples(ds, points=False))
    assert not r.refined and math.isnan(r.reprojection_rms_px)
    assert any("not refined" in w for w in r.warnings)
    et, er = _err(ds.T_flange_camera, r.T_flange_camera)
    assert et < 2.5 and er < 0.3


def test_consistency_metric_separates_right_from_wrong(ds: SyntheticDataset) -> None:
    G, C = ds.T_base_flange, ds.T_camera_target
    right = consistency(G, C, ds.T_flange_camera)
    assert right.rms_mm < 1.0
    assert pose_error(right.T_base_target, ds.T_base_target)[0] < 2e-3
    wrong_X = compose(ds.T_flange_camera, T_from_xyz_rpy((0.02, 0.0, 0.0), (0.0, 0.05, 0.0)))
    assert consistency(G, C, wrong_X).rms_mm > 10 * right.rms_mm
    C_mm = [make_T(c[:3, :3], c[:3, 3] * 1e3) for c in C]
    G_inv, C_inv = [invert(g) for g in G], [invert(c) for c in C]
    for name, (g, c) in {
        "inverted target": (G, C_inv),
        "inverted flange": (G_inv, C),
        "mm/m mix": (G, C_mm),
    }.items():
        best = min((m.consistency.rms_mm for m in solve_linear(g, c) if m.ok), default=math.inf)
        print(f"{name}: best method leaves {best:.0f} mm of spread")
        assert best > Thresholds().gross_consistency_mm > 40 * right.rms_mm, name  # wrong: 125-670 mm


def test_degenerate_rotations_about_one_axis_are_rejected(ds: SyntheticDataset) -> None:
    rng = np.random.default_rng(5)
    G0, X = ds.T_base_flange[0], ds.T_flange_camera
    G, C = [], []
    for k in range(15):
        g = G0 @ make_T(
            Rotation.from_rotvec([0.0, 0.0, math.radians(-35 + 5 * k)]).as_matrix(),
            rng.uniform(-0.02, 0.02, 3),
        )
        G.append(g)
        C.append(invert(X) @ invert(g) @ ds.T_base_target)
    assert motion_stats(G, C).axis_spread_deg < 1.0
    with pytest.raises(HandEyeInputError, match="degenerate motion"):
        solve_hand_eye([HandEyeSample(g, c) for g, c in zip(G, C, strict=True)])


def test_too_small_rotations_are_rejected(ds: SyntheticDataset) -> None:
    rng = np.random.default_rng(6)
    G0, X = ds.T_base_flange[0], ds.T_flange_camera
    G = [
        G0 @ make_T(Rotation.from_rotvec(rng.normal(size=3) * 0.01).as_matrix(), rng.uniform(-0.05, 0.05, 3))
        for _ in range(12)
    ]
    C = [invert(X) @ invert(g) @ ds.T_base_target for g in G]
    with pytest.raises(HandEyeInputError, match="rotates at most"):
        solve_hand_eye([HandEyeSample(g, c) for g, c in zip(G, C, strict=True)])


def test_inverted_target_poses_are_caught_with_a_diagnosis(ds: SyntheticDataset) -> None:
    C_inv = [invert(c) for c in ds.T_camera_target]
    with pytest.raises(HandEyeConsistencyError) as exc:
        solve_hand_eye(_samples(ds, C=C_inv, points=False))
    assert any("T_camera_target is inverted" in p for p in exc.value.problems), exc.value
    with pytest.raises(HandEyeInputError, match="does not reproject"):  # with image points: before solving
        solve_hand_eye(_samples(ds, C=C_inv), intrinsics=ds.intrinsics)


def test_inverted_flange_poses_are_caught_with_a_diagnosis(ds: SyntheticDataset) -> None:
    G_inv = [invert(g) for g in ds.T_base_flange]
    with pytest.raises(HandEyeConsistencyError) as exc:
        solve_hand_eye(_samples(ds, G=G_inv), intrinsics=ds.intrinsics)
    assert any("T_base_flange is inverted" in p for p in exc.value.problems), exc.value


def test_both_inverted_is_not_accepted(ds: SyntheticDataset) -> None:
    # Inverting both keeps the data consistent (the solver then returns T_base_target): caught by
    # plausibility without image points, and by reprojection with them.
    G_inv = [invert(g) for g in ds.T_base_flange]
    C_inv = [invert(c) for c in ds.T_camera_target]
    with pytest.raises(HandEyeConsistencyError, match="implausible"):
        solve_hand_eye(_samples(ds, G=G_inv, C=C_inv, points=False))
    with pytest.raises(HandEyeError):
        solve_hand_eye(_samples(ds, G=G_inv, C=C_inv), intrinsics=ds.intrinsics)


def test_millimetres_are_rejected(ds: SyntheticDataset) -> None:
    G_mm = [make_T(g[:3, :3], g[:3, 3] * 1e3) for g in ds.T_base_flange]
    with pytest.raises(HandEyeInputError, match="millimetres"):
        solve_hand_eye(_samples(ds, G=G_mm, points=False))
    # With the units check disabled, the mix is still not accepted silently.
    lax = Thresholds(max_translation_m=1e9)
    with pytest.raises(HandEyeError):
        solve_hand_eye(_samples(ds, G=G_mm, points=False), thresholds=lax)


def test_too_few_poses_and_non_rigid_inputs(ds: SyntheticDataset) -> None:
    with pytest.raises(HandEyeInputError, match="only 5 poses"):
        solve_hand_eye(_samples(ds)[:5])
    bad = _samples(ds)
    scaled = bad[3].T_base_flange.copy()
    scaled[:3, :3] *= 1.1
    bad[3] = HandEyeSample(scaled, bad[3].T_camera_target, label="p3")
    with pytest.raises(HandEyeInputError, match="pose p3: T_base_flange rotation is not orthonormal"):
        solve_hand_eye(bad)


def test_outlier_pose_is_reported_and_excluded(ds: SyntheticDataset) -> None:
    samples = _samples(ds)
    # Pose 6 recorded 4 mm / 0.5 deg off (e.g. the arm was still moving): image and FK disagree.
    moved = samples[6].T_base_flange @ T_from_xyz_rpy((0.004, 0.0, 0.0), (0.0, 0.0, math.radians(0.5)))
    samples[6] = HandEyeSample(
        moved, samples[6].T_camera_target, samples[6].image_points, samples[6].object_points, "p6"
    )
    r = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    assert r.excluded == ("p6",) and r.n_poses == 14
    p6 = r.per_pose[6]
    assert p6.outlier and p6.excluded and p6.reprojection_rms_px > 3 * r.reprojection_rms_px
    assert sum(p.outlier for p in r.per_pose) == 1
    et, er = _err(ds.T_flange_camera, r.T_flange_camera)
    assert et < 1.0 and er < 0.15
    kept = solve_hand_eye(samples, intrinsics=ds.intrinsics, drop_outliers=False)
    assert kept.excluded == () and kept.per_pose[6].outlier
    assert any("outlier" in w for w in kept.warnings)


def test_failed_methods_are_guarded(ds: SyntheticDataset, monkeypatch: pytest.MonkeyPatch) -> None:
    real = he.cv2.calibrateHandEye

    def flaky(*args, method):
        R, t = real(*args, method=method)
        if method == he.METHODS["PARK"]:
            return -R, t  # det = -1
        if method == he.METHODS["DANIILIDIS"]:
            return R * np.nan, t
        if method == he.METHODS["HORAUD"]:
            raise he.cv2.error("synthetic failure")
        return R, t

    monkeypatch.setattr(he.cv2, "calibrateHandEye", flaky)
    r = solve_hand_eye(_samples(ds), intrinsics=ds.intrinsics)
    errors = {m.name: m.error for m in r.methods}
    assert "det" in errors["PARK"] and "NaN" in errors["DANIILIDIS"] and "OpenCV" in errors["HORAUD"]
    assert r.linear_method == "TSAI" and r.ok
    monkeypatch.setattr(he.cv2, "calibrateHandEye", lambda *a, method: (np.full((3, 3), np.nan), np.zeros(3)))
    with pytest.raises(HandEyeError, match="every hand-eye method failed"):
        solve_hand_eye(_samples(ds))


def test_quality_thresholds_produce_problems(ds: SyntheticDataset) -> None:
    strict = Thresholds(max_consistency_mm=0.01, max_reprojection_px=0.1)
    r = solve_hand_eye(_samples(ds), intrinsics=ds.intrinsics, thresholds=strict)
    assert not r.ok
    assert any("spreads by" in p for p in r.problems) and any("reprojection RMS" in p for p in r.problems)
    assert "verdict: NOT OK" in r.summary()


def test_refinement_with_lens_distortion(ds: SyntheticDataset) -> None:
    import cv2

    from calibration.target import estimate_pose
    from drivers.types import Intrinsics

    i = ds.intrinsics
    intr = Intrinsics(i.fx, i.fy, i.cx, i.cy, i.width, i.height, "plumb_bob", (0.12, -0.25, 1e-3, -5e-4, 0.1))
    rng = np.random.default_rng(8)
    samples = []
    for k, (g, c_true, obj) in enumerate(
        zip(ds.T_base_flange, ds.T_camera_target_true, ds.object_points, strict=True)
    ):
        rvec = cv2.Rodrigues(c_true[:3, :3])[0]
        uv = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, c_true[:3, 3], intr.K, intr.dist)[0].reshape(
            -1, 2
        )
        uv += rng.normal(scale=0.3, size=uv.shape)
        C, _ = estimate_pose(obj, uv, intr)
        samples.append(HandEyeSample(g, C, uv, obj, f"p{k}"))
    r = solve_hand_eye(samples, intrinsics=intr)
    assert r.ok and 0.3 < r.reprojection_rms_px < 0.6, r.summary()
    et, er = _err(ds.T_flange_camera, r.T_flange_camera)
    assert et < 0.8 and er < 0.12
