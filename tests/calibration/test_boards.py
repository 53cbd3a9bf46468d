"""Every board kind: rendered from known poses (warpPerspective of the drawn board), detected, pose
recovered; the board YAML file; ``rgbd-servo calibrate board`` draws each kind; skip reasons reach the
terminal."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.board_file import BoardFileError, load_board, save_board
from calibration.synthetic import render_board
from calibration.target import CalibrationTarget, TargetSpec
from drivers.transforms import R_from_thetau, make_T, pose_error
from drivers.types import Intrinsics
from tests.calibration.session_factory import INTR, cli, make_session

BOARDS = {
    "charuco": TargetSpec(),
    "aruco_grid": TargetSpec(kind="aruco_grid", squares_x=5, squares_y=4, marker_m=0.04, separation_m=0.01),
    "chessboard": TargetSpec(kind="chessboard", squares_x=9, squares_y=6, square_m=0.03),
    "chessboard_even": TargetSpec(kind="chessboard", squares_x=8, squares_y=6, square_m=0.03),
    "circles": TargetSpec(kind="circles", squares_x=7, squares_y=5, square_m=0.035, marker_m=0.015),
    "acircles": TargetSpec(kind="acircles", squares_x=4, squares_y=11, square_m=0.02, marker_m=0.012),
}
#: Boards whose view fixes their orientation whatever the camera's roll.
UNAMBIGUOUS = {"charuco", "aruco_grid", "chessboard", "acircles"}


def _view(rng: np.random.Generator, target: CalibrationTarget, roll: float) -> np.ndarray:
    R = R_from_thetau(rng.normal(size=3) * 0.25) @ R_from_thetau([0.0, 0.0, roll])
    return make_T(R, np.array([0.0, 0.0, 0.45]) - R @ target.center + rng.normal(size=3) * 0.02)


@pytest.mark.parametrize("name", list(BOARDS))
def test_detection_recovers_the_rendered_pose(name: str) -> None:
    target = CalibrationTarget(BOARDS[name])
    rng = np.random.default_rng(7)
    rolls = [0.0, 0.5, -0.6, 2.0] if name in UNAMBIGUOUS else [0.0, 0.5, -0.6, 1.2]
    for roll in rolls:
        T = _view(rng, target, roll)
        det = target.detect(render_board(target, T, INTR, noise_std=1.0, rng=rng), INTR)
        assert det.ok, f"{name}: {det.message}"
        full = len(target.points)  # a marker at the image border may be missed
        assert det.n_points == full if target.board is None else det.n_points >= 0.8 * full
        et, er = pose_error(T, det.T_camera_target)
        # circle centres carry the perspective bias of blob centroids (documented by OpenCV)
        assert et < 0.6e-3 and math.degrees(er) < 0.12, (name, roll, et, math.degrees(er))
        assert det.reprojection_rms_px < 0.5


def test_a_symmetric_board_turned_upside_down_is_read_upright() -> None:
    """A symmetric pattern cannot tell 180 deg apart: the board's x axis is taken toward the image right."""
    target = CalibrationTarget(BOARDS["circles"])
    T = _view(np.random.default_rng(1), target, math.pi)
    det = target.detect(render_board(target, T, INTR), INTR)
    assert det.ok and det.T_camera_target is not None
    assert det.T_camera_target[0, 0] > 0  # x axis toward the image right
    assert math.degrees(pose_error(T, det.T_camera_target)[1]) > 170


def test_not_found_says_why() -> None:
    blank = np.full((480, 640, 3), 128, np.uint8)
    msgs = {name: CalibrationTarget(spec).detect(blank, INTR).message for name, spec in BOARDS.items()}
    assert msgs["chessboard"] == "no 8x5 chessboard (inner corners) found (the whole board must be in view)"
    assert msgs["circles"].startswith("no 7x5 circle grid found")
    assert msgs["acircles"].startswith("no 4x11 asymmetric circle grid found")
    assert msgs["aruco_grid"] == "no ArUco markers of DICT_5X5_100 found"
    assert msgs["charuco"].startswith("no ChArUco corners found (0 DICT_5X5_100 markers seen)")


@pytest.mark.parametrize(
    ("doc", "why"),
    [
        ("kind: star\n", "kind: Input should be"),
        ("squares_x: 9\n", "missing key 'kind'"),
        ("kind: chessboard\nsquares_x: 6\nsquares_y: 6\n", "no orientation"),
        ("kind: circles\nsquare_m: 0.02\nmarker_m: 0.03\n", "smaller than the pitch"),
        ("kind: chessboard\nsquare: 0.02\n", "unknown key 'square'"),
        ("kind: [\n", "not valid YAML at line"),
        ("", "empty file"),
    ],
)
def test_board_file_errors_are_one_line(tmp_path: Path, doc: str, why: str) -> None:
    path = tmp_path / "b.yaml"
    path.write_text(doc)
    with pytest.raises(BoardFileError, match=r"^board file .*b\.yaml: ") as info:
        load_board(path)
    assert why in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("name", list(BOARDS))
def test_board_file_round_trip(tmp_path: Path, name: str) -> None:
    spec = BOARDS[name]
    assert load_board(save_board(tmp_path / "b.yaml", spec)) == spec


@pytest.mark.parametrize("name", ["charuco", "aruco_grid", "chessboard", "circles", "acircles"])
def test_cli_draws_each_board(tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    spec_file = save_board(tmp_path / "in.yaml", BOARDS[name])
    png = tmp_path / "board.png"
    assert cli(["calibrate", "board", str(png), "--board", str(spec_file), "--dpi", "100"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert load_board(png.with_suffix(".yaml")) == BOARDS[name]  # the board file is written beside it
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    px_per_m = 100 / 0.0254
    w, h = BOARDS[name].size_m
    assert abs(img.shape[1] - (w + 0.02) * px_per_m) <= 2 and abs(img.shape[0] - (h + 0.02) * px_per_m) <= 2
    flat = Intrinsics(800.0, 800.0, img.shape[1] / 2, img.shape[0] / 2, img.shape[1], img.shape[0])
    det = CalibrationTarget(BOARDS[name]).detect(img, flat)
    assert det.ok and det.n_points == len(CalibrationTarget(BOARDS[name]).points), det.message


def test_cli_board_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "c.png"
    argv = ["calibrate", "board", str(png), "--board", "chessboard", "--squares", "9x6", "--square-mm", "25"]
    assert cli(argv) == 0
    assert load_board(tmp_path / "c.yaml") == TargetSpec(
        kind="chessboard", squares_x=9, squares_y=6, square_m=0.025
    )
    capsys.readouterr()
    assert cli(["calibrate", "board", str(png), "--board", "hexagons"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected one of charuco" in err[0]
    assert cli(["calibrate", "board", str(tmp_path / "no" / "x.png")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_a_chessboard_session_solved_as_charuco_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The images show a chessboard but the session says ChArUco: every image's reason is on the terminal,
    with a hint, and ``--board FILE`` solves it."""
    chess = TargetSpec(kind="chessboard", squares_x=7, squares_y=6, square_m=0.04)
    make_session(tmp_path / "s", n_poses=10, spec=chess)
    meta = tmp_path / "s" / "session.yaml"
    meta.write_text(meta.read_text().replace("kind: chessboard", "kind: charuco"))
    rc = cli(["calibrate", "solve", str(tmp_path / "s")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2
    assert sum("no ChArUco corners found" in line for line in err) == 10, err
    assert any("shows a chessboard board: solve with --board FILE" in line for line in err), err
    board = save_board(tmp_path / "chess.yaml", chess)
    assert cli(["calibrate", "solve", str(tmp_path / "s"), "--board", str(board)]) == 0
