"""Rules that span sections, and the run record's directory: each a one-line error naming its key.

Through ``rgbd-servo config check`` on the shipped configs (real backends' parameter
models; no device opens).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from servo_app import cli
from servo_app.config import ConfigError, load_config, writable_dir_problem
from servo_app.config.loader import config_dir

SIM = config_dir() / "sim.yaml"
MOCK = config_dir() / "mock.yaml"


def check(path: Path, *sets: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    argv = ["config", "check", str(path)]
    for s in sets:
        argv += ["--set", s]
    code = cli.main(argv)
    return code, capsys.readouterr().err


def assert_one_clear_line(err: str, key: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f": {key}" in lines[0] and "pydantic" not in err and "http" not in err


@pytest.mark.parametrize(
    "path, override",
    [
        (SIM, "camera.params.camera=basler"),
        (SIM, "camera.params.camera=stereo_left"),
        (MOCK, "camera.params.depth=false"),
    ],
)
def test_a_colour_only_camera_with_the_rgbd_estimator(
    path: Path, override: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = check(path, override, capsys=capsys)
    assert code == 2
    assert_one_clear_line(err, "perception.estimator")
    assert "needs depth" in err and "expected one of: endpoint, hsv, planar" in err
    code, _ = check(path, override, "perception.estimator=planar", capsys=capsys)
    assert code == 0


@pytest.mark.parametrize(
    "path, override, key",
    [
        (SIM, "sim.target.size=[0.1, 0.05, 0.04]", "sim.target.size"),
        (SIM, "target.size_m=[0.08, 0.05, 0.05]", "sim.target.size"),
        (MOCK, "camera.params.box_size=[0.08, 0.06, 0.04]", "camera.params.box_size"),
    ],
)
def test_a_rendered_box_of_another_size_than_the_target(
    path: Path, override: str, key: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = check(path, override, capsys=capsys)
    assert code == 2
    assert_one_clear_line(err, key)
    assert "but target.size_m is" in err


def test_a_rendered_box_of_the_target_size_is_fine(capsys: pytest.CaptureFixture[str]) -> None:
    both = ("sim.target.size=[0.1, 0.06, 0.05]", "target.size_m=[0.1, 0.06, 0.05]")
    assert check(SIM, *both, capsys=capsys)[0] == 0


def test_the_key_of_a_cross_check_has_its_line(tmp_path: Path) -> None:
    text = SIM.read_text().replace("  size_m: [0.08, 0.05, 0.04]", "  size_m: [0.09, 0.05, 0.04]")
    f = tmp_path / "sim.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert info.value.paths == ["sim.target.size"]
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.strip().startswith("size: [0.08"))
    assert info.value.problems[0].line == line


def test_a_log_dir_under_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    code, err = check(MOCK, f"run.log_dir={blocker / 'runs'}", capsys=capsys)
    assert code == 2
    assert_one_clear_line(err, "run.log_dir")
    assert f"{blocker} is not a directory" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in a read-only directory")
def test_a_read_only_log_dir_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        code, err = check(MOCK, f"run.log_dir={ro / 'runs'}", capsys=capsys)
    finally:
        ro.chmod(0o700)
    assert code == 2
    assert_one_clear_line(err, "run.log_dir")
    assert "not writable" in err


def test_a_log_dir_that_can_be_created_is_fine_and_is_not_created(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "a" / "b" / "runs"
    assert check(MOCK, f"run.log_dir={target}", capsys=capsys)[0] == 0
    assert not (tmp_path / "a").exists() and list(tmp_path.iterdir()) == []  # no probe file left either


def test_writable_dir_problem_names_the_directory(tmp_path: Path) -> None:
    assert writable_dir_problem(tmp_path) is None
    f = tmp_path / "file"
    f.write_text("")
    assert writable_dir_problem(f) == f"{f} is not a directory"
    assert writable_dir_problem(Path("/proc/rgbd-servo-test")) is not None  # procfs takes no new files


@pytest.mark.parametrize(
    "override, key, message",
    [
        (
            "servo.mapping.workspace.box={min: [0.5, 0, 0], max: [0.4, 1, 1]}",
            "servo.mapping.workspace.box",
            "min < max",
        ),
        (
            "servo.mapping.workspace.half_spaces=[{name: wall, n: [0, 0, 0], d: 1}]",
            "servo.mapping.workspace.half_spaces[0].n",
            "non-zero normal",
        ),
        (
            "servo.mapping.workspace.min_camera_height_m=-0.1",
            "servo.mapping.workspace.min_camera_height_m",
            ">",
        ),
        ("servo.mapping.workspace.reach_m=1.5", "servo.mapping.workspace.reach_m", "0.855"),
        ("servo.mapping.workspace.walls=[]", "servo.mapping.workspace.walls", "unknown key"),
    ],
)
def test_a_bad_workspace_is_one_line_naming_the_key(
    override: str, key: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = check(MOCK, override, capsys=capsys)
    assert code == 2
    assert_one_clear_line(err, key)
    assert message in err.replace("greater than or equal to", ">")


def test_the_shipped_configs_guard_the_table() -> None:
    for name in ("mock", "sim", "lab"):
        ws = load_config(config_dir() / f"{name}.yaml").servo.mapping.workspace
        assert ws.enabled and ws.min_camera_height_m >= 0.1 and ws.box is not None, name
