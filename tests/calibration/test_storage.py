"""Hand-eye file format (round trip, validation problems) and crash-safe session folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import calibration.storage as st
from calibration.handeye import HandEyeSample, solve_hand_eye
from calibration.storage import (
    CalibrationSession,
    HandEyeFileError,
    check_hand_eye_file,
    hand_eye_document,
    load_hand_eye,
    save_hand_eye,
)
from calibration.synthetic import synthetic_dataset
from calibration.target import TargetSpec
from drivers.types import DeviceInfo, Intrinsics

INTR = Intrinsics(617.0, 617.0, 319.5, 239.5, 640, 480)
CAM = DeviceInfo(backend="sr300", model="Intel RealSense SR300", serial="617205001234", firmware="3.26")
ROBOT = DeviceInfo(backend="panda", model="Franka Panda", serial="295341-1325480")
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def document() -> dict:
    ds = synthetic_dataset(np.random.default_rng(3))
    samples = [
        HandEyeSample(g, c, u, o)
        for g, c, u, o in zip(
            ds.T_base_flange, ds.T_camera_target, ds.image_points, ds.object_points, strict=True
        )
    ]
    result = solve_hand_eye(samples, intrinsics=ds.intrinsics)
    return hand_eye_document(
        result, intrinsics=ds.intrinsics, camera=CAM, robot=ROBOT, target=TargetSpec(), session="/tmp/session"
    )


def _write(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_round_trip_is_exact_and_readable_by_the_config(tmp_path: Path, document: dict) -> None:
    path = save_hand_eye(tmp_path / "he.yaml", document)
    cal = load_hand_eye(path, require_calibrated=True)
    assert np.array_equal(cal.T_flange_camera, np.array(document["T_flange_camera"]))  # bit-exact floats
    assert cal.calibrated and cal.camera_serial == CAM.serial
    assert cal.intrinsics == INTR
    assert cal.residuals == document["residuals"]
    assert cal.metadata["n_poses"] == 15 and cal.metadata["method"].endswith("joint estimate")
    assert len(cal.metadata["per_pose"]) == 15 and cal.metadata["target"] == TargetSpec().model_dump()
    assert check_hand_eye_file(path) == []
    assert check_hand_eye_file(path, intrinsics=INTR, camera_serial=CAM.serial) == []
    from servo_app.config import parse_config
    from tests.fakes.configs import mock_config_data

    data = mock_config_data()
    data["hand_eye"] = {"file": str(path)}
    cfg = parse_config(data, "<test>")  # the config reads hand-eye files with this same reader
    assert np.array_equal(cfg.hand_eye.T, cal.T_flange_camera) and cfg.hand_eye.metadata["calibrated"] is True


def test_overwriting_keeps_the_previous_file(tmp_path: Path, document: dict) -> None:
    path = tmp_path / "he.yaml"
    save_hand_eye(path, document)
    first = path.read_text()
    save_hand_eye(path, {**document, "method": "TSAI"})
    backups = list(tmp_path.glob("he.yaml.bak-*"))
    assert len(backups) == 1 and backups[0].read_text() == first
    assert load_hand_eye(path).metadata["method"] == "TSAI"


def test_save_refuses_a_bad_matrix(tmp_path: Path, document: dict) -> None:
    bad = {**document, "T_flange_camera": [[1, 0, 0, 50.0], [0, 1, 0, 0], [0, 0, 1, 60.0], [0, 0, 0, 1]]}
    with pytest.raises(HandEyeFileError, match="millimetres"):
        save_hand_eye(tmp_path / "he.yaml", bad)
    assert not (tmp_path / "he.yaml").exists()


def _rot(deg: float) -> list[list[float]]:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.05], [0.0, 0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"T_flange_camera": None}, "T_flange_camera is missing"),
        ({"T_flange_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 60.0], [0, 0, 0, 1]]}, "not millimetres"),
        (
            {"T_flange_camera": [[1.1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.06], [0, 0, 0, 1]]},
            "not orthonormal",
        ),
        ({"T_flange_camera": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.06], [0, 0, 0, 1]]}, "reflection"),
        ({"T_flange_camera": [[1, 0, 0], [0, 1, 0]]}, "4x4"),
        ({"T_flange_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}, "last row"),
        ({"calibrated": False}, "nominal value"),
        ({"residuals": None}, "residuals: missing"),
        ({"residuals": {"consistency_rms_mm": 12.0}}, "consistency_rms_mm: 12 exceeds"),
        (
            {"residuals": {"consistency_rms_mm": 0.5, "consistency_rms_deg": 0.1}},
            "reprojection_rms_px: missing",
        ),
        (
            {
                "residuals": {
                    "consistency_rms_mm": "x",
                    "consistency_rms_deg": 0.1,
                    "reprojection_rms_px": 0.4,
                }
            },
            "number",
        ),
        ({"n_poses": 4}, "n_poses: 4 poses is fewer than 8"),
        ({"date": "yesterday"}, "ISO 8601"),
        ({"version": 7}, "version"),
        ({"intrinsics": {"fx": 600.0}}, "intrinsics: missing key"),
    ],
)
def test_bad_files_give_specific_problems(
    tmp_path: Path, document: dict, change: dict, expected: str
) -> None:
    doc = {**document}
    for key, value in change.items():
        if value is None:
            doc.pop(key, None)
        else:
            doc[key] = value
    problems = check_hand_eye_file(_write(tmp_path / "bad.yaml", doc))
    assert any(expected in p for p in problems), problems
    with pytest.raises(HandEyeFileError):
        load_hand_eye(tmp_path / "bad.yaml", require_calibrated=True)


def test_unreadable_files(tmp_path: Path) -> None:
    assert "file not found" in check_hand_eye_file(tmp_path / "none.yaml")[0]
    (tmp_path / "syntax.yaml").write_text("T_flange_camera: [1, 2\n")
    assert "not valid YAML" in check_hand_eye_file(tmp_path / "syntax.yaml")[0]
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    assert "expected a mapping" in check_hand_eye_file(tmp_path / "list.yaml")[0]
    assert "directory" in check_hand_eye_file(tmp_path)[0]


def test_camera_mismatch_is_reported(tmp_path: Path, document: dict) -> None:
    path = save_hand_eye(tmp_path / "he.yaml", document)
    other = Intrinsics(640.0, 640.0, 319.5, 239.5, 640, 480)
    problems = check_hand_eye_file(path, intrinsics=other, camera_serial="999")
    assert any("intrinsics.fx" in p for p in problems)
    assert any("camera '617205001234'" in p and "'999'" in p for p in problems)
    assert any(
        "calibrated at 640x480" in p for p in check_hand_eye_file(path, intrinsics=INTR.scaled(320, 240))
    )


def test_shipped_nominal_file(document: dict) -> None:
    path = REPO / "config" / "calibration" / "hand_eye_lab.yaml"
    problems = check_hand_eye_file(path)
    assert len(problems) == 1 and "nominal value" in problems[0]
    assert check_hand_eye_file(path, require_calibrated=False) == []


# -- atomic writes and sessions ------------------------------------------------------------
def test_atomic_write_never_leaves_a_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = st.atomic_write_text(tmp_path / "f.yaml", "old: 1\n")

    def crash(*args, **kwargs):
        raise OSError("power cut")

    monkeypatch.setattr(st.os, "replace", crash)
    with pytest.raises(OSError, match="power cut"):
        st.atomic_write_text(path, "new: 2\n")
    assert path.read_text() == "old: 1\n"
    assert [p.name for p in tmp_path.iterdir()] == ["f.yaml"]  # no temp file left behind


def test_session_records_samples_losslessly(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    s = CalibrationSession.create(
        tmp_path / "s", target=TargetSpec(), intrinsics=INTR, camera=CAM, robot=ROBOT
    )
    img = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    mono = rng.integers(0, 256, size=(480, 640), dtype=np.uint8)
    q = rng.normal(size=7)
    T = np.eye(4)
    T[:3, 3] = [0.3, -0.1, 0.5]
    a = s.add_sample(img, q, T, {"pose": "start"})
    b = s.add_sample(mono, q + 1, T)
    s.annotate(a, {"detection": {"usable": True, "n_points": 24}})
    with pytest.raises(ValueError, match="cannot overwrite"):
        s.annotate(a, {"q": [0.0] * 7})
    again = CalibrationSession.open(tmp_path / "s")
    got = again.samples()
    assert [g.label for g in got] == ["sample_000", "sample_001"] and (a.index, b.index) == (0, 1)
    assert np.array_equal(again.load_image(got[0]), img) and np.array_equal(again.load_image(got[1]), mono)
    assert np.array_equal(got[0].q, q) and np.array_equal(got[0].T_base_flange, T)  # exact floats
    assert got[0].meta["detection"]["n_points"] == 24 and got[0].meta["pose"] == "start"
    assert again.target == TargetSpec() and again.intrinsics == INTR
    # A crash between the image and its YAML: the image is reported, never reused or counted.
    (again.samples_dir / "sample_002.png").write_bytes(b"partial")
    assert [p.name for p in again.incomplete()] == ["sample_002.png"]
    assert len(again.samples()) == 2
    assert again.add_sample(img, q, T).label == "sample_003"


def test_session_create_resume_rules(tmp_path: Path) -> None:
    CalibrationSession.create(tmp_path / "s", target=TargetSpec(), intrinsics=INTR)
    with pytest.raises(FileExistsError):
        CalibrationSession.create(tmp_path / "s", target=TargetSpec(), intrinsics=INTR)
    assert CalibrationSession.create(tmp_path / "s", target=TargetSpec(), intrinsics=INTR, resume=True)
    with pytest.raises(ValueError, match="another target"):
        CalibrationSession.create(
            tmp_path / "s", target=TargetSpec(squares_x=9), intrinsics=INTR, resume=True
        )
    with pytest.raises(ValueError, match="other intrinsics"):
        CalibrationSession.create(
            tmp_path / "s", target=TargetSpec(), intrinsics=INTR.scaled(320, 240), resume=True
        )
    with pytest.raises(FileNotFoundError, match="not a calibration session"):
        CalibrationSession.open(tmp_path)
    bad = tmp_path / "s" / "samples" / "sample_000.yaml"
    bad.write_text("q: [1, 2]\n")
    scan = CalibrationSession.open(tmp_path / "s").scan()
    assert scan.samples == [] and scan.skipped == [
        ("sample_000", "samples/sample_000.yaml: missing key(s) T_base_flange, image")
    ]
