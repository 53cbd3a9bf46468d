"""Stereo calibration on the simulator's fixed stereo head: a board rendered by MuJoCo in both cameras
from known poses; the baseline (drivers/mujoco/cameras.py StereoModel) is recovered within 1 mm, the
file is what the stereo triangulation loads, and ``rgbd-servo calibrate stereo`` writes it."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.board_file import save_board
from calibration.stereo_calib import calibrate_stereo, stereo_pairs
from calibration.stereo_file import StereoFileError, load_projection_matrices, load_stereo, save_stereo
from calibration.target import CalibrationTarget, TargetSpec
from drivers.transforms import R_from_thetau, make_T, pose_error
from tests.calibration.session_factory import cli

BOARD = TargetSpec(kind="chessboard", squares_x=9, squares_y=6, square_m=0.03)
N_PAIRS = 18


def _poses(rng: np.random.Generator, scene, n: int) -> list[np.ndarray]:
    """Board poses in the left camera frame (m) with the whole board inside both images, 0.5-0.6 m
    away, tilted 15-40 deg about varied axes, centred in turn on a 3 x 3 grid of image points (the
    corners of both images must see board points)."""
    intr, target = scene.intrinsics, scene.target
    T_rl = scene.T_right_left
    slots = [(a, b) for b in (0.3, 0.5, 0.7) for a in (0.3, 0.5, 0.7)]
    out: list[np.ndarray] = []
    while len(out) < n:
        fu, fv = slots[len(out) % len(slots)]
        a = rng.uniform(0, np.pi)
        axis = np.array([np.cos(a), np.sin(a), 0.0]) * rng.choice([-1, 1])
        R = R_from_thetau(axis * np.radians(rng.uniform(15, 40))) @ R_from_thetau(
            [0.0, 0.0, rng.uniform(-0.3, 0.3)]
        )
        z = rng.uniform(0.5, 0.6)
        u = (fu + rng.uniform(-0.03, 0.03)) * intr.width
        v = (fv + rng.uniform(-0.03, 0.03)) * intr.height
        T = make_T(
            R, np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z]) - R @ target.center
        )
        ok = True
        for M in (T, T_rl @ T):
            uv = intr.project(target.outline() @ M[:3, :3].T + M[:3, 3])
            ok &= bool(np.all((uv > 2) & (uv < [intr.width - 3, intr.height - 3])))
        if ok:
            out.append(T)
    return out


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory):
    pytest.importorskip("mujoco")
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from drivers.mujoco.cameras import StereoModel
    from tests.calibration.mujoco_board import StereoBoardScene

    tmp = tmp_path_factory.mktemp("stereo")
    scene = StereoBoardScene(CalibrationTarget(BOARD), StereoModel(), tmp)
    try:
        for k, T in enumerate(_poses(np.random.default_rng(11), scene, N_PAIRS)):
            left, right = scene.render(T)
            for side, img in (("left", left), ("right", right)):
                (tmp / side).mkdir(exist_ok=True)
                cv2.imwrite(str(tmp / side / f"{k:02d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        truth = scene.T_right_left
    finally:
        scene.close()
    return tmp, truth, StereoModel()


def _pairs(tmp: Path, warn=lambda _t: None):
    left = sorted((tmp / "left").glob("*.png"))
    right = sorted((tmp / "right").glob("*.png"))
    return stereo_pairs(CalibrationTarget(BOARD), left, right, 8, warn)


@pytest.mark.slow
def test_stereo_head_baseline_within_a_millimetre(rendered, tmp_path: Path) -> None:
    tmp, truth, head = rendered
    warnings: list[str] = []
    pairs = _pairs(tmp, warnings.append)
    print("\n".join(warnings))
    assert len(pairs) >= N_PAIRS - 2  # a steep view may defeat the chessboard detector
    cal = calibrate_stereo(pairs)
    print(cal.summary())
    err_b = abs(cal.baseline_m - head.baseline)
    et, er = pose_error(truth, cal.T_right_left)
    print(
        f"baseline error {err_b * 1e3:.3f} mm (1-sigma {cal.baseline_std_m * 1e3:.3f} mm), "
        f"T_right_left error {et * 1e3:.3f} mm / {math.degrees(er):.4f} deg"
    )
    assert cal.ok, cal.summary()
    assert err_b < 1e-3 and et < 2e-3 and math.degrees(er) < 0.2
    k = head.intrinsics()
    for side in (cal.left, cal.right):
        assert abs(side.fx - k.fx) < 3 and abs(side.cx - k.cx) < 3 and abs(side.cy - k.cy) < 3
    # Rectified: both rectified projections share the focal length and rows (zero vertical disparity).
    assert np.isclose(cal.P_left_rect[1, 3], 0) and np.isclose(cal.P_right_rect[1, 3], 0, atol=1e-6)
    assert abs(abs(cal.P_right_rect[0, 3] / cal.P_right_rect[0, 0]) - cal.baseline_m) < 1e-9
    # The file: what the stereo pipeline loads; triangulation with it recovers a board corner.
    path = save_stereo(tmp_path / "stereo.yaml", cal)
    head_file = load_stereo(path)
    assert np.allclose(head_file.T_right_left, cal.T_right_left, atol=1e-12)
    P1, P2 = load_projection_matrices(path)
    from servo_app.perception.stereo import projection_matrices, triangulate_points

    Q1, Q2 = projection_matrices(cal.left.K, cal.right.K, cal.T_right_left)
    assert np.allclose(P1, Q1) and np.allclose(P2, Q2)
    p = pairs[0]
    und = [
        cv2.undistortPoints(v.image_points.reshape(-1, 1, 2), K.K, K.dist, P=K.K).reshape(-1, 2)
        for v, K in ((p.left, cal.left), (p.right, cal.right))
    ]
    X = triangulate_points(P1, P2, und[0], und[1])
    d = np.linalg.norm(np.diff(X.reshape(5, 8, 3), axis=1), axis=2)  # neighbouring corners: one square apart
    assert abs(float(np.median(d)) - BOARD.square_m) < 2e-4


@pytest.mark.slow
def test_cli_stereo(rendered, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tmp, _, head = rendered
    board = save_board(tmp_path / "board.yaml", BOARD)
    out = tmp_path / "stereo.yaml"
    (tmp / "left" / "99.png").write_bytes(b"broken")
    (tmp / "right" / "99.png").write_bytes(b"broken")
    try:
        argv = [
            "calibrate",
            "stereo",
            str(tmp / "left"),
            str(tmp / "right"),
            "--board",
            str(board),
            "--output",
            str(out),
        ]
        assert cli(argv) == 0
    finally:
        (tmp / "left" / "99.png").unlink()
        (tmp / "right" / "99.png").unlink()
    text = capsys.readouterr()
    assert text.err.strip().splitlines() == [f"skipped {tmp / 'left' / '99.png'}: cannot decode the image"]
    assert "baseline" in text.out
    assert abs(load_stereo(out).baseline_m - head.baseline) < 1e-3


def test_stereo_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "s.yaml"
    for text, why in [
        ("", "empty file"),
        ("format: other\n", "format"),
        ("format: rgbd-servo/stereo\nleft: {fx: 1}\n", "missing key"),
    ]:
        bad.write_text(text)
        with pytest.raises(StereoFileError, match=why) as info:
            load_stereo(bad)
        assert "\n" not in str(info.value)
