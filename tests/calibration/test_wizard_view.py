"""The calibration wizard in the rerun viewer: what is logged, viewer problems, ``calibrate --view*``.

The wizard runs on the mock arm with the synthetic board camera (as in ``test_wizard.py``); the
view logs to an ``.rrd`` file that is read back, or to a headless rerun gRPC proxy standing in for
a running viewer. No timing is asserted.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calibration.storage import check_hand_eye_file
from calibration.wizard import ScriptedConsole, WizardOptions, run_wizard
from servo_app.control.kinematics import PandaKinematics
from servo_app.view.address import free_port, probe
from tests.calibration.test_wizard import FAST, X_GUESS, _open_board_camera, _open_mock_robot

pytest.importorskip("rerun")

from servo_app.view import calibration as cv  # needs rerun
from servo_app.view import sinks
from tests.view.helpers import grpc_proxy, read_entities

OPTIONS = WizardOptions(n_poses=8, seed=3, **FAST)


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


def _wizard(tmp: Path, kin: PandaKinematics, viewer: Any, console: Any = None) -> Any:
    """The auto wizard on the mock arm (start pose + 8 planned) with ``viewer``; returns the result."""
    robot = _open_mock_robot()
    camera = _open_board_camera(kin, robot)
    return run_wizard(
        camera,
        robot,
        tmp / "session",
        kinematics=kin,
        T_flange_camera_guess=X_GUESS,
        options=OPTIONS,
        console=console if console is not None else ScriptedConsole(),
        output=tmp / "hand_eye.yaml",
        viewer=viewer,
    )


def test_the_wizard_logs_board_detection_and_pose_coverage(tmp_path: Path, kin: PandaKinematics) -> None:
    rrd = tmp_path / "wizard.rrd"
    warnings: list[str] = []
    view = cv.CalibrationView(sinks.file_sink(rrd), warn=warnings.append)
    console = cv.TeeConsole(ScriptedConsole(), view)
    res = _wizard(tmp_path, kin, view, console)
    stats = view.close()
    assert res.ok, console.console.text
    n = res.n_captured
    assert n == 9 and stats.captures == n and stats.error is None and warnings == []
    ent = {path.lstrip("/"): columns for path, columns in read_entities(rrd).items()}
    # the board detection: every captured image, its detected corners and the PnP outline
    assert ent[cv.IMAGE]["Image:buffer"] == n
    assert ent[cv.CORNERS]["Points2D:positions"] == n
    assert ent[cv.BOARD_2D]["LineStrips2D:strips"] == n
    # the pose coverage in the base frame: planned poses, each capture's camera pose and frustum,
    # drawn again with the solved hand-eye; the board from the start pose and from the solve
    assert ent[cv.PLANNED]["Points3D:positions"] == 1
    labels = sorted(e for e in ent if e.startswith(f"{cv.CAPTURES}/") and e.count("/") == 2)
    assert len(labels) == n
    for label in labels:
        assert ent[label]["Transform3D:translation"] == 2  # at the capture, and solved
        assert ent[f"{label}/frustum"]["Pinhole:image_from_camera"] == 1
    assert ent[cv.BOARD]["Transform3D:translation"] == 2
    assert ent[f"{cv.BOARD}/points"]["Points3D:positions"] == 1
    # the coverage measures, one sample per capture
    for path in (cv.USABLE, cv.AXIS_SPREAD, cv.AXIS_SPREAD_MIN, cv.IMAGE_CELLS, cv.REPROJECTION, cv.TILT):
        assert ent[path]["Scalars:scalars"] == n, path
    # the wizard's console lines, the capture verdicts among them, and the solve
    assert ent[cv.LOG]["TextLog:text"] > n + 2
    # the coverage measure is the solver's own: the rotation-axis spread of the same poses
    r = res.solve.result
    assert r.n_poses == n
    assert view.axis_spread_deg() == pytest.approx(r.motion.axis_spread_deg, abs=1e-6)
    assert view.axis_spread_deg() > r.thresholds.min_axis_spread_deg
    assert 0.0 < view.image_cells() <= 1.0
    assert check_hand_eye_file(res.output) == []


def test_the_coverage_measures_follow_the_usable_captures() -> None:
    """Image cells from the detected points (4 x 3 grid); the axis spread needs three usable poses."""
    from drivers.types import Intrinsics

    intr = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    hit = cv._cells_hit(np.array([[0.0, 0.0], [639.0, 479.0], [320.0, 240.0]]), intr, cv.CELLS)
    assert hit.shape == (3, 4) and hit.sum() == 3 and hit[0, 0] and hit[2, 3] and hit[1, 2]
    assert not cv._cells_hit(np.zeros((0, 2)), intr, cv.CELLS).any()
    view = cv.CalibrationView(sinks.memory_sink())
    assert view.axis_spread_deg() == 0.0 and view.image_cells() == 0.0
    view.close()


class _Broken:
    """A viewer whose every method raises."""

    calls = 0

    def __getattr__(self, name: str) -> Any:
        def fail(*args: Any) -> None:
            _Broken.calls += 1
            raise RuntimeError(f"{name} exploded")

        return fail


def test_a_viewer_that_raises_is_one_line_and_the_wizard_goes_on(
    tmp_path: Path, kin: PandaKinematics
) -> None:
    console = ScriptedConsole()
    res = _wizard(tmp_path, kin, _Broken(), console)
    assert res.ok and res.n_captured == 9, console.text
    stopped = [line for line in console.lines if "viewer stopped" in line]
    assert stopped == ["viewer stopped: RuntimeError: started exploded; the wizard goes on"]
    assert _Broken.calls == 1  # dropped after the first failure
    assert "Traceback" not in console.text


def test_a_logging_error_is_reported_once_and_the_wizard_goes_on(
    tmp_path: Path, kin: PandaKinematics, monkeypatch: pytest.MonkeyPatch
) -> None:
    warnings: list[str] = []
    view = cv.CalibrationView(sinks.memory_sink(), warn=warnings.append)
    original = view.rec.log
    calls = {"n": 0}

    def log(*args: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] > 40:  # somewhere inside the captures
            raise ValueError("bad batch")
        original(*args, **kwargs)

    monkeypatch.setattr(view.rec, "log", log)
    console = cv.TeeConsole(ScriptedConsole(), view)
    res = _wizard(tmp_path, kin, view, console)
    stats = view.close()
    assert res.ok and res.n_captured == 9
    assert len(warnings) == 1 and warnings[0].startswith("live view stopped: ValueError: bad batch")
    assert stats.error == "ValueError: bad batch" and 0 < stats.captures < 9
    assert calls["n"] == 41  # nothing was logged after the error


def test_a_viewer_that_goes_away_is_reported_once_and_the_wizard_goes_on(
    tmp_path: Path, kin: PandaKinematics
) -> None:
    warnings: list[str] = []
    sink = sinks.memory_sink()
    view = cv.CalibrationView(sink, warn=warnings.append)
    gone = {"after": 3}

    def problem() -> str | None:
        return (
            "the viewer at rerun+http://127.0.0.1:1/proxy does not answer"
            if view.stats.captures >= 3
            else None
        )

    sink.problem = problem  # type: ignore[method-assign]
    res = _wizard(tmp_path, kin, view, cv.TeeConsole(ScriptedConsole(), view))
    stats = view.close()
    assert res.ok and res.n_captured == 9
    assert len(warnings) == 1 and "does not answer" in warnings[0] and "goes on" in warnings[0]
    assert stats.captures == gone["after"] and "does not answer" in (stats.error or "")


# -- the command line -----------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from servo_app.commands import calibrate

    parser = argparse.ArgumentParser(prog="rgbd-servo")
    calibrate.register(parser.add_subparsers(dest="command"))
    return parser


def _cli(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    return int(args.func(args))


def test_calibrate_takes_the_view_options_of_run(tmp_path: Path) -> None:
    p = _parser()
    a = p.parse_args(["calibrate"])
    assert a.view is None and a.view_connect is None
    assert p.parse_args(["calibrate", "--view"]).view == "native"
    assert p.parse_args(["calibrate", "--view", "web"]).view == "web"
    assert p.parse_args(["calibrate", "--view-connect", "9877"]).view_connect.url == (
        "rerun+http://127.0.0.1:9877/proxy"
    )
    assert p.parse_args(["calibrate", "solve", str(tmp_path)]).dir == tmp_path  # sub-commands unchanged
    with pytest.raises(SystemExit):
        p.parse_args(["calibrate", "--view", "--view-connect", "9877"])


@pytest.fixture
def no_devices(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if the wizard opens its devices (i.e. could move anything)."""
    import servo_app.devices

    def refuse(cfg: Any) -> Any:
        raise AssertionError("a device was opened")

    monkeypatch.setattr(servo_app.devices, "make_context", refuse)


def test_a_view_address_where_nothing_answers_fails_before_anything_moves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_devices: None
) -> None:
    port = free_port()
    argv = ["calibrate", "--config", "mock", "--session", str(tmp_path / "s"), "--poses", "8"]
    assert _cli([*argv, "--view-connect", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rgbd-servo calibrate: no viewer answers at rerun+http://127.0.0.1:{port}/proxy")
    assert "Nothing moved" in err and "a device was opened" not in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()


@pytest.fixture
def grpc_server() -> Any:
    """A headless rerun gRPC proxy (``tests.view.helpers.grpc_proxy``): its port."""
    with grpc_proxy() as (port, _):
        yield port


def test_calibrate_view_connect_shows_the_wizard_in_a_running_viewer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], grpc_server: int
) -> None:
    out = tmp_path / "he.yaml"
    argv = [
        "calibrate",
        "--config",
        "mock",
        "--session",
        str(tmp_path / "s"),
        "--poses",
        "8",
        "--speed",
        "0.5",
    ]
    assert _cli([*argv, "--output", str(out), "--view-connect", str(grpc_server)]) == 0
    captured = capsys.readouterr()
    assert f"live view: logging to the viewer at rerun+http://127.0.0.1:{grpc_server}/proxy" in captured.out
    assert "live view stopped" not in captured.err and "viewer stopped" not in captured.out
    assert check_hand_eye_file(out) == []


def test_calibrate_view_web_prints_the_page_and_ends_the_server(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "calibrate",
        "--config",
        "mock",
        "--session",
        str(tmp_path / "s"),
        "--poses",
        "8",
        "--speed",
        "0.5",
    ]
    assert _cli([*argv, "--view", "web"]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.startswith("live view: open "))
    url = line.split()[3]
    assert url.startswith("http://127.0.0.1:") and "?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url
    port = int(url.split(":")[2].split("/")[0])
    assert probe("127.0.0.1", port, 0.5) is not None  # the server was ended with the wizard
