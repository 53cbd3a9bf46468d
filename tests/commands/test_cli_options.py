"""Numeric options of ``rgbd-servo run``: a bad value is one line naming the option and its range, exit 2."""

from __future__ import annotations

import argparse
import io

import pytest
import yaml

from servo_app.cli import field_bounds, main, number
from servo_app.commands import run as run_cmd
from servo_app.loop.session import RunOptions
from tests.fakes.configs import mock_config_data


def run_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """stderr of ``rgbd-servo run ARGV`` that argparse refuses (exit status 2)."""
    with pytest.raises(SystemExit) as exc:
        main(["run", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # one line: no usage block, no traceback
    assert "pydantic" not in err and "http" not in err
    return lines[0]


@pytest.mark.parametrize(
    "flag, value, expected",
    [
        ("--max-time", "-1", "a number > 0 and <= 3600 (s)"),
        ("--max-time", "nan", "a number > 0 and <= 3600 (s)"),
        ("--max-time", "soon", "a number > 0 and <= 3600 (s)"),
        ("--speed", "5", "a number >= 0 and <= 0.5 (m/s)"),
        ("--servo-every", "0", "an integer >= 1 and <= 100"),
        ("--servo-every", "2.5", "an integer >= 1 and <= 100"),
        ("--dry-run-s", "-1", "a number > 0 and <= 3600 (s)"),
        ("--dry-run-s", "0", "a number > 0 and <= 3600 (s)"),
        ("--latency", "2", "a number >= 0 and <= 1 (s)"),
        ("--gain", "0", "a number > 0 (1/s)"),
        ("--seed", "-3", "an integer >= 0"),
    ],
)
def test_a_bad_numeric_option_is_one_line_with_its_range(
    capsys: pytest.CaptureFixture[str], flag: str, value: str, expected: str
) -> None:
    line = run_error(capsys, flag, value)
    assert line.startswith(f"rgbd-servo run: error: argument {flag}: got {value!r}; expected {expected}")


def test_the_ranges_are_the_run_options_own() -> None:
    assert field_bounds(RunOptions, "servo_every") == {"ge": 1.0, "le": 100.0}
    assert field_bounds(RunOptions, "target_speed") == {"ge": 0.0, "le": 0.5}


def test_number_accepts_values_in_range_with_their_type() -> None:
    every = number(int, ge=1, le=100)
    assert every("1") == 1 and isinstance(every("100"), int)
    seconds = number(float, gt=0, le=3600, unit="s")
    assert seconds("0.25") == 0.25 and seconds("3600") == 3600.0
    for bad in ("0", "3600.5", "inf", "-inf", ""):
        with pytest.raises(argparse.ArgumentTypeError, match=r"expected a number > 0 and <= 3600 \(s\)"):
            seconds(bad)


def test_servo_every_is_never_silently_replaced(tmp_path) -> None:
    path = tmp_path / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data()))
    parser = argparse.ArgumentParser()
    run_cmd.register(parser.add_subparsers())
    cfg = run_cmd.load_config(path)
    explicit = run_cmd.options_from_args(cfg, parser.parse_args(["run", "--servo-every", "7"]))
    default = run_cmd.options_from_args(cfg, parser.parse_args(["run"]))
    assert explicit.servo_every == 7 and default.servo_every == 1  # lockstep default


def test_an_invalid_option_combination_is_one_line_naming_the_option(tmp_path) -> None:
    path = tmp_path / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data()))
    parser = argparse.ArgumentParser()
    run_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["run", "--config", str(path), "--approach-accel", "-1", "0", "--no-log"])
    out, err = io.StringIO(), io.StringIO()
    assert run_cmd.execute(args, out=out, err=err) == 2
    text = err.getvalue()
    assert text.strip().splitlines() == [text.strip()] and "pydantic" not in text and "http" not in text
    assert text.startswith(
        "error: --approach-accel (linear_accel): got -1.0; expected greater than or equal to 0"
    )


def test_other_commands_report_bad_options_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["config", "check"])  # FILE missing
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rgbd-servo config check: error:")


def test_the_planar_camera_with_a_depth_estimator_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--camera", "planar", "--estimator", "rgbd", "--no-log"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pydantic" not in err and "http" not in err
    assert "perception.estimator: got 'rgbd', which needs depth" in err
