"""``rgbd-servo run --record``: the run's frames, estimates, truth, joints, events and the 1 kHz stream."""

from __future__ import annotations

import argparse
import io
import json

import numpy as np
import pytest
import yaml

from servo_app.cli import main
from servo_app.commands import run as run_cmd
from servo_app.record import format as fmt
from servo_app.record.reader import read_recording
from tests.fakes.configs import mock_config_data


def execute(*argv: str) -> tuple[int, str, str]:
    p = argparse.ArgumentParser()
    run_cmd.register(p.add_subparsers())
    out, err = io.StringIO(), io.StringIO()
    code = run_cmd.execute(p.parse_args(["run", *argv]), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run_recording(tmp_path_factory):
    """(file, summary) of a 1 s mock run recorded with ``--record``."""
    d = tmp_path_factory.mktemp("run")
    cfg = d / "mock.yaml"
    cfg.write_text(yaml.safe_dump(mock_config_data(width=160, height=120)))
    path = d / "run.mcap"
    code, out, err = execute(
        "--config", str(cfg), "--record", str(path), "--no-log", "--quiet", "--json", "--max-time", "1"
    )
    assert code in (0, 1), err
    return path, json.loads(out)


def test_the_recording_holds_what_the_run_processed_and_sent(run_recording):
    path, summary = run_recording
    rec = read_recording(path)
    assert rec.complete and rec.damaged is None
    r = summary["record"]
    assert r["file"] == str(path) and r["dropped"] == 0 and r["error"] is None
    assert r["frames"] == len(rec.frames) == len(rec.estimates) == len(rec.joint_states) > 10
    assert [e["index"] for e in rec.estimates] == [f.index for f in rec.frames]
    found = [e for e in rec.estimates if e["found"]]
    assert found and len(rec.poses[fmt.POSE_ESTIMATE]) == len(found)
    assert len(rec.poses[fmt.POSE_TRUE_CAMERA_OBJECT]) == len(rec.frames)  # the mock scene knows its truth
    assert all(e["status"] for e in rec.estimates)
    # the 1 kHz stream as sent: every sample, in order, on the control period
    t = np.concatenate([c["t"] for c in rec.joint_commands])
    dq = np.concatenate([np.asarray(c["dq"]) for c in rec.joint_commands])
    assert len(t) == summary["stream"]["samples"] and dq.shape == (len(t), 7)
    assert np.allclose(np.diff(t), 0.001)
    kinds = {e["kind"] for e in rec.events}
    assert kinds and all(isinstance(k, str) for k in kinds)
    assert yaml.safe_load(rec.config_yaml or "")["camera"]["backend"] == "mock"
    assert rec.metadata[fmt.METADATA_NAME]["recorded_by"] == "rgbd-servo run"


def test_replay_reruns_a_run_recording_against_its_estimates_and_truth(run_recording, capsys):
    path, _ = run_recording
    n = len(read_recording(path).frames)
    assert main(["replay", str(path), "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames"] == n and s["recorded"] == n and s["vs_truth_mm"] is not None
    # the run estimated on the camera's own frames, the replay on their jpeg / whole-mm copies
    assert s["vs_recorded_mm"] is not None and s["vs_recorded_mm"]["median"] < 2.0
    # and the law rerun on the new and the recorded estimates commands nearly the same twist
    assert s["twist_vs_recorded_mm_s"] is not None and s["twist_vs_recorded_mm_s"]["n"] > 0


def test_an_unwritable_record_path_is_refused_before_anything_opens(tmp_path):
    cfg = tmp_path / "mock.yaml"
    cfg.write_text(yaml.safe_dump(mock_config_data()))
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = execute("--config", str(cfg), "--record", str(blocker / "x.mcap"), "--no-log", "--quiet")
    assert code == 2 and "--record" in err and "x.mcap" in err
