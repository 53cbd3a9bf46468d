"""The fault matrix: every fault the servo loop must survive, one parametrised test.

Each case runs the lockstep driver on the mock backends (deterministic sim
clock; the perception-process case spawns a real child process and kills it)
with the run record written to disk, injects one fault while the arm is moving,
and asserts the same four things:

1. the run ends with the case's end reason (and the fault is named in the record);
2. the commanded stream decelerates to rest on the smoother's jerk-limited
   profile after the first stop -- it was moving, it reaches exactly zero, it
   never speeds up by more than the jerk limit allows -- and the arm executed
   exactly that stream (nothing else, e.g. an instant hold, was sent); for a
   robot error the arm refuses commands and its own reflex stops it, so the
   stream up to the error is checked instead;
3. 0 limit violations on every 1 ms sample (check_stream) and in the summary;
4. a complete record: ``iterations.csv`` parses into whole rows numbered 0..n-1
   with every column, ``events.jsonl`` parses line by line, ``summary.json``
   parses and agrees with the returned summary, and no temporary file is left.

No wall-clock rate is asserted anywhere: faults are injected at sim times, the
perception process is waited for by its exit, not by a delay.
"""

from __future__ import annotations

import csv
import errno
import functools
import json
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.transforms import make_T
from servo_app.config import parse_config
from servo_app.control import PandaKinematics, check_stream
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.realtime import ProcessEstimator
from servo_app.loop.runlog import COLUMNS
from servo_app.loop.scene import make_scene
from servo_app.loop.session import RunOptions, ServoSession
from servo_app.loop.signals import PLEASE_WAIT, StopFlag, handle_signals
from servo_app.loop.truth_estimator import ScriptedEstimator, TruthEstimator
from servo_app.loop.wiring import hand_eye
from tests.fakes.configs import FixedPoseEstimator, mock_config_data, with_updates

OFFSET = (0.03, -0.02, -0.04, 3.0, -4.0, 8.0)
FAST = {"servo.pbvs.gain": 6.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}
#: Sim time (s) at which faults are injected: the arm is well into its approach by then.
T_FAULT = 0.3
#: A jerk-limited stop may keep speeding up for a moment (acceleration ramps down at the jerk limit).
OVERSHOOT_RAD_S = 0.02


def full_disk_after_half(real: Any) -> Any:
    """A stand-in for a record file's OS file: the next write stores half its bytes, then ENOSPC."""

    class FullDisk:
        def write(self, data: Any) -> int:
            real.write(bytes(data[: len(data) // 2]))  # cut mid-row, as a filling disk does
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def truncate(self, size: int) -> int:
            return real.truncate(size)

        def fileno(self) -> int:
            return real.fileno()

        def close(self) -> None:
            real.close()

    return FullDisk()


# -- injections (hooks called every tick with (session, t - t0)) ----------------------------------
def at(t_fault: float, action: Callable[[ServoSession], None]) -> Callable[[ServoSession, float], None]:
    """A hook that runs ``action(session)`` once, on the first tick at or after ``t_fault`` (s)."""
    done = []

    def hook(session: ServoSession, t: float) -> None:
        if t >= t_fault and not done:
            done.append(t)
            action(session)

    return hook


def disconnect_camera(session: ServoSession) -> None:
    session.devices.camera.faults.disconnect()


def fill_the_disk(session: ServoSession) -> None:
    lf = session.log.csv_file
    assert lf is not None and lf.fh is not None
    lf.fh = full_disk_after_half(lf.fh)


def send(signum: int) -> Callable[[ServoSession], None]:
    return lambda session: os.kill(os.getpid(), signum)


def raise_in_the_loop(session: ServoSession) -> None:
    raise RuntimeError("injected failure in a loop stage")


def kill_perception(session: ServoSession) -> None:
    """SIGKILL the perception process and wait until it is gone."""
    est = session.estimator
    assert isinstance(est, ProcessEstimator) and est.alive
    os.kill(est.pid, signal.SIGKILL)
    est._proc.join(30.0)
    assert not est.alive


# -- the matrix ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Fault:
    """One row of the matrix: how to inject the fault and what the run must end with."""

    name: str
    end_reason: str
    inject: tuple[tuple[float, Callable[[ServoSession], None]], ...] = ()  # (sim time s, action)
    updates: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    wrap: Callable[[Any], Any] | None = None
    signals: bool = False
    named_in_stops: str = ""  # a prefix of the first stop's reason (what the record says)
    reflex: bool = False  # the arm refuses commands: its own reflex stops it
    process: bool = False  # perception in a child process (fixed pose: the arm keeps moving)


MOCK_AGV = {"backend": "mock", "params": {}}
ALL = [
    Fault(
        "camera disconnected for good",
        "camera_lost",
        inject=((T_FAULT, disconnect_camera),),
        named_in_stops="camera",
    ),
    Fault(
        "camera frames stop (no error)",
        "camera_lost",
        updates={"camera.params.faults": {"drop_frames": list(range(9, 400))}},
        named_in_stops="stale",
    ),
    Fault(
        "camera disconnected for 0.3 s",
        "converged",
        inject=((T_FAULT, disconnect_camera), (0.6, lambda s: s.devices.camera.faults.reconnect())),
        named_in_stops="camera",
    ),
    Fault(
        "robot error",
        "robot_error",
        updates={"robot.params.faults": {"errors": [{"name": "cartesian_reflex", "at_command": 300}]}},
        reflex=True,
    ),
    Fault(
        "AGV link loss",
        "converged",
        updates={"agv": {**MOCK_AGV, "params": {"faults": {"link_loss": [{"start": T_FAULT, "end": 0.7}]}}}},
        named_in_stops="agv_link",
    ),
    Fault(
        "AGV fault",
        "converged",
        updates={
            "agv": {
                **MOCK_AGV,
                "params": {"faults": {"status_faults": [{"name": "motor", "start": T_FAULT, "end": 0.7}]}},
            }
        },
        named_in_stops="agv_fault",
    ),
    Fault("SIGINT", "signal", inject=((T_FAULT, send(signal.SIGINT)),), signals=True),
    Fault("SIGTERM", "signal", inject=((T_FAULT, send(signal.SIGTERM)),), signals=True),
    Fault(
        "double SIGINT",
        "signal",
        inject=((T_FAULT, send(signal.SIGINT)), (T_FAULT + 0.01, send(signal.SIGINT))),
        signals=True,
    ),
    Fault(
        "log write error (ENOSPC mid-row)",
        "log_write_error",
        inject=((T_FAULT, fill_the_disk),),
    ),
    Fault(
        "perception exception",
        "converged",
        wrap=lambda est: ScriptedEstimator(est, raise_at=range(9, 16)),
        named_in_stops="lost",
    ),
    Fault("exception in a loop stage", "internal_error", inject=((T_FAULT, raise_in_the_loop),)),
    Fault(
        "perception process killed, more often than restarts allowed",
        "perception_failed",
        inject=((T_FAULT, kill_perception), (0.6, kill_perception)),
        options={"perception_restarts": 1, "feed_forward": False},
        process=True,
    ),
]
#: The matrix (the runs that spawn a perception process are slow).
FAULTS = [pytest.param(f, id=f.name, marks=[pytest.mark.slow] if f.process else []) for f in ALL]


def fault(name: str) -> Fault:
    return next(f for f in ALL if f.name == name)


@dataclass
class Outcome:
    session: ServoSession
    summary: dict[str, Any]
    executed: np.ndarray
    robot_error: str | None
    run_dir: Path
    warnings: list[str]


def run_with_fault(fault: Fault, run_dir: Path) -> Outcome:
    """One lockstep run on the mock backends with ``fault`` injected; the record goes to ``run_dir``."""
    cfg = parse_config(with_updates(mock_config_data(), {**FAST, **fault.updates}), "<fault matrix>")
    opts: dict[str, Any] = {
        "write_log": True,
        "log_dir": run_dir,
        "plots": False,
        "offset": OFFSET,
        "max_time_s": 3.0,
        **fault.options,
    }
    warnings: list[str] = []
    flag = StopFlag()
    hooks = [at(t, action) for t, action in fault.inject]
    with open_devices(cfg) as dev:
        scene = make_scene(dev, PandaKinematics(), hand_eye(cfg))
        if fault.process:
            T = cfg.servo.T_cdes_object @ make_T(np.eye(3), [0.01, 0.0, 0.0])
            est: Any = ProcessEstimator(functools.partial(FixedPoseEstimator, T))
        else:
            opts["estimator"] = "truth"
            est = TruthEstimator(scene.truth)
        est = fault.wrap(est) if fault.wrap is not None else est
        try:
            session = ServoSession(
                cfg, dev, RunOptions(**opts), estimator=est, scene=scene, warn=warnings.append
            )
            if fault.signals:
                with handle_signals(flag):
                    summary = run_lockstep(session, hooks=hooks, stop_flag=flag)
            else:
                summary = run_lockstep(session, hooks=hooks, stop_flag=flag)
        finally:
            if isinstance(est, ProcessEstimator):
                est.close()
        history = dev.robot.history()
        executed = history.dq[history.kind == "command"]
        robot_error = dev.robot.error()
    return Outcome(session, summary, executed, robot_error, run_dir, warnings)


# -- the checks ----------------------------------------------------------------------------------
def first_stop(summary: dict[str, Any]) -> dict[str, Any]:
    stops = [s for s in summary["stops"] if s["kind"] in ("stop", "terminal")]
    assert stops, summary["stops"]
    return stops[0]


def assert_jerk_limited_stop(o: Outcome) -> None:
    """From the first stop on, the commanded stream decelerates to exactly zero (see module docstring)."""
    samples = o.session.stream()
    k = round(1000 * first_stop(o.summary)["t"])
    speed = np.abs(samples).max(axis=1)
    assert speed[k] > 1e-3, "the fault must hit a moving arm"
    at_rest = np.flatnonzero(speed[k:] == 0.0)
    assert at_rest.size, "never came to rest"
    rest = k + int(at_rest[0])
    assert rest - k < 1000  # within 1 s of sim time
    assert speed[k:rest].max() <= speed[k] + OVERSHOOT_RAD_S  # a deceleration, not a push
    assert np.all(samples[-1] == 0.0)  # the run ended at rest


def assert_stream_within_limits(o: Outcome) -> None:
    s, samples = o.session, o.session.stream()
    assert check_stream(samples, s.smoother.limits, s.smoother.dt, q0=s.q_start) == []
    assert o.summary["stream"]["limit_violations"] == 0
    np.testing.assert_array_equal(o.executed, samples[: len(o.executed)])  # nothing else was sent
    assert len(o.executed) == len(samples)  # a refused sample is not in the stream


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    assert path.read_bytes().endswith(b"\r\n"), "the CSV ends in a whole row"
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == COLUMNS
        rows = list(reader)
    for r in rows:
        assert None not in r and None not in r.values(), f"a partial row: {r}"
    assert [int(r["iteration"]) for r in rows] == list(range(len(rows)))
    return rows


def assert_complete_record(o: Outcome) -> None:
    d = o.run_dir
    assert not list(d.glob("*.tmp")) and not list(d.glob(".*.tmp"))
    rows = read_csv_rows(d / "iterations.csv")
    events = [json.loads(line) for line in (d / "events.jsonl").read_text().splitlines()]
    on_disk = json.loads((d / "summary.json").read_text())
    assert on_disk["end_reason"] == o.summary["end_reason"]
    assert on_disk["log"]["csv_rows"] == len(rows)
    assert any(e["kind"] in ("terminal", "robot_error") for e in events)
    mem = o.session.log.rows
    for r, m in zip(rows, mem, strict=False):
        assert float(r["t"]) == pytest.approx(m["t"])  # the disk holds the memory's first rows
    if o.summary["end_reason"] == "log_write_error":
        assert 0 < len(rows) < len(mem) and not on_disk["log"]["complete"]
    else:
        assert len(rows) == len(mem) == o.summary["iterations"] and on_disk["log"]["complete"]


@pytest.mark.parametrize("case", FAULTS)
def test_fault_ends_in_a_jerk_limited_stop_with_a_complete_record(case, tmp_path, capfd):
    o = run_with_fault(case, tmp_path / "run")
    s = o.summary
    assert s["end_reason"] == case.end_reason, (s["terminal"], s["stops"], s["notes"])
    assert_stream_within_limits(o)
    if case.reflex:
        assert o.robot_error == "cartesian_reflex" and len(o.executed) == 300
    else:
        assert_jerk_limited_stop(o)
        assert o.robot_error is None
    assert_complete_record(o)
    if case.named_in_stops:
        assert first_stop(s)["reason"].startswith(case.named_in_stops), s["stops"]
    stderr = capfd.readouterr().err
    assert (PLEASE_WAIT.decode().strip() in stderr) == (case.name == "double SIGINT")
    assert len(o.warnings) == (1 if case.end_reason == "log_write_error" else 0), o.warnings


# -- what each fault leaves in the record, beyond the common checks --------------------------------
def test_camera_loss_ends_within_stale_plus_grace(tmp_path):
    o = run_with_fault(fault("camera disconnected for good"), tmp_path / "run")
    s, session = o.summary, o.session
    terminal = next(x for x in s["stops"] if x["kind"] == "terminal")
    budget = session.camera_loss_s  # servo.safety.stale_frame_s + the grace
    assert budget == pytest.approx(0.1 + 2.0)
    # measured from the last frame (at most one frame period before the disconnect)
    assert T_FAULT + budget - 1 / 30 - 0.002 <= terminal["t"] <= T_FAULT + budget + 0.002
    assert "no frame for" in terminal["reason"]


def test_a_silent_camera_is_lost_after_stale_plus_grace_too(tmp_path):
    o = run_with_fault(fault("camera frames stop (no error)"), tmp_path / "run")
    s = o.summary
    camera = next(x for x in s["stops"] if x["reason"].startswith("camera"))
    terminal = next(x for x in s["stops"] if x["kind"] == "terminal")
    t_last = max(r["t"] for r in o.session.log.rows if r["frame"] == 8) - 0.03  # its capture (30 ms latency)
    assert camera["reason"].startswith("camera: camera silent: no frame for 2.10")
    assert terminal["t"] == pytest.approx(t_last + o.session.camera_loss_s, abs=0.003)
    assert terminal["reason"].startswith("camera_lost: no frame for")


def test_agv_link_loss_is_recorded_and_the_arm_resumes(tmp_path):
    o = run_with_fault(fault("AGV link loss"), tmp_path / "run")
    s = o.summary
    kinds = [(x["kind"], x["reason"].split(":")[0]) for x in s["stops"]]
    assert kinds[:2] == [("stop", "agv_link"), ("resume", "target reacquired; law restarted")]
    resume_t = s["stops"][1]["t"]
    assert 0.7 <= resume_t <= 0.7 + 2 * 0.05  # at the next status read after the link is back
    assert s["agv_status"]["link_losses"] == 1 and s["agv_status"]["last"]["link_ok"]
    assert s["converged"]


def test_agv_fault_names_the_fault(tmp_path):
    o = run_with_fault(fault("AGV fault"), tmp_path / "run")
    s = o.summary
    assert first_stop(s)["reason"] == "agv_fault: AGV fault: motor"
    assert s["agv_status"]["fault_holds"] == 1 and s["agv_status"]["faults_seen"] == ["motor"]


def test_log_write_error_keeps_whole_rows_and_says_so_once(tmp_path):
    o = run_with_fault(fault("log write error (ENOSPC mid-row)"), tmp_path / "run")
    s = o.summary
    assert s["log"]["write_errors"] == [f"iterations.csv: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"]
    events = [json.loads(x) for x in (o.run_dir / "events.jsonl").read_text().splitlines()]
    assert [e["kind"] for e in events].count("log_error") == 1
    assert "No space left on device" in o.warnings[0] and "stopping the run" in o.warnings[0]
    t_error = next(e["t"] for e in events if e["kind"] == "log_error")
    assert t_error == pytest.approx(T_FAULT, abs=0.05)  # at the first row after the disk filled


@pytest.mark.slow
def test_a_killed_perception_process_is_restarted_then_the_run_ends(tmp_path):
    o = run_with_fault(fault("perception process killed, more often than restarts allowed"), tmp_path / "run")
    s = o.summary
    assert s["perception_process"] == {
        "supervised": True,
        "deaths": 2,
        "restarts": 1,
        "max_restarts": 1,
        "failed": True,
    }
    events = [json.loads(x) for x in (o.run_dir / "events.jsonl").read_text().splitlines()]
    restart = [e for e in events if e["kind"] == "perception_restart"]
    assert len(restart) == 1 and "exit code -9" in restart[0]["detail"] and "(1/1)" in restart[0]["detail"]
    # between the two kills the restarted process delivered poses again
    fused_after = [r for r in o.session.log.rows if restart[0]["t"] < r["t"] < 0.6 and r["status"] == "ok"]
    assert fused_after
    assert "1 restart(s) allowed" in s["terminal"]
