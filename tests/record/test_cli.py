"""``rgbd-servo record`` and ``rgbd-servo replay`` on the mock devices: output, reruns, bad input, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from servo_app.cli import main
from servo_app.record import format as fmt
from servo_app.record.reader import read_recording
from tests.fakes.configs import mock_config_data

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def mock_yaml(tmp_path_factory) -> Path:
    """A mock config with a 160 x 120 camera (the block about 0.3 m ahead)."""
    path = tmp_path_factory.mktemp("cfg") / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data(width=160, height=120)))
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, mock_yaml) -> Path:
    """Four frames recorded by ``rgbd-servo record`` from the mock config."""
    out = tmp_path_factory.mktemp("rec") / "four.mcap"
    assert main(["record", "--config", str(mock_yaml), "--out", str(out), "--frames", "4"]) == 0
    return out


def replay(capsys, *argv: str) -> tuple[int, list[str], dict | None, str]:
    """``rgbd-servo replay ARGV``: exit code, per-frame lines, the JSON summary (last line), stderr."""
    code = main(["replay", *argv])
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    summary = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else None
    return code, lines[:-1] if summary is not None else lines, summary, captured.err


def test_record_prints_a_json_line_and_writes_frames_joint_states_events_and_the_config(
    tmp_path, mock_yaml, capsys
):
    out = tmp_path / "r.mcap"
    assert main(["record", "--config", str(mock_yaml), "--out", str(out), "--frames", "3"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["frames"] == 3 and doc["stopped"] == "frames" and doc["mb"] > 0 and doc["mb_per_min"] > 0
    rec = read_recording(out)
    assert rec.complete and len(rec.frames) == 3 and len(rec.joint_states) == 3
    assert len(rec.joint_states[0]["position"]) == 7 and rec.joint_states[0]["name"]
    assert [e["kind"] for e in rec.events] == ["record_start", "record_stop"]
    assert rec.events[-1]["reason"] == "frames"
    cfg = yaml.safe_load(rec.config_yaml or "")
    assert cfg["camera"]["backend"] == "mock" and cfg["camera"]["params"]["width"] == 160
    meta = rec.metadata[fmt.METADATA_NAME]
    assert meta["camera_backend"] == "mock" and meta["depth_encoding"] == "raw"


def test_replay_compares_with_the_recorded_estimates_of_an_earlier_replay(tmp_path, recorded, capsys):
    first = tmp_path / "first.mcap"
    code, lines, s, _ = replay(capsys, str(recorded), "--out", str(first))
    assert code == 0 and s is not None
    assert s["frames"] == 4 and s["found"] == 4 and s["recorded"] == 0 and not s["identical"]
    assert len(lines) == 4 and all(line.startswith("? frame") for line in lines)
    # the same estimator on the same recorded frames again: identical, frame by frame
    code, lines, s, _ = replay(capsys, str(first), "--fail-on-change")
    assert code == 0 and s is not None and s["identical"] and s["unchanged"] == 4
    assert s["vs_recorded_mm"]["max"] == 0.0 and s["vs_recorded_deg"]["max"] == 0.0
    assert all(line.startswith("= frame") for line in lines)
    # the servo law, rerun on both: the same poses command the same twist
    assert s["twist_vs_recorded_mm_s"] == {"n": 4, "median": 0.0, "max": 0.0}
    assert s["twist_vs_recorded_deg_s"]["max"] == 0.0
    assert all("twist vs recorded 0.000 mm/s 0.000 deg/s" in line for line in lines)
    # another setting: every frame is lost now, and says so
    code, lines, s, _ = replay(
        capsys, str(first), "--set", "perception.rgbd.depth_max_m=0.2", "--fail-on-change"
    )
    assert code == 1 and s is not None and s["found_to_lost"] == 4 and s["found"] == 0
    assert s["overrides"] == {"perception.rgbd.depth_max_m": 0.2}
    assert all(line.startswith("- frame") and "recorded found" in line for line in lines)


def test_replay_out_copies_the_recording_and_replaces_its_estimates(tmp_path, recorded, capsys):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert replay(capsys, str(recorded), "--out", str(a), "--quiet")[0] == 0
    assert replay(capsys, str(a), "--out", str(b), "--quiet")[0] == 0
    ra, rb, r0 = read_recording(a), read_recording(b), read_recording(recorded)
    assert len(rb.estimates) == len(ra.estimates) == 4  # replaced, not appended
    assert [e["found"] for e in rb.estimates] == [True] * 4
    assert len(rb.poses[fmt.POSE_ESTIMATE]) == 4
    assert [f.index for f in rb.frames] == [f.index for f in r0.frames]
    for x, y in zip(r0.frames, rb.frames, strict=True):  # images copied, not re-encoded
        assert (x.color == y.color).all()
    meta = rb.metadata[fmt.METADATA_NAME]
    assert meta["replay_of"] == str(a) and meta["replay_estimator"] == "rgbd"
    assert meta["camera_backend"] == "mock"  # the original recording's metadata is kept


def test_replay_with_a_config_file_and_an_estimator(recorded, mock_yaml, capsys):
    code, _, s, _ = replay(capsys, str(recorded), "--config", str(mock_yaml), "--max-frames", "2")
    assert code == 0 and s is not None and s["frames"] == 2 and s["config"] == str(mock_yaml)
    code, _, s, _ = replay(capsys, str(recorded), "--estimator", "planar", "--quiet")
    assert code == 0 and s is not None and s["estimator"] == "planar" and s["frames"] == 4


def test_replay_of_a_cut_file_reruns_up_to_the_cut_with_one_warning(tmp_path, mock_yaml, capsys):
    full = tmp_path / "long.mcap"
    argv = [
        "record",
        "--config",
        str(mock_yaml),
        "--out",
        str(full),
        "--frames",
        "8",
        "--chunk-size",
        "20000",
    ]
    assert main(argv) == 0
    capsys.readouterr()
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    code, _, s, err = replay(capsys, str(cut), "--quiet")
    assert code == 0 and s is not None and 0 < s["frames"] < 8 and not s["complete"]
    warnings_ = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings_) == 1 and str(cut) in warnings_[0] and s["damaged"] in warnings_[0]


@pytest.mark.parametrize(
    ("make", "expect"),
    [
        (lambda d: d / "none.mcap", "no recording at"),
        (lambda d: (d / "notes.mcap", (d / "notes.mcap").write_text("x" * 100))[0], "not an MCAP file"),
        (lambda d: (d / "empty.mcap", (d / "empty.mcap").write_bytes(b""))[0], "empty"),
    ],
    ids=["missing", "not-mcap", "empty"],
)
def test_bad_recordings_are_one_clear_line_naming_the_file(tmp_path, capsys, make, expect):
    path = make(tmp_path)
    code, lines, s, err = replay(capsys, str(path))
    assert code == 2 and s is None and not lines
    assert err.count("\n") == 1 and str(path) in err and expect in err and "Traceback" not in err


def test_bad_config_options_and_outputs_are_clear_errors(tmp_path, recorded, mock_yaml, capsys):
    code, _, _, err = replay(capsys, str(recorded), "--set", "perception.rgbd.depth_max_m=-1")
    assert code == 2 and "perception.rgbd.depth_max_m" in err and "Traceback" not in err
    code, _, _, err = replay(capsys, str(recorded), "--config", str(tmp_path / "nope.yaml"))
    assert code == 2 and "nope.yaml" in err
    code, _, _, err = replay(capsys, str(recorded), "--out", str(recorded))
    assert code == 2 and "is the recording being replayed" in err
    code, _, _, err = replay(capsys, str(recorded), "--estimator", "nope")
    assert code == 2 and "nope" in err
    assert main(["record", "--config", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err and "Traceback" not in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_stops_a_recording_and_leaves_a_complete_file(tmp_path, mock_yaml, sig):
    out = tmp_path / "stopped.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "servo_app.cli", "record", "--config", str(mock_yaml), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    try:
        deadline = time.monotonic() + 120.0  # generous: the first frames come after the imports
        while time.monotonic() < deadline and proc.poll() is None:
            if out.is_file() and out.stat().st_size > 50_000:  # a few chunks' worth of frames
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    doc = json.loads(stdout.strip().splitlines()[-1])
    assert doc["stopped"] == "interrupted" and doc["frames"] > 0
    rec = read_recording(out)
    assert rec.complete and rec.damaged is None and len(rec.frames) == doc["frames"]
    assert rec.events[-1] == {**rec.events[-1], "kind": "record_stop", "reason": "interrupted"}


@pytest.mark.parametrize("command", ["record", "replay"])
def test_help_stays_light(command):
    """``--help`` imports neither the MCAP libraries nor the heavy ones (a presence check, no timing)."""
    code = (
        "import contextlib, io, json, sys\nfrom servo_app.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        f"    main([{command!r}, '--help'])\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    mods = set(json.loads(proc.stdout.splitlines()[-1]))
    assert f"servo_app.commands.{command}" in mods
    heavy = (
        "mcap",
        "foxglove_schemas_protobuf",
        "google.protobuf",
        "open3d",
        "mujoco",
        "cv2",
        "servo_app.loop",
    )
    assert not sorted(m for m in mods if any(m == h or m.startswith(h + ".") for h in heavy))


def test_an_existing_recording_is_never_replaced_without_force(tmp_path, recorded, mock_yaml, capsys):
    out = tmp_path / "keep.mcap"
    out.write_bytes(recorded.read_bytes())
    before = out.read_bytes()
    assert main(["record", "--config", str(mock_yaml), "--out", str(out), "--frames", "2"]) == 2
    assert "exists" in capsys.readouterr().err and out.read_bytes() == before
    code, _, _, err = replay(capsys, str(recorded), "--out", str(out), "--quiet")
    assert code == 2 and "exists" in err and out.read_bytes() == before
    assert main(["record", "--config", str(mock_yaml), "--out", str(out), "--frames", "2", "--force"]) == 0
    assert len(read_recording(out).frames) == 2
