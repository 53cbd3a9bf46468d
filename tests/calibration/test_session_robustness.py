"""Damaged session folders: each corrupt or missing file is skipped with one warning line naming it and
the solve goes on; a session that cannot be opened is one error line with exit status 2, never a traceback.

Exit status of ``rgbd-servo calibrate solve``: 0 a good calibration, 1 one that misses a quality
threshold, 2 an error (a session that cannot be opened, too few usable samples, bad options).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.storage import CalibrationSession
from calibration.wizard import solve_session
from drivers.transforms import pose_error
from tests.calibration.session_factory import INTR, cli, make_session


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    path = tmp_path_factory.mktemp("robust") / "session"
    _, X = make_session(path, n_poses=12)
    return path, X


@pytest.fixture
def session(recorded: tuple[Path, np.ndarray], tmp_path: Path) -> Path:
    copy = tmp_path / "s"
    shutil.copytree(recorded[0], copy)
    return copy


def _solve(session: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, list[str], str]:
    rc = cli(["calibrate", "solve", str(session), *extra])
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "Traceback" not in out.out
    return rc, [line for line in out.err.splitlines() if line.strip()], out.out


def _sample_yaml(session: Path, k: int) -> Path:
    return session / "samples" / f"sample_{k:03d}.yaml"


def test_an_intact_session_solves_without_warnings(session: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err, out = _solve(session, capsys)
    assert rc == 0 and err == [], err
    assert "skipped" not in out


@pytest.mark.parametrize(
    ("damage", "expect"),
    [
        ("delete_image", r"skipped sample_003: samples/sample_003\.png missing"),
        ("delete_yaml", r"skipped sample_003: samples/sample_003\.yaml missing"),
        ("empty_yaml", r"skipped sample_003: samples/sample_003\.yaml: empty file"),
        ("garbled_yaml", r"skipped sample_003: samples/sample_003\.yaml: not valid YAML at line \d+"),
        ("truncated_png", r"skipped sample_003: samples/sample_003\.png: cannot decode the image"),
        (
            "bad_pose",
            r"skipped sample_003: samples/sample_003\.yaml: T_base_flange: rotation is not orthonormal",
        ),
        ("no_q", r"skipped sample_003: samples/sample_003\.yaml: missing key\(s\) q"),
        ("blank_image", r"skipped sample_003: samples/sample_003\.png: no ChArUco corners found"),
    ],
)
def test_a_damaged_sample_is_skipped_with_one_line(
    session: Path, capsys: pytest.CaptureFixture[str], damage: str, expect: str
) -> None:
    yml, png = _sample_yaml(session, 3), session / "samples" / "sample_003.png"
    if damage == "delete_image":
        png.unlink()
    elif damage == "delete_yaml":
        yml.unlink()
    elif damage == "empty_yaml":
        yml.write_text("")
    elif damage == "garbled_yaml":
        yml.write_text("q: [0.1, 0.2\nT_base_flange: {{{\n")
    elif damage == "truncated_png":
        png.write_bytes(png.read_bytes()[:300])
    elif damage == "bad_pose":
        doc = yaml.safe_load(yml.read_text())
        doc["T_base_flange"][0][0] += 0.2
        yml.write_text(yaml.safe_dump(doc))
    elif damage == "no_q":
        doc = yaml.safe_load(yml.read_text())
        del doc["q"]
        yml.write_text(yaml.safe_dump(doc))
    elif damage == "blank_image":
        import cv2

        cv2.imwrite(str(png), np.full((480, 640), 128, np.uint8))
    rc, err, out = _solve(session, capsys, "--json")
    assert len(err) == 1, err
    assert re.match(expect, err[0]), err[0]
    report = json.loads(out)
    assert rc == 0 and report["ok"], out
    assert [s[0] for s in report["skipped"]] == ["sample_003"] and report["n_poses"] == 11


def test_a_pose_typed_with_three_decimals_is_reorthonormalised(
    session: Path, recorded: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    for k in (2, 5):
        yml = _sample_yaml(session, k)
        doc = yaml.safe_load(yml.read_text())
        doc["T_base_flange"] = [[round(v, 3) for v in row] for row in doc["T_base_flange"]]
        yml.write_text(yaml.safe_dump(doc))
    rc, err, _ = _solve(session, capsys)
    assert rc == 0
    assert len(err) == 2 and all("re-orthonormalised" in line for line in err), err
    assert "sample_002.yaml" in err[0] and "sample_005.yaml" in err[1]
    solved = solve_session(session, write=False)
    # Read and used; on otherwise exact robot poses the solver may still call 0.5 mm of rounding an outlier.
    assert {"sample_002", "sample_005"} <= set(solved.used) and solved.result.n_poses >= 10
    et, _ = pose_error(recorded[1], solved.result.T_flange_camera)
    assert et < 2e-3


def test_several_damaged_files_each_give_one_line(session: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (session / "samples" / "sample_001.png").unlink()
    _sample_yaml(session, 4).unlink()
    _sample_yaml(session, 7).write_text("")
    rc, err, _ = _solve(session, capsys)
    assert rc == 0 and len(err) == 3, err
    assert [e.split(":")[0] for e in err] == [
        "skipped sample_001",
        "skipped sample_004",
        "skipped sample_007",
    ]


def test_a_garbled_session_yaml_is_one_error_line(
    session: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    meta = session / CalibrationSession.META
    meta.write_text("format: rgbd-servo/hand-eye-session\ntarget: {kind: charuco\n")
    rc, err, _ = _solve(session, capsys)
    assert rc == 2 and len(err) == 1, err
    assert "session.yaml" in err[0] and "not valid YAML" in err[0] and "--board" in err[0]
    # With the board and the intrinsics given, the solve goes on (one warning about session.yaml).
    from calibration.board_file import save_board
    from calibration.target import TargetSpec
    from drivers.intrinsics_file import save_intrinsics

    board = save_board(tmp_path / "board.yaml", TargetSpec())
    intr = save_intrinsics(tmp_path / "intr.yaml", INTR)
    rc, err, _ = _solve(session, capsys, "--board", str(board), "--intrinsics", str(intr))
    assert rc == 0 and len(err) == 1 and "session.yaml" in err[0], err
    # An empty one, one of another format, one with a bad target: each a single line, status 2.
    for text, why in [
        ("", "empty file"),
        ("format: other\n", "format"),
        ("format: rgbd-servo/hand-eye-session\ntarget: {kind: star}\nintrinsics: {}\n", "target"),
    ]:
        meta.write_text(text)
        rc, err, _ = _solve(session, capsys)
        assert rc == 2 and len(err) == 1 and why in err[0], err


def test_missing_session_and_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err, _ = _solve(tmp_path / "nothing", capsys)
    assert rc == 2 and len(err) == 1 and "no such session folder" in err[0]
    rc, err, _ = _solve(tmp_path, capsys)
    assert rc == 2 and len(err) == 1 and "not a calibration session" in err[0]
    (tmp_path / "board.yaml").write_text("kind: chessboard\nsquares_x: 5\nsquares_y: 5\n")
    rc, err, _ = _solve(tmp_path, capsys, "--board", str(tmp_path / "board.yaml"))
    assert rc == 2 and len(err) == 1 and "no orientation" in err[0], err


def test_too_few_usable_samples_lists_every_reason(session: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for k in range(6):
        (session / "samples" / f"sample_{k:03d}.png").unlink()
    rc, err, _ = _solve(session, capsys)
    assert rc == 2
    assert sum(line.startswith("skipped sample_") for line in err) == 6
    assert any("only 6 poses; need at least 8" in line for line in err)
