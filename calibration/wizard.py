"""The hand-eye calibration wizard (``rgbd-servo calibrate``) and session re-solving.

Two setups (``WizardOptions.setup``, recorded in the session as ``setup``): **eye-in-hand**
(the camera on the flange, the board fixed: ``T_flange_camera``) and **eye-to-hand** (the
camera fixed in the world, the board on the flange: ``T_base_camera`` and ``T_flange_target``,
:mod:`calibration.eye_to_hand`). The flow is the same; eye-to-hand plans with
``plan_eye_to_hand_poses`` (the board turned in front of the fixed camera) from a guess of the
board mount, solves with ``solve_eye_to_hand`` and writes ``eye_to_hand.yaml``.

:func:`run_wizard` with an open camera and arm:

1. captures the start pose: the board must be in view (whole board, ~0.3-0.5 m);
2. proposes ``n_poses`` well-spread poses around it (camera tilted 10-35 deg
   about different axes around the board centre, rolled, IK-checked, board
   predicted in view with the initial hand-eye guess; :mod:`calibration.poses`;
   eye-to-hand: the board turned as much in front of the fixed camera);
3. for each: **auto** -- drives the arm there (``calibration.motion.move_to``,
   rate-limited, through the ``Robot`` interface; mock and MuJoCo arms, or a
   real arm after an explicit confirmation) -- or **manual** -- tells the
   operator where to move the arm by hand (guiding mode) and waits for Enter;
   then captures (image + q + FK pose, written to the session folder at once),
   detects the board and shows the quality; bad captures can be retaken (manual);
4. solves from the session folder exactly like ``rgbd-servo calibrate solve DIR``
   (:func:`solve_session`): checks, four OpenCV methods, consistency, refinement,
   outliers; writes ``DIR/hand_eye.yaml`` (eye-to-hand: ``DIR/eye_to_hand.yaml``) and
   ``DIR/report.txt``, and the output
   file when the result passes the quality thresholds (or ``force``).

All interaction goes through a :class:`Console` (``say``/``ask``), so the
wizard is scriptable: tests pass canned answers. A :class:`WizardViewer`
(``viewer=``; ``servo_app.view.calibration.CalibrationView`` for rerun) is told
the plan, every capture and the solve as they happen; whatever it raises is
reported once on the console and the wizard goes on without it (eye-in-hand only).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

import cv2
import numpy as np

from calibration.eye_to_hand import EyeToHandResult, plan_eye_to_hand_poses, solve_eye_to_hand
from calibration.handeye import DEFAULT_METHODS, HandEyeResult, solve_hand_eye
from calibration.handeye_inputs import HandEyeError, HandEyeInputError, HandEyeSample, NoiseModel, Thresholds
from calibration.motion import move_to
from calibration.poses import PlannedPose, plan_poses
from calibration.storage import (
    CalibrationSession,
    SessionSample,
    eye_to_hand_document,
    hand_eye_document,
    save_hand_eye,
)
from calibration.target import CalibrationTarget, Detection, TargetSpec
from drivers.camera import Camera
from drivers.errors import DriverError
from drivers.robot import Robot
from drivers.transforms import validate_T
from drivers.types import DeviceInfo, Frame, Intrinsics

__all__ = [
    "SETUPS",
    "CaptureQuality",
    "CaptureRecord",
    "Console",
    "ScriptedConsole",
    "SessionSolve",
    "StdConsole",
    "WizardOptions",
    "WizardResult",
    "WizardViewer",
    "judge_detection",
    "run_wizard",
    "session_setup",
    "solve_session",
]

#: The calibration setups: camera on the flange (board fixed), camera fixed (board on the flange).
Setup = Literal["eye-in-hand", "eye-to-hand"]
SETUPS: tuple[str, ...] = get_args(Setup)


# =============================================================================
# Interaction
# =============================================================================
class Console(Protocol):
    """Where the wizard talks to the operator."""

    def say(self, text: str) -> None: ...

    def ask(self, prompt: str) -> str: ...


class StdConsole:
    """stdout / stdin."""

    def say(self, text: str) -> None:
        print(text, flush=True)

    def ask(self, prompt: str) -> str:
        try:
            return input(prompt)
        except EOFError:
            return "q"


class ScriptedConsole:
    """Canned answers (``""`` = Enter) for tests and scripts; records everything said."""

    def __init__(self, answers: Sequence[str] = (), default: str = "") -> None:
        self.answers = list(answers)
        self.default = default
        self.lines: list[str] = []
        self.prompts: list[str] = []

    def say(self, text: str) -> None:
        self.lines.append(text)

    def ask(self, prompt: str) -> str:
        self.prompts.append(prompt)
        return self.answers.pop(0) if self.answers else self.default

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


# =============================================================================
# Options and results
# =============================================================================
@dataclass(frozen=True)
class WizardOptions:
    """Wizard settings (angles in degrees, times in seconds)."""

    n_poses: int = 15
    setup: Setup = "eye-in-hand"  # recorded in session.yaml; solve_session reads it back
    manual: bool = False
    min_tilt_deg: float = 10.0
    max_tilt_deg: float = 35.0
    max_roll_deg: float = 30.0
    speed_factor: float = 0.2  # fraction of the arm's velocity/acceleration/jerk limits (auto)
    settle_s: float = 0.3  # hold still before capturing (auto)
    seed: int = 0
    resume: bool = False
    return_to_start: bool = True
    methods: tuple[str, ...] = DEFAULT_METHODS
    thresholds: Thresholds = field(default_factory=Thresholds)
    noise: NoiseModel = field(default_factory=NoiseModel)  # robot pose noise of the joint estimate
    force: bool = False  # write the output file even when the result misses a quality threshold
    extra: dict[str, Any] = field(default_factory=dict)  # recorded in session.yaml


@dataclass(frozen=True)
class CaptureQuality:
    """Verdict on one detection (``usable`` and why not)."""

    usable: bool
    text: str
    reason: str = ""


@dataclass(frozen=True)
class SessionSolve:
    """Result of solving a session folder.

    ``result``: the solver's result. Eye-to-hand (``setup``): that of the swapped problem (its
    ``T_flange_camera`` is ``T_base_camera``, its ``T_base_target`` is ``T_flange_target``;
    residuals, sigma and verdict apply unchanged), named properly by ``eye_to_hand``.
    """

    result: HandEyeResult
    document: dict[str, Any]
    used: tuple[str, ...]
    skipped: tuple[tuple[str, str], ...]  # (sample label, why)
    session: CalibrationSession
    result_path: Path | None
    setup: Setup = "eye-in-hand"
    eye_to_hand: EyeToHandResult | None = None

    def summary(self) -> str:
        """The solver's summary with the setup's frame names."""
        return self.eye_to_hand.summary() if self.eye_to_hand is not None else self.result.summary()


@dataclass
class WizardResult:
    """What the wizard did: the session, the solve (None if it failed: see ``error``), the output."""

    session: Path
    n_captured: int
    solve: SessionSolve | None = None
    error: str | None = None
    output: Path | None = None

    @property
    def ok(self) -> bool:
        return self.solve is not None and self.solve.result.ok and self.error is None


#: Fewest target points a capture needs to be used.
MIN_USABLE_POINTS = 8
#: Largest per-image PnP reprojection RMS (px) of a usable capture.
MAX_CAPTURE_REPROJECTION_PX = 1.5


@dataclass(frozen=True)
class CaptureRecord:
    """One capture as the wizard took it (what a :class:`WizardViewer` is shown).

    Attributes:
        label: the sample's label in the session folder ("sample_000", "sample_001", ...).
        pose: which pose it is ("start", "planned 3").
        frame: the camera frame (RGB or mono image, intrinsics in px).
        q: joint positions (rad).
        T_base_flange: FK flange pose in the robot base frame (4x4, m).
        detection: the board in the image (points in px; ``T_camera_target`` in m, camera optical
            frame), and ``quality`` its verdict.
    """

    label: str
    pose: str
    frame: Frame
    q: np.ndarray
    T_base_flange: np.ndarray
    detection: Detection
    quality: CaptureQuality


class WizardViewer(Protocol):
    """A live view of the wizard (``servo_app.view.calibration.CalibrationView`` logs to rerun).

    Called from the wizard's thread, in this order: :meth:`started` once, :meth:`captured` for
    the start pose, :meth:`planned` once, :meth:`captured` per later capture, :meth:`solved` at
    the end (when the wizard gets that far). All poses are in the robot base frame (m).
    """

    def started(
        self, target: CalibrationTarget, intrinsics: Intrinsics, T_flange_camera_guess: np.ndarray
    ) -> None: ...

    def planned(self, poses: Sequence[PlannedPose]) -> None: ...

    def captured(self, capture: CaptureRecord) -> None: ...

    def solved(self, solve: SessionSolve | None, error: str | None) -> None: ...


class _ViewerHook:
    """Calls a :class:`WizardViewer`; the first exception is one console line, then the view is dropped."""

    def __init__(self, viewer: WizardViewer | None, console: Console) -> None:
        self.viewer, self.console = viewer, console

    def __call__(self, method: str, *args: Any) -> None:
        if self.viewer is None:
            return
        try:
            getattr(self.viewer, method)(*args)
        except Exception as exc:  # a view must never take the wizard down
            self.viewer = None
            with contextlib.suppress(Exception):  # nowhere left to report to
                self.console.say(f"viewer stopped: {type(exc).__name__}: {exc}; the wizard goes on")


def judge_detection(
    det: Detection, intrinsics: Intrinsics, total_points: int, label: str = ""
) -> CaptureQuality:
    """Human summary and usability of one detection."""
    head = f"{label}: " if label else ""
    if not det.ok:
        return CaptureQuality(False, f"{head}board not found ({det.message})", det.message)
    text = (
        f"{head}{det.n_points}/{total_points} points, PnP reprojection {det.reprojection_rms_px:.2f} px, "
        f"distance {det.distance_m():.3f} m, board tilt {det.tilt_deg():.0f} deg, "
        f"coverage {det.coverage(intrinsics):.0%}"
    )
    if det.n_points < MIN_USABLE_POINTS:
        return CaptureQuality(False, text, f"only {det.n_points} points (< {MIN_USABLE_POINTS})")
    if not det.reprojection_rms_px <= MAX_CAPTURE_REPROJECTION_PX:
        why = f"PnP reprojection {det.reprojection_rms_px:.2f} px (> {MAX_CAPTURE_REPROJECTION_PX} px)"
        return CaptureQuality(False, text, why)
    return CaptureQuality(True, text)


# =============================================================================
# Solving a session
# =============================================================================
def _device(d: Any) -> DeviceInfo | None:
    if not isinstance(d, dict):
        return None
    return DeviceInfo(
        backend=str(d.get("backend", "")),
        model=str(d.get("model", "")),
        serial=str(d.get("serial", "")),
        firmware=str(d.get("firmware", "") or ""),
    )


def solve_session(
    path: str | Path,
    *,
    thresholds: Thresholds | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    refine: bool = True,
    drop_outliers: bool = True,
    fk: Callable[[np.ndarray], np.ndarray] | None = None,
    write: bool = True,
    noise: NoiseModel | None = None,
    target: TargetSpec | None = None,
    intrinsics: Intrinsics | None = None,
    warn: Callable[[str], None] | None = None,
    setup: str | None = None,
) -> SessionSolve:
    """Detect the board in every saved image of a session and solve the hand-eye calibration.

    ``setup`` (``eye-in-hand`` | ``eye-to-hand``) overrides the one the session recorded
    (:func:`session_setup`; a session without one is eye-in-hand).

    ``fk`` recomputes ``T_base_flange`` from the recorded joints (e.g. with a
    corrected robot model) instead of using the recorded poses. ``target`` /
    ``intrinsics`` replace the session's (see :meth:`CalibrationSession.open`).
    A damaged or missing sample file, an image that does not decode and an image
    the board is not found in are skipped, each with one line to ``warn`` (as it
    happens, before the solve) naming the file and why; the solve goes on with the
    rest. With ``write`` the result goes to ``DIR/hand_eye.yaml`` and the report to
    ``DIR/report.txt`` (a failed solve writes only the report). Raises
    ``HandEyeError`` subclasses when the data cannot give a calibration,
    ``FileNotFoundError``/``ValueError`` (one line) for a session that cannot be opened.
    """
    say = warn if warn is not None else (lambda _text: None)
    session = CalibrationSession.open(path, target=target, intrinsics=intrinsics)
    chosen = session_setup(session) if setup is None else _checked_setup(setup, "setup")
    tgt = CalibrationTarget(session.target)
    intr = session.intrinsics
    samples: list[HandEyeSample] = []
    used: list[str] = []
    if "warning" in session.meta:
        say(f"warning: {session.meta['warning']} (using the given board and intrinsics)")
    scan = session.scan()
    skipped: list[tuple[str, str]] = []

    def skip(label: str, why: str) -> None:
        skipped.append((label, why))
        say(f"skipped {label}: {why}")

    for label, why in scan.skipped:
        skip(label, why)
    for text in scan.warnings:
        say(f"warning: {text}")
    for s in scan.samples:
        try:
            det = tgt.detect(session.load_image(s), intr)
        except (ValueError, cv2.error) as exc:
            skip(s.label, str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
            continue
        quality = judge_detection(det, intr, len(tgt.points))
        if not quality.usable:
            skip(s.label, f"{CalibrationSession.SAMPLES}/{s.image_path.name}: {quality.reason}")
            continue
        T_bf = validate_T(fk(s.q), "fk(q)") if fk is not None else s.T_base_flange
        assert det.T_camera_target is not None
        samples.append(HandEyeSample(T_bf, det.T_camera_target, det.image_points, det.object_points, s.label))
        used.append(s.label)
    if not samples and scan.samples:
        hint = board_hint(session, tgt)
        if hint:
            say(hint)
            skipped.append(("board", hint))
    skipped_text = "".join(f"\nskipped {label}: {why}" for label, why in skipped)
    try:
        if not samples:
            raise HandEyeInputError(
                "hand-eye inputs rejected before solving:",
                [f"no usable sample ({len(skipped)} skipped, listed above)"],
            )
        solver = solve_eye_to_hand if chosen == "eye-to-hand" else solve_hand_eye
        solved = solver(
            samples,
            intrinsics=intr,
            methods=methods,
            thresholds=thresholds,
            refine=refine,
            drop_outliers=drop_outliers,
            noise=noise,
        )
    except HandEyeError as exc:
        if write:
            report = (
                f"session {session.path}\nFAILED with {len(samples)} usable samples:\n{exc}{skipped_text}\n"
            )
            session.write_report(report)
        raise
    about = {
        "intrinsics": intr,
        "camera": _device(session.meta.get("camera")),
        "robot": _device(session.meta.get("robot")),
        "target": session.target,
        "session": session.path,
    }
    if isinstance(solved, EyeToHandResult):
        result, e2h, doc = solved.hand_eye, solved, eye_to_hand_document(solved, **about)
    else:
        result, e2h, doc = solved, None, hand_eye_document(solved, **about)
    out = SessionSolve(result, doc, tuple(used), tuple(skipped), session, None, chosen, e2h)
    if write:
        notes = "".join(f"\nwarning: {w}" for w in scan.warnings)
        report = f"session {session.path}\n{len(used)} usable samples\n{out.summary()}{skipped_text}{notes}\n"
        out = replace(out, result_path=session.write_result(doc, report))
    return out


def _checked_setup(value: object, where: str) -> Setup:
    if value not in SETUPS:
        raise ValueError(f"{where}: got {value!r}; expected one of {', '.join(SETUPS)}")
    return value  # type: ignore[return-value]


def session_setup(session: CalibrationSession) -> Setup:
    """The setup a session recorded (``setup`` in session.yaml; eye-in-hand when absent).
    ``ValueError`` naming the file for an unknown value."""
    return _checked_setup(
        session.meta.get("setup", "eye-in-hand"), f"{session.path / CalibrationSession.META}: setup"
    )


def board_hint(session: CalibrationSession, target: CalibrationTarget) -> str:
    """Why no image showed the session's board, when another board kind is in the first image ("" if
    none is): the usual mistake is a session recorded with the wrong board spec."""
    from calibration.target import BOARD_KINDS

    first = session.samples()[0]
    try:
        image = session.load_image(first)
    except ValueError:
        return ""
    spec = target.spec
    guesses = []
    for kind in BOARD_KINDS:
        if kind == spec.kind:
            continue
        try:
            guesses.append(TargetSpec.model_validate({**spec.model_dump(), "kind": kind}))
        except ValueError:  # this geometry cannot be that kind
            continue
    for guess in guesses:
        try:
            det = CalibrationTarget(guess).detect(image, session.intrinsics)
        except (ValueError, cv2.error):
            continue
        if det.n_points >= MIN_USABLE_POINTS:
            return (
                f"no image shows the session's board ({spec.describe()}), but {first.label} shows a "
                f"{guess.kind} board: solve with --board FILE describing the printed board"
            )
    return ""


# =============================================================================
# The wizard
# =============================================================================
@dataclass
class _Capture:
    frame: Frame
    q: np.ndarray
    T_base_flange: np.ndarray
    still: bool


def _capture(camera: Camera, robot: Robot, fk: Callable[[np.ndarray], np.ndarray]) -> _Capture:
    """A frame taken while the arm stands still (the frame before it is discarded: it may be stale)."""
    camera.read(timeout=2.0)
    q_before = robot.state().q
    frame = camera.read(timeout=2.0)
    st = robot.state()
    still = float(np.max(np.abs(st.q - q_before))) < 2e-4 and float(np.max(np.abs(st.dq))) < 5e-3
    return _Capture(frame, st.q.copy(), fk(st.q), still)


class _Wizard:
    def __init__(
        self,
        camera: Camera,
        robot: Robot,
        fk: Callable[[np.ndarray], np.ndarray],
        kinematics: Any,
        target: CalibrationTarget,
        session: CalibrationSession,
        options: WizardOptions,
        console: Console,
        view: _ViewerHook | None = None,
    ) -> None:
        self.camera, self.robot, self.fk, self.kin = camera, robot, fk, kinematics
        self.target, self.session, self.opt, self.con = target, session, options, console
        self.view = view if view is not None else _ViewerHook(None, console)
        self.intr = camera.intrinsics
        self.n_captured = 0

    def capture_and_save(self, label_hint: str) -> tuple[SessionSample, Detection, CaptureQuality] | None:
        """Capture until still (3 tries), save at once, detect, report. None if the arm never held still."""
        for _ in range(3):
            cap = _capture(self.camera, self.robot, self.fk)
            if cap.still:
                break
            self.con.say("  the arm moved during the capture: hold it still")
            if self.opt.manual:
                self.con.ask("  press Enter when the arm is still ")
        else:
            return None
        sample = self.session.add_sample(
            cap.frame.color,
            cap.q,
            cap.T_base_flange,
            {"pose": label_hint, "frame_index": cap.frame.index, "t_frame": cap.frame.t_host},
        )
        self.n_captured += 1
        det = self.target.detect(cap.frame.color, self.intr)
        quality = judge_detection(det, self.intr, len(self.target.points), sample.label)
        self.session.annotate(sample, {"detection": _detection_meta(det, quality)})
        self.con.say(
            ("  " if quality.usable else "  REJECTED ")
            + quality.text
            + (f" ({quality.reason})" if quality.reason else "")
        )
        self.view(
            "captured",
            CaptureRecord(sample.label, label_hint, cap.frame, cap.q, cap.T_base_flange, det, quality),
        )
        return sample, det, quality

    def start_pose(self) -> Detection | None:
        """Capture the start pose (manual: let the operator aim first)."""
        aim = (
            "Turn the board on the flange to face the fixed camera (whole board in view)"
            if self.opt.setup == "eye-to-hand"
            else "Aim the camera at the board (whole board in view, 0.3-0.5 m)"
        )
        while True:
            if self.opt.manual:
                answer = self.con.ask(f"{aim}, then press Enter (q = quit): ").strip().lower()
                if answer == "q":
                    return None
            got = self.capture_and_save("start")
            if got is not None and got[2].usable:
                return got[1]
            if not self.opt.manual:
                return None

    def visit(self, k: int, n: int, pose: PlannedPose) -> str:
        """Go to one pose and capture it; returns "ok", "skipped", "rejected" or "quit"."""
        head = f"pose {k}/{n}: tilt {pose.tilt_deg:.0f} deg"
        if self.opt.manual:
            self.con.say(f"{head}: {pose.hint}")
            self.con.say("  target joints (rad): " + " ".join(f"{v:+.3f}" for v in pose.q))
            while True:
                answer = self.con.ask("  move the arm there by hand, then Enter (s = skip, q = finish): ")
                answer = answer.strip().lower()
                if answer in ("q", "s"):
                    return "quit" if answer == "q" else "skipped"
                got = self.capture_and_save(f"planned {k}")
                if got is None or got[2].usable:
                    return "ok" if got is not None else "rejected"
                again = (
                    self.con.ask("  retake? (Enter = retake, k = keep anyway, s = skip): ").strip().lower()
                )
                if again in ("k", "s"):
                    return "ok" if again == "k" else "rejected"
        self.con.say(head)
        try:
            move_to(self.robot, pose.q, speed_factor=self.opt.speed_factor, settle_s=self.opt.settle_s)
        except (DriverError, ValueError) as exc:
            self.con.say(f"  could not reach the pose: {exc}")
            _recover(self.robot, self.con)
            return "skipped"
        got = self.capture_and_save(f"planned {k}")
        return "ok" if got is not None and got[2].usable else "rejected"


def _recover(robot: Robot, console: Console) -> None:
    try:
        if robot.error() is not None:
            robot.recover()
        robot.stop()
    except DriverError as exc:  # the caller reports the failed pose; keep going if possible
        console.say(f"  recovery failed: {exc}")


def _detection_meta(det: Detection, quality: CaptureQuality) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "usable": quality.usable,
        "n_points": det.n_points,
        "n_markers": det.n_markers,
        "reprojection_px": round(det.reprojection_rms_px, 4) if det.ok else None,
    }
    if det.T_camera_target is not None:
        meta["T_camera_target"] = [[float(v) for v in row] for row in det.T_camera_target]
    if quality.reason:
        meta["reason"] = quality.reason
    return meta


def run_wizard(
    camera: Camera,
    robot: Robot,
    session_dir: str | Path,
    *,
    kinematics: Any,
    T_flange_camera_guess: np.ndarray | None = None,
    T_flange_target_guess: np.ndarray | None = None,
    target: TargetSpec | None = None,
    options: WizardOptions | None = None,
    console: Console | None = None,
    output: str | Path | None = None,
    confirm_motion: Callable[[str], bool] | None = None,
    viewer: WizardViewer | None = None,
) -> WizardResult:
    """Run the whole calibration (see module doc). ``camera`` and ``robot`` must be open.

    Args:
        kinematics: ``PandaKinematics`` (FK of the flange ``T_base_flange(q)`` and IK for planning).
        T_flange_camera_guess: rough hand-eye (e.g. the CAD mount, 4x4 m) used only to plan poses;
            required for ``options.setup`` eye-in-hand.
        T_flange_target_guess: rough pose of the board on the flange (4x4, m) used only to plan
            poses; required for eye-to-hand (the camera is placed from it and the start view).
        output: calibration file to write when the result is good (``options.force``: always).
        confirm_motion: asked once before the arm moves by itself (auto mode); return False to
            abort. None = no confirmation (simulation).
        viewer: shown the plan, every capture and the solve (:class:`WizardViewer`); an exception
            it raises is one console line and the wizard goes on without it.
    """
    opt = options or WizardOptions()
    con = console or StdConsole()
    spec = target or TargetSpec()
    tgt = CalibrationTarget(spec)
    setup = _checked_setup(opt.setup, "WizardOptions.setup")
    guess_name = "T_flange_target_guess" if setup == "eye-to-hand" else "T_flange_camera_guess"
    given = T_flange_target_guess if setup == "eye-to-hand" else T_flange_camera_guess
    if given is None:
        raise ValueError(f"{setup} calibration needs {guess_name} (a rough 4x4 pose, m) to plan poses")
    X_guess = validate_T(given, guess_name)
    session = CalibrationSession.create(
        session_dir,
        target=spec,
        intrinsics=camera.intrinsics,
        camera=camera.info(),
        robot=robot.info(),
        extra={"setup": setup, "mode": "manual" if opt.manual else "auto", guess_name: X_guess, **opt.extra},
        resume=opt.resume,
    )
    earlier = session.samples()
    before = len(earlier)
    con.say(f"session {session.path} ({before} earlier samples)" if before else f"session {session.path}")
    result = WizardResult(session.path, 0)
    recorded = session_setup(session)
    if recorded != setup:
        result.error = f"cannot resume {session.path} as {setup}: it is an {recorded} session; nothing moved"
        con.say(result.error)
        return result
    need = opt.thresholds.min_poses
    if opt.n_poses + 1 + before < need:  # + the start pose
        result.error = (
            f"{opt.n_poses} poses (+ the start pose{f' + {before} earlier samples' if before else ''}) "
            f"cannot reach the {need} the solve needs: ask for {need - 1 - before} or more (15 is better); "
            "nothing moved"
        )
        con.say(result.error)
        return result
    con.say(f"target: {spec.describe()}; camera {camera.info().model} ({camera.info().serial})")
    intr = camera.intrinsics
    if intr.model == "inverse_brown_conrady" and any(intr.coeffs):
        con.say(
            "warning: the camera reports inverse Brown-Conrady distortion; it is applied as OpenCV's "
            "forward model (approximate): prefer a stream without distortion or OpenCV coefficients"
        )
    fk = kinematics.fk
    if viewer is not None and setup == "eye-to-hand":
        con.say("the live view shows eye-in-hand calibrations only: going on without it")
        viewer = None
    view = _ViewerHook(viewer, con)
    view("started", tgt, intr, X_guess)
    wiz = _Wizard(camera, robot, fk, kinematics, tgt, session, opt, con, view)

    det0 = wiz.start_pose()
    if det0 is None or det0.T_camera_target is None:
        aim = (
            "turn the board to the fixed camera" if setup == "eye-to-hand" else "aim the camera at the board"
        )
        result.error = f"the board is not visible from the start pose: {aim} and retry"
        con.say(result.error)
        result.n_captured = wiz.n_captured
        return result
    q0 = robot.state().q.copy()
    lim = robot.limits
    # A resumed session gets new poses: another random stream, and none near a recorded pose.
    rng = np.random.default_rng([opt.seed, before]) if before else np.random.default_rng(opt.seed)
    planner = plan_eye_to_hand_poses if setup == "eye-to-hand" else plan_poses
    plan = planner(
        kinematics,
        q0,
        X_guess,
        det0.T_camera_target,
        tgt,
        camera.intrinsics,
        opt.n_poses,
        rng,
        q_min=lim.q_min,
        q_max=lim.q_max,
        min_tilt_deg=opt.min_tilt_deg,
        max_tilt_deg=opt.max_tilt_deg,
        max_roll_deg=opt.max_roll_deg,
        avoid=[smp.T_base_flange for smp in earlier],
    )
    con.say(f"planned {len(plan)} poses (asked for {opt.n_poses})")
    view("planned", plan)
    if len(plan) + wiz.n_captured + before < need:
        result.error = (
            f"only {len(plan)} reachable poses with the board in view "
            f"(+ {wiz.n_captured + before} captured): "
            f"fewer than the {need} the solve needs; move the start pose to the middle of the workspace "
            "and the board about 0.4 m away. Nothing moved"
        )
        con.say(result.error)
        result.n_captured = wiz.n_captured
        return result
    if (
        not opt.manual
        and confirm_motion is not None
        and not confirm_motion(
            f"The arm will move by itself through {len(plan)} poses at {opt.speed_factor:.0%} of its limits."
        )
    ):
        result.error = "motion not confirmed"
        result.n_captured = wiz.n_captured
        return result
    counts = {"ok": 0, "skipped": 0, "rejected": 0}
    if not opt.manual:
        robot.activate()  # confirmed: the arm may move by itself from here on
    try:
        for k, pose in enumerate(plan, start=1):
            status = wiz.visit(k, len(plan), pose)
            if status == "quit":
                break
            counts[status] += 1
        if not opt.manual and opt.return_to_start:
            try:
                move_to(robot, q0, speed_factor=opt.speed_factor, settle_s=0.0)
            except (DriverError, ValueError) as exc:
                con.say(f"could not return to the start pose: {exc}")
    finally:
        try:
            robot.deactivate()
        except DriverError as exc:
            con.say(f"stopping the arm failed: {exc}")
    result.n_captured = wiz.n_captured
    con.say(
        f"captured {wiz.n_captured} samples ({counts['ok']} planned poses usable, "
        f"{counts['rejected']} rejected, {counts['skipped']} skipped); solving..."
    )
    try:
        solved = solve_session(
            session.path, thresholds=opt.thresholds, methods=opt.methods, noise=opt.noise, warn=con.say
        )
    except HandEyeError as exc:
        result.error = str(exc)
        con.say(f"calibration FAILED: {exc}")
        view("solved", None, result.error)
        con.say(
            f"the samples are kept in {session.path}; add poses with --resume, or re-solve with "
            f"'rgbd-servo calibrate solve {session.path}'"
        )
        return result
    result.solve = solved
    con.say(solved.summary())
    view("solved", solved, None)
    if output is not None:
        if solved.result.ok or opt.force:
            result.output = save_hand_eye(output, solved.document)
            con.say(f"wrote {result.output}")
        else:
            con.say(
                f"NOT writing {output}: the result misses the quality thresholds (--force writes it anyway)"
            )
    con.say(f"session result: {solved.result_path}")
    return result
