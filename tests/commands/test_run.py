"""``rgbd-servo run`` (called through servo_app.commands.run; the lead wires it into the CLI)."""

from __future__ import annotations

import argparse
import io
import json

import pytest
import yaml

from servo_app.commands import run as run_cmd
from tests.fakes.configs import mock_config_data


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    run_cmd.register(sub)
    return p.parse_args(["run", *argv])


def execute(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = run_cmd.execute(parse(*argv), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def mock_cfg(tmp_path):
    data = mock_config_data()
    data["servo"] = {"pbvs": {"gain": 6.0}, "mapping": {"v_max": 0.5, "omega_max": 1.0}}
    path = tmp_path / "mock.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_defaults_are_the_sim_with_the_pipeline():
    a = parse()
    assert a.config == "sim" and a.estimator is None and a.camera == "rgbd" and a.target == "static"
    assert a.offset is None and not a.yes and not a.dry_run


def test_run_converges_and_prints_progress_and_summary(mock_cfg, tmp_path):
    code, out, err = execute(
        "--config",
        str(mock_cfg),
        "--estimator",
        "truth",
        "--log-dir",
        str(tmp_path / "r"),
        "--offset",
        "0.03 -0.02 -0.04 3 -4 8",
    )
    assert code == 0, err
    assert "iter    0" in out and "converged:   yes" in out and "0 limit violations" in out
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["converged"] and summary["setup"]["offset"] == [0.03, -0.02, -0.04, 3.0, -4.0, 8.0]
    assert (tmp_path / "r" / "iterations.csv").is_file() and (tmp_path / "r" / "error.png").is_file()


def test_json_summary_on_stdout(mock_cfg):
    code, out, err = execute(
        "--config",
        str(mock_cfg),
        "--estimator",
        "truth",
        "--no-log",
        "--json",
        "--offset",
        "0.02 0 -0.02 0 0 5",
        "--gain",
        "8",
        "--seed",
        "3",
    )
    assert code == 0, err
    s = json.loads(out)
    assert s["converged"] and s["law_params"]["gain"] == {"lambda_0": 8.0, "lambda_inf": 8.0, "slope_0": 0.0}
    assert "iter" in err  # progress goes to stderr with --json


def test_max_time_exit_status(mock_cfg):
    code, out, _ = execute("--config", str(mock_cfg), "--estimator", "truth", "--no-log", "--max-time", "0.2")
    assert code == 1 and "ended by:    max_time" in out


def test_dry_run_moves_nothing(mock_cfg):
    code, out, err = execute(
        "--config", str(mock_cfg), "--estimator", "truth", "--no-log", "--dry-run", "--dry-run-s", "0.2"
    )
    assert code == 0, err
    assert "pre-flight: passed" in out and "'commands_sent': 0" in out


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--offset", "1 2 3"], "6 finite numbers"),
        (["--config", "no/such.yaml"], "does not exist"),
        (["--set", "servo.mapping.v_max=99"], "v_max"),
    ],
)
def test_bad_input_is_exit_2(mock_cfg, argv, msg, capsys):
    if argv[0] == "--offset":
        with pytest.raises(SystemExit):
            parse(*argv)
        assert msg in capsys.readouterr().err
        return
    if argv[0] != "--config":
        argv = ["--config", str(mock_cfg), *argv]
    code, _, err = execute(*argv)
    assert code == 2 and msg in err


def test_unreachable_or_invisible_offset_is_exit_2(mock_cfg):
    code, _, err = execute(
        "--config", str(mock_cfg), "--estimator", "truth", "--no-log", "--offset", "0.3 0 0 0 0 0"
    )
    assert code == 2 and "no part of the block would be in the image" in err


def test_planar_camera_override_on_mock(mock_cfg):
    from servo_app.config import load_config

    cfg = load_config(mock_cfg)
    o = run_cmd.config_overrides(cfg, parse("--camera", "planar"))
    assert o == {"camera.params.depth": False, "perception.estimator": "planar"}
    sim = {"camera.params.camera": "basler", "perception.estimator": "planar"}
    assert (
        run_cmd.config_overrides(load_config(run_cmd.resolve_config_arg("sim")), parse("--camera", "planar"))
        == sim
    )


def _no_devices(cfg, *args, **kwargs):
    raise AssertionError("a device was opened")


def test_an_unwritable_log_dir_is_one_line_before_any_device_opens(mock_cfg, tmp_path, monkeypatch):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    monkeypatch.setattr(run_cmd, "open_devices", _no_devices)
    code, out, err = execute("--config", str(mock_cfg), "--log-dir", str(not_a_dir / "run"))
    assert code == 2 and len(err.splitlines()) == 1 and "--log-dir" in err and "not a directory" in err
    assert out == ""


def test_a_log_dir_without_free_space_is_one_line_before_any_device_opens(mock_cfg, tmp_path, monkeypatch):
    from servo_app.loop import preflight

    monkeypatch.setattr(run_cmd, "log_dir_check", lambda path: preflight.log_dir_check(path, 2**62))
    monkeypatch.setattr(run_cmd, "open_devices", _no_devices)
    code, _, err = execute("--config", str(mock_cfg), "--log-dir", str(tmp_path / "r"))
    assert code == 3 and len(err.splitlines()) == 1 and "MiB free" in err and "a run needs" in err


def test_ctrl_c_during_start_up_is_one_line_and_non_zero(mock_cfg, monkeypatch):
    def interrupted_import(cfg, *args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:  # what a C extension does with an interrupt during its import
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(run_cmd, "open_devices", interrupted_import)
    code, out, err = execute("--config", str(mock_cfg), "--no-log")
    assert code == 130 and err == "interrupted during start-up: nothing was moved\n" and out == ""

    def not_an_interrupt(cfg, *args, **kwargs):
        raise ImportError("no module named open3d")

    monkeypatch.setattr(run_cmd, "open_devices", not_an_interrupt)
    with pytest.raises(ImportError, match="open3d"):  # a real error is not hidden
        execute("--config", str(mock_cfg), "--no-log")


def test_a_log_write_error_stops_the_run_with_one_warning_and_exit_1(mock_cfg, tmp_path, monkeypatch):
    import errno
    import os

    from servo_app.loop.runlog import LineFile

    real_write = LineFile.write

    def fills_up(self, line):
        if self.path.name == "iterations.csv" and self.lines >= 6 and self.fh is not None:
            self._fail(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
            return False
        return real_write(self, line)

    monkeypatch.setattr(LineFile, "write", fills_up)
    run_dir = tmp_path / "r"
    code, out, err = execute(
        "--config", str(mock_cfg), "--estimator", "truth", "--log-dir", str(run_dir), "--quiet"
    )
    assert code == 1
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "No space left on device" in warnings[0]
    assert "ended by:    log_write_error: iterations.csv" in out
    assert "LOG INCOMPLETE: iterations.csv: [Errno 28] No space left on device" in out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["end_reason"] == "log_write_error" and summary["log"]["csv_rows"] == 5
    assert summary["stream"]["limit_violations"] == 0 and not list(run_dir.glob("*.tmp"))
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "error.png",
        "events.jsonl",
        "iterations.csv",
        "summary.json",
        "velocity.png",
    ]


@pytest.mark.parametrize(
    "end, converged, errors, code",
    [
        ("converged", True, [], 0),
        ("converged", True, ["summary.json: [Errno 28] No space left on device"], 1),
        ("signal", False, [], 130),
        ("camera_lost", False, [], 1),
        ("perception_failed", False, [], 1),
        ("log_write_error", False, ["iterations.csv: [Errno 5] Input/output error"], 1),
    ],
)
def test_exit_status(end, converged, errors, code):
    from servo_app.loop.status import EndReason

    summary = {
        "end_reason": EndReason(end),
        "converged": converged,
        "log": {"write_errors": errors},
        "stream": {"limit_violations": 0},
    }
    assert run_cmd.exit_status(summary, "static") == code
