"""Run record: CSV rows flushed as written, events, summary JSON, plots."""

from __future__ import annotations

import csv
import errno
import json
import os

import numpy as np
import pytest

from servo_app.loop.runlog import COLUMNS, VEL, VEL_CAPPED, LineFile, RunLog, make_run_dir, plot_overlay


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


class FailAfter:
    """A record file's OS file that accepts ``n`` writes, then stores half of the next one and fails."""

    def __init__(self, real, n: int, err: int = errno.ENOSPC) -> None:
        self.real, self.n, self.err = real, n, err

    def write(self, data):
        if self.n <= 0:
            self.real.write(bytes(data[: len(data) // 2]))
            raise OSError(self.err, os.strerror(self.err))
        self.n -= 1
        return self.real.write(data)

    def truncate(self, size):
        return self.real.truncate(size)

    def fileno(self):
        return self.real.fileno()

    def close(self):
        self.real.close()


def test_a_failed_write_leaves_whole_rows_and_is_reported_once(tmp_path):
    log = RunLog(tmp_path / "run")
    add_rows(log, 3)
    log.csv_file.fh = FailAfter(log.csv_file.fh, 2)
    add_rows(log, 6)  # rows 3, 4 written; row 5 fails half-way; 6.. are kept in memory only
    assert len(log.rows) == 9 and log.csv_rows == 5
    with open(tmp_path / "run" / "iterations.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3, 4]
    assert all(None not in r.values() for r in rows)
    assert (tmp_path / "run" / "iterations.csv").read_bytes().endswith(b"\r\n")
    assert log.new_errors() == [f"iterations.csv: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"]
    assert log.new_errors() == []  # reported once
    log.event(0.5, "stop", "still written: only the CSV failed")
    log.close()
    assert json.loads((tmp_path / "run" / "events.jsonl").read_text())["kind"] == "stop"
    assert log.write_errors == [f"iterations.csv: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"]


def test_the_capped_twist_is_logged_beside_the_raw_one(tmp_path):
    log = RunLog(tmp_path)
    raw = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.1])
    log.iteration(
        t=0.0,
        frame=0,
        status="ok",
        state="tracking",
        e=None,
        v_c=raw,
        v_c_capped=raw * 0.5,
        q=np.zeros(7),
        dq=np.zeros(7),
        latency=0.0,
        processing=0.0,
    )
    log.close()
    with open(tmp_path / "iterations.csv", newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert [float(row[k]) for k in VEL] == raw.tolist()
    assert [float(row[k]) for k in VEL_CAPPED] == (raw * 0.5).tolist()
    assert VEL_CAPPED == ("v_cap_x", "v_cap_y", "v_cap_z", "w_cap_x", "w_cap_y", "w_cap_z")


def test_summary_write_failure_leaves_no_temporary_file(tmp_path, monkeypatch):
    log = RunLog(tmp_path)
    assert log.write_summary({"a": 1}) == tmp_path / "summary.json"

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    assert log.write_summary({"a": 2}) is None
    assert json.loads((tmp_path / "summary.json").read_text()) == {"a": 1}  # the old one, whole
    assert not list(tmp_path.glob("*.tmp"))
    assert log.new_errors() == [f"summary.json: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"]
    log.close()


def test_an_interrupted_plot_leaves_neither_a_partial_png_nor_a_temporary_file(tmp_path, monkeypatch):
    import matplotlib.figure

    log = RunLog(tmp_path)
    add_rows(log, 5)

    def interrupted(self, fh, **kwargs):
        fh.write(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted)
    with pytest.raises(KeyboardInterrupt):
        log.plot()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["events.jsonl", "iterations.csv"]
    log.close()


def test_a_log_that_cannot_be_created_leaves_nothing_behind(tmp_path, monkeypatch):
    def no_space(self, line):
        self.error = "iterations.csv: [Errno 28] No space left on device"
        return False

    monkeypatch.setattr(LineFile, "write", no_space)
    with pytest.raises(OSError, match="header"):
        RunLog(tmp_path / "run")
    assert list((tmp_path / "run").iterdir()) == []
