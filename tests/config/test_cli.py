"""``rgbd-servo config`` (check, show, --set), overrides, and the shipped ``config/*.yaml`` files."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from drivers import registry
from servo_app import cli
from servo_app.config import (
    ConfigError,
    default_config_path,
    dump_config,
    load_config,
    parse_config,
    rigid_transform_problem,
)
from tests.fakes.config_stubs import CONFIG_FILES, MINIMAL, REPO, use_stubs, write_yaml


def test_default_config_path() -> None:
    assert default_config_path("mock") == REPO / "config" / "mock.yaml"
    with pytest.raises(FileNotFoundError, match=r"known: .*mock"):
        default_config_path("nope")


# -----------------------------------------------------------------------------
# Shipped config files, against the real backends
# -----------------------------------------------------------------------------
def _missing_modules(path: Path) -> list[str]:
    data = yaml.safe_load(path.read_text())
    out = []
    for kind in ("camera", "robot", "agv"):
        section = data.get(kind)
        if not isinstance(section, dict) or section.get("backend") not in registry.BACKENDS[kind]:
            continue
        module = registry.BACKENDS[kind][section["backend"]].partition(":")[0]
        if importlib.util.find_spec(module) is None:
            out.append(module)
    sim_modules = ("drivers.mujoco.params", "drivers.mujoco.world")
    if "sim" in data and all(importlib.util.find_spec(m) is None for m in sim_modules):
        out.append("drivers.mujoco.world")
    return out


@pytest.mark.parametrize("path", CONFIG_FILES, ids=[p.name for p in CONFIG_FILES])
def test_shipped_config_is_valid(path: Path) -> None:
    missing = _missing_modules(path)
    if missing:
        pytest.skip(f"backend modules not written yet: {', '.join(missing)}")
    cfg = load_config(path)
    assert cfg.source == str(path)
    for section in cfg.devices().values():
        assert isinstance(section.validated, section.backend_class().Params)
    assert parse_config(dump_config(cfg), "dump") == cfg


def test_shipped_configs_exist() -> None:
    names = {p.stem for p in CONFIG_FILES}
    assert {"mock", "lab"} <= names


def test_lab_config_schema_and_hand_eye(monkeypatch: pytest.MonkeyPatch) -> None:
    """lab.yaml's non-device parts are valid and its hand-eye file loads (stub devices)."""
    use_stubs(monkeypatch)
    data = yaml.safe_load((REPO / "config" / "lab.yaml").read_text())
    for kind in ("camera", "robot", "agv"):
        data[kind]["params"] = {}
    cfg = parse_config(data, "lab.yaml", base_dir=REPO / "config")
    assert cfg.real_robot and cfg.run.clock == "realtime"
    assert rigid_transform_problem(cfg.hand_eye.T, 0.5) is None
    assert cfg.hand_eye.metadata.get("calibrated") is False


def test_lab_validation_imports_no_vendor_library() -> None:
    lab = REPO / "config" / "lab.yaml"
    if _missing_modules(lab):
        pytest.skip("lab backends not written yet")
    code = (
        "import sys; from servo_app.config import load_config; load_config(sys.argv[1]);"
        "bad = [m for m in ('pyrealsense2', 'pypylon', 'panda_py', 'pylibfranka') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(lab)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# -----------------------------------------------------------------------------
# CLI
# -----------------------------------------------------------------------------
@pytest.mark.usefixtures("stubs")
def test_cli_check_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write_yaml(tmp_path / "ok.yaml", MINIMAL + "perception:\n  estimator: hsv\n")
    assert cli.main(["config", "check", str(f)]) == 0
    out = capsys.readouterr().out
    assert f"OK: {f}" in out
    assert "camera=mock, robot=mock" in out and "perception: hsv" in out and "pbvs (adaptive" in out


@pytest.mark.usefixtures("stubs")
def test_cli_check_invalid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = write_yaml(tmp_path / "ok.yaml", MINIMAL)
    bad = write_yaml(tmp_path / "bad.yaml", MINIMAL + "servo:\n  smoother:\n    safety_factor: 2\n")
    assert cli.main(["config", "check", str(good), str(bad)]) == 2
    captured = capsys.readouterr()
    assert f"OK: {good}" in captured.out and "OK: " + str(bad) not in captured.out
    assert str(bad) in captured.err and "servo.smoother.safety_factor (line 7): got 2" in captured.err


@pytest.mark.usefixtures("stubs")
def test_cli_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write_yaml(tmp_path / "ok.yaml", MINIMAL)
    assert cli.main(["config", "show", str(f)]) == 0
    text = capsys.readouterr().out
    shown = yaml.safe_load(text)
    assert shown["servo"]["mapping"]["v_max"] == 0.25 and shown["camera"]["params"]["width"] == 640
    assert parse_config(shown) == load_config(f)


@pytest.mark.usefixtures("stubs")
def test_apply_overrides(tmp_path: Path) -> None:
    from servo_app.config import apply_overrides, parse_override

    cfg = load_config(write_yaml(tmp_path / "ok.yaml", MINIMAL))
    new = apply_overrides(cfg, dict([parse_override("servo.pbvs.gain=0.8"), parse_override("run.seed=7")]))
    assert new.servo.pbvs.gain(0.3) == 0.8 and new.run.seed == 7 and cfg.run.seed == 0
    assert new.camera.validated == cfg.camera.validated
    with pytest.raises(ConfigError) as info:
        apply_overrides(cfg, {"servo.mapping.v_max": 5.0})
    assert info.value.paths == ["servo.mapping.v_max"]
    assert "with overrides servo.mapping.v_max=5.0" in str(info.value)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_override("servo.mapping.v_max")


def test_cli_check_by_name_and_set(capsys: pytest.CaptureFixture[str]) -> None:
    if _missing_modules(REPO / "config" / "mock.yaml"):
        pytest.skip("mock backends not written yet")
    assert cli.main(["config", "check", "mock", "--set", "servo.law=pid"]) == 0
    out = capsys.readouterr().out
    assert f"OK: {REPO / 'config' / 'mock.yaml'}" in out and "servo:      pid" in out
    assert cli.main(["config", "check", "mock", "--set", "servo.law=fuzzy"]) == 0
    assert "servo:      fuzzy" in capsys.readouterr().out
    assert cli.main(["config", "check", "mock", "--set", "servo.law=fuzy"]) == 2
    assert "servo.law: got 'fuzy'" in capsys.readouterr().err
    assert cli.main(["config", "check", "mock", "--set", "servo.v_max=0.1"]) == 2
    assert "servo.v_max: renamed: use servo.mapping.v_max" in capsys.readouterr().err
