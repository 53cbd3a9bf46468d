"""Calibration target detection, the wizard end to end (mock arm + rendered board), re-solving, CLI.

The MuJoCo scene has no textures, so it cannot show a printed board; the
wizard runs on the mock arm (drivers/mock/robot.py, which enforces the Panda's
velocity/acceleration/jerk limits on every 1 ms sample) with a synthetic
camera that renders the ChArUco board by warping its image under the true
pose (calibration/synthetic.py). The ground-truth hand-eye must be recovered.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.storage import CalibrationSession, check_hand_eye_file, load_hand_eye
from calibration.synthetic import SyntheticRig, render_board
from calibration.target import CalibrationTarget, TargetSpec
from calibration.wizard import ScriptedConsole, WizardOptions, run_wizard, solve_session
from drivers.mock.robot import MockRobot
from drivers.transforms import R_from_thetau, T_from_xyz_rpy, compose, make_T, pose_error
from drivers.types import Intrinsics
from servo_app.control.kinematics import PandaKinematics

INTR = Intrinsics(617.0, 617.0, 319.5, 239.5, 640, 480)
#: True mount: Franka-hand-like -45 deg about z, 6 cm ahead, a little off-axis and tilted.
X_TRUE = T_from_xyz_rpy((0.035, -0.03, 0.06), (0.02, -0.03, -math.pi / 4))
#: The wizard's starting guess is off by ~14 mm / ~3 deg: it must only be good enough to plan.
X_GUESS = compose(X_TRUE, T_from_xyz_rpy((0.008, -0.006, 0.010), (0.03, -0.02, 0.04)))
#: Faster motion than the wizard's cautious default (keeps the tests cheap; limits still enforced).
FAST = {"speed_factor": 0.5, "settle_s": 0.1}


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


def _open_mock_robot() -> MockRobot:
    robot = MockRobot()
    robot.open()
    return robot


def _open_board_camera(kin: PandaKinematics, robot, board_offset_m=None):
    """The synthetic camera on ``robot``'s flange (mount ``X_TRUE``), opened; the board faces the
    arm's current pose, moved by ``board_offset_m`` (base frame, m) when given."""
    target = CalibrationTarget()
    rig = SyntheticRig.facing_board(X_TRUE, robot.state().q, kin.fk, target)
    if board_offset_m is not None:
        rig.T_base_target = compose(rig.T_base_target, make_T(np.eye(3), board_offset_m))
    camera = rig.camera(robot, target=target)
    camera.open()
    return camera


def _run_wizard(robot, session: Path, kin: PandaKinematics, console=None, board_offset_m=None, **kw):
    """``run_wizard`` on ``robot`` with the synthetic board camera (``_open_board_camera``), starting
    from the hand-eye guess ``X_GUESS``; returns (result, console: a new ``ScriptedConsole`` by default)."""
    console = ScriptedConsole() if console is None else console
    camera = _open_board_camera(kin, robot, board_offset_m)
    res = run_wizard(
        camera, robot, session, kinematics=kin, T_flange_camera_guess=X_GUESS, console=console, **kw
    )
    return res, console


def _err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    t, r = pose_error(A, B)
    return t * 1e3, math.degrees(r)


# -- target ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "spec",
    [
        TargetSpec(),
        TargetSpec(squares_x=9, squares_y=6, square_m=0.03, marker_m=0.022, dictionary="DICT_4X4_50"),
        TargetSpec(kind="aruco_grid", squares_x=5, squares_y=4, marker_m=0.04, separation_m=0.01),
    ],
)
def test_detection_recovers_the_rendered_pose(spec: TargetSpec) -> None:
    target = CalibrationTarget(spec)
    rng = np.random.default_rng(1)
    for _ in range(3):
        R = R_from_thetau(rng.normal(size=3) * 0.3)
        T = make_T(R, np.array([0.0, 0.0, 0.4]) - R @ target.center + rng.normal(size=3) * 0.02)
        det = target.detect(render_board(target, T, INTR, noise_std=1.0, rng=rng), INTR)
        assert det.ok, det.message
        assert det.n_points == len(target.points)
        et, er = _err(T, det.T_camera_target)
        assert et < 0.5 and er < 0.1, (et, er)
        assert det.reprojection_rms_px < 0.5
        # Object points are the board's own points (target frame, metres).
        assert np.all(np.isin(det.object_points.round(6), target.points.round(6)).all(axis=1))


def test_detection_failures_are_explained() -> None:
    target = CalibrationTarget()
    blank = np.full((480, 640, 3), 128, np.uint8)
    det = target.detect(blank, INTR)
    assert not det.ok and "no ChArUco corners" in det.message and np.isnan(det.distance_m())
    with pytest.raises(ValueError, match="image is 320x240 but intrinsics are 640x480"):
        target.detect(blank[:240, :320], INTR)
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        TargetSpec(dictionary="DICT_9X9_1")
    with pytest.raises(ValueError, match="smaller than square_m"):
        TargetSpec(square_m=0.02, marker_m=0.03)


# -- wizard, auto mode ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def auto_run(tmp_path_factory: pytest.TempPathFactory, kin: PandaKinematics):
    tmp = tmp_path_factory.mktemp("wizard")
    robot = _open_mock_robot()
    options = WizardOptions(n_poses=12, seed=3, **FAST)
    res, console = _run_wizard(robot, tmp / "session", kin, options=options, output=tmp / "hand_eye.yaml")
    return res, robot, console, tmp


def test_wizard_auto_recovers_ground_truth(auto_run) -> None:
    res, robot, console, _ = auto_run
    assert res.ok, console.text
    r = res.solve.result
    et, er = _err(X_TRUE, r.T_flange_camera)
    print(
        f"wizard (auto, mock arm): {r.n_poses} poses, error {et:.3f} mm / {er:.4f} deg, "
        f"consistency {r.consistency.rms_mm:.3f} mm, reprojection {r.reprojection_rms_px:.3f} px"
    )
    assert et < 0.5 and er < 0.05
    assert res.n_captured == 13 and r.n_poses == 13  # start pose + 12 planned
    assert robot.violations == [] and robot.error() is None  # every sample within the Panda's limits
    assert np.max(np.abs(robot.state().q - robot.params.q0)) < 1e-3  # returned to the start pose
    assert "planned 12 poses" in console.text and "verdict: OK" in console.text


def test_wizard_writes_everything_it_recorded(auto_run) -> None:
    res, _, _, tmp = auto_run
    assert res.output == tmp / "hand_eye.yaml"
    assert check_hand_eye_file(res.output) == []
    assert check_hand_eye_file(res.output, intrinsics=INTR, camera_serial="synthetic-board-0") == []
    cal = load_hand_eye(res.output)
    assert np.array_equal(cal.T_flange_camera, res.solve.result.T_flange_camera)
    session = CalibrationSession.open(res.session)
    samples = session.samples()
    assert len(samples) == 13 and session.incomplete() == []
    assert all(s.meta["detection"]["usable"] for s in samples)
    # Recorded poses are FK of the recorded joints (what the solve trusts).
    kin = PandaKinematics()
    for s in samples:
        assert np.allclose(kin.fk(s.q), s.T_base_flange, atol=1e-12)
    assert (res.session / "report.txt").read_text().count("verdict: OK") == 1
    assert (res.session / "hand_eye.yaml").is_file()


def test_resolving_the_session_reproduces_the_result(auto_run) -> None:
    res, *_ = auto_run
    again = solve_session(res.session, write=False)
    assert np.allclose(again.result.T_flange_camera, res.solve.result.T_flange_camera, atol=1e-9)
    assert again.used == tuple(f"sample_{k:03d}" for k in range(13))


def test_interrupted_session_still_solves(auto_run, tmp_path: Path) -> None:
    res, *_ = auto_run
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(res.session, copy)
    (copy / "samples" / "sample_004.yaml").unlink()  # crash after writing image 4, before its pose
    (copy / "samples" / "sample_013.png").write_bytes(b"\x89PNG partial")  # crash mid-capture
    solved = solve_session(copy)
    skipped = dict(solved.skipped)
    assert set(skipped) == {"sample_004", "sample_013"} and "interrupted" in skipped["sample_004"]
    assert solved.result.n_poses == 12 and solved.result.ok
    assert _err(X_TRUE, solved.result.T_flange_camera)[0] < 0.5


# -- wizard, manual mode --------------------------------------------------------------------------
class Operator(ScriptedConsole):
    """Plays the operator of --manual: reads the printed target joints and moves the arm there
    (here with the mock arm's own motion; on hardware by hand in guiding mode), skips one pose."""

    def __init__(self, robot: MockRobot, skip: int) -> None:
        super().__init__()
        self.robot, self.skip, self.q_target, self.poses = robot, skip, None, 0

    def say(self, text: str) -> None:
        super().say(text)
        m = re.search(r"target joints \(rad\): (.*)", text)
        if m:
            self.q_target = np.array([float(v) for v in m.group(1).split()])

    def ask(self, prompt: str) -> str:
        self.prompts.append(prompt)
        if "move the arm there by hand" in prompt:
            self.poses += 1
            if self.poses == self.skip:
                return "s"
            from calibration.motion import move_to

            self.robot.activate()  # the "hand" moving the arm; the wizard itself never activates it here
            move_to(self.robot, self.q_target, speed_factor=0.5, settle_s=0.05)
            self.robot.deactivate()
        return ""


def test_wizard_manual_mode(tmp_path: Path, kin: PandaKinematics) -> None:
    robot = _open_mock_robot()
    op = Operator(robot, skip=3)
    res, _ = _run_wizard(
        robot, tmp_path / "s", kin, op, options=WizardOptions(n_poses=9, manual=True, seed=1)
    )
    assert res.ok, op.text
    assert res.n_captured == 9  # start + 8 of 9 planned (one skipped)
    assert any("Aim the camera at the board" in p for p in op.prompts)
    assert "move the camera" in op.text  # hand-guiding hints
    et, er = _err(X_TRUE, res.solve.result.T_flange_camera)
    assert et < 0.8 and er < 0.08
    assert res.output is None


def test_wizard_without_the_board_in_view(tmp_path: Path, kin: PandaKinematics) -> None:
    robot = _open_mock_robot()
    res, _ = _run_wizard(robot, tmp_path / "s", kin, board_offset_m=(2.0, 0.0, 0.0))  # 2 m to the side
    assert not res.ok and res.solve is None and "not visible" in res.error
    assert robot.commands_executed == 0  # nothing moved
    assert len(CalibrationSession.open(tmp_path / "s").samples()) == 1  # the failed capture is still kept


def test_too_few_poses_are_refused_before_anything_moves(tmp_path: Path, kin: PandaKinematics) -> None:
    robot = _open_mock_robot()
    options = WizardOptions(n_poses=5, **FAST)
    res, _ = _run_wizard(robot, tmp_path / "s", kin, options=options, output=tmp_path / "he.yaml")
    assert res.solve is None and "cannot reach the 8" in res.error and "nothing moved" in res.error
    assert robot.commands_executed == 0 and res.n_captured == 0
    assert not (tmp_path / "he.yaml").exists()


def test_cli_refuses_too_few_poses_before_anything_moves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["calibrate", "--config", "mock", "--session", str(tmp_path / "s"), "--poses", "5"]
    assert _cli(argv) == 2
    err = capsys.readouterr().err
    assert "--poses 5" in err and "Nothing moved" in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()


def test_wizard_reports_a_failed_solve(tmp_path: Path, kin: PandaKinematics) -> None:
    """Enough poses planned, but one skipped by the operator: the solve refuses 7, --resume is advised."""
    robot = _open_mock_robot()
    op = Operator(robot, skip=3)
    options = WizardOptions(n_poses=7, manual=True, seed=1)
    res, _ = _run_wizard(robot, tmp_path / "s", kin, op, options=options, output=tmp_path / "he.yaml")
    assert res.solve is None and "only 7 poses; need at least 8" in res.error, op.text
    assert not (tmp_path / "he.yaml").exists()
    assert "FAILED" in (tmp_path / "s" / "report.txt").read_text()
    assert "--resume" in op.text


def test_wizard_on_the_mujoco_arm_with_fk_errors(
    tmp_path: Path, kin: PandaKinematics, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The simulated Panda's servos (lag, settling) move the camera; the board is rendered from an arm
    whose kinematic parameters differ from the nominal model the solver gets (joint offsets 0.1 deg,
    link placements 0.5 mm / 0.05 deg), as on real hardware. The result must still be close and no
    worse than the best OpenCV method on the same data."""
    pytest.importorskip("mujoco")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    from calibration.handeye import solve_linear
    from calibration.kinematic_error import perturbed_kinematics
    from drivers.device import BackendContext
    from drivers.mujoco.robot import MujocoRobot

    real = perturbed_kinematics(kin, np.random.default_rng(5))
    with MujocoRobot(None, BackendContext()) as robot:
        target = CalibrationTarget()
        rig = SyntheticRig.facing_board(X_TRUE, robot.state().q, real.fk, target)  # rendered by the real arm
        camera = rig.camera(robot, target=target)
        camera.open()
        console = ScriptedConsole()
        res = run_wizard(
            camera,
            robot,
            tmp_path / "s",
            kinematics=kin,  # the solver's nominal FK
            T_flange_camera_guess=X_GUESS,
            console=console,
            options=WizardOptions(n_poses=14, seed=2, **FAST),
        )
        assert robot.error() is None
    assert res.solve is not None, console.text
    r = res.solve.result
    et, er = _err(X_TRUE, r.T_flange_camera)
    samples_G = [s.T_base_flange for s in res.solve.session.samples()]
    dets = [m for m in (s.meta["detection"] for s in res.solve.session.samples())]
    C = [np.array(d["T_camera_target"]) for d in dets]
    cv = [_err(X_TRUE, m.T_flange_camera) for m in solve_linear(samples_G, C) if m.ok]
    best_t, best_r = min(e[0] for e in cv), min(e[1] for e in cv)
    print(
        f"wizard (MuJoCo arm, FK errors): {et:.3f} mm / {er:.4f} deg; best OpenCV {best_t:.3f} / {best_r:.4f}"
    )
    assert et < 5.0 and er < 0.5, r.summary()  # the FK errors move the best X by a few mm
    assert et <= 1.1 * best_t + 0.1 and er <= 1.1 * best_r + 0.01, r.summary()


# -- CLI ------------------------------------------------------------------------------------------
def _cli(argv: list[str]) -> int:
    from servo_app.commands import calibrate

    parser = argparse.ArgumentParser(prog="rgbd-servo")
    calibrate.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_cli_solve_check_board(auto_run, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res, *_ = auto_run
    out = tmp_path / "he.yaml"
    assert _cli(["calibrate", "solve", str(res.session), "--output", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["n_poses"] == 13 and report["output"] == str(out)
    assert np.allclose(report["T_flange_camera"], X_TRUE, atol=1e-3)
    assert _cli(["calibrate", "check", str(out)]) == 0
    assert capsys.readouterr().out.startswith("OK:")
    nominal = Path(__file__).resolve().parents[2] / "config" / "calibration" / "hand_eye_lab.yaml"
    assert _cli(["calibrate", "check", str(nominal)]) == 1
    assert "nominal value" in capsys.readouterr().out
    assert _cli(["calibrate", "check", str(nominal), "--allow-nominal"]) == 0
    assert _cli(["calibrate", "solve", str(tmp_path / "nothing")]) == 2
    # The printable board: the pattern at 300 dpi is detected with the stated geometry.
    png = tmp_path / "board.png"
    assert _cli(["calibrate", "board", str(png), "--dpi", "150"]) == 0
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    px_per_mm = 150 / 25.4
    assert abs(img.shape[0] - 220 * px_per_mm) <= 1 and abs(img.shape[1] - 300 * px_per_mm) <= 1  # + margins
    flat = Intrinsics(800.0, 800.0, img.shape[1] / 2, img.shape[0] / 2, img.shape[1], img.shape[0])
    assert CalibrationTarget().detect(img, flat).n_points == 24


def test_cli_wizard_on_the_mock_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``rgbd-servo calibrate`` on config/mock.yaml: the mock camera cannot see a board, so a synthetic
    board camera is used with the config's hand-eye as ground truth, recovered from a wrong guess."""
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
    assert _cli([*argv, "--output", str(out)]) == 0
    text = capsys.readouterr().out
    m = re.search(r"synthetic ground truth: error ([0-9.]+) mm / ([0-9.]+) deg", text)
    assert m and float(m.group(1)) < 0.5 and float(m.group(2)) < 0.05, text
    assert check_hand_eye_file(out) == []
    # --resume adds poses to the same session; the board options must match the recorded target.
    assert _cli([*argv, "--resume", "--poses", "2", "--seed", "1"]) == 0
    samples = CalibrationSession.open(tmp_path / "s").samples()
    assert len(samples) == 9 + 3
    # --resume proposes new poses: none of the two new planned poses repeats an earlier one.
    first = np.array([s.T_base_flange[:3, 3] for s in samples[:9]])
    for s in samples[10:]:
        assert np.min(np.linalg.norm(first - s.T_base_flange[:3, 3], axis=1)) > 0.005
    with pytest.raises(SystemExit):
        _cli(["calibrate", "--squares", "7by5"])
