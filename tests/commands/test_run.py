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
    assert code == 2 and "not be fully in the image" in err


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
