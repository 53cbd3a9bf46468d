"""Servo loop against the MuJoCo world (lockstep): a few seconds of sim time each (marked slow)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from servo_app.config import apply_overrides
from servo_app.control import check_stream
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession
from tests.fakes.configs import sim_config

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.slow

FAST = {"servo.pbvs.gain": 12.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}


def run_sim(overrides=None, **options):
    cfg = apply_overrides(sim_config(), {**FAST, **(overrides or {})})
    opts = {"write_log": False, "max_time_s": 3.0, **options}
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, RunOptions(**opts))
        summary = run_lockstep(session)
        robot_error = dev.robot.error()
    samples = session.stream()
    assert check_stream(samples, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []
    assert robot_error is None  # the simulated Panda accepted every sample (its libfranka-style checks)
    return session, summary


def test_truth_estimator_converges_from_the_default_offset():
    _, s = run_sim(estimator="truth")
    assert s["converged"], s["terminal"]
    te = s["final_true_error"]
    assert te["t_mm"] <= 0.5 and te["r_deg"] <= 0.5
    assert s["time_to_converge_s"] < 1.5


def test_rgbd_pipeline_closes_the_loop():
    _, s = run_sim(offset=(0.03, -0.02, -0.04, -3.0, 4.0, 8.0))
    assert s["converged"], (s["terminal"], s["final_error"])
    assert s["fused"] >= 0.9 * s["iterations"]
    te = s["final_true_error"]  # the estimator's own bias remains (about a millimetre)
    assert te["t_mm"] < 3.0 and te["r_deg"] < 0.5


def test_moving_target_feed_forward_in_the_sim():
    session, s = run_sim(
        {"sim.agv.start": [0.62, 0.0, math.pi]},
        estimator="truth",
        offset=(0.0,) * 6,
        target="moving",
        target_start_s=0.2,
        max_time_s=2.5,
    )
    rows = [r for r in session.log.rows if r["t"] >= 1.5]
    err = np.mean([r["true_e_t"] for r in rows])
    assert err < 5e-3, err
    assert s["terminal"] == "max_time"


def test_a_log_write_error_in_the_sim_is_a_jerk_limited_stop_the_simulated_panda_accepts(tmp_path):
    """The MuJoCo Panda checks every sample like libfranka: the stop after a full disk passes them."""
    import csv
    import errno

    from servo_app.loop.runlog import COLUMNS

    def fill_the_disk(session, t):
        lf = session.log.csv_file
        if t >= 0.3 and lf.fh is not None and lf.error is None:
            lf._fail(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))

    cfg = apply_overrides(sim_config(), FAST)
    opts = RunOptions(estimator="truth", log_dir=tmp_path / "run", plots=False, max_time_s=3.0)
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, opts, warn=lambda m: None)
        s = run_lockstep(session, hooks=[fill_the_disk])
        robot_error = dev.robot.error()
    samples = session.stream()
    assert s["end_reason"] == "log_write_error" and robot_error is None
    assert check_stream(samples, session.smoother.limits, session.smoother.dt, q0=session.q_start) == []
    k = round(1000 * next(x["t"] for x in s["stops"] if x["kind"] == "terminal"))
    assert np.abs(samples[k]).max() > 1e-3 and np.all(samples[-1] == 0.0)
    with open(tmp_path / "run" / "iterations.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert tuple(reader.fieldnames) == COLUMNS and len(rows) == s["log"]["csv_rows"] > 0
    assert (tmp_path / "run" / "summary.json").is_file()
