"""The acquisition section of ``bench servo``: per-camera configs, start draws and the statistics,
with the lockstep run replaced by a function that records what it was given."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from servo_app.bench.servo_acquisition import CAMERAS, bench_acquisition
from servo_app.config import load_config

CONFIG = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"


def _summary(k: int) -> dict[str, Any]:
    """What a lockstep run returns, reduced to the keys the section reads; run k misses the tolerance
    when k is odd."""
    t = 0.2 + 0.5 * (k % 2)
    return {
        "converged": True,
        "time_to_converge_s": 3.0,
        "acquisition": {"image_phase": True, "handed_over": True, "t_handover_s": 0.5},
        "true_error_at_convergence": {"t_mm": t, "r_deg": 0.05, "within_tolerance": t <= 0.5},
        "end_reason": "converged",
        "stops": [],
        "stream": {"limit_violations": 0},
        "joint_limits": {"margin_held": True},
        "log_dir": f"runs/{k}",
        "_rows": [],
    }


def test_each_camera_runs_its_own_config_from_the_same_starts(tmp_path: Path) -> None:
    base = load_config(CONFIG)
    seen: dict[str, list[tuple[Any, ...]]] = {}

    def run(cfg, args, name, out_dir, **options):
        camera = name.split("-")[1]
        seen.setdefault(camera, []).append(
            (
                cfg.camera.params["camera"],
                cfg.perception.estimator,
                cfg.target.rests_level,
                tuple(options["offset"]),
            )
        )
        return _summary(len(seen[camera]) - 1)

    args = argparse.Namespace(
        acquisition_starts=4, acquisition_seed=7, acquisition_cameras=list(CAMERAS), acquisition_time=5.0
    )
    out = bench_acquisition(base, args, tmp_path, run)
    assert set(out["cameras"]) == {"rgbd", "planar", "planar_level"}
    assert {s[:3] for s in seen["rgbd"]} == {("sr300", "rgbd", False)}
    assert {s[:3] for s in seen["planar"]} == {("basler", "planar", False)}
    assert {s[:3] for s in seen["planar_level"]} == {("basler", "planar", True)}
    # both planar variants are drawn with the same (Basler) view check: the same starts
    assert [s[3] for s in seen["planar"]] == [s[3] for s in seen["planar_level"]]
    for cam in out["cameras"].values():
        assert cam["runs"] == 4 and cam["converged"] == 4
        assert cam["within_tolerance_fraction"] == 0.5
        assert cam["true_error_at_convergence_mm"]["max"] == 0.7
