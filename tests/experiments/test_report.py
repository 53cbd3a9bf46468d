"""The experiment's records, results document, table and check, from synthetic run logs (no sim)."""

from __future__ import annotations

import json
import math

import pytest

from servo_app.experiments import metrics, report
from servo_app.experiments.cases import FULL, QUICK, build_plan
from tests.experiments.synthetic import TOL, make_record, rows, summary

STARTS = [(0.1, 0.05, -0.02, 5.0, -10.0, 3.0), (0.0, -0.12, 0.05, -12.0, 4.0, 8.0)]


def _doc(records, plan):
    return report.build_results(
        plan,
        records,
        config="config/sim.yaml",
        tol=TOL,
        frame_rate_hz=30.0,
        vision_latency_s=0.03,
        machine={"cpu_model": "test CPU", "cores": 2, "cores_usable": 1, "python": "3.11", "platform": "x"},
        wall_s=100.0,
        cpu_s=80.0,
        plots=["out/fig10_translation_error.png"],
    )


@pytest.fixture()
def quick_doc():
    plan = build_plan(STARTS, seed=0, quick=True, budget=QUICK)
    records = []
    for case in plan.cases:
        converge = case.expect_converged
        records.append(
            make_record(case, converge=converge, cpu=200.0 if case.pipeline == "traditional" else 30.0)
        )
    return plan, records, _doc(records, plan)


def test_record_of_a_converging_run():
    from servo_app.experiments.cases import Case

    case = Case("rgbd", "classic", "static", 0, STARTS[0], 20.0, ("10", "11", "13", "14c"))
    rec = make_record(case)
    c = rec["convergence"]
    assert c["declared"] and c["true_within_tolerance"] and rec["converged"]
    assert c["outcome"] == "converged"
    assert c["iterations"] == rec["convergence"]["iterations"] > 100
    assert rec["time_optimal"]["bound_s"] == 1.5 and rec["time_optimal"]["bound_iterations"] == 45
    assert rec["time_optimal"]["ratio"] == pytest.approx(c["time_s"] / 1.5, abs=1e-3)
    # the first frame (cold start) is left out of the per-iteration cost
    assert rec["timing"]["perception_cpu_ms_first"] == 30.0
    assert rec["timing"]["perception_cpu_ms"]["min"] == pytest.approx(30.01)
    json.dumps(rec)


def test_declared_but_true_error_beyond_tolerance_is_not_converged():
    rs = rows(300)
    for r in rs:
        r["true_e_t"] = r["e_t"] + 0.002  # a 2 mm bias the estimate does not see
    s = summary(rs, converged_at=250)
    c = metrics.convergence(s)
    assert c["declared"] and not c["true_within_tolerance"] and not c["converged"]
    assert c["outcome"] == "declared, true error beyond the tolerance"


def test_tracking_after_convergence():
    rs = rows(300)
    events = [{"t": rs[200]["t"], "kind": "converged"}, {"t": rs[250]["t"], "kind": "unconverged"}]
    for r in rs[250:260]:
        r["true_e_t"] = 0.002
    tr = metrics.tracking(rs, events, rs[200]["t"], TOL)
    assert tr["frames_after"] == 100 and tr["unconverged_events"] == 1
    assert tr["true_within_tolerance_fraction"] == pytest.approx(0.9)
    assert tr["true_error_after_mm"]["max"] == pytest.approx(2.0)
    assert metrics.tracking(rs, [], None, TOL)["frames_after"] == 0


def test_paper_angles_are_the_papers_euler_angles_of_thetau():
    from drivers.transforms import R_from_thetau, euler_paper_from_R

    tu = [[0.01, -0.02, 0.03], [math.nan, 0.0, 0.0], [0.3, -0.5, 1.2]]
    ang = metrics.paper_angles(tu)
    assert ang[0] == pytest.approx([0.01, -0.02, 0.03], abs=1e-3)
    assert all(math.isnan(v) for v in ang[1])
    assert ang[2] == pytest.approx(euler_paper_from_R(R_from_thetau(tu[2])), abs=1e-12)


def test_results_document_keys_and_table(quick_doc):
    _, _, doc = quick_doc
    for key in (
        "experiment",
        "seed",
        "quick",
        "settings",
        "starts",
        "runs",
        "comparison",
        "beyond",
        "check",
        "plots",
        "machine",
        "timing",
    ):
        assert key in doc
    json.dumps(doc)
    assert [row["key"] for row in doc["comparison"]] == [c.key for c in report.PAPER]
    table = report.comparison_table(doc)
    assert table[0].startswith("| Fig. | quantity | paper |")
    assert len(table) == 2 + len(report.PAPER)
    text = "\n".join(table)
    for paper_value in (
        "~600",
        "350-400",
        "500-600",
        "~55 ms",
        "~300",
        "~30 ms",
        "2.5-6 s",
        "fails to converge",
    ):
        assert paper_value in text
    ms = next(r for r in doc["comparison"] if r["key"] == "traditional_ms")["ours"]["default"]["text"]
    assert ms.startswith("20") and ms.endswith("ms CPU (wall 30.0 ms)")  # the traditional pipeline's cost
    assert "declared 2/2, true error in tolerance 2/2" in text


def test_report_markdown_has_every_section(quick_doc):
    _, _, doc = quick_doc
    md = report.render_markdown(doc)
    for heading in (
        "## Ours beside the paper",
        "## Beyond the paper",
        "## Every run",
        "## Check",
        "### Where ours differ, and why",
        "## Machine and cost",
        "## Figures",
    ):
        assert heading in md
    assert "test CPU" in md and "fig10_translation_error.png" in md
    assert "Every case expected to converge converged" in md


def test_check_names_the_cases_that_did_not_converge():
    plan = build_plan(STARTS * 4, seed=0, quick=False, budget=FULL)
    records = [make_record(c, converge=c.expect_converged) for c in plan.cases]
    assert report.check(records)["ok"]
    bad = plan.cases[3]
    records[3] = make_record(bad, converge=False)
    chk = report.check(records)
    assert not chk["ok"] and [f["case"] for f in chk["failed"]] == [bad.name]
    assert "not converged within" in chk["failed"][0]["why"]
    # a case expected not to converge that does is only noted
    moving_classic = next(i for i, c in enumerate(plan.cases) if not c.expect_converged)
    records[3] = make_record(bad)
    records[moving_classic] = make_record(plan.cases[moving_classic], converge=True)
    chk = report.check(records)
    assert chk["ok"] and chk["unexpected"][0]["case"] == plan.cases[moving_classic].name


def test_beyond_table_sets_laws_beside_the_bound():
    plan = build_plan(STARTS * 4, seed=0, quick=False, budget=FULL)
    records = [make_record(c, rate=0.03 if c.law == "classic" else 0.1) for c in plan.cases]
    doc = _doc(records, plan)
    rows_ = [r for r in doc["beyond"] if r["pipeline"] == "rgbd" and r["start"] == 0]
    assert rows_[0]["bound_s"] == 1.5
    laws = rows_[0]["laws"]
    assert laws["default"]["iterations"] < laws["classic"]["iterations"]
    lines = report.beyond_table(doc)
    assert lines[0].count("|") == 6 and "(45)" in lines[2]


def test_deterministic_drops_the_measured_costs(quick_doc):
    _, _, doc = quick_doc
    d = report.deterministic(doc)
    assert "machine" not in d and "timing" not in d and all("timing" not in r for r in d["runs"])
    other = json.loads(json.dumps(doc))
    other["timing"]["wall_s"] = 1.0
    other["runs"][0]["timing"]["wall_s"] = 99.0
    assert report.deterministic(other) == json.loads(json.dumps(d))


def test_failed_run_record_counts_as_not_converged():
    from servo_app.experiments.run import failed_record

    plan = build_plan(STARTS, seed=0, quick=True)
    rec = failed_record(plan.cases[0], "SceneError: unreachable")
    chk = report.check([rec])
    assert not chk["ok"] and chk["failed"][0]["why"].startswith("error: SceneError")
    assert "error: SceneError" in "\n".join(report.runs_table(_doc([rec], plan)))
