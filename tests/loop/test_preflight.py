"""Hardware pre-flight checks, dry run and the confirmation prompt (on mock devices)."""

from __future__ import annotations

import io

import numpy as np

from servo_app.config import parse_config
from servo_app.devices import open_devices
from servo_app.loop.preflight import confirm, dry_run, preflight
from servo_app.loop.session import RunOptions, ServoSession
from tests.fakes.configs import mock_config_data, with_updates


def levels(rep):
    return {c.name: c.level for c in rep.checks}


class Found:
    def __init__(self, found=True):
        self.found = found
        self.resets = 0

    def reset(self):
        self.resets += 1

    def estimate(self, frame):
        from servo_app.perception.types import ObjectPose, PoseQuality

        if not self.found:
            return ObjectPose.not_found("empty_mask: none")
        return ObjectPose(np.eye(4), PoseQuality(found=True), 0.0)


def test_mock_setup_passes_with_warnings_for_inline_hand_eye():
    cfg = parse_config(mock_config_data(), "<t>")
    with open_devices(cfg) as dev:
        rep = preflight(cfg, dev, Found())
    lv = levels(rep)
    assert rep.ok, rep.format()
    assert lv["camera"] == lv["robot"] == lv["limits"] == lv["target"] == lv["joint margin"] == "ok"
    assert lv["calibration"] == "warning"
    assert "pre-flight: passed" in rep.format()


def test_failures_are_reported(tmp_path):
    he = tmp_path / "he.yaml"
    he.write_text("T_flange_camera: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 50.0], [0, 0, 0, 1]]\n")  # mm!
    data = with_updates(mock_config_data(), {"robot.params.q0": [0.0, -0.785, 0.0, -0.08, 0.0, 1.57, 0.785]})
    cfg = parse_config(data, "<t>")
    with open_devices(cfg) as dev:
        rep = preflight(cfg, dev, Found(False))
    lv = levels(rep)
    assert not rep.ok
    assert lv["joint margin"] == "error" and lv["target"] == "error"
    # a hand-eye file written in millimetres is refused by the config loader itself
    data2 = with_updates(mock_config_data(), {"hand_eye": {"file": str(he)}})
    try:
        parse_config(data2, "<t>")
        refused = False
    except ValueError:
        refused = True
    assert refused


def test_calibration_file_checked(tmp_path):
    he = tmp_path / "he.yaml"
    he.write_text(
        "T_flange_camera: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]]\ncalibrated: false\n"
    )
    cfg = parse_config(with_updates(mock_config_data(), {"hand_eye": {"file": str(he)}}), "<t>")
    with open_devices(cfg) as dev:
        rep = preflight(cfg, dev, Found())
    cal = [c for c in rep.checks if c.name == "calibration"]
    assert rep.ok and cal and all(c.level == "warning" for c in cal)  # usable, but not a real calibration


def test_dry_run_sends_no_command():
    cfg = parse_config(mock_config_data(), "<t>")
    with open_devices(cfg) as dev:
        s = ServoSession(cfg, dev, RunOptions(estimator="truth", write_log=False))
        out = io.StringIO()
        res = dry_run(s, duration_s=0.3, out=out)
        assert dev.robot.commands_executed == 0
    assert res["commands_sent"] == 0 and res["found"] >= 1 and res["limit_violations"] == 0
    assert "dq =" in out.getvalue()


def test_confirmation_requires_typing_yes():
    assert confirm("go?", input_fn=lambda p: "yes", interactive=True)
    assert not confirm("go?", input_fn=lambda p: "y", interactive=True)
    assert not confirm("go?", input_fn=lambda p: "yes", interactive=False)  # no terminal: refuse

    def eof(p):
        raise EOFError

    assert not confirm("go?", input_fn=eof, interactive=True)


def test_log_dir_check_needs_a_writable_place_with_free_space(tmp_path):
    from servo_app.loop.preflight import log_dir_check

    ok = log_dir_check(tmp_path / "runs" / "new")  # created later, in a writable directory
    assert ok.level == "ok" and "writable" in ok.detail and not (tmp_path / "runs").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    bad = log_dir_check(blocker / "runs")
    assert bad.level == "error" and "not a directory" in bad.detail
    full = log_dir_check(tmp_path, min_free_bytes=2**62)
    assert full.level == "error" and "MiB free" in full.detail and "\n" not in full.detail
    assert list(tmp_path.iterdir()) == [blocker]  # the probe left nothing behind


def test_preflight_reports_the_log_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cfg = parse_config(mock_config_data(), "<t>")
    with open_devices(cfg) as dev:
        rep = preflight(cfg, dev, Found(), log_dir=blocker / "run")
    assert not rep.ok and levels(rep)["log dir"] == "error"
