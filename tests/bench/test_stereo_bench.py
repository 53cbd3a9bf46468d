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
        # the true marker-to-pre-grasp distance (simulator ground truth): the outline-fitted stereo
        # points leave well under 2 mm
        assert r["final_error_mm"]["max"] < 2.0, r["runs"]
    assert result["head_error"] is None and result["compensation"] is None
    assert set(result["perception_ms"]) == {"320x240", "640x480"}
    for t in result["perception_ms"].values():
        assert t["classes"] == 5 and t["locate_ms"] > 0.0
    # the controllers' cost: the fuzzy rule base and a whole compute of each law, CPU us per call
    assert set(result["law_us"]) == {"pid", "fuzzy"}
    assert all(v["compute_us"] > 0.0 for v in result["law_us"].values())
    assert result["law_us"]["fuzzy"]["evaluate_us"] > 0.0


def test_the_head_error_case_fits_the_compensation_once_and_runs_every_start_with_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``--head-error`` and ``--compensate`` wiring, without the simulator (the motion and the runs are
    stand-ins)."""
    import numpy as np

    from servo_app.endpoint import compensation_motion
    from servo_app.endpoint.compensation import fit_compensation
    from servo_app.endpoint.compensation_motion import CompensationFit, PosePair

    rng = np.random.default_rng(0)
    fk = rng.uniform([0.3, -0.5, 0.2], [0.6, -0.1, 0.3], (6, 3))
    pairs = tuple(PosePair(f"pose {k}", p + 0.01, p, np.zeros(7)) for k, p in enumerate(fk))
    fits: list[object] = []

    def fake_fit(cfg: object, **kw: object) -> CompensationFit:
        fits.append(cfg)
        comp = fit_compensation(fk + 0.01, fk)
        return CompensationFit(comp, pairs, (0.017,) * 6, (0.0,) * 6)

    seen: list[tuple[object, object]] = []

    def fake_one(cfg, offset, max_time):  # type: ignore[no-untyped-def]
        ep = cfg.perception.params("endpoint")
        seen.append((ep.head_error, ep.compensation_file))
        return {
            "converged": True,
            "time_s": 1.0,
            "overshoot_mm": 0.0,
            "final_error_mm": 0.5,
            "end_reason": "x",
        }

    monkeypatch.setattr(compensation_motion, "fit_in_sim", fake_fit)
    monkeypatch.setattr(stereo, "_one", fake_one)
    monkeypatch.setattr(stereo, "perception_ms", lambda cfg, repeat: {})
    parser = argparse.ArgumentParser()
    stereo.add_arguments(parser)
    result = stereo.run(
        parser.parse_args(["--quick", "--head-error", "0.02", "0", "0", "0", "2", "0", "--compensate"])
    )
    assert len(fits) == 1
    assert result["head_error"] == [0.02, 0.0, 0.0, 0.0, 2.0, 0.0]
    assert result["compensation"]["pairs"] == 6 and result["compensation"]["rms_after_mm"] < 1e-6
    assert len(seen) == 4 and all(h == (0.02, 0.0, 0.0, 0.0, 2.0, 0.0) and f for h, f in seen)
    assert result["pid"]["final_error_mm"] == {"median": 0.5, "max": 0.5}
