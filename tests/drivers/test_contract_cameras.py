"""Contract test, cameras: frames of the documented format, ``latest()``, capabilities.

Rigs (how each backend case is built and driven without hardware): ``tests/fakes/contract_rigs.py``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.camera import Camera
from drivers.types import Frame
from tests.fakes.contract_rigs import CameraRig, params_of, rig_fixture

camera_rig = pytest.fixture(params=params_of("camera"))(rig_fixture)


@pytest.fixture
def open_camera(camera_rig: CameraRig) -> Camera:
    """A new camera of ``camera_rig``, opened (closed by the rig's teardown)."""
    return camera_rig.make_open()


def _check_frame(f: Frame, cam: Camera, rig: CameraRig) -> None:
    assert isinstance(f, Frame)
    if rig.mono:
        assert f.color.ndim == 2 and f.is_mono
    else:
        assert f.color.ndim == 3 and f.color.shape[2] == 3
    assert f.color.dtype == np.uint8
    h, w = f.color.shape[:2]
    assert f.intrinsics == cam.intrinsics
    assert (f.intrinsics.width, f.intrinsics.height) == (w, h)
    if not cam.has_depth:
        assert f.depth is None
        return
    d = f.depth
    assert d is not None and d.dtype == np.float32 and d.shape == (h, w)
    assert not np.any(d == 0.0), "invalid depth must be NaN, never 0"
    assert not np.any(np.isinf(d))
    valid = np.isfinite(d)
    assert valid.any() and np.all(d[valid] > 0)
    for r, c in rig.known_invalid:
        assert np.isnan(d[r, c]), f"pixel {(r, c)} has no valid depth in this scene, got {d[r, c]}"


def test_camera_read_delivers_frames_of_the_documented_format(camera_rig, open_camera):
    rig, cam = camera_rig, open_camera
    frames = [cam.read(timeout=5.0) for _ in range(3)]
    for f in frames:
        _check_frame(f, cam, rig)
    idx = [f.index for f in frames]
    assert idx == sorted(set(idx)), f"frame indices must increase, got {idx}"
    for bad in (0.0, -0.5):
        with pytest.raises(ValueError, match="timeout"):
            cam.read(timeout=bad)
    later = cam.read(timeout=5.0)  # a refused timeout broke nothing
    _check_frame(later, cam, rig)
    assert later.index > idx[-1]


def test_camera_latest_never_blocks_and_only_returns_newer_frames(camera_rig, open_camera):
    rig, cam = camera_rig, open_camera
    last = cam.read(timeout=5.0).index
    for _ in range(4):
        t_sim = rig.sim_time(cam) if rig.sim_time else None
        t0 = time.monotonic()
        f = cam.latest()
        if rig.sim_time is not None:
            assert rig.sim_time(cam) == t_sim, "latest() advanced the simulated clock"
        else:  # real time: a sanity bound only (it polls librealsense / pylon queues)
            assert time.monotonic() - t0 < 1.0
        if f is not None:
            _check_frame(f, cam, rig)
            assert f.index > last
            last = f.index
        if rig.sim_time is not None:
            assert f is None or cam.latest() is None  # each frame is delivered once
            rig.let_time_pass(cam)
            f = cam.latest()
            assert f is not None and f.index > last, "frames captured meanwhile are not offered"
            last = f.index
        else:
            rig.let_time_pass(cam)


def test_camera_capabilities_match_the_opened_camera(camera_rig):
    rig = camera_rig
    cls = rig.cls
    caps = cls.capabilities(rig.params)
    assert caps.hardware is cls.hardware
    cam = rig.make()
    assert caps.has_depth is cam.has_depth  # known before open
    cam.open()
    assert caps.has_depth is cam.has_depth
    assert (cam.read(timeout=5.0).depth is not None) is caps.has_depth
    cam.close()
    overrides = cls.colour_only_params(rig.params)
    if not rig.colour_only:
        assert overrides is None
        return
    assert isinstance(overrides, dict)
    planar = cls.Params.model_validate(rig.params.model_dump() | overrides)
    assert cls.capabilities(planar).has_depth is False
    cam = rig.make_open(planar)
    assert not cam.has_depth
    f = cam.read(timeout=5.0)
    assert f.depth is None and f.intrinsics == cam.intrinsics
