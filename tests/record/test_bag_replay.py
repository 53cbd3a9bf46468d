"""``rgbd-servo replay FILE.bag``: a librealsense bag rerun through the SR300 backend's playback.

The bag is written here by librealsense itself (``drivers.realsense_synth``: a ``software_device``
recorded by ``rs.recorder``) from frames of the mock camera, whose box pose is known: the block
moves 3 mm per frame, then leaves the view. Playback goes through ``SR300Camera`` (Z16 depth to
metres, alignment, intrinsics), so the frames perception sees are what librealsense gives back.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from drivers.transforms import R_from_thetau, make_T
from drivers.types import Intrinsics
from servo_app.cli import main
from tests.fakes.configs import mock_config_data

pytestmark = pytest.mark.vendor

pytest.importorskip("pyrealsense2", reason="pyrealsense2 (the realsense extra) is not installed")

from drivers.mock.camera import MockCamera  # noqa: E402
from drivers.realsense_synth import SynthDevice, write_bag  # noqa: E402

#: Frames in view (the block moves +3 mm along the camera x axis per frame), then one without it.
N_SEEN = 5
STEP_M = 0.003

_POSE = re.compile(r"pose t=\(([^)]*)\) mm thetau=\(([^)]*)\) deg")


@pytest.fixture(scope="module")
def mock_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The mock config (160 x 120 camera, the block 0.3 m ahead) the frames are rendered with."""
    path = tmp_path_factory.mktemp("cfg") / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data(width=160, height=120)))
    return path


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory, mock_yaml: Path) -> tuple[Path, list[np.ndarray]]:
    """(a bag of N_SEEN + 1 mock frames, the true ``T_camera_object`` of the frames in view, m)."""
    params = yaml.safe_load(mock_yaml.read_text())["camera"]["params"]
    cam = MockCamera(MockCamera.Params(**params))
    depth, color, truth = [], [], []
    with cam:
        T0 = cam.T_camera_box
        for k in range(N_SEEN + 1):
            T = T0.copy()
            T[0, 3] += STEP_M * k if k < N_SEEN else 1.0  # the last frame: the block is 1 m to the side
            cam.set_box_pose(T)
            frame = cam.read(timeout=1.0)
            depth.append(frame.depth)
            color.append(frame.color)
            if k < N_SEEN:
                truth.append(T)
        intr = frame.intrinsics
    path = write_bag(tmp_path_factory.mktemp("bag") / "mock.bag", depth, color, SynthDevice(intr, fps=30))
    return path, truth


def replay(
    capsys: pytest.CaptureFixture[str], *argv: str
) -> tuple[int, list[str], dict[str, Any] | None, str]:
    """``rgbd-servo replay ARGV``: exit code, per-frame lines, the JSON summary (last line), stderr."""
    code = main(["replay", *argv])
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    summary = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    return code, lines[:-1] if summary is not None else lines, summary, captured.err


def _pose(line: str) -> np.ndarray:
    """``T_camera_object`` (4x4, m) from a frame line's ``pose t=(...) mm thetau=(...) deg``."""
    m = _POSE.search(line)
    assert m, line
    t = np.array([float(v) for v in m.group(1).split(",")]) / 1e3
    r = np.radians([float(v) for v in m.group(2).split(",")])
    return make_T(R_from_thetau(r), t)


def test_a_bag_replays_like_a_recording(
    scene: tuple[Path, list[np.ndarray]], mock_yaml: Path, capsys
) -> None:
    bag, truth = scene
    code, lines, s, err = replay(capsys, str(bag), "--config", str(mock_yaml))
    assert code == 0, err
    assert s is not None and err == ""
    assert len(lines) == N_SEEN + 1 and all(line.startswith("? frame") for line in lines)
    assert s["format"] == "librealsense bag" and s["camera"]["model"] == "Intel RealSense SR300"
    assert s["config"] == str(mock_yaml) and s["estimator"] == "rgbd"
    assert s["frames"] == N_SEEN + 1 and s["found"] == N_SEEN and s["lost"] == 1
    assert s["recorded"] == 0 and s["complete"] and s["damaged"] is None and not s["identical"]
    # the frame times are the bag's timestamps from its first frame (k / 30 s)
    times = [float(re.search(r"t=\s*([0-9.]+) s", line).group(1)) for line in lines]  # type: ignore[union-attr]
    assert times == pytest.approx([k / 30 for k in range(N_SEEN + 1)], abs=1e-3)
    # each found frame prints its pose: it is the block's true pose (up to the block's symmetry)
    for line, T_true in zip(lines[:N_SEEN], truth, strict=True):
        assert "  found" in line
        T = _pose(line)
        assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 2e-3, line
        cos = abs(float(T[:3, 2] @ T_true[:3, 2]))  # the face normal, whichever symmetric pose
        assert cos > np.cos(np.radians(2.0)), line
    assert "lost (" in lines[-1] and "pose t=" not in lines[-1]


def test_a_bag_written_out_as_a_recording_is_compared_with_later(
    tmp_path: Path, scene: tuple[Path, list[np.ndarray]], mock_yaml: Path, capsys
) -> None:
    bag, _ = scene
    out = tmp_path / "from_bag.mcap"
    code, _, s, err = replay(capsys, str(bag), "--config", str(mock_yaml), "--out", str(out), "--quiet")
    assert code == 0 and s is not None and s["out"] == str(out), err
    # the recording holds the bag's frames and their estimates: a replay compares with them
    code, lines, s2, err = replay(capsys, str(out))
    assert code == 0 and s2 is not None, err
    assert s2["frames"] == N_SEEN + 1 and s2["recorded"] == N_SEEN + 1 and s2["recorded_found"] == N_SEEN
    assert s2["found_to_lost"] == 0 and s2["lost_to_found"] == 0
    assert s2["vs_recorded_mm"]["max"] < 1.0  # the recording's depth is in mm, the bag's in 1/8 mm
    assert s2["config"].endswith("(recorded)")
    assert all(line[0] in "=~" for line in lines[:N_SEEN]) and lines[-1].startswith("= frame")


def test_max_frames_stops_a_bag_early(scene: tuple[Path, list[np.ndarray]], mock_yaml: Path, capsys) -> None:
    bag, _ = scene
    code, lines, s, _ = replay(capsys, str(bag), "--config", str(mock_yaml), "--max-frames", "2")
    assert code == 0 and s is not None and len(lines) == 2 and s["frames"] == 2 and not s["complete"]
    code, _, s, _ = replay(capsys, str(bag), "--config", str(mock_yaml), "--fail-on-change", "--quiet")
    assert code == 1 and s is not None  # nothing recorded to compare with is not "unchanged"


def test_a_bag_without_config_uses_the_sr300_lab_config(scene: tuple[Path, list[np.ndarray]], capsys) -> None:
    bag, _ = scene
    code, lines, s, err = replay(capsys, str(bag), "--quiet")
    assert code == 0 and s is not None, err
    assert s["config"].endswith("lab.yaml (default for a .bag)") and s["frames"] == N_SEEN + 1 and lines == []


def test_bad_bags_are_one_clear_line(tmp_path: Path, mock_yaml: Path, capsys) -> None:
    not_a_bag = tmp_path / "notes.bag"
    not_a_bag.write_text("not a bag\n")
    intr = Intrinsics(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=64, height=48)
    d435 = write_bag(
        tmp_path / "d435.bag",
        [np.full((48, 64), 0.5, np.float32)] * 2,
        [np.zeros((48, 64, 3), np.uint8)] * 2,
        SynthDevice(intr, name="Intel RealSense D435"),
    )
    cases = [
        (tmp_path / "missing.bag", "no such file"),
        (not_a_bag, "is not a librealsense .bag"),
        (d435, "pinned for the SR300"),
    ]
    for path, message in cases:
        code, lines, s, err = replay(capsys, str(path), "--config", str(mock_yaml))
        assert code == 2 and s is None and lines == [], (path, err)
        assert err.startswith("rgbd-servo replay: error: ") and message in err and err.count("\n") == 1, err
    # the config's own SR300 option lets another model through, as for a live camera
    code, _, s, err = replay(
        capsys, str(d435), "--config", "lab", "--set", "camera.params.allow_other_models=true", "--quiet"
    )
    assert code == 0 and s is not None and s["camera"]["model"] == "Intel RealSense D435", err
