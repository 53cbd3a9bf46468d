"""``rgbd-servo calibrate``: hand-eye calibration, eye-in-hand or eye-to-hand.

* ``rgbd-servo calibrate [--config CFG] [--manual] [--poses N] [--output FILE] [--view [web] |
  --view-connect ADDR] ...`` runs the wizard (:mod:`calibration.wizard`) on the config's camera
  and arm. ``--view`` / ``--view web`` / ``--view-connect ADDR`` show the board detection and the
  pose coverage in rerun as they happen (:mod:`servo_app.view.calibration`), like ``run --view``:
  the viewer is started or probed before any device opens (one error line, exit status 2, nothing
  moves), and a viewer that goes away later is one warning while the wizard goes on.
  Every capture is saved to the session folder (``--session DIR``, default
  ``<run.log_dir>/calibration/<UTC time>``) as it happens; ``--resume`` adds
  poses to an existing session. ``--manual``: the operator moves the arm by
  hand (guiding mode) and presses Enter at each pose -- the way to calibrate
  on hardware. Without it the arm moves by itself (simulation; a real arm asks
  for confirmation first, ``--yes`` skips it).
  Cameras that cannot see a printed board (``mock``, ``mujoco``) are replaced
  by a synthetic board camera (:mod:`calibration.synthetic`, also forced with
  ``--synthetic``): the config's hand-eye transform is then the ground truth,
  the wizard starts from a deliberately wrong guess, and the error of the
  result against the truth is printed.
* ``rgbd-servo calibrate --eye-to-hand [--target-guess X Y Z R P Y] ...``: the same wizard for a
  camera fixed in the world with the board on the flange (:mod:`calibration.eye_to_hand`):
  it writes ``T_base_camera`` and ``T_flange_target`` (``eye_to_hand.yaml`` in the session).
  On the simulator (``camera.backend: mujoco`` with a fixed camera, ``stereo_left`` /
  ``stereo_right``, e.g. ``--config eye-to-hand-sim``) the ``--board`` pattern is put on the
  flange (``sim.flange_board``) and the error against the sim's truth is printed.
* ``rgbd-servo calibrate solve DIR [--output FILE] [--board FILE] [--intrinsics FILE]
  [--eye-to-hand | --eye-in-hand]`` re-solves a saved session as the setup it recorded (or the
  one given); a damaged or missing sample file is skipped with one line on stderr naming it.
* ``rgbd-servo calibrate check FILE`` validates a hand-eye or eye-to-hand file (what the servo
  pre-flight checks); exit status 0 when usable, 1 otherwise.
* ``rgbd-servo calibrate board OUT.png [--board KIND|FILE] [--dpi 300]`` writes the
  printable board and its board YAML file.
* ``rgbd-servo calibrate intrinsics IMAGES... --board FILE [--output F.yaml]
  [--compare F.yaml | --compare-camera --config CFG]`` calibrates a camera's
  intrinsics (the file the basler backend reads) or checks given ones.
* ``rgbd-servo calibrate stereo LEFT RIGHT --board FILE [--output F.yaml]``
  calibrates a fixed stereo head (the file ``calibration.stereo_file`` loads).
* ``rgbd-servo calibrate compensation --config CFG [--poses N] [--out FILE] [--yes] [--force]``
  (the stereo end-point task): drives the gripper marker through N poses in front of the
  fixed head, pairs the marker measured by the head (uncompensated) with its FK position and
  fits paper 2's compensating transform (:mod:`servo_app.endpoint.compensation_motion`); the
  file is what ``perception.endpoint.compensation_file`` loads.

Exit status: 0 success, 1 a calibration that misses the quality thresholds (or
a file with problems, or compared intrinsics that disagree), 2 an error (bad
options or input file, a session that cannot be opened, no board in view,
rejected data such as too few poses or poor image coverage, an output file that
exists without ``--force``, motion not confirmed).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np
from pydantic import ValidationError

if TYPE_CHECKING:
    from calibration.handeye_inputs import NoiseModel, Thresholds
    from calibration.target import TargetSpec
    from drivers.types import Intrinsics

#: Error of the initial hand-eye guess in synthetic mode (m, rad): the wizard must not need the truth.
SYNTHETIC_GUESS_ERROR = ((0.008, -0.006, 0.010), (0.03, -0.02, 0.04))


# -- shared options -------------------------------------------------------------
def _fail(command: str, message: object) -> int:
    """Print one error line for ``command`` and return the error exit status (2)."""
    print(f"rgbd-servo {command}: {message}", file=sys.stderr)
    return 2


def _die(message: str) -> NoReturn:
    """Print one error line and exit with the error status (2): bad options or input files."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def _warn(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _add_board_args(p: argparse.ArgumentParser) -> None:
    from calibration.target import BOARD_KINDS

    g = p.add_argument_group("calibration board (or one board YAML file: --board FILE.yaml)")
    g.add_argument(
        "--board",
        default="charuco",
        metavar="KIND|FILE",
        help=f"board kind ({', '.join(BOARD_KINDS)}) or a board YAML file (default charuco)",
    )
    g.add_argument(
        "--squares",
        default="7x5",
        help="squares (charuco, chessboard), markers (aruco_grid) or circles, XxY (default 7x5)",
    )
    g.add_argument(
        "--square-mm", type=float, default=40.0, help="square edge (charuco, chessboard) or circle pitch, mm"
    )
    g.add_argument("--marker-mm", type=float, default=30.0, help="marker edge or circle diameter, mm")
    g.add_argument("--separation-mm", type=float, default=10.0, help="gap between markers, mm (aruco_grid)")
    g.add_argument("--dictionary", default="DICT_5X5_100", help="cv2.aruco dictionary (default DICT_5X5_100)")


def _spec(args: argparse.Namespace) -> TargetSpec:
    from calibration.board_file import BoardFileError, load_board
    from calibration.target import BOARD_KINDS, TargetSpec, validation_text

    if args.board not in BOARD_KINDS:
        if not args.board.lower().endswith((".yaml", ".yml", ".json")) and not Path(args.board).exists():
            _die(
                f"rgbd-servo calibrate: --board: got {args.board!r}; expected one of "
                f"{', '.join(BOARD_KINDS)} or a board YAML file"
            )
        try:
            return load_board(args.board)
        except BoardFileError as exc:
            _die(f"rgbd-servo calibrate: {exc}")
    try:
        sx, sy = (int(v) for v in args.squares.lower().split("x"))
    except ValueError:
        _die(f"rgbd-servo calibrate: --squares must look like 7x5, got {args.squares!r}")
    try:
        return TargetSpec(
            kind=args.board,
            squares_x=sx,
            squares_y=sy,
            square_m=args.square_mm / 1e3,
            marker_m=args.marker_mm / 1e3,
            separation_m=args.separation_mm / 1e3,
            dictionary=args.dictionary,
        )
    except ValidationError as exc:
        _die(f"rgbd-servo calibrate: bad board: {validation_text(exc)}")


def _board_file(path: Path | None) -> TargetSpec | None:
    """The board of a ``--board FILE`` option of a sub-command (None when not given)."""
    from calibration.board_file import BoardFileError, load_board

    if path is None:
        return None
    try:
        return load_board(path)
    except BoardFileError as exc:
        _die(f"rgbd-servo calibrate: {exc}")


def _intrinsics_file(path: Path | None) -> Intrinsics | None:
    """The intrinsics of an ``--intrinsics FILE`` option (None when not given)."""
    from drivers.intrinsics_file import IntrinsicsFileError, load_intrinsics

    if path is None:
        return None
    try:
        return load_intrinsics(path)
    except IntrinsicsFileError as exc:
        _die(f"rgbd-servo calibrate: {exc}")


def _thresholds(args: argparse.Namespace) -> Thresholds:
    from calibration.handeye_inputs import Thresholds

    return Thresholds(
        min_poses=args.min_poses,
        max_consistency_mm=args.max_consistency_mm,
        max_reprojection_px=args.max_reprojection_px,
    )


def _noise(args: argparse.Namespace) -> NoiseModel:
    from calibration.handeye_inputs import NoiseModel

    try:
        return NoiseModel.from_mm_deg(args.robot_sigma_mm, args.robot_sigma_deg)
    except ValueError as exc:
        _die(f"rgbd-servo calibrate: {exc}")


def _add_output_args(p: argparse.ArgumentParser) -> None:
    """``--output``/``--force`` of the commands that write a hand-eye file (the wizard and ``solve``)."""
    p.add_argument("--output", type=Path, help="hand-eye file to write when the result is good")
    p.add_argument(
        "--force", action="store_true", help="write --output even when a quality threshold is missed"
    )


def _add_quality_args(p: argparse.ArgumentParser) -> None:
    from calibration.handeye_inputs import PANDA_ROBOT_SIGMA_DEG, PANDA_ROBOT_SIGMA_MM, Thresholds

    d = Thresholds()
    n = p.add_argument_group("noise model (weights of the joint estimate; the data refine it)")
    n.add_argument(
        "--robot-sigma-mm",
        type=float,
        default=PANDA_ROBOT_SIGMA_MM,
        help=f"FK flange pose error per axis, 1 sigma, mm (default {PANDA_ROBOT_SIGMA_MM:g}: a Panda)",
    )
    n.add_argument(
        "--robot-sigma-deg",
        type=float,
        default=PANDA_ROBOT_SIGMA_DEG,
        help=f"FK flange rotation error per axis, 1 sigma, deg (default {PANDA_ROBOT_SIGMA_DEG:g}: a Panda)",
    )
    g = p.add_argument_group("quality thresholds")
    g.add_argument("--min-poses", type=int, default=d.min_poses, help=f"fewest poses (default {d.min_poses})")
    g.add_argument(
        "--max-consistency-mm",
        type=float,
        default=d.max_consistency_mm,
        help="largest RMS spread of T_base_target, mm (default: from the noise model and the poses)",
    )
    g.add_argument(
        "--max-reprojection-px",
        type=float,
        default=d.max_reprojection_px,
        help=f"largest RMS reprojection error, px (default {d.max_reprojection_px:g})",
    )


# -- wizard --------------------------------------------------------------------
def _run_wizard(args: argparse.Namespace) -> int:
    from calibration.storage import CalibrationSession
    from calibration.synthetic import BoardCameraParams, SyntheticRig
    from calibration.target import CalibrationTarget
    from calibration.wizard import StdConsole, WizardOptions, run_wizard
    from drivers.errors import DriverError
    from drivers.intrinsics_file import PinholeParams
    from drivers.transforms import T_from_xyz_rpy, compose, pose_error
    from servo_app.config import ConfigError, config_path_or_name, load_config
    from servo_app.control.kinematics import PandaKinematics
    from servo_app.devices import make_context

    spec = _spec(args)
    try:
        cfg = load_config(config_path_or_name(args.config))
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    real_robot = cfg.real_robot
    cam_cls: Any = cfg.camera.backend_class()
    images_board = cam_cls.capabilities(cfg.camera.validated).images_any_scene
    eye_to_hand = args.eye_to_hand
    if eye_to_hand:
        refused = _eye_to_hand_refusal(args, cfg, images_board)
        if refused:
            return _fail("calibrate", f"--eye-to-hand: {refused}. Nothing moved")
    synthetic = not eye_to_hand and (args.synthetic or not images_board)
    if synthetic and real_robot:
        print(
            "rgbd-servo calibrate: --synthetic needs a mock or simulated arm, not a real one", file=sys.stderr
        )
        return 2
    X_true = X_guess = None
    if not eye_to_hand:
        X_config = cfg.hand_eye_T()
        if X_config is None:
            X_config = T_from_xyz_rpy((0.0, 0.0, 0.05), (0.0, 0.0, 0.0))
            print("no hand_eye in the config: planning with a guess of 5 cm along the flange z axis")
        if synthetic:
            X_true = X_config
            X_guess = compose(X_true, T_from_xyz_rpy(*SYNTHETIC_GUESS_ERROR))
        else:
            X_guess = X_config
    session_dir = Path(args.session) if args.session else _default_session_dir(cfg.run.log_dir)
    if args.resume and not (session_dir / CalibrationSession.META).exists():
        print(f"rgbd-servo calibrate: --resume: {session_dir} holds no session", file=sys.stderr)
        return 2
    try:
        earlier = len(CalibrationSession.open(session_dir).samples()) if args.resume else 0
    except (FileNotFoundError, ValueError) as exc:
        return _fail("calibrate", exc)
    if args.poses + 1 + earlier < args.min_poses:  # the start pose is captured too
        print(
            f"rgbd-servo calibrate: --poses {args.poses} gives at most {args.poses + 1 + earlier} poses "
            f"(start pose{f', {earlier} earlier samples' if earlier else ''}); the solve needs "
            f"{args.min_poses}: use --poses {args.min_poses - 1 - earlier} or more (15 is better). "
            "Nothing moved",
            file=sys.stderr,
        )
        return 2
    console: Any = StdConsole()
    options = WizardOptions(
        n_poses=args.poses,
        setup="eye-to-hand" if eye_to_hand else "eye-in-hand",
        manual=args.manual,
        min_tilt_deg=args.tilt[0],
        max_tilt_deg=args.tilt[1],
        speed_factor=args.speed,
        seed=args.seed,
        resume=args.resume,
        thresholds=_thresholds(args),
        noise=_noise(args),
        force=args.force,
        extra={"config": cfg.source, "synthetic": synthetic},
    )

    def confirm(text: str) -> bool:
        if not real_robot or args.yes:
            return True
        answer = console.ask(
            f"{text}\nKeep the workspace clear and the emergency stop at hand. Type 'move': "
        )
        return answer.strip().lower() == "move"

    kin = PandaKinematics()
    view = _open_wizard_view(args, options.thresholds.min_axis_spread_deg)  # before any device opens
    if isinstance(view, int):
        return view
    if view is not None:
        from servo_app.view.calibration import TeeConsole

        console = TeeConsole(console, view)  # the wizard's lines in the viewer's log too
    scratch = tempfile.TemporaryDirectory(prefix="rgbd-servo-board-")  # the sim board's image
    try:
        ctx = make_context(cfg)
        target = CalibrationTarget(spec)
        Y_true = Y_guess = None
        if eye_to_hand:
            Y_true, Y_guess = _eye_to_hand_guess(args, cfg, ctx, target, scratch.name)
        robot = cfg.robot.create(ctx)
    except BaseException:
        scratch.cleanup()
        if view is not None:
            view.close()
        raise
    try:
        with robot:
            if synthetic:
                cam_params = cfg.camera.validated  # a camera configured by its pinhole keys lends them
                pinhole = (
                    PinholeParams.of(cam_params.intrinsics()) if isinstance(cam_params, PinholeParams) else {}
                )
                params = BoardCameraParams(**pinhole, seed=args.seed)
                rig = SyntheticRig.facing_board(X_true, robot.state().q, kin.fk, target)
                camera = rig.camera(robot, params, target)
                print(
                    f"synthetic board camera (the {cfg.camera.backend} camera cannot see a board); "
                    "ground truth = the config's hand-eye"
                )
            else:
                camera = cfg.camera.create(ctx)
            with camera:
                res = run_wizard(
                    camera,
                    robot,
                    session_dir,
                    kinematics=kin,
                    T_flange_camera_guess=X_guess,
                    T_flange_target_guess=Y_guess,
                    target=spec,
                    options=options,
                    console=console,
                    output=args.output,
                    confirm_motion=confirm,
                    viewer=view,
                )
                T_base_camera_true = _sim_fixed_camera_truth(camera) if eye_to_hand else None
    except (DriverError, OSError, ValueError) as exc:
        print(f"rgbd-servo calibrate: {exc}", file=sys.stderr)
        return 2
    finally:
        scratch.cleanup()
        if view is not None:
            view.close()
    if res.solve is None:
        return 2
    if X_true is not None:
        e_t, e_r = pose_error(X_true, res.solve.result.T_flange_camera)
        print(f"synthetic ground truth: error {e_t * 1e3:.3f} mm / {np.degrees(e_r):.4f} deg")
    e2h = res.solve.eye_to_hand
    if e2h is not None and T_base_camera_true is not None and Y_true is not None:
        e_t, e_r = pose_error(T_base_camera_true, e2h.T_base_camera)
        f_t, f_r = pose_error(Y_true, e2h.T_flange_target)
        r = e2h.hand_eye.residuals()
        print(
            f"sim ground truth: T_base_camera error {e_t * 1e3:.3f} mm / {np.degrees(e_r):.4f} deg "
            f"(reported 1 sigma {r['std_translation_mm']:.3f} mm / {r['std_rotation_deg']:.4f} deg); "
            f"T_flange_target error {f_t * 1e3:.3f} mm / {np.degrees(f_r):.4f} deg"
        )
    if (
        not eye_to_hand
        and res.output is None
        and args.output is None
        and cfg.hand_eye is not None
        and cfg.hand_eye.file is not None
    ):
        print(f"to use it: rgbd-servo calibrate solve {res.session} --output {cfg.hand_eye.file}")
    return 0 if res.ok else 1


#: The simulator's fixed cameras (the stereo head's two sides): the cameras eye-to-hand can use there.
SIM_FIXED_CAMERAS = ("stereo_left", "stereo_right")


def _eye_to_hand_refusal(args: argparse.Namespace, cfg: Any, images_board: bool) -> str:
    """Why ``--eye-to-hand`` cannot run with these options and config ("" when it can)."""
    from servo_app.view import cli as view_cli

    if args.synthetic:
        return "--synthetic renders a board seen by a camera on the flange (eye-in-hand only)"
    if view_cli.requested(args):
        return "the live view (--view) shows eye-in-hand calibrations only"
    if cfg.camera.backend == "mujoco":
        name = getattr(cfg.camera.validated, "camera", None)
        if name not in SIM_FIXED_CAMERAS:
            return (
                f"camera.params.camera is {name!r}, not a fixed camera: the simulator's fixed cameras are "
                f"{' and '.join(SIM_FIXED_CAMERAS)} (e.g. --config eye-to-hand-sim)"
            )
        return ""
    if not images_board:
        return (
            f"the {cfg.camera.backend} camera cannot see a printed board: use a real fixed camera or the "
            "simulator's (--config eye-to-hand-sim)"
        )
    if args.target_guess is None:
        return "give --target-guess X Y Z ROLL PITCH YAW: where the board sits on the flange (m, deg)"
    return ""


def _eye_to_hand_guess(
    args: argparse.Namespace, cfg: Any, ctx: Any, target: Any, folder: str
) -> tuple[np.ndarray | None, np.ndarray]:
    """(true ``T_flange_target`` or None, the planning guess of it), both 4x4 m.

    On the simulator the ``--board`` pattern is put on the flange (``sim.flange_board``, image
    written to ``folder``): its mount is the truth, and without ``--target-guess`` the wizard
    plans from the truth moved by a deliberate error (``SYNTHETIC_GUESS_ERROR``).
    """
    from drivers.transforms import T_from_xyz_rpy, compose

    guess = None
    if args.target_guess is not None:
        x, y, z, *rpy = args.target_guess
        guess = T_from_xyz_rpy((x, y, z), tuple(np.radians(rpy)))
    if cfg.camera.backend != "mujoco":
        assert guess is not None, "checked by _eye_to_hand_refusal"
        return None, guess
    from calibration.sim_board import with_flange_board
    from drivers.mujoco.world import PARAMS_KEY

    world, Y_true = with_flange_board(cfg.sim_params or _world_params(), target, folder)
    ctx.set(PARAMS_KEY, world)
    print(
        f"simulator: the board ({target.spec.describe()}) is on the flange at "
        "sim.flange_board.T_flange_board; ground truth = the sim's fixed camera pose and that mount"
    )
    return Y_true, guess if guess is not None else compose(Y_true, T_from_xyz_rpy(*SYNTHETIC_GUESS_ERROR))


def _world_params() -> Any:
    from drivers.mujoco.params import WorldParams

    return WorldParams()


def _sim_fixed_camera_truth(camera: Any) -> np.ndarray | None:
    """True ``T_base_camera`` (4x4, m) of a simulated fixed camera (None for other cameras)."""
    world = getattr(camera, "world", None)
    name = getattr(getattr(camera, "params", None), "camera", None)
    if world is None or name not in SIM_FIXED_CAMERAS:
        return None
    return np.asarray(world.truth.T_base_camera(name), dtype=np.float64)


def _open_wizard_view(args: argparse.Namespace, min_axis_spread_deg: float) -> Any:
    """The wizard's live view for ``--view`` / ``--view web`` / ``--view-connect`` (a
    ``servo_app.view.calibration.CalibrationView``), None without them, or the exit status (2)
    after one error line when the viewer cannot start or nothing answers at the address."""
    from servo_app.view import cli as view_cli
    from servo_app.view.address import ViewError

    if not view_cli.requested(args):
        return None
    try:
        sink = view_cli.open_view(args, sys.stdout)
    except ViewError as exc:
        return _fail("calibrate", f"{exc}. Nothing moved")
    from servo_app.view.calibration import CalibrationView

    return CalibrationView(sink, warn=_warn, min_axis_spread_deg=min_axis_spread_deg)


def _default_session_dir(log_dir: str | Path) -> Path:
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(log_dir) / "calibration" / stamp


# -- solve / check / board --------------------------------------------------------------
def _run_solve(args: argparse.Namespace) -> int:
    from calibration.handeye_inputs import HandEyeError
    from calibration.storage import HandEyeFileError, save_hand_eye
    from calibration.wizard import solve_session

    try:
        solved = solve_session(
            args.dir,
            thresholds=_thresholds(args),
            noise=_noise(args),
            refine=not args.no_refine,
            drop_outliers=not args.keep_outliers,
            target=_board_file(args.board),
            intrinsics=_intrinsics_file(args.intrinsics),
            warn=_warn,
            setup=args.setup,
        )
    except HandEyeError as exc:
        print(f"calibration FAILED: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, OSError) as exc:
        return _fail("calibrate solve", exc)
    r = solved.result
    written = None
    if args.output is not None and (r.ok or args.force):
        try:
            written = save_hand_eye(args.output, solved.document)
        except (HandEyeFileError, OSError) as exc:
            return _fail("calibrate solve", exc)
    if args.json:
        res = r.residuals()
        poses: dict[str, Any] = (
            {
                "T_base_camera": r.T_flange_camera.tolist(),
                "T_flange_target": r.T_base_target.tolist(),
                "sigma_T_base_camera": {
                    "translation_mm": res.get("std_translation_mm"),
                    "rotation_deg": res.get("std_rotation_deg"),
                },
            }
            if solved.setup == "eye-to-hand"
            else {"T_flange_camera": r.T_flange_camera.tolist()}
        )
        out = {
            "ok": r.ok,
            "setup": solved.setup,
            **poses,
            "method": r.method,
            "n_poses": r.n_poses,
            "residuals": res,
            "problems": list(r.problems),
            "warnings": list(r.warnings),
            "skipped": [list(s) for s in solved.skipped],
            "result_file": str(solved.result_path) if solved.result_path else None,
            "output": str(written) if written else None,
        }
        print(json.dumps(out, indent=2))
    else:
        print(solved.summary())
        if solved.skipped:
            print(f"{len(solved.skipped)} sample(s) skipped (listed above and in the session's report.txt)")
        print(f"session result: {solved.result_path}")
        if written:
            print(f"wrote {written}")
        elif args.output is not None:
            print(f"NOT writing {args.output}: the result misses the quality thresholds (--force writes it)")
    return 0 if r.ok else 1


def _run_check(args: argparse.Namespace) -> int:
    from calibration.storage import check_hand_eye_file

    problems = check_hand_eye_file(
        args.file, setup=None, require_calibrated=not args.allow_nominal, thresholds=_thresholds(args)
    )
    if args.json:
        print(json.dumps({"file": str(args.file), "ok": not problems, "problems": problems}, indent=2))
    elif problems:
        print(f"{args.file}: {len(problems)} problem(s):")
        for p in problems:
            print(f"  - {p}")
    else:
        print(f"OK: {args.file}")
    return 0 if not problems else 1


def _run_board(args: argparse.Namespace) -> int:
    import cv2

    from calibration.board_file import save_board
    from calibration.target import CalibrationTarget

    spec = _spec(args)
    if args.dpi <= 0 or args.margin_mm < 0:
        return _fail(
            "calibrate board", f"--dpi must be > 0 and --margin-mm >= 0, got {args.dpi}, {args.margin_mm}"
        )
    px_per_m = args.dpi / 0.0254
    img, _ = CalibrationTarget(spec).image(px_per_m, args.margin_mm / 1e3)
    try:
        ok = cv2.imwrite(str(args.out), img)
    except cv2.error:
        ok = False
    if not ok:
        return _fail("calibrate board", f"cannot write {args.out} (a .png path in an existing folder?)")
    h, w = img.shape
    print(
        f"wrote {args.out}: {spec.describe()}, {w}x{h} px at {args.dpi:g} dpi "
        f"({w / px_per_m * 1e3:.0f} x {h / px_per_m * 1e3:.0f} mm with margin). Print at 100 % scale, "
        "glue it flat and measure a square: write the measured sizes in the board file."
    )
    spec_path = args.spec if args.spec is not None else args.out.with_suffix(".yaml")
    try:
        save_board(spec_path, spec)
    except OSError as exc:
        return _fail("calibrate board", f"cannot write {spec_path}: {exc.strerror or exc}")
    print(f"wrote {spec_path}: the board file (--board {spec_path})")
    return 0


def _grid(text: str, option: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        _die(f"rgbd-servo calibrate: {option} must look like 4x3, got {text!r}")
    if a < 1 or b < 1:
        _die(f"rgbd-servo calibrate: {option} must be at least 1x1, got {text!r}")
    return a, b


def _coverage_limits(args: argparse.Namespace) -> Any:
    from calibration.intrinsics_calib import CoverageLimits

    return CoverageLimits(
        cells=_grid(args.cells, "--cells"),
        min_views=args.min_views,
        min_tilt_deg=args.min_tilt_deg,
        max_rms_px=args.max_rms_px,
    )


def _camera_intrinsics(config: str) -> Intrinsics:
    """The intrinsics the camera of ``config`` reports (an SR300: its factory values); opens it."""
    from drivers.errors import DriverError
    from servo_app.config import ConfigError, config_path_or_name, load_config
    from servo_app.devices import make_context

    try:
        cfg = load_config(config_path_or_name(config))
        camera = cfg.camera.create(make_context(cfg))
        with camera:
            return camera.intrinsics
    except (ConfigError, DriverError, OSError, ValueError) as exc:
        _die(f"rgbd-servo calibrate intrinsics: --compare-camera: {exc}")


def _run_intrinsics(args: argparse.Namespace) -> int:
    from calibration.board_views import expand_images, views_from_images
    from calibration.intrinsics_calib import (
        IntrinsicsError,
        calibrate_intrinsics,
        compare_intrinsics,
        intrinsics_file_text,
    )
    from calibration.storage import atomic_write_text
    from calibration.target import CalibrationTarget

    spec = _spec(args)
    reference = _intrinsics_file(args.compare)
    if args.compare_camera:
        reference = _camera_intrinsics(args.config)
    paths = expand_images(args.images)
    if not paths:
        return _fail("calibrate intrinsics", f"no images in {' '.join(map(str, args.images))}")
    if not args.json:
        print(f"board: {spec.describe()}; {len(paths)} images")
    views = views_from_images(CalibrationTarget(spec), paths, args.min_points, _warn)
    try:
        cal = calibrate_intrinsics(
            views, limits=_coverage_limits(args), fix_k3=not args.k3, zero_tangential=args.no_tangential
        )
    except IntrinsicsError as exc:
        print(f"intrinsics calibration REFUSED ({len(views)} usable views of {len(paths)}):", file=sys.stderr)
        for p in exc.problems or (str(exc),):
            print(f"  - {p}", file=sys.stderr)
        return 2
    comparison = None
    if reference is not None:
        try:
            comparison = compare_intrinsics(reference, cal, views)
        except IntrinsicsError as exc:
            return _fail("calibrate intrinsics", exc)
    written = None
    if args.output is not None and (cal.ok or args.force):
        text = intrinsics_file_text(
            cal, json_format=args.output.suffix.lower() == ".json", source=spec.describe()
        )
        try:
            written = atomic_write_text(args.output, text)
        except OSError as exc:
            return _fail("calibrate intrinsics", f"cannot write {args.output}: {exc.strerror or exc}")
    if args.json:
        k = cal.intrinsics
        out: dict[str, Any] = {
            "ok": cal.ok,
            "intrinsics": {
                "fx": k.fx,
                "fy": k.fy,
                "cx": k.cx,
                "cy": k.cy,
                "width": k.width,
                "height": k.height,
            },
            "coeffs": list(k.coeffs),
            "rms_px": cal.rms_px,
            "std": cal.std,
            "n_views": len(cal.labels),
            "per_view_rms_px": dict(zip(cal.labels, cal.per_view_rms_px, strict=True)),
            "problems": list(cal.problems),
            "warnings": list(cal.warnings),
            "output": str(written) if written else None,
        }
        if comparison is not None:
            out["comparison"] = {
                "difference_px": comparison.difference_px,
                "difference_sigma": comparison.difference_sigma,
                "rms_reference_px": comparison.rms_reference_px,
                "rms_calibrated_px": comparison.rms_calibrated_px,
                "agrees": comparison.agrees,
            }
        print(json.dumps(out, indent=2))
    else:
        print(cal.summary())
        if comparison is not None:
            print(comparison.summary())
        if written:
            print(f"wrote {written} (for the basler backend: camera.basler.intrinsics_file: {written})")
        elif args.output is not None:
            print(
                f"NOT writing {args.output}: the calibration misses a quality threshold (--force writes it)"
            )
    if not cal.ok:
        return 1
    return 0 if comparison is None or comparison.agrees else 1


def _run_stereo(args: argparse.Namespace) -> int:
    from calibration.board_views import expand_images
    from calibration.intrinsics_calib import IntrinsicsError
    from calibration.stereo_calib import StereoError, calibrate_stereo, stereo_pairs
    from calibration.stereo_file import save_stereo
    from calibration.target import CalibrationTarget

    spec = _spec(args)
    left_intr = _intrinsics_file(args.left_intrinsics)
    right_intr = _intrinsics_file(args.right_intrinsics)
    left, right = expand_images([args.left]), expand_images([args.right])
    if not left or not right:
        return _fail("calibrate stereo", f"no images in {args.left if not left else args.right}")
    if not args.json:
        print(f"board: {spec.describe()}; {len(left)} left and {len(right)} right images")
    pairs = stereo_pairs(CalibrationTarget(spec), left, right, args.min_points, _warn)
    try:
        cal = calibrate_stereo(
            pairs,
            left=left_intr,
            right=right_intr,
            limits=_coverage_limits(args),
            fix_k3=not args.k3,
            max_rms_px=args.max_rms_px,
        )
    except (StereoError, IntrinsicsError) as exc:
        print(f"stereo calibration REFUSED ({len(pairs)} usable pairs):", file=sys.stderr)
        for p in getattr(exc, "problems", ()) or (str(exc),):
            print(f"  - {p}", file=sys.stderr)
        return 2
    written = None
    if args.output is not None and (cal.ok or args.force):
        try:
            written = save_stereo(args.output, cal)
        except OSError as exc:
            return _fail("calibrate stereo", f"cannot write {args.output}: {exc.strerror or exc}")
    if args.json:
        P1, P2 = cal.projection_matrices()
        print(
            json.dumps(
                {
                    "ok": cal.ok,
                    "baseline_m": cal.baseline_m,
                    "baseline_std_m": cal.baseline_std_m,
                    "T_right_left": cal.T_right_left.tolist(),
                    "rms_px": cal.rms_px,
                    "n_pairs": len(cal.labels),
                    "P_left": P1.tolist(),
                    "P_right": P2.tolist(),
                    "problems": list(cal.problems),
                    "output": str(written) if written else None,
                },
                indent=2,
            )
        )
    else:
        print(cal.summary())
        if written:
            print(f"wrote {written} (calibration.stereo_file.load_projection_matrices reads it)")
        elif args.output is not None:
            print(
                f"NOT writing {args.output}: the calibration misses a quality threshold (--force writes it)"
            )
    return 0 if cal.ok else 1


# -- compensation (the stereo end-point task) ----------------------------------------------
#: Default marker layer: from the objects' tops + the pre-grasp height up by this much (m).
COMPENSATION_LAYER_M = 0.15
#: The marker keeps at least this above the objects' tops during every move (m).
COMPENSATION_PATH_CLEARANCE_M = 0.05
#: The config key of the compensation file (what ``run`` loads, what this command writes by default).
COMPENSATION_KEY = "perception.endpoint.compensation_file"


def _config_without_compensation(path: Path, overrides: dict[str, Any]) -> tuple[Any, Path | None]:
    """(The config of ``path`` with ``overrides``, but no compensation, and the compensation file the
    config or an override names, absolute; None when none does).

    The motion measures the marker uncompensated, so the compensation a config names is neither
    loaded nor checked: it may not exist yet, or be the broken file this run replaces.
    """
    from servo_app.config import apply_overrides, parse_config
    from servo_app.config.yaml_source import load_yaml

    data, lines = load_yaml(path)
    named: Path | None = None
    perception = data.get("perception") if isinstance(data, dict) else None
    endpoint = perception.get("endpoint") if isinstance(perception, dict) else None
    if isinstance(endpoint, dict) and endpoint.get("compensation_file"):
        named = Path(str(endpoint["compensation_file"])).expanduser()
        named = named if named.is_absolute() else path.resolve().parent / named
        endpoint["compensation_file"] = None
    if overrides.get(COMPENSATION_KEY):
        named = Path(str(overrides[COMPENSATION_KEY])).expanduser().resolve()
    overrides = {k: v for k, v in overrides.items() if k != COMPENSATION_KEY}
    cfg = parse_config(data, str(path), base_dir=path.resolve().parent, lines=lines)
    return apply_overrides(cfg, overrides), named


def _existing_file_note(path: Path) -> str:
    """What is wrong with an existing compensation file, for the refusal to overwrite it ("" if usable)."""
    from servo_app.endpoint.estimator import read_compensation

    try:
        read_compensation(path)
    except ValueError as exc:
        return f" and is not a usable compensation: {exc}"
    return ""


def _run_compensation(args: argparse.Namespace) -> int:
    """``calibrate compensation``: the automatic motion, the fit, the report and the file (module doc)."""
    from calibration.wizard import StdConsole
    from drivers.errors import DriverError
    from drivers.types import StereoFrame
    from servo_app.config import ConfigError, config_path_or_name, parse_override
    from servo_app.control.kinematics import PandaKinematics
    from servo_app.control.workspace import WorkspaceGuard
    from servo_app.devices import open_devices
    from servo_app.endpoint.compensation import MIN_PAIRS
    from servo_app.endpoint.compensation_motion import (
        HeadView,
        MotionOptions,
        collect_pairs,
        compensation_document,
        fit_pairs,
        measure_marker,
        plan_marker_poses,
        save_compensation,
    )
    from servo_app.endpoint.estimator import EndpointEstimator, EndpointParams
    from servo_app.loop.wiring import hand_eye

    cmd = "calibrate compensation"
    if args.poses < MIN_PAIRS:
        return _fail(
            cmd,
            f"--poses {args.poses}: the fit needs at least {MIN_PAIRS} usable poses; use --poses "
            f"{MIN_PAIRS} or more (10 is better). Nothing moved, nothing written",
        )
    if not 0.0 < args.speed <= 1.0:
        return _fail(cmd, f"--speed {args.speed}: expected a fraction of the joint limits in (0, 1]")
    if args.heights is not None and not 0.0 <= args.heights[0] < args.heights[1]:
        return _fail(cmd, f"--heights {args.heights[0]} {args.heights[1]}: expected 0 <= LOW < HIGH (m)")
    try:
        overrides = dict(parse_override(item) for item in args.set or ())
        cfg, named = _config_without_compensation(config_path_or_name(args.config), overrides)
    except (ConfigError, ValueError) as exc:
        print(str(exc), file=sys.stderr)
        return 2
    perception: Any = cfg.perception  # the stage sections are built at run time (mypy cannot see them)
    servo: Any = cfg.servo
    if perception.estimator != "endpoint":
        return _fail(
            cmd,
            f"{cfg.source}: perception.estimator is {perception.estimator!r}: the compensation is "
            "for the stereo end-point task (perception.estimator: endpoint, e.g. --config stereo-sim)",
        )
    raw = perception.params("endpoint")
    assert isinstance(raw, EndpointParams)
    # the file the config names, else a default under run.log_dir (no stereo calibration file is
    # configured for the head: its calibration is perception.endpoint.T_base_left)
    out = named or Path(cfg.run.log_dir) / "calibration" / "stereo_compensation.yaml"
    if args.out is not None:
        out = args.out
    configured = named is not None and out.resolve() == named.resolve()
    if out.exists() and not args.force:
        return _fail(
            cmd,
            f"{out} exists{_existing_file_note(out)}: --force replaces it. Nothing moved, nothing written",
        )
    # the estimator that measures: the config's head calibration (and head_error), no compensation
    params = EndpointEstimator.params_for_config(raw, cfg)
    assert isinstance(params, EndpointParams)
    params = params.model_copy(update={"object": params.object or params.objects[0].name})
    estimator = EndpointEstimator(params, None, np.asarray(servo.T_cdes_object, dtype=np.float64))
    if estimator.unusable:
        return _fail(cmd, f"{estimator.unusable.removeprefix('error: ')}. Nothing moved")
    try:
        X = hand_eye(cfg)
    except ValueError as exc:
        return _fail(cmd, exc)
    ws = servo.mapping.workspace
    top = ws.table_z_m + max(o.height for o in params.objects)
    z_range = (
        (ws.table_z_m + args.heights[0], ws.table_z_m + args.heights[1])
        if args.heights is not None
        else (top + params.pregrasp_height_m, top + params.pregrasp_height_m + COMPENSATION_LAYER_M)
    )
    guard = WorkspaceGuard(ws, X, servo.mapping.v_max)
    kin = PandaKinematics()
    console = StdConsole()

    def confirm(text: str) -> bool:
        if args.yes:
            return True
        answer = console.ask(
            f"{text}\nKeep the workspace clear and the emergency stop at hand. Type 'move': "
        )
        return answer.strip().lower() == "move"

    options = MotionOptions(speed_factor=args.speed, frames=args.frames)
    try:
        with open_devices(cfg) as devices:
            robot, camera = devices.robot, devices.camera
            frame = camera.read(timeout=2.0)
            if not isinstance(frame, StereoFrame):
                return _fail(
                    cmd, "the camera gives no stereo pairs (camera.params.camera: stereo). Nothing moved"
                )
            plan = plan_marker_poses(
                kin,
                robot.state().q,
                X,
                HeadView.of(frame, estimator.T_base_left),
                params.R_goal(),
                args.poses,
                np.random.default_rng(args.seed),
                limits=robot.limits.scaled(args.speed),
                guard=guard,
                z_range=z_range,
                min_path_z=top + COMPENSATION_PATH_CLEARANCE_M,
                marker_radius_m=params.marker.radius,
            )
            print(
                f"planned {len(plan)} marker poses (asked for {args.poses}) at marker heights "
                f"{z_range[0]:.3f}-{z_range[1]:.3f} m in the head's view"
            )
            if len(plan) < MIN_PAIRS:
                return _fail(
                    cmd,
                    f"only {len(plan)} safe reachable poses with the marker in both views; the fit needs "
                    f"{MIN_PAIRS}: check the head calibration and --heights. Nothing moved, nothing written",
                )
            pairs = collect_pairs(
                robot,
                camera,
                plan,
                lambda f: measure_marker(estimator, f),
                lambda q: (kin.fk(q) @ X)[:3, 3],
                options=options,
                confirm=confirm,
            )
    except (DriverError, OSError, ValueError) as exc:
        return _fail(cmd, f"{exc}. Nothing written")
    if pairs is None:
        return _fail(cmd, "motion not confirmed: nothing moved, nothing written")
    try:
        fit = fit_pairs(pairs)
    except ValueError as exc:
        return _fail(cmd, f"{exc}. Nothing written")
    print(fit.summary())
    rms_mm = 1e3 * fit.compensation.rms_after_m
    if rms_mm > args.max_rms_mm and not args.force:
        print(
            f"NOT writing {out}: the RMS residual after the compensation, {rms_mm:.2f} mm, is above "
            f"--max-rms-mm {args.max_rms_mm:g} (--force writes it anyway)"
        )
        return 1
    head_error = [float(v) for v in params.head_error]
    # the head calibration the pairs were measured through: the compensation belongs to it
    extra: dict[str, Any] = {"config": str(cfg.source), "T_base_left": estimator.T_base_left.tolist()}
    if any(head_error):
        extra["head_error"] = head_error
    try:
        written = save_compensation(out, compensation_document(fit, extra), overwrite=args.force)
    except (FileExistsError, ValueError) as exc:
        return _fail(cmd, f"{exc}. Nothing written")
    except OSError as exc:
        return _fail(cmd, f"cannot write {out}: {exc.strerror or exc}")
    print(f"wrote {written}")
    if not configured:
        sets = "".join(
            f" --set {shlex.quote(item)}"
            for item in args.set or ()
            if not item.strip().startswith(COMPENSATION_KEY + "=")
        )
        use = shlex.quote(f"{COMPENSATION_KEY}={written.resolve()}")
        print(
            f"to use it: rgbd-servo run --config {shlex.quote(args.config)}{sets} --object NAME --set {use}"
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="hand-eye calibration wizard (camera on the flange, or fixed: --eye-to-hand); "
        "also: solve check board intrinsics stereo",
        description="Hand-eye calibration: eye-in-hand (camera on the flange) or --eye-to-hand (camera "
        "fixed in the world, board on the flange). Without a sub-command: run the wizard.",
    )
    p.add_argument("--config", default="mock", help="run config file or shipped name (default: mock)")
    p.add_argument("--session", help="session folder (default <run.log_dir>/calibration/<UTC time>)")
    p.add_argument("--resume", action="store_true", help="add poses to an existing session folder")
    p.add_argument("--poses", type=int, default=15, help="poses to propose (default 15)")
    p.add_argument(
        "--manual", action="store_true", help="move the arm by hand (guiding mode); Enter captures"
    )
    p.add_argument(
        "--eye-to-hand",
        action="store_true",
        help="the camera is fixed in the world and the board is on the flange: solve T_base_camera",
    )
    p.add_argument(
        "--target-guess",
        type=float,
        nargs=6,
        metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
        help="--eye-to-hand: rough pose of the board (its first corner) on the flange, m and deg "
        "(R = Rz Ry Rx); used only to plan poses (simulator default: its mount with a deliberate error)",
    )
    _add_output_args(p)
    p.add_argument("--synthetic", action="store_true", help="synthetic board camera on a mock/simulated arm")
    p.add_argument("--seed", type=int, default=0, help="pose proposal seed")
    p.add_argument("--speed", type=float, default=0.2, help="fraction of the joint limits for motion (auto)")
    p.add_argument(
        "--tilt", type=float, nargs=2, default=(10.0, 35.0), metavar=("MIN", "MAX"), help="tilt range, deg"
    )
    p.add_argument("--yes", action="store_true", help="do not ask before a real arm moves by itself")
    from servo_app.view import cli as view_cli

    view_cli.add_arguments(p)  # --view [native|web] / --view-connect ADDR: the wizard in rerun
    _add_board_args(p)
    _add_quality_args(p)
    p.set_defaults(func=_run_wizard)

    ss = p.add_subparsers(
        dest="calibrate_command", metavar="{solve,check,board,intrinsics,stereo,compensation}"
    )
    s = ss.add_parser("solve", help="re-solve a saved calibration session folder")
    s.add_argument("dir", type=Path, help="session folder")
    _add_output_args(s)
    s.add_argument("--no-refine", action="store_true", help="skip the reprojection refinement")
    s.add_argument("--keep-outliers", action="store_true", help="do not drop outlier poses")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.add_argument("--board", type=Path, help="board YAML file replacing the session's recorded board")
    s.add_argument("--intrinsics", type=Path, help="intrinsics file replacing the session's recorded ones")
    sg = s.add_mutually_exclusive_group()
    sg.add_argument(
        "--eye-to-hand",
        dest="setup",
        action="store_const",
        const="eye-to-hand",
        help="solve as eye-to-hand (fixed camera): T_base_camera (default: the setup the session recorded)",
    )
    sg.add_argument(
        "--eye-in-hand",
        dest="setup",
        action="store_const",
        const="eye-in-hand",
        help="solve as eye-in-hand (camera on the flange): T_flange_camera",
    )
    _add_quality_args(s)
    s.set_defaults(func=_run_solve, setup=None)

    c = ss.add_parser("check", help="validate a hand-eye file (servo pre-flight)")
    c.add_argument("file", type=Path, help="hand-eye YAML file")
    c.add_argument("--allow-nominal", action="store_true", help="accept a nominal (uncalibrated) value")
    c.add_argument("--json", action="store_true", help="print JSON")
    _add_quality_args(c)
    c.set_defaults(func=_run_check)

    b = ss.add_parser("board", help="write the printable calibration board as PNG")
    b.add_argument("out", type=Path, help="PNG file")
    b.add_argument("--dpi", type=float, default=300.0, help="print resolution (default 300)")
    b.add_argument("--margin-mm", type=float, default=10.0, help="white margin, mm (default 10)")
    b.add_argument("--spec", type=Path, help="board YAML file to write (default: OUT with suffix .yaml)")
    _add_board_args(b)
    b.set_defaults(func=_run_board)

    i = ss.add_parser(
        "intrinsics",
        help="camera intrinsics from images of a board (writes the file the basler backend reads)",
        description="Calibrate a camera's intrinsics (pinhole + plumb-bob distortion) from board images.",
    )
    i.add_argument("images", nargs="+", type=Path, help="image files or folders of images")
    i.add_argument("--output", type=Path, help="intrinsics file to write (YAML, or JSON by suffix)")
    i.add_argument(
        "--force", action="store_true", help="write --output even when a quality threshold is missed"
    )
    i.add_argument(
        "--compare", type=Path, help="intrinsics file to hold against the board (e.g. factory values)"
    )
    i.add_argument(
        "--compare-camera",
        action="store_true",
        help="hold the intrinsics the --config camera reports (an SR300's factory values) against the board",
    )
    i.add_argument("--config", default="mock", help="run config whose camera --compare-camera opens")
    i.add_argument("--cells", default="4x3", help="image cells (XxY) that must all hold board points")
    i.add_argument("--min-views", type=int, default=8, help="fewest usable views (default 8)")
    i.add_argument("--min-tilt-deg", type=float, default=15.0, help="tilt of a tilted view, deg (default 15)")
    i.add_argument(
        "--min-points", type=int, default=8, help="fewest board points in a usable view (default 8)"
    )
    i.add_argument(
        "--max-rms-px", type=float, default=1.0, help="largest RMS reprojection error, px (default 1)"
    )
    i.add_argument("--k3", action="store_true", help="also estimate k3 (wide-angle lenses)")
    i.add_argument("--no-tangential", action="store_true", help="fix p1 = p2 = 0")
    i.add_argument("--json", action="store_true", help="print JSON")
    _add_board_args(i)
    i.set_defaults(func=_run_intrinsics)

    st = ss.add_parser(
        "stereo",
        help="fixed stereo head: both intrinsics, extrinsics, rectification, projection matrices",
        description="Calibrate a fixed binocular head from image pairs of a board (the i-th left and "
        "right images, in name order, are one pair).",
    )
    st.add_argument("left", type=Path, help="folder (or image) of the left camera's views")
    st.add_argument("right", type=Path, help="folder (or image) of the right camera's views")
    st.add_argument("--output", type=Path, help="stereo file to write (YAML)")
    st.add_argument(
        "--force", action="store_true", help="write --output even when a quality threshold is missed"
    )
    st.add_argument(
        "--left-intrinsics", type=Path, help="keep these left intrinsics (file) instead of calibrating"
    )
    st.add_argument("--right-intrinsics", type=Path, help="keep these right intrinsics (file)")
    st.add_argument("--cells", default="4x3", help="image cells (XxY) that must all hold board points")
    st.add_argument("--min-views", type=int, default=8, help="fewest usable views (default 8)")
    st.add_argument(
        "--min-tilt-deg", type=float, default=15.0, help="tilt of a tilted view, deg (default 15)"
    )
    st.add_argument(
        "--min-points", type=int, default=8, help="fewest board points in a usable view (default 8)"
    )
    st.add_argument(
        "--max-rms-px", type=float, default=1.0, help="largest RMS reprojection error, px (default 1)"
    )
    st.add_argument("--k3", action="store_true", help="also estimate k3 (wide-angle lenses)")
    st.add_argument("--json", action="store_true", help="print JSON")
    _add_board_args(st)
    st.set_defaults(func=_run_stereo)

    cp = ss.add_parser(
        "compensation",
        help="stereo end-point task: fit the head's compensating transform from an automatic motion",
        description="Drive the gripper marker through N poses in front of the fixed stereo head, pair the "
        "marker measured by the head (base frame through the head calibration, uncompensated) with its FK "
        "position, fit the rigid compensation and write it (perception.endpoint.compensation_file).",
    )
    cp.add_argument(
        "--config", default="stereo-sim", help="run config file or shipped name (default: stereo-sim)"
    )
    cp.add_argument("--poses", type=int, default=10, help="marker poses to visit (default 10; at least 4)")
    cp.add_argument(
        "--out",
        type=Path,
        help="compensation file to write (default: the configured perception.endpoint.compensation_file, "
        "else <run.log_dir>/calibration/stereo_compensation.yaml)",
    )
    cp.add_argument(
        "--force",
        action="store_true",
        help="replace an existing file; write even when --max-rms-mm is missed",
    )
    cp.add_argument("--yes", action="store_true", help="do not ask before the arm moves by itself")
    cp.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config key (YAML value), e.g. perception.endpoint.head_error=[0.02,0,0,0,2,0]",
    )
    cp.add_argument("--speed", type=float, default=0.2, help="fraction of the joint limits for motion")
    cp.add_argument("--seed", type=int, default=0, help="pose proposal seed")
    cp.add_argument(
        "--heights",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        help="marker centre heights above the table, m (default: from the objects' tops + the pre-grasp "
        f"height up by {COMPENSATION_LAYER_M:g} m)",
    )
    cp.add_argument("--frames", type=int, default=3, help="stereo pairs averaged per pose (default 3)")
    cp.add_argument(
        "--max-rms-mm",
        type=float,
        default=3.0,
        help="largest RMS residual after the compensation to write the file, mm (default 3)",
    )
    cp.set_defaults(func=_run_compensation)
