"""The perception benchmark harness (mock frames, small N) and the traditional RGB-D baseline."""

from __future__ import annotations

import argparse

import numpy as np

from servo_app.bench import perception as bench
from servo_app.perception.traditional import TraditionalParams, TraditionalPipeline
from tests.fakes.perception_synth import box_pose, render_frame


def test_traditional_baseline_returns_an_object_pose() -> None:
    T = box_pose(0.4, (0.0, 0.0), 0.5, (0.3, 0.2))
    frame, _ = render_frame(T, seed=31)
    pose = TraditionalPipeline(params=TraditionalParams(), seed=1).estimate(frame)
    assert {"prior", "cloud", "global", "icp", "validate", "total"} <= set(pose.quality.timings_ms)
    if pose.found:  # RANSAC on FPFH is not reliable on a box; it must not crash
        assert np.all(np.isfinite(pose.T_camera_object))
    empty = TraditionalPipeline().estimate(type(frame)(frame.color, None, frame.intrinsics, 0, 0.0))
    assert not empty.found and empty.quality.reason.startswith("no_depth")


def test_bench_on_mock_frames_reports_every_section() -> None:
    ap = argparse.ArgumentParser()
    bench.add_arguments(ap)
    args = ap.parse_args(
        [
            "--frames",
            "6",
            "--sequence-length",
            "2",
            "--source",
            "mock",
            "--skip",
            "planar",
            "--skip",
            "hsv_stereo",
            "--repeat",
            "2",
        ]
    )
    doc = bench.run(args)
    assert doc["source"] == "mock" and doc["frames"] == 6 and doc["sequences"] == 3
    r = doc["rgbd"]
    assert r["success_rate"] >= 5 / 6
    assert r["translation_mm"]["median"] < 2.0 and r["rotation_deg"]["median"] < 1.0
    assert r["cold"]["latency_ms"]["n"] >= 3 and r["tracking"]["latency_ms"]["n"] >= 1
    assert "predict" in r["tracking"]["stage_median_ms"]
    assert r["timing_passes"] == 2 and len(r["pass_median_ms"]) == 2
    assert r["cold"]["latency_ms"]["n"] + r["tracking"]["latency_ms"]["n"] == 2 * 6  # both passes timed
    assert doc["traditional"]["frames"] == 6 and "latency_ms" in doc["traditional"]
    assert doc["ratio_tracking_to_traditional"] > 0
    seg = doc["segmentation"]
    assert seg["ncut"]["iou"]["median"] > 0.9
    assert set(doc["meets_targets"]) == set(bench.TARGETS)
