"""``rgbd-servo calibrate``: eye-in-hand hand-eye calibration.

* ``rgbd-servo calibrate [--config CFG] [--manual] [--poses N] [--output FILE] ...``
  runs the wizard (:mod:`calibration.wizard`) on the config's camera and arm.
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
* ``rgbd-servo calibrate solve DIR [--output FILE]`` re-solves a saved session.
* ``rgbd-servo calibrate check FILE`` validates a hand-eye file (what the servo
  pre-flight checks); exit status 0 when usable, 1 otherwise.
* ``rgbd-servo calibrate board OUT.png [--dpi 300]`` writes the printable board.

Exit status: 0 success, 1 a calibration that misses the quality thresholds (or
a file with problems), 2 an error (bad config, no board in view, rejected data).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

if TYPE_CHECKING:
    from calibration.handeye_inputs import NoiseModel, Thresholds
    from calibration.target import TargetSpec

#: Error of the initial hand-eye guess in synthetic mode (m, rad): the wizard must not need the truth.
SYNTHETIC_GUESS_ERROR = ((0.008, -0.006, 0.010), (0.03, -0.02, 0.04))


# -- shared options -------------------------------------------------------------
def _add_board_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("calibration board")
    g.add_argument("--board", choices=["charuco", "aruco_grid"], default="charuco", help="board type")
    g.add_argument("--squares", default="7x5", help="squares (charuco) or markers (grid), XxY (default 7x5)")
    g.add_argument("--square-mm", type=float, default=40.0, help="chessboard square edge, mm (charuco)")
    g.add_argument("--marker-mm", type=float, default=30.0, help="marker edge, mm")
    g.add_argument("--separation-mm", type=float, default=10.0, help="gap between markers, mm (aruco_grid)")
    g.add_argument("--dictionary", default="DICT_5X5_100", help="cv2.aruco dictionary (default DICT_5X5_100)")


def _spec(args: argparse.Namespace) -> TargetSpec:
    from calibration.target import TargetSpec

    try:
        sx, sy = (int(v) for v in args.squares.lower().split("x"))
    except ValueError:
        raise SystemExit(
            f"rgbd-servo calibrate: --squares must look like 7x5, got {args.squares!r}"
        ) from None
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
        msgs = "; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors(include_url=False))
        raise SystemExit(f"rgbd-servo calibrate: bad board: {msgs}") from None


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
        raise SystemExit(f"rgbd-servo calibrate: {exc}") from None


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
    synthetic = args.synthetic or not cam_cls.capabilities(cfg.camera.validated).images_any_scene
    if synthetic and real_robot:
        print(
            "rgbd-servo calibrate: --synthetic needs a mock or simulated arm, not a real one", file=sys.stderr
        )
        return 2
    X_config = cfg.hand_eye_T()
    if X_config is None:
        X_config = T_from_xyz_rpy((0.0, 0.0, 0.05), (0.0, 0.0, 0.0))
        print("no hand_eye in the config: planning with a guess of 5 cm along the flange z axis")
    if synthetic:
        X_true = X_config
        X_guess = compose(X_true, T_from_xyz_rpy(*SYNTHETIC_GUESS_ERROR))
    else:
        X_true, X_guess = None, X_config
    session_dir = Path(args.session) if args.session else _default_session_dir(cfg.run.log_dir)
    if args.resume and not (session_dir / CalibrationSession.META).exists():
        print(f"rgbd-servo calibrate: --resume: {session_dir} holds no session", file=sys.stderr)
        return 2
    earlier = len(CalibrationSession.open(session_dir).samples()) if args.resume else 0
    if args.poses + 1 + earlier < args.min_poses:  # the start pose is captured too
        print(
            f"rgbd-servo calibrate: --poses {args.poses} gives at most {args.poses + 1 + earlier} poses "
            f"(start pose{f', {earlier} earlier samples' if earlier else ''}); the solve needs "
            f"{args.min_poses}: use --poses {args.min_poses - 1 - earlier} or more (15 is better). "
            "Nothing moved",
            file=sys.stderr,
        )
        return 2
    console = StdConsole()
    options = WizardOptions(
        n_poses=args.poses,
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
    ctx = make_context(cfg)
    robot = cfg.robot.create(ctx)
    target = CalibrationTarget(spec)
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
                    target=spec,
                    options=options,
                    console=console,
                    output=args.output,
                    confirm_motion=confirm,
                )
    except (DriverError, OSError, ValueError) as exc:
        print(f"rgbd-servo calibrate: {exc}", file=sys.stderr)
        return 2
    if res.solve is None:
        return 2
    if X_true is not None:
        e_t, e_r = pose_error(X_true, res.solve.result.T_flange_camera)
        print(f"synthetic ground truth: error {e_t * 1e3:.3f} mm / {np.degrees(e_r):.4f} deg")
    if (
        res.output is None
        and args.output is None
        and cfg.hand_eye is not None
        and cfg.hand_eye.file is not None
    ):
        print(f"to use it: rgbd-servo calibrate solve {res.session} --output {cfg.hand_eye.file}")
    return 0 if res.ok else 1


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
        )
    except HandEyeError as exc:
        print(f"calibration FAILED: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"rgbd-servo calibrate solve: {exc}", file=sys.stderr)
        return 2
    r = solved.result
    written = None
    if args.output is not None and (r.ok or args.force):
        try:
            written = save_hand_eye(args.output, solved.document)
        except (HandEyeFileError, OSError) as exc:
            print(f"rgbd-servo calibrate solve: {exc}", file=sys.stderr)
            return 2
    if args.json:
        out = {
            "ok": r.ok,
            "T_flange_camera": r.T_flange_camera.tolist(),
            "method": r.method,
            "n_poses": r.n_poses,
            "residuals": r.residuals(),
            "problems": list(r.problems),
            "warnings": list(r.warnings),
            "skipped": [list(s) for s in solved.skipped],
            "result_file": str(solved.result_path) if solved.result_path else None,
            "output": str(written) if written else None,
        }
        print(json.dumps(out, indent=2))
    else:
        print(r.summary())
        for label, why in solved.skipped:
            print(f"skipped {label}: {why}")
        print(f"session result: {solved.result_path}")
        if written:
            print(f"wrote {written}")
        elif args.output is not None:
            print(f"NOT writing {args.output}: the result misses the quality thresholds (--force writes it)")
    return 0 if r.ok else 1


def _run_check(args: argparse.Namespace) -> int:
    from calibration.storage import check_hand_eye_file

    problems = check_hand_eye_file(
        args.file, require_calibrated=not args.allow_nominal, thresholds=_thresholds(args)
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

    from calibration.target import CalibrationTarget

    spec = _spec(args)
    px_per_m = args.dpi / 0.0254
    img, _ = CalibrationTarget(spec).image(px_per_m, args.margin_mm / 1e3)
    if not cv2.imwrite(str(args.out), img):
        print(f"rgbd-servo calibrate board: cannot write {args.out}", file=sys.stderr)
        return 2
    h, w = img.shape
    print(
        f"wrote {args.out}: {spec.describe()}, {w}x{h} px at {args.dpi:g} dpi "
        f"({w / px_per_m * 1e3:.0f} x {h / px_per_m * 1e3:.0f} mm with margin). Print at 100 % scale, "
        "glue it flat and measure a square: pass the measured --square-mm/--marker-mm."
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="hand-eye calibration wizard (camera on the flange); also: solve, check, board",
        description="Eye-in-hand hand-eye calibration. Without a sub-command: run the wizard.",
    )
    p.add_argument("--config", default="mock", help="run config file or shipped name (default: mock)")
    p.add_argument("--session", help="session folder (default <run.log_dir>/calibration/<UTC time>)")
    p.add_argument("--resume", action="store_true", help="add poses to an existing session folder")
    p.add_argument("--poses", type=int, default=15, help="poses to propose (default 15)")
    p.add_argument(
        "--manual", action="store_true", help="move the arm by hand (guiding mode); Enter captures"
    )
    _add_output_args(p)
    p.add_argument("--synthetic", action="store_true", help="synthetic board camera on a mock/simulated arm")
    p.add_argument("--seed", type=int, default=0, help="pose proposal seed")
    p.add_argument("--speed", type=float, default=0.2, help="fraction of the joint limits for motion (auto)")
    p.add_argument(
        "--tilt", type=float, nargs=2, default=(10.0, 35.0), metavar=("MIN", "MAX"), help="tilt range, deg"
    )
    p.add_argument("--yes", action="store_true", help="do not ask before a real arm moves by itself")
    _add_board_args(p)
    _add_quality_args(p)
    p.set_defaults(func=_run_wizard)

    ss = p.add_subparsers(dest="calibrate_command", metavar="{solve,check,board}")
    s = ss.add_parser("solve", help="re-solve a saved calibration session folder")
    s.add_argument("dir", type=Path, help="session folder")
    _add_output_args(s)
    s.add_argument("--no-refine", action="store_true", help="skip the reprojection refinement")
    s.add_argument("--keep-outliers", action="store_true", help="do not drop outlier poses")
    s.add_argument("--json", action="store_true", help="print JSON")
    _add_quality_args(s)
    s.set_defaults(func=_run_solve)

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
    _add_board_args(b)
    b.set_defaults(func=_run_board)
