"""Basler backend through the real pylon runtime's camera emulator (no camera, no mocks).

Import order: ``PYLON_CAMEMU`` must be set before pypylon is imported.
With pypylon 26.10 here the variable is read at every enumeration/device
creation instead (checked: 2 -> 1 -> 0 -> 4 cameras in one process), so these
in-process tests cannot be polluted by an earlier ``import pypylon``; the
backend sets it itself from ``emulated``. ``test_fresh_interpreter`` still runs
the backend in a clean subprocess, as a user's program would.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.basler import BaslerCamera, nominal_intrinsics
from drivers.errors import BackendUnavailable, DeviceNotFound, DeviceNotOpen, DriverError, FrameTimeout
from drivers.intrinsics_file import IntrinsicsFileError, load_intrinsics, save_intrinsics
from drivers.types import Intrinsics
from tests.fakes.basler_images import H, W

pytestmark = pytest.mark.vendor


@pytest.fixture(scope="module")
def mono_dir(tmp_path_factory) -> tuple[Path, list[np.ndarray]]:
    folder = tmp_path_factory.mktemp("mono")
    imgs = [np.random.default_rng(i).integers(0, 256, (H, W), dtype=np.uint8) for i in range(3)]
    for i, img in enumerate(imgs):
        assert cv2.imwrite(str(folder / f"m{i}.png"), img)
    return folder, imgs


def _cam(**kw) -> BaslerCamera:
    kw.setdefault("emulated", 2)
    return BaslerCamera(BaslerCamera.Params(**kw))


def _which(frame_img: np.ndarray, imgs: list[np.ndarray]) -> int:
    hits = [i for i, img in enumerate(imgs) if np.array_equal(frame_img, img)]
    assert len(hits) == 1, "frame is not pixel-identical to exactly one served image"
    return hits[0]


def test_registry_resolves_basler():
    assert registry.resolve("camera", "basler") is BaslerCamera


def test_find_lists_the_emulator(monkeypatch):
    monkeypatch.setenv("PYLON_CAMEMU", "1")
    found = BaslerCamera.find()
    emu = [d for d in found if d.extra.get("device_class") == "BaslerCamEmu"]
    assert [d.serial for d in emu] == ["0815-0000"]
    assert emu[0].backend == "basler" and emu[0].model == "Emulation"


def test_open_by_serial_and_info():
    with _cam(serial="0815-0001") as cam:
        info = cam.info()
        assert info.serial == "0815-0001" and info.firmware
        assert info.extra["calibration"].startswith("uncalibrated")
        assert not cam.calibrated
        f = cam.read(timeout=2.0)
        assert f.depth is None and f.color.dtype == np.uint8
        assert f.intrinsics == cam.intrinsics


def test_bad_serial_lists_emulated_serials():
    with pytest.raises(DeviceNotFound, match=r"no Basler camera with serial 'NOPE'.*0815-0000.*0815-0001"):
        _cam(serial="NOPE").open()


@pytest.mark.parametrize("fmt", ["RGB8", "BGR8"])
def test_colour_images_cycle_in_name_order(basler_rgb_dir, fmt):
    folder, imgs = basler_rgb_dir
    with _cam(image_dir=str(folder), pixel_format=fmt, grab_strategy="one_by_one") as cam:
        frames = [cam.read(timeout=2.0) for _ in range(7)]
    order = [_which(f.color, imgs) for f in frames]  # BGR8 is converted back to RGB
    start = order[0]
    assert order == [(start + k) % 3 for k in range(7)]
    assert all(a.index < b.index for a, b in itertools.pairwise(frames))
    assert frames[0].color.shape == (H, W, 3) and frames[0].intrinsics.width == W


def test_mono_images_are_pixel_exact(mono_dir):
    folder, imgs = mono_dir
    with _cam(image_dir=str(folder), pixel_format="Mono8", grab_strategy="one_by_one") as cam:
        frames = [cam.read(timeout=2.0) for _ in range(4)]
    assert all(f.is_mono and f.color.shape == (H, W) for f in frames)
    order = [_which(f.color, imgs) for f in frames]
    assert order == [(order[0] + k) % 3 for k in range(4)]


def test_latest_only_and_latest(basler_rgb_dir):
    folder, imgs = basler_rgb_dir
    with _cam(image_dir=str(folder), frame_rate_hz=100.0) as cam:
        first = cam.read(timeout=2.0)
        time.sleep(0.2)  # ~20 images arrive; latest_only keeps the newest
        t0 = time.monotonic()
        newest = cam.latest()
        assert time.monotonic() - t0 < 0.5  # no waiting (generous: shared CPU)
        assert newest is not None and newest.index >= first.index + 4  # skipped images counted
        _which(newest.color, imgs)
        again = cam.latest()  # never repeats a frame already returned
        assert again is None or again.index > newest.index


def test_nodes_are_set_and_read_back(basler_rgb_dir):
    folder, _ = basler_rgb_dir
    params = dict(
        exposure_s=0.0025, frame_rate_hz=20.0, gain_raw=300, packet_size=8192, inter_packet_delay=100
    )
    with _cam(image_dir=str(folder), grab_strategy="one_by_one", **params) as cam:
        s = cam.settings()
        for key, value in params.items():
            assert s[key] == pytest.approx(value), key
        assert s["pixel_format"] in ("RGB8", "RGB8Packed")
        cam.read(2.0)
        t0 = time.monotonic()
        for _ in range(5):
            cam.read(2.0)
        period = (time.monotonic() - t0) / 5
    # the emulator honours 20 Hz (its default 100 Hz gives ~12 ms); the upper bound is far from
    # nominal, for a loaded machine
    assert 0.04 < period < 0.5


def test_read_times_out_between_slow_frames(basler_rgb_dir):
    folder, _ = basler_rgb_dir
    with _cam(image_dir=str(folder), frame_rate_hz=5.0) as cam:  # 200 ms between images
        cam.read(timeout=2.0)
        t0 = time.monotonic()
        with pytest.raises(FrameTimeout, match=r"no image within 0\.050 s"):
            cam.read(timeout=0.05)
        assert 0.04 < time.monotonic() - t0 < 1.0
        assert cam.read(timeout=2.0).color.shape == (H, W, 3)  # still grabbing afterwards


def test_out_of_range_node_value_is_a_clear_error():
    with pytest.raises(DriverError, match=r"exposure_s.*outside \[100"):
        _cam(exposure_s=100.0).open()


def test_intrinsics_file_is_used(basler_rgb_dir, tmp_path):
    folder, _ = basler_rgb_dir
    intr = Intrinsics(70.0, 71.0, 31.0, 24.5, W, H, "plumb_bob", (0.1, -0.05, 0.001, 0.0, 0.0))
    path = save_intrinsics(tmp_path / "cal.yaml", intr)
    assert load_intrinsics(path) == intr
    with _cam(image_dir=str(folder), intrinsics_file=str(path)) as cam:
        assert cam.calibrated and cam.info().extra["calibration"] == f"file {path}"
        assert cam.read(2.0).intrinsics == intr


def test_intrinsics_file_for_another_size_fails_at_open(basler_rgb_dir, tmp_path):
    folder, _ = basler_rgb_dir
    path = save_intrinsics(tmp_path / "cal.json", Intrinsics(500.0, 500.0, 329.0, 246.5, 659, 494))
    with pytest.raises(IntrinsicsFileError, match=r"for 659x494 but the camera delivers 64x48"):
        _cam(image_dir=str(folder), intrinsics_file=str(path)).open()


def test_nominal_intrinsics_without_file(basler_rgb_dir):
    folder, _ = basler_rgb_dir
    with _cam(image_dir=str(folder), nominal_focal_length_m=0.012) as cam:
        intr = cam.read(2.0).intrinsics
    assert intr == nominal_intrinsics(W, H, 0.012, 7.4e-6)
    assert intr.fx == pytest.approx(0.012 / 7.4e-6) and (intr.cx, intr.cy) == ((W - 1) / 2, (H - 1) / 2)


@pytest.mark.parametrize(
    ("text", "suffix", "message"),
    [
        ("fy: 1\ncx: 1\ncy: 1\nwidth: 4\nheight: 4\n", ".yaml", "missing key .fx."),
        ("fx: -3\nfy: 1\ncx: 1\ncy: 1\nwidth: 4\nheight: 4\n", ".yaml", "fx: Input should be greater than 0"),
        ("fx: 1\nfy: 1\ncx: 9\ncy: 1\nwidth: 4\nheight: 4\n", ".yaml", "outside the 4x4 image"),
        (
            '{"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 4, "height": 4, "coeffs": [1, 2, 3]}',
            ".json",
            "4, 5, 8, 12 or 14 coefficients",
        ),
        ("{not json", ".json", "not valid .json"),
        ("- just\n- a list\n", ".yaml", "expected a mapping"),
        ("fx: 1\nfy: 1\ncx: 1\ncy: 1\nwidth: 4\nheight: 4\nlens: 8mm\n", ".yaml", "lens: Extra inputs"),
    ],
)
def test_bad_intrinsics_files_are_rejected_in_config(tmp_path, text, suffix, message):
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    with pytest.raises(IntrinsicsFileError, match=message):
        load_intrinsics(path)
    with pytest.raises(ValidationError, match=message):  # before any device opens
        BaslerCamera.Params(intrinsics_file=str(path))


def test_missing_intrinsics_file(tmp_path):
    with pytest.raises(ValidationError, match="cannot read it"):
        BaslerCamera.Params(intrinsics_file=str(tmp_path / "none.yaml"))


def test_ros_camera_info_layout(tmp_path):
    doc = {
        "image_width": 640,
        "image_height": 480,
        "distortion_model": "plumb_bob",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [600.0, 0, 320.0, 0, 601.0, 240.0, 0, 0, 1]},
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0.2, 0.0, 0.0, 0.3]},
    }
    path = tmp_path / "ros.json"
    path.write_text(json.dumps(doc))
    intr = load_intrinsics(path)
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (600, 601, 320, 240, 640, 480)
    assert intr.model == "plumb_bob" and intr.coeffs == (0.1, 0.2, 0.0, 0.0, 0.3)


def test_params_validation(tmp_path):
    with pytest.raises(ValidationError, match="gain_db or gain_raw"):
        BaslerCamera.Params(gain_db=3.0, gain_raw=200)
    with pytest.raises(ValidationError, match="IPv4"):
        BaslerCamera.Params(ip="10.0.0.300")
    with pytest.raises(ValidationError, match=r"no \.png"):
        BaslerCamera.Params(image_dir=str(tmp_path))
    with pytest.raises(ValidationError, match="Input should be 'RGB8', 'BGR8' or 'Mono8'"):
        BaslerCamera.Params(pixel_format="YUV422")


@pytest.mark.slow  # pylon's GigE unicast discovery waits ~1.3 s
def test_unreachable_ip_is_device_not_found():
    with pytest.raises(DeviceNotFound, match=r"no GigE camera answers at 192\.0\.2\.10"):
        _cam(ip="192.0.2.10").open()


def test_not_open_raises():
    cam = BaslerCamera()
    with pytest.raises(DeviceNotOpen):
        cam.latest()
    cam.close()


def test_missing_pypylon_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pypylon", None)
    with pytest.raises(BackendUnavailable, match=r"basler.*pip install 'pypylon'"):
        _cam().open()


def test_fresh_interpreter(basler_rgb_dir):
    """A new process with no PYLON_CAMEMU: emulated=1 alone must be enough."""
    folder, imgs = basler_rgb_dir
    code = textwrap.dedent(
        f"""
        import os, numpy as np
        os.environ.pop("PYLON_CAMEMU", None)
        from drivers.basler import BaslerCamera
        with BaslerCamera(BaslerCamera.Params(emulated=1, image_dir={str(folder)!r})) as cam:
            f = cam.read(2.0)
            print(cam.info().serial, f.color.shape, int(f.color.astype(np.int64).sum()))
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "PYLON_CAMEMU"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
        env=env,
    )
    assert out.returncode == 0, out.stderr
    serial, rest = out.stdout.split(" ", 1)
    assert serial == "0815-0000" and rest.startswith(f"({H}, {W}, 3)")
    assert int(rest.rsplit(" ", 1)[1]) in {int(i.astype(np.int64).sum()) for i in imgs}


def _run_python(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYLON_CAMEMU"}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
        env=env,
    )


def test_basler_then_sr300_in_one_process():
    """pyrealsense2 segfaults on import after pylon enumerated; the basler backend preloads it."""
    out = _run_python(
        """
        from drivers.basler import BaslerCamera
        from drivers.realsense import SR300Camera
        print(len(BaslerCamera.find()), SR300Camera.find())
        """
    )
    assert out.returncode == 0, (out.returncode, out.stderr)
    assert out.stdout.split()[-1] == "[]"


def test_sr300_refuses_to_crash_after_raw_pylon():
    out = _run_python(
        """
        import pypylon.pylon as pylon
        pylon.TlFactory.GetInstance().EnumerateDevices()
        from drivers.errors import BackendUnavailable
        from drivers.realsense import SR300Camera
        try:
            SR300Camera.find()
        except BackendUnavailable as exc:
            print("refused:", exc)
        """
    )
    assert out.returncode == 0, (out.returncode, out.stderr)
    assert "refused:" in out.stdout and "after pylon" in out.stdout
