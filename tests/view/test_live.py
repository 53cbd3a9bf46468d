"""``LiveView``: what a run logs to rerun, off the 1 kHz thread; a failing view never stops the run."""

from __future__ import annotations

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from servo_app.view import live, sinks  # noqa: E402
from servo_app.view.live import LiveView  # noqa: E402
from tests.view.helpers import read_entities, run_with_view  # noqa: E402

FRAME_ENTITIES = (live.ROBOT, live.CAMERA, live.COLOR, live.DEPTH, live.TARGET, live.CAMERA_DESIRED)
PLOTS = (live.ERROR_T, live.ERROR_R, live.TWIST, live.JOINTS, live.LATENCY)


def test_fast_arrow_transform_is_what_rerun_builds():
    rng = np.random.default_rng(1)
    from drivers.transforms import R_from_thetau, make_T

    T = make_T(R_from_thetau(rng.normal(size=3)), rng.normal(size=3))
    ours = live._transform(T)
    theirs = rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])
    for name in ("translation", "mat3x3"):
        assert getattr(ours, name).as_arrow_array().equals(getattr(theirs, name).as_arrow_array())
    assert np.allclose(live._rotation(np.array([0.1, -0.2, 0.3])), R_from_thetau([0.1, -0.2, 0.3]))


def test_fast_image_buffer_is_what_rerun_builds():
    img = (np.arange(6 * 4 * 3) % 251).astype(np.uint8).reshape(6, 4, 3)
    depth = np.linspace(0.2, 1.0, 24, dtype=np.float32).reshape(6, 4)
    for a, arch in ((img, rr.Image(img)), (depth, rr.DepthImage(depth))):
        assert live._blob(a).equals(arch.buffer.as_arrow_array())
        fmts = live._ImageFormats()
        assert fmts.format_of(a, depth=a.dtype == np.float32).equals(arch.format.as_arrow_array())


def test_a_mock_run_logs_frames_transforms_plots_and_events_to_a_file(tmp_path):
    path = tmp_path / "run.rrd"
    stats, summary = run_with_view(lambda: LiveView(sinks.file_sink(path), queue_frames=1000))
    assert stats.error is None and stats.dropped == 0
    assert stats.frames >= summary["iterations"] > 10  # every processed frame (the last may not be applied)
    ents = read_entities(path)
    for e in FRAME_ENTITIES:
        assert f"/{e}" in ents, e
    assert ents[f"/{live.COLOR}"]["Image:buffer"] == stats.frames
    assert ents[f"/{live.DEPTH}"]["DepthImage:buffer"] == stats.frames
    assert ents[f"/{live.CAMERA}"]["Transform3D:translation"] == stats.frames
    assert ents[f"/{live.IMAGE}"]["Pinhole:image_from_camera"] >= 1
    assert ents[f"/{live.ROBOT}"]["Arrows3D:vectors"] == stats.frames
    for p in PLOTS:
        assert ents[f"/{p}"]["Scalars:scalars"] == stats.frames, p  # every frame's sample, none lost
    assert ents[f"/{live.EVENTS}"]["TextLog:text"] >= 1  # at least the terminal stop
    assert ents[f"/{live.TARGET_TRUE}"]["Transform3D:translation"] > 0  # the mock scene knows its truth


@pytest.mark.slow
def test_a_sim_run_with_the_rgbd_pipeline_logs_its_segmentation(tmp_path):
    path = tmp_path / "sim.rrd"
    stats, summary = run_with_view(lambda: LiveView(sinks.file_sink(path), queue_frames=1000), sim=True)
    assert stats.error is None and stats.frames >= summary["iterations"] > 5
    ents = read_entities(path)
    assert ents[f"/{live.MASK}"]["SegmentationImage:buffer"] > 0
    assert ents[f"/{live.COLOR}"]["Image:buffer"] == stats.frames
    assert ents[f"/{live.ERROR_T}"]["Scalars:scalars"] > 0
    assert summary["end_reason"] is not None


def test_a_logging_error_is_reported_once_and_the_run_goes_on(monkeypatch):
    calls = []

    def broken(self, item):
        calls.append(item.index)
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(live.FrameLogger, "log", broken)
    warnings: list[str] = []
    stats, summary = run_with_view(lambda: LiveView(sinks.memory_sink(), warn=warnings.append))
    assert len(calls) == 1  # the view stopped at the first error
    assert len(warnings) == 1 and "disk on fire" in warnings[0] and "goes on" in warnings[0]
    assert stats.error is not None and "disk on fire" in stats.error
    assert summary["iterations"] > 10 and summary["stream"]["limit_violations"] == 0
    assert summary["end_reason"] is not None  # the run ran to its own end


def test_a_viewer_that_goes_away_is_reported_once_and_the_run_goes_on():
    sink = sinks.memory_sink()
    state = {"n": 0}

    def problem():
        state["n"] += 1
        return None if state["n"] < 5 else "the viewer exited (status 0)"

    sink.problem = problem  # type: ignore[method-assign]
    warnings: list[str] = []
    stats, summary = run_with_view(lambda: LiveView(sink, warn=warnings.append, queue_frames=1000))
    assert len(warnings) == 1 and "exited" in warnings[0]
    assert 0 < stats.frames < summary["iterations"]
    assert summary["iterations"] > 10


def test_frame_never_blocks_a_full_queue_drops():
    view = LiveView(sinks.memory_sink(), queue_frames=1)
    view._thread = object()  # type: ignore[assignment]  # "started", but nothing drains the queue
    view._session = type("S", (), {"t0": 0.0, "core": object(), "log": type("L", (), {"rows": []})()})()
    from drivers.types import Frame, Intrinsics

    intr = Intrinsics(fx=50.0, fy=50.0, cx=8.0, cy=6.0, width=16, height=12)
    frame = Frame(np.zeros((12, 16, 3), np.uint8), None, intr, 0, 0.0)
    for _ in range(5):
        view.frame(frame, np.zeros(7), 0.0, None)
    assert view.stats.dropped == 4
