"""A short recording of the MuJoCo sim, replayed: depth to 0.5 mm, the same perception frame by frame.

The frames are recorded as ``rgbd-servo record`` does (``record_devices``), keeping the
camera's own frames to compare with; the replay camera and ``rgbd-servo replay`` then
run the sim config's estimator on the recorded frames.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from drivers.replay import EndOfRecording, ReplayCamera, ReplayCameraParams
from drivers.types import Frame
from servo_app.cli import main
from servo_app.commands.record import record_devices, resolved_config_yaml
from servo_app.config import default_config_path, load_config
from servo_app.devices import open_devices
from servo_app.loop.wiring import build_estimator
from servo_app.record import format as fmt
from servo_app.record.reader import read_recording
from servo_app.record.writer import RecordingWriter

os.environ.setdefault("MUJOCO_GL", "egl")

pytestmark = pytest.mark.slow

N_FRAMES = 4


class KeepingWriter(RecordingWriter):
    """A writer that keeps every frame it is given, as the camera delivered it."""

    kept: list[Frame]

    def write_frame(self, frame: Frame) -> bool:
        self.kept = [*getattr(self, "kept", []), frame]
        return super().write_frame(frame)


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    """(path, the live frames, the sim config) of a four-frame recording of config/sim.yaml."""
    cfg = load_config(default_config_path("sim"))
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    with open_devices(cfg) as devices, KeepingWriter(path, config_yaml=resolved_config_yaml(cfg)) as writer:
        result = record_devices(devices, writer, max_frames=N_FRAMES)
    assert result.reason == "frames" and result.frames == N_FRAMES
    return path, writer.kept, cfg


def replayed(path) -> list[Frame]:
    """Every frame of ``path`` through the replay camera."""
    out = []
    with ReplayCamera(ReplayCameraParams(file=path)) as cam:
        while True:
            try:
                out.append(cam.read(timeout=1.0))
            except EndOfRecording:
                return out


def test_depth_comes_back_within_half_a_millimetre_and_the_truth_is_recorded(sim_recording):
    path, live, _ = sim_recording
    frames = replayed(path)
    assert [f.index for f in frames] == [f.index for f in live]
    for a, b in zip(live, frames, strict=True):
        assert a.intrinsics == b.intrinsics and (a.t_host, a.t_device) == (b.t_host, b.t_device)
        assert a.depth is not None and b.depth is not None
        assert np.array_equal(np.isnan(a.depth), np.isnan(b.depth))
        valid = ~np.isnan(a.depth)
        assert valid.mean() > 0.5
        assert np.max(np.abs(a.depth[valid].astype(np.float64) - b.depth[valid])) <= 0.0005 + 1e-7
        assert np.mean(np.abs(a.color.astype(int) - b.color.astype(int))) < 3.0  # jpeg q90
    rec = read_recording(path)
    assert rec.complete and len(rec.joint_states) == N_FRAMES
    assert [s for s, _ in rec.poses[fmt.POSE_TRUE_CAMERA]] == [f.index for f in live]
    assert len(rec.poses[fmt.POSE_TRUE_OBJECT]) == N_FRAMES


def test_the_estimator_on_the_recorded_frames_gives_the_same_result_every_time(
    sim_recording, tmp_path, capsys
):
    path, _, cfg = sim_recording
    runs = []
    for _ in range(2):  # the replay camera, twice, each with a new estimator of the config
        est = build_estimator(cfg)
        runs.append([est.estimate(f) for f in replayed(path)])
    # rgbd-servo replay (the recorded config's estimator, same code path) writes its estimates
    out = tmp_path / "estimates.mcap"
    assert main(["replay", str(path), "--out", str(out), "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == N_FRAMES and summary["vs_truth_mm"] is not None
    rec = read_recording(out)
    by_index = dict(rec.poses[fmt.POSE_ESTIMATE])
    assert [e["found"] for e in rec.estimates] == [p.found for p in runs[0]]
    for a, b, e in zip(runs[0], runs[1], rec.estimates, strict=True):
        assert a.found == b.found and a.quality.reason == b.quality.reason
        if a.found:
            assert np.array_equal(a.T_camera_object, b.T_camera_object)
            assert np.allclose(by_index[e["index"]], a.T_camera_object, atol=1e-9)
    assert sum(p.found for p in runs[0]) >= N_FRAMES - 1
    # and replaying that file again changes nothing
    assert main(["replay", str(out), "--quiet", "--fail-on-change"]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["identical"] and again["vs_recorded_mm"]["max"] == 0.0
