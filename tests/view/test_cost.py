"""``bench servo``'s ``view`` section: the logging cost per frame is measured and reported (no viewer)."""

from __future__ import annotations

import pytest

pytest.importorskip("rerun")


@pytest.mark.slow
def test_bench_view_reports_the_cost_per_frame():
    from servo_app.view.cost import bench_view
    from tests.fakes.configs import sim_config

    r = bench_view(sim_config(width=160, height=120), frames=4)
    assert r["frames"] == 4 and r["resolution"] == [160, 120]
    assert r["log_ms"]["median"] > 0 and r["process_cpu_ms_per_frame"] > 0
    assert set(r["log_ms"]) == {"median", "p90", "mean"} and isinstance(r["within_goal"], bool)
    assert r["file_mb_per_frame"] > 0


def test_the_view_section_can_be_skipped():
    import argparse

    from servo_app.bench import servo

    p = argparse.ArgumentParser()
    servo.add_arguments(p)
    args = p.parse_args(["--skip", "view", "--view-frames", "5"])
    assert "view" in args.skip and args.view_frames == 5
