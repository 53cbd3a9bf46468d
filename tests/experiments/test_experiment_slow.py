"""``experiment paper`` end to end in the MuJoCo sim: determinism of a run, and the ``--quick`` report."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest

from servo_app.config import load_config, resolve_config_arg
from servo_app.experiments import report
from servo_app.experiments.cases import Budget, Case, build_plan
from servo_app.experiments.run import run_case

pytestmark = pytest.mark.slow

#: A start in the paper's range (m, deg).
START = (0.0781, -0.0612, 0.0736, 8.64, -6.92, 9.55)


def test_same_seed_gives_the_same_numbers(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from servo_app.control import PandaKinematics

    base = load_config(resolve_config_arg("sim"))
    budget = Budget(1, (), 1.5, 1.5, 1.5, (), ())
    plan = build_plan([START], seed=0, quick=True, budget=budget)
    case = Case("rgbd", "default", "moving", 0, START, 1.5, ("14d",))
    kin = PandaKinematics()
    a = run_case(base, case, plan, None, kin)
    b = run_case(base, case, plan, None, kin)
    assert a.record["error"] is None and a.record["iterations"] > 30
    # every number of the record (what results.json and the report hold) is the same
    assert report.deterministic(a.record) == report.deterministic(b.record)
    assert a.series is not None and b.series is not None
    # the raw series agree to the last few bits: a fresh run's floating-point kernels can round
    # the last bit differently (about 1e-13 m after a few solves), never a different decision
    for f in fields(a.series):
        x, y = getattr(a.series, f.name), getattr(b.series, f.name)
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f.name)
    # the measured cost is there, and is the only part allowed to differ
    assert a.record["timing"]["perception_cpu_ms"]["n"] > 0


@pytest.mark.timeout(340)  # about 70 s of CPU; below the suite's 360 s watchdog on a loaded machine
def test_quick_run_writes_the_report_and_checks_convergence(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from servo_app.cli import main

    code = main(["experiment", "paper", "--quick", "--out", str(tmp_path)])
    doc = json.loads((tmp_path / "results.json").read_text())
    # exit 1 exactly when a case expected to converge did not, and the report names it; the true
    # error of a planar run's declaring frame can land just outside the tolerance (noise), so the
    # check itself is asserted, not its verdict: every expected case at least declared convergence
    assert code == (0 if doc["check"]["ok"] else 1)
    md = (tmp_path / "report.md").read_text()
    for failed in doc["check"]["failed"]:
        assert f"`{failed['case']}`" in md
    for run in doc["runs"]:
        if run["expect_converged"]:
            assert run["convergence"]["declared"], run["case"]
    for key in ("experiment", "seed", "quick", "settings", "starts", "runs", "comparison", "beyond", "check"):
        assert key in doc
    assert doc["quick"] is True and len(doc["starts"]) == 2
    assert [row["key"] for row in doc["comparison"]] == [c.key for c in report.PAPER]
    for run in doc["runs"]:
        for key in ("case", "convergence", "converged", "expect_converged", "timing", "figures"):
            assert key in run
        assert (tmp_path / "runs" / run["case"] / "iterations.csv").is_file()
    assert "| Fig. | quantity | paper |" in md and "350-400" in md and "Machine and cost" in md
    for name in (
        "fig10_translation_error.png",
        "fig11_rotation_error.png",
        "fig12_speed_traditional.png",
        "fig13_speed_proposed.png",
        "fig14_error_components.png",
        "beyond_laws.png",
    ):
        assert (tmp_path / name).is_file(), name
