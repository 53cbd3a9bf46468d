"""Run record: CSV rows flushed as written, events, summary JSON, plots."""

from __future__ import annotations

import csv
import json

import numpy as np

from servo_app.loop.runlog import COLUMNS, RunLog, make_run_dir, plot_overlay


def add_rows(log: RunLog, n: int) -> None:
    for k in range(n):
        e = np.array([0.01, -0.02, 0.005, 0.01, 0.0, -0.02]) * np.exp(-k / 10)
        log.iteration(
            t=k / 30,
            frame=k,
            status="ok",
            state="tracking",
            e=e,
            v_c=-e,
            q=np.zeros(7),
            dq=np.full(7, 0.1),
            latency=0.03,
            processing=0.02,
            true_error=(1e-3, 2e-3),
            raw_error=(1.1e-3, 2.1e-3),
        )


def test_rows_are_on_disk_before_close(tmp_path):
    log = RunLog(tmp_path / "run")
    add_rows(log, 5)
    log.event(0.1, "stop", "lost: scripted")
    # read while still open: an interrupted run keeps what it recorded
    with open(tmp_path / "run" / "iterations.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5 and tuple(rows[0]) == COLUMNS
    assert abs(float(rows[4]["e_t"]) - log.rows[4]["e_t"]) < 1e-9
    assert rows[0]["true_e_t"] == "0.001" and rows[0]["dq7"] == "0.1"
    ev = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert ev == [{"t": 0.1, "kind": "stop", "detail": "lost: scripted"}]
    log.close()
    log.close()  # idempotent


def test_summary_and_plots(tmp_path):
    log = RunLog(tmp_path)
    add_rows(log, 40)
    log.iteration(
        t=1.4,
        frame=40,
        status="lost",
        state="stopping:lost",
        e=None,
        v_c=np.zeros(6),
        q=np.zeros(7),
        dq=np.zeros(7),
        latency=0.03,
        processing=0.01,
        reason="empty_mask",
    )
    p = log.write_summary({"iterations": 41, "q": np.arange(3.0), "converged": np.bool_(True)})
    assert json.loads(p.read_text()) == {"iterations": 41, "q": [0.0, 1.0, 2.0], "converged": True}
    paths = log.plot("test")
    assert [x.name for x in paths] == ["error.png", "velocity.png"]
    assert all(x.stat().st_size > 5000 and x.read_bytes()[:4] == b"\x89PNG" for x in paths)
    (ov,) = plot_overlay([("a", log.rows), ("b", log.rows[:20])], tmp_path / "bench")
    assert ov.read_bytes()[:4] == b"\x89PNG"
    log.close()


def test_memory_only_log_and_fresh_run_dirs(tmp_path):
    log = RunLog(None)
    add_rows(log, 3)
    assert len(log.rows) == 3 and log.write_summary({}) is None and log.plot() == []
    a, b = make_run_dir(tmp_path, "x"), make_run_dir(tmp_path, "x")
    assert a != b and a.is_dir() and b.is_dir()
