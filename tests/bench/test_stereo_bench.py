"""``rgbd-servo bench stereo --quick``: PID vs fuzzy on the stereo end-point task (slow)."""

from __future__ import annotations

import argparse

import pytest

from servo_app.bench import stereo

pytestmark = pytest.mark.slow


def test_the_quick_stereo_bench_reports_both_laws_and_every_run_converges() -> None:
    parser = argparse.ArgumentParser()
    stereo.add_arguments(parser)
    result = stereo.run(parser.parse_args(["--quick"]))
    for law in ("pid", "fuzzy"):
        r = result[law]
        assert {"converged", "time_s", "overshoot_mm", "final_error_mm"} <= set(r)
        done, total = (int(v) for v in r["converged"].split("/"))
        assert total == 2 and done == total, r["runs"]
        for key in ("time_s", "overshoot_mm", "final_error_mm"):
            assert set(r[key]) == {"median", "max"}
            assert r[key]["max"] is not None
    assert set(result["perception_ms"]) == {"320x240", "640x480"}
    for t in result["perception_ms"].values():
        assert t["classes"] == 5 and t["locate_ms"] > 0.0
