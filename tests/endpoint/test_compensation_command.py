"""``rgbd-servo calibrate compensation``: bad input refused before motion; in the MuJoCo sim with a
2 cm / 2 deg head error, the fitted file removes the error from the objects and the run converges."""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import servo_app.devices
from calibration.wizard import StdConsole
from servo_app.cli import main
from servo_app.config import apply_overrides, load_config
from servo_app.endpoint.estimator import EndpointEstimator, load_compensation

CONFIG = Path(__file__).resolve().parents[2] / "config" / "stereo-sim.yaml"
HEAD_ERROR = "perception.endpoint.head_error=[0.02, 0.0, 0.0, 0.0, 2.0, 0.0]"  # 2 cm along x, 2 deg about y
#: Fewer, faster poses than the command's cautious default (the Panda's limits are still enforced).
QUICK = ["--poses", "6", "--speed", "0.5"]


def _cmd(*argv: str) -> list[str]:
    return ["calibrate", "compensation", "--config", str(CONFIG), *argv]


@pytest.fixture
def no_devices(monkeypatch: pytest.MonkeyPatch) -> None:
    """Opening a device fails the test: the command must refuse before."""

    from servo_app.commands import run

    def refuse(cfg: object) -> None:
        raise AssertionError("a device was opened")

    monkeypatch.setattr(servo_app.devices, "open_devices", refuse)
    monkeypatch.setattr(run, "open_devices", refuse)


def _config_naming(tmp_path: Path, text: str) -> Path:
    """A copy of stereo-sim.yaml whose compensation_file is ``comp.yaml`` (holding ``text``) next to it."""
    cfg = tmp_path / "stereo.yaml"
    cfg.write_text(
        CONFIG.read_text().replace("    compensation_file: null ", "    compensation_file: comp.yaml ", 1)
    )
    (tmp_path / "comp.yaml").write_text(text)
    return cfg


# -- refused before anything opens ------------------------------------------------------------------
def test_too_few_poses_is_refused_before_any_device_opens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_devices: None
) -> None:
    out = tmp_path / "comp.yaml"
    assert main(_cmd("--poses", "3", "--yes", "--out", str(out))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--poses 3: the fit needs at least 4 usable poses" in err[0]
    assert "Nothing moved, nothing written" in err[0]
    assert not out.exists()


def test_an_existing_garbled_compensation_is_not_replaced_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_devices: None
) -> None:
    garbled = "compensation: [1, 2\n"
    cfg = _config_naming(tmp_path, garbled)
    assert main(["calibrate", "compensation", "--config", str(cfg), "--yes"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'comp.yaml'} exists and is not a usable compensation: not valid YAML" in err
    assert "--force replaces it. Nothing moved, nothing written" in err
    assert (tmp_path / "comp.yaml").read_text() == garbled


def test_a_run_with_a_garbled_or_non_finite_compensation_is_one_config_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_devices: None
) -> None:
    nan_T = "[[.nan, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
    cases = {
        "compensation: [1, 2\n": "not valid YAML",
        f"compensation: {{T: {nan_T}, rms_before_m: 0.04, rms_after_m: 0.001, pairs: 8}}\n": "not finite",
    }
    for text, why in cases.items():
        cfg = _config_naming(tmp_path, text)
        assert main(["run", "--config", str(cfg), "--object", "green", "--no-log"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "perception.endpoint.compensation_file" in err[0] and why in err[0]


def test_a_config_without_the_end_point_estimator_is_refused(
    capsys: pytest.CaptureFixture[str], no_devices: None
) -> None:
    assert main(["calibrate", "compensation", "--config", "sim", "--yes"]) == 2
    assert "for the stereo end-point task" in capsys.readouterr().err


# -- in the sim ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_nothing_moves_before_the_motion_is_confirmed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    prompts: list[str] = []
    monkeypatch.setattr(StdConsole, "ask", lambda self, prompt: prompts.append(prompt) or "no")
    seen: list[tuple[np.ndarray, np.ndarray, int]] = []
    real = servo_app.devices.open_devices

    @contextlib.contextmanager
    def spy(cfg: object) -> Iterator[object]:
        with real(cfg) as devices:
            robot = devices.robot
            activations = []
            monkeypatch.setattr(robot, "activate", lambda: activations.append(1))
            q0 = robot.state().q.copy()
            yield devices
            seen.append((q0, robot.state().q.copy(), len(activations)))

    monkeypatch.setattr(servo_app.devices, "open_devices", spy)
    out = tmp_path / "comp.yaml"
    assert main(_cmd(*QUICK, "--out", str(out))) == 2
    assert len(prompts) == 1 and "Type 'move'" in prompts[0] and "through 6 poses" in prompts[0]
    assert "motion not confirmed: nothing moved, nothing written" in capsys.readouterr().err
    ((q0, q1, activations),) = seen
    assert activations == 0 and np.max(np.abs(q1 - q0)) < 1e-6
    assert not out.exists()


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The command on the sim with the head error: (the file it wrote, its stdout)."""
    out = tmp_path_factory.mktemp("compensation") / "comp.yaml"
    capture = pytest.MonkeyPatch()
    asked: list[str] = []
    capture.setattr(StdConsole, "ask", lambda self, prompt: asked.append(prompt) or "")
    stdout = io.StringIO()
    capture.setattr(sys, "stdout", stdout)
    try:
        code = main(_cmd(*QUICK, "--yes", "--out", str(out), "--set", HEAD_ERROR))
    finally:
        capture.undo()
    assert code == 0, stdout.getvalue()
    assert not asked  # --yes: no question
    return out, stdout.getvalue()


@pytest.mark.slow
def test_the_command_fits_a_compensation_that_removes_the_head_error(fitted: tuple[Path, str]) -> None:
    path, text = fitted
    comp = load_compensation(path)
    # a 2 cm / 2 deg head error puts the marker ~4-5 cm off; the fit leaves the centroids' bias
    assert comp.rms_before_m > 0.03
    assert comp.rms_after_m < 0.003 and comp.rms_after_m < comp.rms_before_m / 15
    assert comp.n >= 5
    assert "residual before: RMS" in text and f"wrote {path}" in text
    assert "--set perception.endpoint.compensation_file=" in text  # not the configured file: how to use it


@pytest.mark.slow
def test_with_the_compensation_the_objects_are_where_they_are_and_the_run_converges(
    fitted: tuple[Path, str],
) -> None:
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.session import RunOptions, ServoSession

    cfg = apply_overrides(
        load_config(CONFIG),
        {
            "perception.endpoint.object": "green",
            "perception.endpoint.head_error": [0.02, 0.0, 0.0, 0.0, 2.0, 0.0],
            "perception.endpoint.compensation_file": str(fitted[0]),
        },
    )

    class Twin(EndpointEstimator):
        """The compensated estimator the loop uses, and an uncompensated one on the same frames."""

        def __init__(self, *args, **kw) -> None:
            super().__init__(*args, **kw)
            self.raw = EndpointEstimator(self.params, None, self.T_cdes_object)

        def estimate(self, frame):
            self.raw.estimate(frame)
            return super().estimate(frame)

    p = EndpointEstimator.params_for_config(cfg.perception.params("endpoint"), cfg)
    est = Twin(p, load_compensation(fitted[0]), np.asarray(cfg.servo.T_cdes_object))
    with open_devices(cfg) as devices:
        summary = run_lockstep(
            ServoSession(cfg, devices, RunOptions(write_log=False, max_time_s=15.0), estimator=est)
        )
    assert summary["converged"], summary["end_reason"]
    assert summary["final_true_error"]["t_mm"] < 2.5
    errors = {}
    for o in cfg.sim_params.stereo_task.objects:
        without, with_ = est.raw.centre(o.name), est.centre(o.name)
        assert without is not None and with_ is not None, o.name
        errors[o.name] = (np.linalg.norm(without - o.centre()), np.linalg.norm(with_ - o.centre()))
    for name, (without, with_) in errors.items():
        assert without > 0.03 and with_ < 0.005 and with_ < without / 8, (name, without, with_)


@pytest.mark.slow
def test_too_few_poses_with_the_marker_seen_is_a_clear_error_and_nothing_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from servo_app.endpoint import compensation_motion as cm

    real = cm.measure_marker
    calls: list[int] = []

    def hidden_after_the_first_pose(estimator: EndpointEstimator, frame: object) -> cm.MarkerMeasurement:
        calls.append(1)
        if len(calls) > 3:  # the first pose's 3 frames
            return cm.MarkerMeasurement(None, "marker: not in the right view")
        return real(estimator, frame)  # type: ignore[arg-type]

    monkeypatch.setattr(cm, "measure_marker", hidden_after_the_first_pose)
    out = tmp_path / "comp.yaml"
    assert main(_cmd("--poses", "4", "--speed", "0.5", "--yes", "--out", str(out))) == 2
    captured = capsys.readouterr()
    assert "pose 2/4: skipped: marker: not in the right view" in captured.out
    assert "only 1 usable pose(s) of 4; the fit needs at least 4" in captured.err
    assert "Nothing written" in captured.err and not out.exists()
