"""CLI smoke tests through servo_app.cli.main (same code path as the console script)."""

from __future__ import annotations

import json

import pytest

from servo_app.cli import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("demo", "devices", "config", "bench"):
        assert cmd in out


def test_no_command_prints_help(capsys):
    assert main([]) == 0
    assert "usage: rgbd-servo" in capsys.readouterr().out


def test_demo_on_mock_backends(capsys):
    assert main(["demo", "--config", "mock", "--frames", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [f["index"] for f in report["frames"]] == [0, 1, 2]
    assert report["camera"]["backend"] == "mock"
    assert report["intrinsics"]["width"] == 640
    # the mock scene shows the block at ~0.4 m: some valid depth, plausible median
    assert 0 < report["frames"][0]["depth_valid_frac"] < 1
    assert 0.2 < report["frames"][0]["depth_median_m"] < 1.0
    assert len(report["robot_q_rad"]) == 7


def test_demo_bad_config_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: {backend: nosuch}\nrobot: {backend: mock}\n")
    assert main(["demo", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "camera.backend" in err and "nosuch" in err


def test_devices_lists_every_backend(capsys):
    assert main(["devices", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    seen = {(r["kind"], r["backend"]) for r in rows}
    assert ("camera", "mock") in seen and ("robot", "panda") in seen and ("agv", "agv-serial") in seen
    mock_cam = next(r for r in rows if r["kind"] == "camera" and r["backend"] == "mock")
    assert mock_cam["status"] == "ok" and mock_cam["devices"][0]["serial"]
    for r in rows:  # every row is either ok or says why not
        assert r["status"] == "ok" or r["reason"]


def test_unknown_backend_error_lists_known():
    from drivers import registry

    known = "known camera backends: basler, mock, mujoco, replay, sr300"
    with pytest.raises(registry.UnknownBackend, match=known):
        registry.resolve("camera", "kinect")
