"""SR300 backend through the real librealsense 2.54 runtime, without a camera.

Frames are pushed through a librealsense ``software_device`` into a ``.bag``
(``drivers.realsense_synth``), then replayed through ``rs.pipeline`` +
``rs.align`` by ``SR300Camera(playback_file=...)``: every conversion the live
path does (Z16 -> metres, depth scale, alignment, intrinsics, frame numbers,
timestamps) runs in librealsense itself. No vendor mocks.
"""

from __future__ import annotations

import itertools
import sys
import time

import numpy as np
import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.errors import BackendUnavailable, DeviceNotFound, DeviceNotOpen, DriverError, FrameTimeout
from drivers.realsense import EndOfStream, SR300Camera, depth_to_metres
from drivers.realsense_synth import (
    SR300_DEPTH_SCALE_M,
    SynthDevice,
    depth_to_units,
    plane_with_box,
    write_bag,
)
from drivers.types import Intrinsics
from tests.fakes.realsense_scene import BOX, FPS, INTR, H, N, W

pytestmark = pytest.mark.vendor


def _open(path, **kw) -> SR300Camera:
    return SR300Camera(SR300Camera.Params(playback_file=str(path), **kw))


def _read_all(cam: SR300Camera, timeout: float = 5.0) -> list:
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            frames.append(cam.read(timeout=timeout))
    return frames


def test_registry_resolves_sr300():
    assert registry.resolve("camera", "sr300") is SR300Camera


def test_playback_round_trip(sr300_scene):
    path, depth, color = sr300_scene
    with _open(path) as cam:
        assert cam.intrinsics == INTR
        assert cam.depth_scale == pytest.approx(SR300_DEPTH_SCALE_M, rel=1e-6)
        info = cam.info()
        assert (info.model, info.serial, info.firmware) == (
            "Intel RealSense SR300",
            "SYNTH0000001",
            "3.26.1.0",
        )
        t0 = time.monotonic()
        frames = _read_all(cam, timeout=30.0)
        elapsed = time.monotonic() - t0
    assert len(frames) == N
    assert [f.index for f in frames] == list(range(1, N + 1))
    assert np.allclose([f.t_device for f in frames], np.arange(N) / FPS, atol=1e-6)
    assert all(f.intrinsics == INTR for f in frames)
    # the end of the file is noticed by the playback's drain (about 1 s), not the caller's 30 s timeout
    assert elapsed < 15.0
    for f, d_m, c in zip(frames, depth, color, strict=True):
        assert np.array_equal(f.color, c)  # pixel-exact RGB
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
        units = depth_to_units(d_m, SR300_DEPTH_SCALE_M)
        expect_valid = (units > 0) & (d_m >= 0.2) & (d_m <= 1.5)
        assert np.array_equal(np.isfinite(f.depth), expect_valid)
        err = np.abs(f.depth[expect_valid] - units[expect_valid] * SR300_DEPTH_SCALE_M)
        assert err.max() <= SR300_DEPTH_SCALE_M
        assert np.isnan(f.depth[400, 300:305]).all() and np.isnan(f.depth[:, :10]).all()
        assert np.isnan(f.depth[:, -10:]).all()
    box = [float(np.median(f.depth[BOX[1] : BOX[3], BOX[0] : BOX[2]])) for f in frames]
    assert np.allclose(box, 0.45 - 0.001 * np.arange(N), atol=SR300_DEPTH_SCALE_M)


def test_read_after_end_keeps_raising_end_of_stream(sr300_scene):
    path, _, _ = sr300_scene
    with _open(path) as cam:
        _read_all(cam)
        t0 = time.monotonic()
        with pytest.raises(FrameTimeout):  # EndOfStream is a FrameTimeout
            cam.read(timeout=5.0)
        assert time.monotonic() - t0 < 2.5  # the end is noticed, not waited out
        assert cam.latest() is None


def test_latest_returns_newest_without_blocking(sr300_scene):
    path, _, color = sr300_scene
    seen = []
    with _open(path) as cam:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and (not seen or seen[-1].index < N):
            t0 = time.monotonic()
            f = cam.latest()
            assert time.monotonic() - t0 < 1.0  # never waits for a frame (bound: shared CPU)
            if f is not None:
                seen.append(f)
            time.sleep(0.005)
        assert seen and seen[-1].index == N
        assert np.array_equal(seen[-1].color, color[-1])
        assert all(a.index < b.index for a, b in itertools.pairwise(seen))
        assert cam.latest() is None


def test_repeat_playback_keeps_indices_monotonic(sr300_scene):
    path, _, color = sr300_scene
    with _open(path, playback_repeat=True) as cam:
        frames = [cam.read(timeout=2.0) for _ in range(2 * N + 2)]
    idx = [f.index for f in frames]
    assert all(a < b for a, b in itertools.pairwise(idx))
    # which recorded frame each read shows (a loaded machine may skip one: read() keeps the newest)
    shown = [next(k for k, c in enumerate(color) if np.array_equal(f.color, c)) for f in frames]
    assert any(b < a for a, b in itertools.pairwise(shown)), f"no second pass in {shown}"


def test_distortion_and_depth_intrinsics_round_trip(tmp_path):
    ci = Intrinsics(
        60.0, 61.0, 31.5, 23.5, 64, 48, "inverse_brown_conrady", (0.125, -0.25, 0.001, 0.002, 0.03)
    )
    di = Intrinsics(55.0, 55.5, 32.0, 24.0, 64, 48, "brown_conrady", (0.5, 0.25, 0.0, 0.0, -0.125))
    depth, color = plane_with_box(ci, 3)
    path = write_bag(tmp_path / "d.bag", depth, color, SynthDevice(ci, depth_intrinsics=di))
    f32 = lambda v: tuple(float(np.float32(x)) for x in v)  # noqa: E731 - librealsense stores float32
    with _open(path) as cam:
        assert cam.intrinsics.model == "inverse_brown_conrady"
        assert cam.intrinsics.coeffs == f32(ci.coeffs)
        assert (cam.intrinsics.fx, cam.intrinsics.fy, cam.intrinsics.cx) == (60.0, 61.0, 31.5)
    with _open(path, align_to_color=False) as cam:  # colour re-projected into the depth camera
        assert cam.intrinsics.model == "brown_conrady"
        assert cam.intrinsics.coeffs == f32(di.coeffs)
        assert cam.read(2.0).intrinsics == cam.intrinsics


def test_alignment_uses_recorded_extrinsics(tmp_path):
    """Depth camera 20 mm to the +x of colour: the box edge moves by fx * t / z pixels."""
    intr = Intrinsics(617.0, 617.0, 319.5, 239.5, W, H)
    T_color_depth = np.eye(4)
    T_color_depth[0, 3] = 0.02
    depth, color = plane_with_box(intr, 2, plane_m=0.5, box_m=0.45, box_px=BOX, invalid_px=())
    path = write_bag(tmp_path / "e.bag", depth, color, SynthDevice(intr, T_color_depth=T_color_depth))
    with _open(path) as cam:
        f = cam.read(2.0)
    row = f.depth[240]
    shift = 617.0 * 0.02 / 0.45  # 27.4 px
    box_cols = np.flatnonzero(np.abs(row - 0.45) < 1e-3)
    assert abs(box_cols[0] - (BOX[0] + shift)) <= 1.5
    assert abs(box_cols[-1] + 1 - (BOX[2] + shift)) <= 1.5
    assert np.isnan(row[:20]).all()  # no depth maps to the left border


def test_non_sr300_recording_is_rejected(tmp_path):
    depth, color = plane_with_box(Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48), 2)
    dev = SynthDevice(Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48), name="Intel RealSense D435", serial="D4")
    path = write_bag(tmp_path / "d435.bag", depth, color, dev)
    with pytest.raises(DeviceNotFound, match=r"2\.54 is pinned for the SR300.*'Intel RealSense D435'"):
        _open(path).open()
    with _open(path, allow_other_models=True) as cam:
        assert cam.info().model == "Intel RealSense D435"


def test_config_must_match_playback_file(sr300_scene):
    path, _, _ = sr300_scene
    with pytest.raises(DriverError, match=r"width=1280 \(file has 640\)"):
        _open(path, width=1280, height=720).open()
    with _open(path, width=640, fps=30) as cam:  # explicit but matching is fine
        assert cam.read(2.0).color.shape == (H, W, 3)


def test_params_are_validated_before_open():
    with pytest.raises(ValidationError, match="no 641x480 mode"):
        SR300Camera.Params(width=641)
    with pytest.raises(ValidationError, match=r"1920x1080 runs at \(30,\) fps, not 60"):
        SR300Camera.Params(width=1920, height=1080, fps=60)
    with pytest.raises(ValidationError, match="depth_min_m"):
        SR300Camera.Params(depth_min_m=2.0, depth_max_m=1.0)
    with pytest.raises(ValidationError, match="Extra inputs"):
        SR300Camera.Params(exposure=3)
    assert SR300Camera.Params(width=1280, height=720, fps=60).fps == 60


def test_no_live_device_here():
    found = SR300Camera.find()
    assert isinstance(found, list) and all(d.backend == "sr300" for d in found)
    with pytest.raises(DeviceNotFound, match=r"serial 'BOGUS123'.*attached:"):
        SR300Camera(SR300Camera.Params(serial="BOGUS123")).open()


def test_missing_playback_file(tmp_path):
    with pytest.raises(DeviceNotFound, match="does not exist"):
        _open(tmp_path / "nope.bag").open()


def test_not_open_raises():
    cam = SR300Camera()
    with pytest.raises(DeviceNotOpen):
        cam.read()
    cam.close()  # idempotent


def test_missing_pyrealsense2_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(BackendUnavailable, match=r"sr300.*pyrealsense2==2\.54\.2\.5684"):
        SR300Camera().open()
    with pytest.raises(BackendUnavailable):
        SR300Camera.find()


def test_depth_to_metres_edges():
    raw = np.array([0, 1600, 1601, 12000, 12001], dtype=np.uint16)  # 0.2 m and 1.5 m at 1/8 mm
    d = depth_to_metres(raw, 0.000125, 0.2, 1.5)
    assert np.isnan(d[0]) and d[1] == pytest.approx(0.2) and d[3] == pytest.approx(1.5)
    assert np.isfinite(d[2]) and np.isnan(d[4])


def test_write_bag_rejects_bad_frames(tmp_path):
    dev = SynthDevice(Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48))
    good_d, good_c = plane_with_box(dev.color_intrinsics, 1)
    with pytest.raises(ValueError, match="depth frame 0"):
        write_bag(tmp_path / "x.bag", [np.zeros((10, 10), np.float32)], good_c, dev)
    with pytest.raises(ValueError, match="colour frame 0"):
        write_bag(tmp_path / "x.bag", good_d, [good_c[0].astype(np.float32)], dev)
    with pytest.raises(ValueError, match="Z16 range"):
        write_bag(tmp_path / "x.bag", [good_d[0] * 100], good_c, dev)
