"""``rgbd-servo perceive`` on saved frames (16-bit PNG / .npy depth): JSON, Euler angles, exit codes."""

from __future__ import annotations

import argparse
import json
import math

import cv2
import numpy as np
import pytest
import yaml

from drivers.intrinsics_file import save_intrinsics
from drivers.transforms import R_from_euler_paper
from servo_app.bench.perception import symmetric_error
from servo_app.commands import perceive
from tests.fakes.perception_synth import K, box_pose, render_frame

T_TRUE = box_pose(0.42, (0.01, -0.01), 0.6, (0.25, -0.15))


#: The saved frame's files (names in the ``files`` folder) per option; tests change or add some.
FRAME_FILES = {"--color": "color.png", "--depth": "depth.npy", "--intrinsics": "cam.yaml"}


def _file_args(files, opts: dict[str, str | None]) -> list[str]:
    """``[option, files / name, ...]`` for each option of ``opts`` whose name is not None."""
    return [x for k, v in opts.items() if v is not None for x in (k, str(files / v))]


def _run(argv: list[str], capsys) -> tuple[int, dict]:
    ap = argparse.ArgumentParser()
    perceive.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *argv])
    code = args.func(args)
    return code, json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("frame")
    frame, _ = render_frame(T_TRUE, seed=21)
    cv2.imwrite(str(d / "color.png"), frame.color[:, :, ::-1])
    counts = np.nan_to_num(frame.depth / 0.0001, nan=0.0).round().astype(np.uint16)  # 0.1 mm per count
    cv2.imwrite(str(d / "depth.png"), counts)
    np.save(d / "depth.npy", frame.depth)
    save_intrinsics(d / "cam.yaml", K)
    (d / "block.yaml").write_text(
        yaml.safe_dump({"size_m": [0.08, 0.05, 0.04], "color_rgb": [235, 110, 170]})
    )
    empty = np.full_like(frame.color, 110)
    cv2.imwrite(str(d / "empty.png"), empty)
    return d


def test_rgbd_on_a_16_bit_png_prints_the_pose_and_writes_debug_images(files, capsys) -> None:
    opts = {**FRAME_FILES, "--depth": "depth.png", "--target": "block.yaml", "--debug-dir": "dbg"}
    code, doc = _run([*_file_args(files, opts), "--depth-scale", "0.0001"], capsys)
    assert code == 0 and doc["found"] and doc["pipeline"] == "rgbd"
    T = np.array(doc["T_camera_object"])
    et, er = symmetric_error(T, T_TRUE, (0.08, 0.05, 0.04))
    assert et < 0.002 and er < math.radians(1.0)
    np.testing.assert_allclose(doc["translation_m"], T[:3, 3], atol=1e-6)
    # Euler angles per eqs. 16-17 reproduce R, and follow the eq. 17 formulas
    e = doc["euler_deg"]
    a, b, g = (math.radians(e[k]) for k in ("alpha", "beta", "gamma"))
    np.testing.assert_allclose(R_from_euler_paper(a, b, g), T[:3, :3], atol=1e-4)
    R = T[:3, :3]
    assert a == pytest.approx(math.atan2(R[2, 1], R[2, 2]), abs=1e-4)
    assert b == pytest.approx(math.asin(-R[2, 0]), abs=1e-4)
    assert g == pytest.approx(math.atan2(R[1, 0], R[0, 0]), abs=1e-4)
    assert np.linalg.norm(doc["thetau_rad"]) == pytest.approx(
        math.radians(doc["rotation_angle_deg"]), abs=1e-4
    )
    assert len(doc["quaternion_xyzw"]) == 4 and doc["quality"]["mask_area_px"] > 1000
    assert "total" in doc["timings_ms"]
    for name in ("mask.png", "boundary.png", "overlay.png", "equalized.png"):
        img = cv2.imread(str(files / "dbg" / name), cv2.IMREAD_UNCHANGED)
        assert img is not None and img.shape[:2] == (480, 640) and img.max() > 0


def test_npy_depth_and_the_hsv_segmenter(files, capsys) -> None:
    code, doc = _run([*_file_args(files, FRAME_FILES), "--pipeline", "hsv"], capsys)
    assert code == 0 and doc["found"]
    et, er = symmetric_error(np.array(doc["T_camera_object"]), T_TRUE, (0.08, 0.05, 0.04))
    assert et < 0.003 and er < math.radians(2.0)


def test_not_found_exits_1_with_a_reason(files, capsys) -> None:
    code, doc = _run(_file_args(files, {**FRAME_FILES, "--color": "empty.png"}), capsys)
    assert code == 1 and doc["found"] is False and doc["reason"].startswith("empty_mask")
    assert "T_camera_object" not in doc


@pytest.mark.parametrize(
    "change",
    [
        {"--color": "missing.png"},
        {"--depth": "missing.npy"},
        {"--target": "bad_target.yaml"},
        {"--intrinsics": "small.yaml"},
        {"--depth": None},  # rgbd without depth
    ],
)
def test_unusable_input_exits_2(files, capsys, change) -> None:
    (files / "bad_target.yaml").write_text("size_m: [0.08, 0.05, 0.04]\ncolour: red\n")
    save_intrinsics(files / "small.yaml", K.scaled(320, 240))
    code, doc = _run(_file_args(files, {**FRAME_FILES, **change}), capsys)
    assert code == 2 and doc["found"] is False and doc["reason"].startswith("bad_input")


def test_depth_loader_units(tmp_path) -> None:
    counts = np.array([[0, 1000], [2000, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), counts)
    z = perceive.load_depth(str(tmp_path / "d.png"), 0.001)
    assert np.isnan(z[0, 0]) and z[0, 1] == pytest.approx(1.0) and z[1, 0] == pytest.approx(2.0)
    np.save(tmp_path / "i.npy", counts)
    np.testing.assert_allclose(perceive.load_depth(str(tmp_path / "i.npy"), 0.0005)[0, 1], 0.5)
    np.save(tmp_path / "f.npy", np.array([[0.4, -1.0]], np.float64))
    zf = perceive.load_depth(str(tmp_path / "f.npy"), 0.001)  # float = metres, scale ignored
    assert zf[0, 0] == pytest.approx(0.4) and np.isnan(zf[0, 1])
    with pytest.raises(perceive.InputError):
        perceive.load_depth(str(tmp_path / "d.png"), 0.0)
