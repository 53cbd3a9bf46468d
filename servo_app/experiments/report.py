"""``results.json``, the table beside the paper's numbers, ``report.md`` and the convergence check.

Everything here works on the runs' JSON records (:func:`servo_app.experiments.run.record`), so the
unit tests build them from synthetic rows. The paper's numbers are those its §4 states for each
figure (:data:`PAPER`). Measured costs (CPU and wall time) are kept under ``timing`` keys and
``machine``; :func:`deterministic` drops them, leaving what the same seed must reproduce exactly.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_app.experiments.cases import CLASSIC_GAIN, LAWS, PIPELINES, SCENE_OVERRIDES, Plan
from servo_app.experiments.metrics import Tolerance, stats

Record = Mapping[str, Any]

#: Keys of a results document that hold measured costs or the machine (not deterministic).
NON_DETERMINISTIC = ("timing", "machine", "wall_s", "cpu_s", "generated")


@dataclass(frozen=True)
class PaperClaim:
    """One number or statement of the paper's §4.

    Attributes:
        key: identifier in ``results.json``'s ``comparison``.
        figure: the figure (``"10-11"``, ``"14d"``...).
        quantity: what is compared.
        paper: the paper's value as it states it.
    """

    key: str
    figure: str
    quantity: str
    paper: str


PAPER: tuple[PaperClaim, ...] = (
    PaperClaim("planar_iterations", "10-11", "planar camera: iterations to converge (8 positions)", "~600"),
    PaperClaim(
        "rgbd_iterations", "10-11", "RGB-D (proposed): iterations to converge (8 positions)", "350-400"
    ),
    PaperClaim("traditional_iterations", "12", "traditional RGB-D: iterations to converge", "500-600"),
    PaperClaim("traditional_ms", "12", "traditional RGB-D: processing time per iteration", "~55 ms"),
    PaperClaim("proposed_iterations", "13", "proposed RGB-D: iterations to converge (same start)", "~300"),
    PaperClaim("proposed_ms", "13", "proposed RGB-D: processing time per iteration", "~30 ms"),
    PaperClaim("planar_static", "14a", "planar camera, static target", "converges"),
    PaperClaim("planar_moving", "14b", "planar camera, moving target", "fails to converge"),
    PaperClaim("rgbd_static", "14c", "RGB-D camera, static target", "converges, faster than planar"),
    PaperClaim("rgbd_moving", "14d", "RGB-D camera, moving target", "converges within 2.5-6 s"),
)


# -- selection and aggregation -------------------------------------------------------------------
def select(
    records: Iterable[Record],
    pipeline: str | None = None,
    law: str | None = None,
    target: str | None = None,
    start: int | None = None,
) -> list[Record]:
    """The records matching every given field."""
    return [
        r
        for r in records
        if (pipeline is None or r["pipeline"] == pipeline)
        and (law is None or r["law"] == law)
        and (target is None or r["target"] == target)
        and (start is None or r["start"] == start)
    ]


def laws_of(records: Iterable[Record]) -> list[str]:
    """The laws present, in :data:`LAWS` order."""
    present = {r["law"] for r in records}
    return [name for name in LAWS if name in present]


def group(records: Sequence[Record]) -> dict[str, Any]:
    """Convergence of a group of runs (e.g. the eight starts of one pipeline and law).

    ``iterations`` / ``time_s``: statistics of the declared convergence's iteration and time over
    the runs that declared it; ``declared`` / ``true`` / ``converged`` counts out of ``runs``;
    the true error at convergence (mm, deg); perception CPU ms (median of the runs' medians).
    """
    conv = [r["convergence"] for r in records]
    its = [c["iterations"] for c in conv if c["iterations"] is not None]
    ts = [c["time_s"] for c in conv if c["time_s"] is not None]
    te = [c["true_error_at_convergence"] for c in conv if c["true_error_at_convergence"]]
    cpu = [r["timing"]["perception_cpu_ms"]["median"] for r in records]
    wall = [r["timing"]["processing_wall_ms"]["median"] for r in records]
    ratios = [(r.get("time_optimal") or {}).get("ratio") for r in records]
    return {
        "runs": len(records),
        "declared": sum(bool(c["declared"]) for c in conv),
        "true_within_tolerance": sum(bool(c["true_within_tolerance"]) for c in conv),
        "converged": sum(bool(c["converged"]) for c in conv),
        "iterations": stats(its, 1),
        "time_s": stats(ts, 3),
        "true_error_at_convergence_mm": stats([e["t_mm"] for e in te], 3),
        "true_error_at_convergence_deg": stats([e["r_deg"] for e in te], 3),
        "ratio_to_time_optimal": stats([x for x in ratios if x is not None], 3),
        "timing": {
            "perception_cpu_ms": stats([x for x in cpu if x is not None], 2),
            "processing_wall_ms": stats([x for x in wall if x is not None], 2),
        },
    }


def _range(s: Mapping[str, Any], unit: str = "", nd: int = 0) -> str:
    """``"344 [330-360]"`` (median [min-max]) of a :func:`stats` dict; ``"-"`` when empty."""
    if not s.get("n"):
        return "-"
    f = f"{{:.{nd}f}}"
    med, lo, hi = (f.format(s[k]) for k in ("median", "min", "max"))
    u = f" {unit}" if unit else ""
    return f"{med}{u}" if s["n"] == 1 else f"{med} [{lo}-{hi}]{u}"


def _counts(g: Mapping[str, Any]) -> str:
    n = g["runs"]
    return f"declared {g['declared']}/{n}, true error in tolerance {g['true_within_tolerance']}/{n}"


def _iterations_cell(recs: Sequence[Record]) -> tuple[str, dict[str, Any]]:
    if not recs:
        return "not run", {}
    g = group(recs)
    if not g["iterations"]["n"] and len(recs) == 1:
        r = recs[0]
        fe = r.get("final_true_error")
        end = "" if not fe else f"; true error at the end {fe['t_mm']:.1f} mm / {fe['r_deg']:.2f}°"
        return f"not converged in {r['iterations']} iterations ({r['max_time_s']:g} s){end}", g
    return f"{_range(g['iterations'])} ({_counts(g)})", g


def _ms_cell(recs: Sequence[Record]) -> tuple[str, dict[str, Any]]:
    if not recs:
        return "not run", {}
    g = group(recs)
    cpu, wall = g["timing"]["perception_cpu_ms"], g["timing"]["processing_wall_ms"]
    if not cpu.get("n"):
        return "-", g
    return f"{cpu['median']:.1f} ms CPU (wall {wall['median']:.1f} ms)", g


def _outcome_cell(recs: Sequence[Record]) -> tuple[str, dict[str, Any]]:
    if not recs:
        return "not run", {}
    r = recs[0]
    c = r["convergence"]
    if r.get("error"):
        return f"error: {r['error']}", {}
    te = c["true_error_at_convergence"]
    true = "" if not te else f", true error {te['t_mm']:.2f} mm / {te['r_deg']:.2f}°"
    if not c["declared"]:
        extra = ""
        fe = r.get("final_true_error")
        if fe:
            extra = f"; true error at the end {fe['t_mm']:.1f} mm / {fe['r_deg']:.2f}°"
        text = f"not converged in {r['max_time_s']:g} s{extra}"
    else:
        text = f"{c['outcome']} at {c['time_s']:.2f} s (iteration {c['iterations']}){true}"
    tr = r.get("tracking")
    if tr and tr.get("true_within_tolerance_fraction") is not None:
        text += (
            f"; after it {100 * tr['true_within_tolerance_fraction']:.0f} % of frames in tolerance, "
            f"true error mean {tr['true_error_after_mm']['mean']:.2f} mm, "
            f"{tr['unconverged_events']} × unconverged"
        )
    return text, {"case": r["case"], "convergence": c, "tracking": tr}


def comparison(records: Sequence[Record]) -> list[dict[str, Any]]:
    """One row per :data:`PAPER` claim: the paper's value and ours per law (text and numbers)."""
    out = []
    for claim in PAPER:
        ours: dict[str, Any] = {}
        for law in laws_of(records):
            recs: list[Record]
            if claim.key in ("planar_iterations", "rgbd_iterations"):
                recs = select(records, claim.key.split("_")[0], law, "static")
                text, data = _iterations_cell(recs)
            elif claim.key == "traditional_iterations":
                text, data = _iterations_cell(select(records, "traditional", law, "static", 0))
            elif claim.key == "proposed_iterations":
                text, data = _iterations_cell(select(records, "rgbd", law, "static", 0))
            elif claim.key == "traditional_ms":
                text, data = _ms_cell(select(records, "traditional", law, "static", 0))
            elif claim.key == "proposed_ms":
                text, data = _ms_cell(select(records, "rgbd", law, "static", 0))
            else:
                pipeline, target = claim.key.split("_")
                text, data = _outcome_cell(select(records, pipeline, law, target, 0))
            ours[law] = {"text": text, "data": data}
        out.append(
            {
                "key": claim.key,
                "figure": claim.figure,
                "quantity": claim.quantity,
                "paper": claim.paper,
                "ours": ours,
            }
        )
    return out


def beyond(records: Sequence[Record]) -> list[dict[str, Any]]:
    """Per static start and pipeline: each law's time and iterations to converge and the
    time-optimal bound (s; in iterations at the camera rate), with each law's ratio to it."""
    out = []
    keys = sorted({(r["pipeline"], r["start"]) for r in records if r["target"] == "static"})
    for pipeline, start in keys:
        row: dict[str, Any] = {"pipeline": pipeline, "start": start, "laws": {}}
        bound = None
        for law in laws_of(records):
            recs = select(records, pipeline, law, "static", start)
            if not recs:
                continue
            r = recs[0]
            c = r["convergence"]
            to = r.get("time_optimal") or {}
            bound = bound or to.get("bound_s")
            row["bound_iterations"] = row.get("bound_iterations") or to.get("bound_iterations")
            row["laws"][law] = {
                "converged": c["converged"],
                "declared": c["declared"],
                "time_s": c["time_s"],
                "iterations": c["iterations"],
                "ratio": to.get("ratio"),
            }
        row["bound_s"] = bound
        out.append(row)
    return out


def check(records: Sequence[Record]) -> dict[str, Any]:
    """The convergence check: ``failed`` -- cases expected to converge that did not (declared and
    true error in tolerance), or that raised; ``unexpected`` -- cases expected not to converge that
    did; ``ok`` when nothing failed."""
    failed, unexpected = [], []
    for r in records:
        c = r["convergence"]
        if r.get("error"):
            failed.append({"case": r["case"], "why": f"error: {r['error']}"})
        elif r["expect_converged"] and not r["converged"]:
            why = c["outcome"]
            te = c["true_error_at_convergence"]
            if te:
                why += f" (true error at convergence {te['t_mm']:.3f} mm / {te['r_deg']:.3f}°)"
            elif not c["declared"]:
                why += f" within {r['max_time_s']:g} s"
            failed.append({"case": r["case"], "why": why})
        elif not r["expect_converged"] and r["converged"]:
            unexpected.append({"case": r["case"], "why": f"converged though {r['expectation']}"})
    return {"ok": not failed, "failed": failed, "unexpected": unexpected}


# -- the document ---------------------------------------------------------------------------------
def build_results(
    plan: Plan,
    records: Sequence[Record],
    *,
    config: str,
    tol: Tolerance,
    frame_rate_hz: float,
    vision_latency_s: float,
    machine: Mapping[str, Any],
    wall_s: float,
    cpu_s: float,
    plots: Sequence[str] = (),
) -> dict[str, Any]:
    """The ``results.json`` document."""
    b = plan.budget
    return {
        "experiment": "paper",
        "seed": plan.seed,
        "quick": plan.quick,
        "config": config,
        "settings": {
            "tolerance": tol.as_dict(),
            "frame_rate_hz": frame_rate_hz,
            "vision_latency_s": vision_latency_s,
            "moving_speed_m_s": plan.moving_speed,
            "classic_gain_1_s": CLASSIC_GAIN,
            "overrides": dict(SCENE_OVERRIDES),
            "budget": {
                "starts": b.starts,
                "static_max_s": b.static_max_s,
                "moving_max_s": b.moving_max_s,
                "traditional_max_s": b.traditional_max_s,
                "static_runs": [
                    {"law": law, "starts": n, "pipelines": list(p)} for law, n, p in b.static_runs
                ],
                "traditional_laws": list(b.traditional_laws),
                "moving_laws": list(b.moving_laws),
            },
            "laws": {k: {"title": v.title, "overrides": dict(v.overrides)} for k, v in LAWS.items()},
            "pipelines": {k: {"title": v.title, "camera": v.camera} for k, v in PIPELINES.items()},
        },
        "starts": [list(s) for s in plan.starts],
        "rejected_starts": [{"offset": list(o), "why": why} for o, why in plan.rejected],
        "runs": [dict(r) for r in records],
        "comparison": comparison(records),
        "beyond": beyond(records),
        "check": check(records),
        "plots": list(plots),
        "machine": dict(machine),
        "timing": {"wall_s": round(wall_s, 1), "cpu_s": round(cpu_s, 1)},
    }


def deterministic(doc: Any) -> Any:
    """``doc`` without the keys of :data:`NON_DETERMINISTIC` (at any depth)."""
    if isinstance(doc, Mapping):
        return {k: deterministic(v) for k, v in doc.items() if k not in NON_DETERMINISTIC}
    if isinstance(doc, list | tuple):
        return [deterministic(v) for v in doc]
    return doc


def _md_escape(text: str) -> str:
    return str(text).replace("|", "\\|")


def comparison_table(doc: Mapping[str, Any]) -> list[str]:
    """The markdown table of ``doc["comparison"]``: figure, quantity, paper, ours per law."""
    laws = laws_of(doc["runs"])
    head = "| Fig. | quantity | paper | " + " | ".join(f"ours, {law} law" for law in laws) + " |"
    sep = "|---|---|---|" + "---|" * len(laws)
    lines = [head, sep]
    for row in doc["comparison"]:
        cells = [row["ours"].get(law, {}).get("text", "not run") for law in laws]
        lines.append(
            f"| {row['figure']} | {_md_escape(row['quantity'])} | {_md_escape(row['paper'])} | "
            + " | ".join(_md_escape(c) for c in cells)
            + " |"
        )
    return lines


def beyond_table(doc: Mapping[str, Any]) -> list[str]:
    """Markdown: per static start, each law's time / iterations and the time-optimal bound."""
    laws = laws_of(doc["runs"])
    head = (
        "| pipeline | position | "
        + " | ".join(f"{law}: s (iterations), ratio" for law in laws)
        + " | time-optimal bound: s (iterations) |"
    )
    lines = [head, "|---|---|" + "---|" * len(laws) + "---|"]
    for row in doc["beyond"]:
        cells = []
        for law in laws:
            d = row["laws"].get(law)
            if d is None:
                cells.append("not run")
            elif d["time_s"] is None:
                cells.append("not converged")
            else:
                mark = "" if d["converged"] else " (true error beyond tolerance)"
                ratio = "-" if d["ratio"] is None else f"{d['ratio']:.2f}"
                cells.append(f"{d['time_s']:.2f} ({d['iterations']}), {ratio}{mark}")
        b = row.get("bound_s")
        bound = "-" if b is None else f"{b:.2f} ({row.get('bound_iterations')})"
        lines.append(f"| {row['pipeline']} | {row['start'] + 1} | " + " | ".join(cells) + f" | {bound} |")
    return lines


def runs_table(doc: Mapping[str, Any]) -> list[str]:
    """Markdown: every run (case, declared convergence, true error, expected, perception cost)."""
    lines = [
        "| case | figures | outcome | declared at: iteration (s) | true error at convergence | "
        "expected to converge | perception CPU ms (median) | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["runs"]:
        c = r["convergence"]
        te = c["true_error_at_convergence"]
        at = "-" if not c["declared"] else f"{c['iterations']} ({c['time_s']:.2f})"
        true = "-" if not te else f"{te['t_mm']:.3f} mm / {te['r_deg']:.3f}°"
        cpu = r["timing"]["perception_cpu_ms"]["median"]
        outcome = f"error: {r['error']}" if r.get("error") else c["outcome"]
        lines.append(
            f"| {r['case']} | {', '.join(r['figures']) or '-'} | {_md_escape(outcome)} | {at} | {true} | "
            f"{'yes' if r['expect_converged'] else 'no'} | {'-' if cpu is None else f'{cpu:.1f}'} | "
            f"{r['timing']['wall_s']:.0f} |"
        )
    return lines


def _law_line(doc: Mapping[str, Any], law: str, pipeline: str) -> dict[str, Any]:
    recs = select(doc["runs"], pipeline, law, "static")
    return group(recs) if recs else {}


def _when(r: Record) -> str:
    """``"converged at 2.40 s"`` / ``"declared at ... (true error beyond)"`` / ``"not converged in 10 s"``."""
    c = r["convergence"]
    if not c["declared"]:
        return f"not converged in {r['max_time_s']:g} s"
    if c["converged"]:
        return f"converged at {c['time_s']:.2f} s"
    return f"declared at {c['time_s']:.2f} s, true error beyond the tolerance"


def discussion(doc: Mapping[str, Any]) -> list[str]:
    """Where ours differ from the paper and why, with this run's numbers."""
    s = doc["settings"]
    runs = doc["runs"]
    fps = s["frame_rate_hz"]
    lam = s["classic_gain_1_s"]
    tol = s["tolerance"]
    t_model = math.log(150 / tol["t_mm"]) / lam
    cl_r = _law_line(doc, "classic", "rgbd")
    measured = ""
    if cl_r and cl_r["iterations"]["n"]:
        measured = f" (measured with the classic law: {_range(cl_r['iterations'])} iterations, RGB-D)"
    lines = [
        "### Where ours differ, and why",
        "",
        f"* **An iteration is one camera frame at {fps:g} Hz.** Our loop runs perception on every frame "
        f"of the simulated camera with a fixed {1e3 * s['vision_latency_s']:.0f} ms latency on the "
        "lockstep clock, so the iteration count is the time to converge × the frame rate, and the "
        "time is set by the gain: a constant gain λ shrinks the error as exp(−λt), so from about "
        f"15 cm to {tol['t_mm']:g} mm takes ln(e₀/tol)/λ ≈ {t_model:.0f} s at λ = {lam:g} 1/s, "
        f"≈ {fps * t_model:.0f} iterations{measured}. The paper gives neither its gain nor its "
        "frame rate, so its iteration counts are not a property of the pipeline alone; the agreement "
        "of the classic law's count with the paper's 350-400 says that the paper's loop behaves "
        "like a constant gain of about this size at about this rate, not that the pipelines match.",
    ]
    de_r, de_p = _law_line(doc, "default", "rgbd"), _law_line(doc, "default", "planar")
    pairs = [(law, _law_line(doc, law, "rgbd"), _law_line(doc, law, "planar")) for law in laws_of(runs)]
    pairs = [(law, r, p) for law, r, p in pairs if r and p and r["iterations"]["n"] and p["iterations"]["n"]]
    if pairs:
        its = "; ".join(
            f"{law} law: RGB-D {_range(r['iterations'])}, planar {_range(p['iterations'])} "
            f"(ratio of medians {p['iterations']['median'] / r['iterations']['median']:.2f})"
            for law, r, p in pairs
        )
        err = "; ".join(
            f"{law} law: RGB-D {_range(r['true_error_at_convergence_mm'], 'mm', 3)} "
            f"({r['true_within_tolerance']}/{r['runs']} in tolerance), planar "
            f"{_range(p['true_error_at_convergence_mm'], 'mm', 3)} "
            f"({p['true_within_tolerance']}/{p['runs']})"
            for law, r, p in pairs
        )
        lines.append(
            f"* **Planar vs RGB-D (Figs. 10-11).** Iterations to converge -- {its}; the paper's "
            "~600 vs 350-400 is a ratio of about 1.6. In the sim both cameras deliver frames at the "
            "same rate and both pipelines process every frame, so the paper's explanation of its gap, "
            "the RGB-D pipeline's shorter servo cycle, cannot appear here; what remains is the "
            "estimate's quality. True error at the frame that declared convergence -- "
            f"{err}. The planar pipeline takes depth from the block's apparent size and its estimate "
            "is noisier (the arm follows that noise, so the true error of the declaring frame can "
            "land just outside the tolerance), and it cannot see small tilts of the block's top "
            "face: every run here uses the level-support prior (`target.rests_level`; the sim's table "
            "and AGV deck are level), without which the planar camera settles tilted by the angle it "
            "cannot see (about 1 mm of true error)."
        )
    if de_r:
        planar = f" and {_range(de_p['iterations'])} (planar)" if de_p else ""
        lines.append(
            f"* **The default law** converges in {_range(de_r['iterations'])} iterations (RGB-D){planar}: "
            "the adaptive gain is high near the goal and the predictive update acts on the arm's own "
            "kinematics between frames, so convergence takes a few seconds instead of ten or more. "
            "Its time is "
            f"{_range(de_r['ratio_to_time_optimal'], '', 2)}× the time-optimal bound (RGB-D)"
            + (f", the classic law's {_range(cl_r['ratio_to_time_optimal'], '', 2)}×" if cl_r else "")
            + ". The bound is the fastest jerk-limited rest-to-rest joint motion from the start to "
            "the final joints under the smoother's limits; it ignores the camera-twist caps "
            "(`servo.mapping.v_max` / `omega_max`) and that a servo only learns where the goal is "
            "from the images, and the last millimetres of an exponential approach take most of "
            "the time."
        )
    trad = select(runs, "traditional", target="static")
    prop = select(runs, "rgbd", target="static", start=0)
    if trad and prop:
        tc = group(trad)["timing"]["perception_cpu_ms"]["median"]
        pc = group(prop)["timing"]["perception_cpu_ms"]["median"]
        lost = [float(r["lost_fraction"]) for r in trad if r.get("lost_fraction") is not None]
        ratio = "" if not tc or not pc else f" ({tc / pc:.0f}× our RGB-D pipeline's {pc:.0f} ms)"
        outcome = "; ".join(f"{r['law']} law: {_when(r)}" for r in trad)
        lines.append(
            f"* **Traditional vs proposed (Figs. 12-13).** Our traditional baseline (Open3D FPFH + "
            f"RANSAC + ICP with the project's block check) costs {tc:.0f} ms of CPU per frame{ratio}; "
            "the paper reports ~55 vs ~30 ms on an i7-8700. The lockstep clock processes every frame "
            "whatever it costs, so here the cost does not change the iteration count; on hardware a "
            "pipeline slower than the 33 ms frame interval processes every second or later frame, "
            "and each iteration takes longer, as in the paper. What stops our traditional run is "
            "accuracy: its poses fail the block check (silhouette, fit) in up to "
            + (f"{100 * max(lost):.0f} %" if lost else "many")
            + f" of the frames, where the loop holds the arm ({outcome}). Its runs are shorter "
            "than the paper's 500-600 iterations because each of its frames costs about half a "
            "second of CPU here."
        )
    mov_cl = select(runs, law="classic", target="moving")
    mov_de = select(runs, law="default", target="moving")
    if mov_cl:
        lag = 1e3 * s["moving_speed_m_s"] / lam
        outcome = "; ".join(
            f"{'planar' if r['pipeline'] == 'planar' else 'RGB-D'}: {_when(r)}" for r in mov_cl
        )
        lines.append(
            f"* **Moving target, classic law (Fig. 14b, d).** A constant gain without feed-forward lags "
            f"an AGV at {s['moving_speed_m_s']:g} m/s by v/λ ≈ {lag:.0f} mm with either camera ({outcome}): "
            "this is the paper's planar result (Fig. 14b), and here the RGB-D camera fails the same "
            "way; the paper's RGB-D convergence within 2.5-6 s needs a faster loop, feed-forward or "
            "a target that slows down."
        )
    if mov_de:
        outcome = "; ".join(
            f"{'planar' if r['pipeline'] == 'planar' else 'RGB-D'}: {_when(r)}" for r in mov_de
        )
        frac = [
            f"{'planar' if r['pipeline'] == 'planar' else 'RGB-D'} "
            f"{100 * r['tracking']['true_within_tolerance_fraction']:.0f} %"
            for r in mov_de
            if (r.get("tracking") or {}).get("true_within_tolerance_fraction") is not None
        ]
        after = (
            f"; afterwards the true error is within the tolerance in {', '.join(frac)} of the frames"
            if frac
            else ""
        )
        planar_moving = [r for r in mov_de if r["pipeline"] == "planar"]
        if planar_moving and planar_moving[0]["convergence"]["converged"]:
            vs_paper = (
                "The planar camera converges on the moving target too, unlike the paper's (Fig. 14b), "
                "which failed because its iteration period was long: here both cameras iterate at the "
                "frame rate and the feed-forward removes the lag."
            )
        elif planar_moving:
            vs_paper = "As in the paper (Fig. 14b), the planar camera does not converge on the moving target."
        else:
            vs_paper = ""
        lines.append(
            "* **Moving target, default law (Fig. 14b, d).** The target filter estimates the block's "
            f"velocity and the law feeds it forward ({outcome}{after}). {vs_paper} The AGV shuttles "
            "back and forth along its path with smooth turnarounds, where the estimated velocity lags "
            "the real one and the error briefly leaves the tolerance (the `unconverged` events in the "
            "runs' logs)."
        )
    lines += [
        "* **The images are rendered, not the paper's.** MuJoCo renders the block, the table and the "
        "distractors with the sim's SR300-like depth noise (0.5 mm + 2.5 mm·z², 1/8 mm steps, edge "
        "dropouts) and colour noise; the real SR300's artefacts, the lab's lighting and the paper's "
        "block are not reproduced, and the true error is the simulator's ground truth, which the "
        "paper did not have.",
        "* **Machine.** The paper used an i7-8700 under a PREEMPT_RT kernel; the CPU times here are "
        "this machine's (below), measured per `estimate()` call with the process CPU clock, so other "
        "load on the machine does not inflate them; the wall times do include it.",
    ]
    return lines


def render_markdown(doc: Mapping[str, Any]) -> str:
    """``report.md``: settings, the comparison table, beyond the paper, every run, the check,
    the discussion and the machine."""
    s = doc["settings"]
    m = doc.get("machine") or {}
    t = doc.get("timing") or {}
    chk = doc["check"]
    laws = laws_of(doc["runs"])
    mode = "quick" if doc["quick"] else "full"
    lines = [
        f"# Paper §4 re-run in simulation ({mode} run, seed {doc['seed']})",
        "",
        f"Config `{doc['config']}`; {len(doc['runs'])} lockstep MuJoCo runs; "
        f"camera {s['frame_rate_hz']:g} Hz; "
        f"convergence tolerance {s['tolerance']['t_mm']:g} mm / {s['tolerance']['r_deg']:g}° "
        "(`servo.convergence`).",
        "",
        "Every run: "
        + ", ".join(f"`{k}: {json.dumps(v)}`" for k, v in s.get("overrides", {}).items())
        + " (the sim's table and AGV deck are level).",
        "",
        "Laws:",
        "",
    ]
    lines += [f"* **{law}**: {s['laws'][law]['title']}" for law in laws]
    lines += [
        "",
        "An *iteration* is one vision iteration of the loop (a row of the run log). *Declared* = the "
        "run's own convergence monitor on the estimate; *true* = the simulator's error of the frame "
        "that declared it, within the same tolerance. A case **converged** when both hold.",
        "",
        f"Starts: {len(doc['starts'])} seeded camera offsets from the desired pose, 10-20 cm / 10-30° "
        "(tx ty tz m, rx ry rz deg):",
        "",
    ]
    lines += [f"{k + 1}. `{' '.join(f'{v:g}' for v in st)}`" for k, st in enumerate(doc["starts"])]
    rejected = doc.get("rejected_starts") or []
    if rejected:
        lines += [
            "",
            f"{len(rejected)} draw(s) in view were not used (a start must be reachable, and every "
            "pipeline that runs from it must find the block in its first frames there):",
            "",
        ]
        lines += [f"* `{' '.join(f'{v:g}' for v in r['offset'])}`: {_md_escape(r['why'])}" for r in rejected]
    lines += ["", "## Ours beside the paper", ""]
    lines += comparison_table(doc)
    lines += [
        "",
        "Iterations: median [min-max] over the runs that declared convergence. Time per iteration: "
        "CPU time of the pipeline's `estimate()` per frame (median; the run log's wall `processing` "
        "in brackets).",
        "",
        "## Beyond the paper: classic vs default law vs the time-optimal bound",
        "",
    ]
    lines += beyond_table(doc)
    lines += [
        "",
        "Ratio = time to converge / time-optimal bound (ruckig, rest to rest from the start to the "
        "final joints under the smoother's limits; `servo_app.control.time_optimal`).",
        "",
        "## Every run",
        "",
    ]
    lines += runs_table(doc)
    lines += ["", "## Check", ""]
    if chk["ok"]:
        lines.append("Every case expected to converge converged (declared and true error in tolerance).")
    else:
        lines.append("**Not converged (expected to):**")
        lines += [f"* `{f['case']}`: {f['why']}" for f in chk["failed"]]
    for u in chk["unexpected"]:
        lines.append(f"* unexpected: `{u['case']}` {u['why']}")
    expected_not = [r for r in doc["runs"] if not r["expect_converged"]]
    if expected_not:
        lines += ["", "Cases not expected to converge:"]
        lines += [f"* `{r['case']}`: {r['expectation']}" for r in expected_not]
    lines += [""]
    lines += discussion(doc)
    lines += [
        "",
        "## Machine and cost",
        "",
        f"* CPU: {m.get('cpu_model', '?')}, {m.get('cores', '?')} cores ({m.get('cores_usable', '?')} usable "
        f"by this process); Python {m.get('python', '?')}; {m.get('platform', '?')}",
        f"* load average at the end: {m.get('load_average')}",
        f"* wall time {t.get('wall_s', 0):.0f} s ({t.get('wall_s', 0) / 60:.1f} min), CPU time "
        f"{t.get('cpu_s', 0):.0f} s ({t.get('cpu_s', 0) / 60:.1f} min)"
        + (
            f"; wall / CPU = {t['wall_s'] / t['cpu_s']:.1f}: the rest is other processes on the same core"
            if t.get("cpu_s")
            else ""
        ),
        "* costliest runs (CPU s): "
        + ", ".join(
            f"`{r['case']}` {r['timing']['cpu_s']:.0f}"
            for r in sorted(doc["runs"], key=lambda r: -r["timing"]["cpu_s"])[:4]
        ),
        "",
        "## Figures",
        "",
    ]
    lines += [f"* `{Path(p).name}`" for p in doc.get("plots", [])]
    return "\n".join(lines) + "\n"


def write(doc: Mapping[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """Write ``results.json`` and ``report.md`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    j = out_dir / "results.json"
    j.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    md = out_dir / "report.md"
    md.write_text(render_markdown(doc))
    return j, md
