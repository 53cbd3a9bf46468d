"""Camera intrinsics calibration: rendered chessboard views from known poses recover fx, fy, cx, cy
within a few sigma; projected points with lens distortion recover it; views that miss image cells or
tilt are refused; ``rgbd-servo calibrate intrinsics`` writes the file the basler backend reads."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.board_file import save_board
from calibration.board_views import BoardView
from calibration.intrinsics_calib import (
    IntrinsicsError,
    calibrate_intrinsics,
    compare_intrinsics,
)
from calibration.synthetic import render_board
from calibration.target import CalibrationTarget, TargetSpec
from drivers.intrinsics_file import load_intrinsics, save_intrinsics
from drivers.transforms import R_from_thetau, make_T
from drivers.types import Intrinsics
from tests.calibration.session_factory import cli

#: A Basler acA640 with a 6 mm lens, principal point a few px off centre.
TRUE = Intrinsics(812.0, 809.0, 331.0, 243.5, 659, 494)
BOARD = TargetSpec(kind="chessboard", squares_x=9, squares_y=6, square_m=0.025)


def _poses(
    rng: np.random.Generator, target: CalibrationTarget, n: int, region: tuple[float, float, float, float]
):
    """``n`` board poses (T_camera_target, m) whose whole outline projects inside ``region`` of the image
    (fractions x0, y0, x1, y1), tilted 15-40 deg about varied axes, 0.3-0.5 m away (0.5-0.65 m for a
    region of less than half the image)."""
    out = []
    x0, y0, x1, y1 = region
    while len(out) < n:
        axis = np.array([np.cos(a := rng.uniform(0, np.pi)), np.sin(a), 0.0])
        R = R_from_thetau(axis * np.radians(rng.uniform(15, 40)) * rng.choice([-1, 1]))
        R = R @ R_from_thetau([0.0, 0.0, rng.uniform(-0.3, 0.3)])
        small = (x1 - x0) * (y1 - y0) < 0.5  # a board that must fit a part of the image: farther, centred
        z = rng.uniform(0.5, 0.65) if small else rng.uniform(0.3, 0.5)
        f = 0.35 if small else 0.0
        u = rng.uniform(x0 + f * (x1 - x0), x1 - f * (x1 - x0)) * TRUE.width
        v = rng.uniform(y0 + f * (y1 - y0), y1 - f * (y1 - y0)) * TRUE.height
        p = np.array([(u - TRUE.cx) / TRUE.fx * z, (v - TRUE.cy) / TRUE.fy * z, z])
        T = make_T(R, p - R @ target.center)
        uv = TRUE.project(target.outline() @ T[:3, :3].T + T[:3, 3])
        inside = (uv[:, 0] > x0 * TRUE.width) & (uv[:, 0] < x1 * TRUE.width - 1)
        inside &= (uv[:, 1] > y0 * TRUE.height) & (uv[:, 1] < y1 * TRUE.height - 1)
        if inside.all():
            out.append(T)
    return out


def _render(tmp: Path, region=(0.0, 0.0, 1.0, 1.0), n: int = 14, seed: int = 0) -> list[Path]:
    target = CalibrationTarget(BOARD)
    rng = np.random.default_rng(seed)
    tmp.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, T in enumerate(_poses(rng, target, n, region)):
        img = render_board(target, T, TRUE, noise_std=1.0, rng=rng)
        paths.append(tmp / f"view_{k:02d}.png")
        cv2.imwrite(str(paths[-1]), img[:, :, 0])
    return paths


@pytest.fixture(scope="module")
def images(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return _render(tmp_path_factory.mktemp("intr") / "views")


def _views(paths: list[Path]) -> list[BoardView]:
    from calibration.board_views import views_from_images

    return views_from_images(CalibrationTarget(BOARD), paths, 8, lambda _t: None)


def test_rendered_views_recover_the_intrinsics_within_a_few_sigma(images: list[Path]) -> None:
    cal = calibrate_intrinsics(_views(images))
    assert cal.ok, cal.summary()
    print(cal.summary())
    for name in ("fx", "fy", "cx", "cy"):
        err = getattr(cal.intrinsics, name) - getattr(TRUE, name)
        assert abs(err) <= 4 * cal.std[name], (name, err, cal.std[name])
        assert cal.std[name] < 1.5  # px
    assert cal.rms_px < 0.2
    assert np.all(np.abs(cal.intrinsics.coeffs[:4]) < 0.02)  # no distortion rendered


def test_projected_points_with_distortion_are_recovered() -> None:
    """cv2.projectPoints with plumb-bob distortion and 0.2 px noise: the distortion is estimated too."""
    truth = Intrinsics(812.0, 809.0, 331.0, 243.5, 659, 494, "plumb_bob", (-0.21, 0.12, 0.0008, -0.0005, 0.0))
    target = CalibrationTarget(BOARD)
    rng = np.random.default_rng(3)
    views = []
    for k, T in enumerate(_poses(rng, target, 20, (0.0, 0.0, 1.0, 1.0))):
        r = cv2.Rodrigues(T[:3, :3])[0]
        uv = cv2.projectPoints(target.points, r, T[:3, 3], truth.K, truth.dist)[0].reshape(-1, 2)
        uv += rng.normal(scale=0.2, size=uv.shape)
        views.append(BoardView(str(k), uv, target.points, np.arange(len(uv)), (truth.width, truth.height)))
    cal = calibrate_intrinsics(views)
    assert cal.ok, cal.summary()
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(cal.intrinsics, name) - getattr(truth, name)) <= 4 * cal.std[name], name
    for i, name in enumerate(("k1", "k2", "p1", "p2")):
        assert abs(cal.intrinsics.coeffs[i] - truth.coeffs[i]) <= 4 * cal.std[name] + 1e-6, name
    assert abs(cal.rms_px - 0.2 * np.sqrt(2)) < 0.03  # OpenCV: RMS of the 2-D point error


def test_views_in_one_image_corner_are_refused(tmp_path: Path) -> None:
    views = _views(_render(tmp_path, region=(0.0, 0.0, 0.6, 0.6), n=10, seed=1))
    with pytest.raises(IntrinsicsError, match="never reached") as info:
        calibrate_intrinsics(views)
    assert "bottom right" in str(info.value)


def test_views_without_tilt_are_refused(tmp_path: Path) -> None:
    target = CalibrationTarget(BOARD)
    views = []
    for k, (u, v) in enumerate([(a, b) for a in (0.3, 0.5, 0.7) for b in (0.3, 0.5, 0.7)]):
        z = 0.5
        p = np.array([(u * TRUE.width - TRUE.cx) / TRUE.fx * z, (v * TRUE.height - TRUE.cy) / TRUE.fy * z, z])
        R = R_from_thetau([0.0, 0.0, 0.05 * k])  # rolled, never tilted
        T = make_T(R, p - R @ target.center)
        uv = TRUE.project(target.points @ T[:3, :3].T + T[:3, 3])
        views.append(BoardView(str(k), uv, target.points, np.arange(len(uv)), (TRUE.width, TRUE.height)))
    with pytest.raises(IntrinsicsError, match="views tilted by 15 deg or more"):
        calibrate_intrinsics(views)


def test_compare_reports_the_difference_in_sigma(images: list[Path]) -> None:
    views = _views(images)
    cal = calibrate_intrinsics(views)
    same = compare_intrinsics(TRUE, cal, views)
    assert same.agrees and abs(same.rms_reference_px - same.rms_calibrated_px) < 0.05
    off = Intrinsics(TRUE.fx * 1.02, TRUE.fy * 1.02, TRUE.cx, TRUE.cy, TRUE.width, TRUE.height)
    worse = compare_intrinsics(off, cal, views)
    assert (
        not worse.agrees
        and worse.difference_sigma["fx"] > 10
        and worse.rms_reference_px > same.rms_reference_px
    )
    with pytest.raises(IntrinsicsError, match="for 640x480"):
        compare_intrinsics(TRUE.scaled(640, 480), cal, views)


def test_cli_writes_the_basler_intrinsics_file(
    images: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    board = save_board(tmp_path / "board.yaml", BOARD)
    folder = images[0].parent
    (folder / "broken.png").write_bytes(b"not a png")
    out = tmp_path / "basler.yaml"
    argv = ["calibrate", "intrinsics", str(folder), "--board", str(board), "--output", str(out)]
    assert cli(argv) == 0
    text = capsys.readouterr()
    assert text.err.strip().splitlines() == [f"skipped {folder / 'broken.png'}: cannot decode the image"]
    assert "RMS reprojection" in text.out and "+-" in text.out
    intr = load_intrinsics(out)  # the reader of the basler backend's intrinsics_file
    assert (intr.width, intr.height) == (TRUE.width, TRUE.height) and abs(intr.fx - TRUE.fx) < 3
    assert "1-sigma" in out.read_text()
    from drivers.basler import BaslerCamera

    BaslerCamera.Params(intrinsics_file=out)  # the backend's config accepts it
    # Held against reference intrinsics (the SR300 check): agreeing -> 0, 2 % off -> 1.
    ref = save_intrinsics(tmp_path / "factory.yaml", TRUE)
    assert cli([*argv[:5], "--compare", str(ref), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["comparison"]["agrees"] and set(report["std"]) >= {"fx", "fy", "cx", "cy", "k1"}
    off = save_intrinsics(
        tmp_path / "off.yaml", Intrinsics(TRUE.fx * 1.02, TRUE.fy, TRUE.cx, TRUE.cy, 659, 494)
    )
    assert cli([*argv[:5], "--compare", str(off)]) == 1
    assert "DISAGREE" in capsys.readouterr().out
    (folder / "broken.png").unlink()


def test_cli_refuses_poor_coverage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _render(tmp_path / "corner", region=(0.0, 0.0, 0.6, 0.6), n=9, seed=2)
    board = save_board(tmp_path / "board.yaml", BOARD)
    out = tmp_path / "i.yaml"
    rc = cli(
        ["calibrate", "intrinsics", str(tmp_path / "corner"), "--board", str(board), "--output", str(out)]
    )
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "REFUSED" in err and "never reached" in err and "Traceback" not in err
    assert cli(["calibrate", "intrinsics", str(tmp_path / "empty-dir-that-is-missing")]) == 2
