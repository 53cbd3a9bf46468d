"""The ``replay`` camera backend: a recording played through the ``Camera`` interface (mock recordings)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import yaml

from drivers.errors import FrameTimeout
from drivers.replay import EndOfRecording, ReplayCamera, ReplayCameraParams
from servo_app.config import ConfigError, parse_config
from servo_app.devices import open_devices
from servo_app.record.reader import RecordingDamaged, read_recording
from servo_app.record.writer import RecordOptions
from tests.fakes.configs import mock_config_data
from tests.fakes.recordings import write_mock_recording


@pytest.fixture
def five(tmp_path):
    path = tmp_path / "five.mcap"
    write_mock_recording(path, 5, options=RecordOptions(color_format="png"))
    return path


def test_plays_every_frame_as_recorded_then_ends(five):
    recorded = read_recording(five).frames
    with ReplayCamera(ReplayCameraParams(file=five)) as cam:
        assert cam.has_depth and cam.intrinsics == recorded[0].intrinsics
        got = [cam.read(timeout=1.0) for _ in range(3)] + [cam.latest(), cam.latest()]
        with pytest.raises(EndOfRecording, match=r"five\.mcap"):
            cam.read(timeout=1.0)
    for a, b in zip(recorded, got, strict=True):
        assert b is not None and (a.index, a.t_host, a.t_device) == (b.index, b.t_host, b.t_device)
        assert np.array_equal(a.color, b.color)
        assert np.array_equal(a.depth, b.depth, equal_nan=True)


def test_a_loop_keeps_indices_and_device_time_increasing(five):
    with ReplayCamera(ReplayCameraParams(file=five, loop=True)) as cam:
        frames = [cam.read(timeout=1.0) for _ in range(12)]
    assert [f.index for f in frames] == list(range(12))
    t = np.array([f.t_device for f in frames])
    assert np.all(np.diff(t) > 0)


def test_paced_replay_does_not_deliver_a_frame_before_it_is_due(five):
    # at 1 % of the recorded rate the second frame is due seconds after the first: never early
    with ReplayCamera(ReplayCameraParams(file=five, pace=True, speed=0.01)) as cam:
        first = cam.read(timeout=1.0)
        assert cam.latest() is None
        with pytest.raises(FrameTimeout):
            cam.read(timeout=0.01)
    assert first.index == 0


def test_a_cut_recording_plays_up_to_the_cut_with_one_warning_also_when_looping(tmp_path):
    full = tmp_path / "full.mcap"
    write_mock_recording(full, 8, options=RecordOptions(chunk_size=20_000))
    n_full = len(read_recording(full).frames)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingDamaged)
        with ReplayCamera(ReplayCameraParams(file=cut)) as cam:
            frames = []
            while True:
                try:
                    frames.append(cam.read(timeout=1.0))
                except EndOfRecording:
                    break
        with ReplayCamera(ReplayCameraParams(file=cut, loop=True)) as cam:
            looped = [cam.read(timeout=1.0) for _ in range(3 * len(frames))]
    damage = [w for w in caught if issubclass(w.category, RecordingDamaged)]
    assert 0 < len(frames) < n_full
    assert len(damage) == 2  # one per camera opened: each lap after the first is silent
    assert [f.index for f in looped] == list(range(3 * len(frames)))


def test_a_config_selects_it_and_the_devices_open_with_it(five, tmp_path):
    data = mock_config_data()
    data["camera"] = {"backend": "replay", "params": {"file": str(five)}}
    cfg = parse_config(data, "<replay>")
    with open_devices(cfg) as devices:
        assert devices.camera.backend_name == "replay"
        assert devices.camera.read(timeout=1.0).index == 0
    mono = tmp_path / "mono.mcap"
    write_mock_recording(mono, 2, camera={"mono": True, "depth": False})
    data["camera"]["params"]["file"] = str(mono)
    with pytest.raises(ConfigError, match="needs depth"):  # rgbd on a colour-only recording
        parse_config(data, "<replay>")
    assert (
        parse_config({**data, "perception": {"estimator": "planar"}}, "<replay>").camera.backend == "replay"
    )


def test_unknown_params_and_a_missing_file_key_are_config_errors():
    data = mock_config_data()
    data["camera"] = {"backend": "replay", "params": {"path": "x.mcap"}}
    with pytest.raises(ConfigError) as exc:
        parse_config(data, "<replay>")
    text = str(exc.value)
    assert "camera.params.file" in text and "camera.params.path" in text
    assert yaml.safe_dump(data)  # the document itself is fine YAML
