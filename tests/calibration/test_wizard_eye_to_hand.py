"""The eye-to-hand wizard end to end in MuJoCo: a board on the simulated Panda's flange, seen by the
world's fixed camera (config/eye-to-hand-sim.yaml), rendered by MuJoCo (EGL).

The world renders the arm with the nominal model; the wizard plans and solves with a perturbed one
(joint offsets 0.1 deg, link placements 0.5 mm / 0.05 deg: ``calibration.kinematic_error``), so its
FK is off as a real arm's is. T_base_camera must come out close to the camera's true pose, within
the reported 1 sigma's reach; the session re-solves as eye-to-hand without being told, a damaged
sample is skipped with one line, and too few poses are refused before anything moves.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.kinematic_error import perturbed_kinematics
from calibration.sim_board import with_flange_board
from calibration.storage import CalibrationSession, HandEyeFileError, check_hand_eye_file, load_hand_eye
from calibration.target import CalibrationTarget
from calibration.wizard import ScriptedConsole, WizardOptions, run_wizard, solve_session
from drivers.transforms import T_from_xyz_rpy, compose, pose_error
from servo_app.control.kinematics import PandaKinematics

CONFIG = Path(__file__).resolve().parents[2] / "config" / "eye-to-hand-sim.yaml"
#: The wizard's guess of the board mount is off by ~14 mm / ~3 deg.
GUESS_ERROR = T_from_xyz_rpy((0.008, -0.006, 0.010), (0.03, -0.02, 0.04))
FAST = {"speed_factor": 0.5, "settle_s": 0.1}


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    t, r = pose_error(A, B)
    return t * 1e3, math.degrees(r)


def _world(tmp: Path):
    from servo_app.config import load_config

    target = CalibrationTarget()
    sim = load_config(CONFIG).sim_params
    world, Y_true = with_flange_board(sim, target, tmp)
    return world, Y_true


def _run(tmp: Path, session: Path, kinematics, Y_guess, options: WizardOptions, console=None):
    """``run_wizard`` on the MuJoCo arm and fixed camera; returns (result, console, true T_base_camera)."""
    from drivers.device import BackendContext
    from drivers.mujoco.camera import MujocoCamera, MujocoCameraParams
    from drivers.mujoco.robot import MujocoRobot
    from drivers.mujoco.world import PARAMS_KEY

    world, _ = _world(tmp)
    ctx = BackendContext()
    ctx.set(PARAMS_KEY, world)
    console = ScriptedConsole() if console is None else console
    with MujocoRobot(None, ctx) as robot, MujocoCamera(MujocoCameraParams(camera="stereo_left"), ctx) as cam:
        res = run_wizard(
            cam,
            robot,
            session,
            kinematics=kinematics,
            T_flange_target_guess=Y_guess,
            options=options,
            console=console,
            output=session.parent / f"{session.name}.yaml",
        )
        assert robot.error() is None
        T_true = cam.world.truth.T_base_camera("stereo_left")
        moved = cam.world.truth.q()
    return res, console, T_true, moved


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory):
    pytest.importorskip("mujoco")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MUJOCO_GL", "egl")
        tmp = tmp_path_factory.mktemp("e2h")
        nominal = PandaKinematics()
        real_model = perturbed_kinematics(nominal, np.random.default_rng(5))  # what the solver believes
        _, Y_true = _world(tmp)
        options = WizardOptions(n_poses=14, seed=2, setup="eye-to-hand", **FAST)
        res, console, T_true, _ = _run(tmp, tmp / "s", real_model, compose(Y_true, GUESS_ERROR), options)
        yield res, console, T_true, Y_true, real_model, tmp


def test_eye_to_hand_wizard_recovers_the_fixed_camera(sim_run) -> None:
    """The reported 1 sigma covers the noise; the arm's FK error (known here: the world renders the
    nominal model) biases T_base_camera as a whole, by at most the FK error at the poses plus its
    rotation over the lever arm from the flange to the camera."""
    res, console, T_true, Y_true, solver_kin, _ = sim_run
    assert res.ok, console.text
    e2h = res.solve.eye_to_hand
    assert e2h is not None and res.solve.setup == "eye-to-hand"
    et, er = _err(T_true, e2h.T_base_camera)
    yt, yr = _err(Y_true, e2h.T_flange_target)
    r = e2h.hand_eye.residuals()
    sigma_mm, sigma_deg = r["std_translation_mm"], r["std_rotation_deg"]
    nominal = PandaKinematics()
    samples = res.solve.session.samples()
    fk = np.array([_err(nominal.fk(s.q), solver_kin.fk(s.q)) for s in samples])
    lever_m = max(float(np.linalg.norm(T_true[:3, 3] - s.T_base_flange[:3, 3])) for s in samples)
    print(
        f"eye-to-hand wizard (MuJoCo, FK errors {fk[:, 0].max():.2f} mm / {fk[:, 1].max():.3f} deg): "
        f"T_base_camera error {et:.3f} mm / {er:.4f} deg, reported 1 sigma {sigma_mm:.3f} mm / "
        f"{sigma_deg:.4f} deg; T_flange_target {yt:.3f} mm / {yr:.4f} deg; {e2h.hand_eye.n_poses} poses"
    )
    bound_mm = fk[:, 0].max() + math.radians(fk[:, 1].max()) * lever_m * 1e3 + 3 * sigma_mm
    assert et <= bound_mm and er <= fk[:, 1].max() + 3 * sigma_deg, e2h.summary()
    assert yt < 3.0 and yr < 0.3, e2h.summary()  # the mount is relative to the flange: hardly biased
    assert res.n_captured == 15 and "planned 14 poses" in console.text
    assert "T_base_camera" in console.text and "T_flange_camera" not in console.text


def test_cli_on_the_sim_config_is_within_the_reported_sigma(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The CLI on config/eye-to-hand-sim.yaml with the FK the world renders: no bias, so the error
    against the true camera pose is within 3 reported sigma."""
    pytest.importorskip("mujoco")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    out = tmp_path / "e2h.yaml"
    argv = ["calibrate", "--eye-to-hand", "--config", str(CONFIG), "--session", str(tmp_path / "s")]
    assert _cli([*argv, "--poses", "10", "--speed", "0.5", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    m = re.search(
        r"T_base_camera error ([0-9.]+) mm / ([0-9.]+) deg \(reported 1 sigma ([0-9.]+) mm / ([0-9.]+) deg\)",
        text,
    )
    assert m, text
    et, er, st, sr = (float(v) for v in m.groups())
    assert et <= 3 * st and er <= 3 * sr, text
    assert check_hand_eye_file(out, setup="eye-to-hand") == []


def test_the_result_files_name_the_fixed_camera(sim_run) -> None:
    res, *_ = sim_run
    meta = yaml.safe_load((res.session / "session.yaml").read_text())
    assert meta["setup"] == "eye-to-hand" and "T_flange_target_guess" in meta
    assert res.output == res.session.parent / "s.yaml"
    for path in (res.output, res.session / "eye_to_hand.yaml"):
        doc = yaml.safe_load(path.read_text())
        assert doc["format"] == "rgbd-servo/eye-to-hand" and doc["setup"] == "eye-to-hand"
        assert np.allclose(doc["T_base_camera"], res.solve.eye_to_hand.T_base_camera)
        assert "T_flange_target" in doc and "T_flange_camera" not in doc and "T_base_target" not in doc
        assert doc["residuals"]["std_translation_mm"] > 0
        assert check_hand_eye_file(path, setup=None) == []
    assert not (res.session / "hand_eye.yaml").exists()
    # The servo reads eye-in-hand files only: the pre-flight and the loader say why.
    problems = check_hand_eye_file(res.output)
    assert len(problems) == 1 and "eye-to-hand calibration" in problems[0]
    with pytest.raises(HandEyeFileError, match="eye-to-hand calibration"):
        load_hand_eye(res.output)


def test_the_session_resolves_as_eye_to_hand_and_skips_a_damaged_sample(sim_run, tmp_path: Path) -> None:
    res, *_ = sim_run
    again = solve_session(res.session, write=False)
    assert again.setup == "eye-to-hand"
    assert np.allclose(again.eye_to_hand.T_base_camera, res.solve.eye_to_hand.T_base_camera, atol=1e-9)
    copy = tmp_path / "copy"
    shutil.copytree(res.session, copy)
    (copy / "samples" / "sample_003.yaml").write_text("q: [0.1, 0.2\n")  # truncated by a crash
    lines: list[str] = []
    solved = solve_session(copy, warn=lines.append)
    assert solved.result.ok
    assert [line for line in lines if "sample_003" in line] == [lines[0]] and len(lines) == 1
    assert "sample_003.yaml" in lines[0] and "not valid YAML" in lines[0]
    assert solved.result.n_poses == 14 and (copy / "eye_to_hand.yaml").is_file()


def test_resume_proposes_new_poses_and_keeps_the_setup(sim_run, tmp_path: Path) -> None:
    res, _, _, Y_true, kin, tmp = sim_run
    session = tmp_path / "resumed"
    shutil.copytree(res.session, session)  # the module's session stays as the wizard left it
    before = CalibrationSession.open(session).samples()
    options = WizardOptions(n_poses=3, seed=2, setup="eye-to-hand", resume=True, **FAST)
    again, console, *_ = _run(tmp, session, kin, compose(Y_true, GUESS_ERROR), options)
    assert again.ok, console.text
    after = CalibrationSession.open(session).samples()
    assert len(after) == len(before) + 4  # start pose + 3 planned
    first = np.array([s.T_base_flange[:3, 3] for s in before])
    for s in after[len(before) + 1 :]:
        assert np.min(np.linalg.norm(first - s.T_base_flange[:3, 3], axis=1)) > 0.005
    # The session stays eye-to-hand: resuming it as eye-in-hand is refused before anything moves.
    wrong = WizardOptions(n_poses=3, seed=2, resume=True, **FAST)
    from drivers.device import BackendContext
    from drivers.mujoco.camera import MujocoCamera, MujocoCameraParams
    from drivers.mujoco.robot import MujocoRobot

    ctx = BackendContext()
    with MujocoRobot(None, ctx) as robot, MujocoCamera(MujocoCameraParams(camera="stereo_left"), ctx) as cam:
        q0 = robot.state().q.copy()
        refused = run_wizard(
            cam,
            robot,
            session,
            kinematics=kin,
            T_flange_camera_guess=np.eye(4),
            options=wrong,
            console=ScriptedConsole(),
        )
        assert np.allclose(robot.state().q, q0)
    assert refused.solve is None and "it is an eye-to-hand session" in refused.error
    assert len(CalibrationSession.open(session).samples()) == len(after)


# -- CLI ------------------------------------------------------------------------------------------
def _cli(argv: list[str]) -> int:
    from servo_app.commands import calibrate

    parser = argparse.ArgumentParser(prog="rgbd-servo")
    calibrate.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_cli_solve_reads_the_setup_from_the_session(sim_run, capsys: pytest.CaptureFixture[str]) -> None:
    res, *_ = sim_run
    assert _cli(["calibrate", "solve", str(res.session), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["setup"] == "eye-to-hand" and "T_flange_camera" not in out
    assert np.allclose(out["T_base_camera"], res.solve.eye_to_hand.T_base_camera, atol=1e-6)
    assert np.allclose(out["T_flange_target"], res.solve.eye_to_hand.T_flange_target, atol=1e-6)
    assert out["sigma_T_base_camera"]["translation_mm"] > 0
    assert _cli(["calibrate", "solve", str(res.session), "--eye-to-hand"]) == 0
    assert "T_base_camera" in capsys.readouterr().out
    assert _cli(["calibrate", "check", str(res.output)]) == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--config", str(CONFIG), "--poses", "3"], "--poses 3"),
        (["--config", "mock"], "the mock camera cannot see a printed board"),
        (["--config", "sim"], "camera.params.camera is 'sr300', not a fixed camera"),
        (["--config", str(CONFIG), "--synthetic"], "eye-in-hand only"),
    ],
)
def test_cli_refuses_before_anything_moves(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _cli(["calibrate", "--eye-to-hand", "--session", str(tmp_path / "s"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Nothing moved" in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()
