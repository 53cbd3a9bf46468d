"""Checks before a real robot moves, a dry run, and the explicit confirmation.

:func:`preflight` (devices open, nothing commanded) returns a :class:`PreflightReport`:

* **devices reachable** -- the camera delivers a frame within a timeout, the
  arm reports its state and no error, the AGV link (if any) is up;
* **calibration** -- a configured hand-eye file exists and is sane
  (``calibration.storage.check_hand_eye_file`` when that module is present,
  else a rigid-transform check here); "not a real calibration" is a warning;
* **limits** -- the arm's limits are within the Panda's documented ones, the
  servo's caps and safety factor are within them, the arm is inside its joint
  limits with the configured margin;
* **workspace** -- the camera and the flange are inside ``servo.mapping.workspace``
  now, and at the desired camera pose (from the block found in the first frame),
  which must also be within the arm's reach;
* **target** -- perception finds the block in a frame (no motion without a target);
* **log dir** -- the run record can be written (:func:`log_dir_check`: a file can be
  written there and enough space is free); ``rgbd-servo run`` runs this one before
  any device opens, for every run that writes a record.

:func:`dry_run` then computes perception, the servo law, the joint mapping and
the smoother stream on live frames and prints them, without sending a single
command; :func:`confirm` asks the operator to type ``yes`` before any motion.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from drivers.errors import DriverError
from drivers.transforms import invert
from drivers.types import PANDA_CARTESIAN_LIMITS, PANDA_LIMITS, Intrinsics
from servo_app.config import AppConfig, writable_dir_problem
from servo_app.control import PandaKinematics, UnreachableGoal, WorkspaceGuard, choose_desired
from servo_app.devices import Devices
from servo_app.loop.status import CheckLevel


@dataclass(frozen=True)
class Check:
    """One pre-flight check: what was checked, its outcome and what was found."""

    name: str
    level: CheckLevel
    detail: str


@dataclass
class PreflightReport:
    checks: list[Check] = field(default_factory=list)

    def add(self, name: str, level: CheckLevel, detail: str) -> None:
        self.checks.append(Check(name, CheckLevel(level), detail))

    @property
    def ok(self) -> bool:
        return not any(c.level is CheckLevel.ERROR for c in self.checks)

    @property
    def errors(self) -> list[Check]:
        return [c for c in self.checks if c.level is CheckLevel.ERROR]

    def as_dict(self) -> dict:
        return {"ok": self.ok, "checks": [c.__dict__ for c in self.checks]}

    def format(self) -> str:
        mark = {CheckLevel.OK: "  ok  ", CheckLevel.WARNING: " WARN ", CheckLevel.ERROR: " FAIL "}
        lines = [f"[{mark[c.level]}] {c.name}: {c.detail}" for c in self.checks]
        lines.append("pre-flight: " + ("passed" if self.ok else f"FAILED ({len(self.errors)} error(s))"))
        return "\n".join(lines)


#: Free space the run record needs at pre-flight (bytes); a 60 s run writes about 2 MB.
MIN_LOG_FREE_BYTES = 50 * 2**20


def log_dir_check(path: str | Path, min_free_bytes: int = MIN_LOG_FREE_BYTES) -> Check:
    """Whether run records can be written under ``path`` (never creates it).

    The directory, or the nearest existing ancestor it would be created in, must
    accept a new file (``servo_app.config.writable_dir_problem``, the check of
    ``config check``) and have ``min_free_bytes`` (bytes) free there: a full disk
    still accepts an empty file. The detail is one line naming the directory.
    """
    path = Path(path)
    why = writable_dir_problem(path)
    if why is not None:
        return Check("log dir", CheckLevel.ERROR, f"{path}: {why}")
    where = path.expanduser().absolute()
    while not where.exists():
        where = where.parent
    st = os.statvfs(where)
    free = st.f_bavail * st.f_frsize
    if free < min_free_bytes:
        need = f"a run needs {min_free_bytes / 2**20:.0f} MiB"
        return Check(
            "log dir", CheckLevel.ERROR, f"{path}: only {free / 2**20:.1f} MiB free in {where}, {need}"
        )
    return Check("log dir", CheckLevel.OK, f"{path}: writable, {free / 2**30:.1f} GiB free")


def _hand_eye_problems(path: Path, intrinsics: Intrinsics | None) -> tuple[list[str], list[str]]:
    """(errors, warnings) about a hand-eye file (the calibration's own checks)."""
    from calibration.storage import check_hand_eye_file

    errors = check_hand_eye_file(path, require_calibrated=False)
    if errors:
        return errors, []
    strict = check_hand_eye_file(path, require_calibrated=True, intrinsics=intrinsics)
    return [], strict


def _workspace_guard(cfg: AppConfig) -> tuple[PandaKinematics, WorkspaceGuard, np.ndarray] | None:
    """(kinematics, guard, T_flange_camera) of the config's workspace; None when disabled or no hand-eye."""
    m, X = cfg.servo.mapping, cfg.hand_eye_T()
    if not m.workspace.enabled or X is None:
        return None
    return PandaKinematics(), WorkspaceGuard(m.workspace, X, m.v_max), X


def _workspace_now(rep: PreflightReport, cfg: AppConfig, q: np.ndarray) -> None:
    """The camera and the flange are inside the workspace at ``q`` (one line either way)."""
    built = _workspace_guard(cfg)
    if built is None:
        rep.add("workspace", CheckLevel.WARNING, "servo.mapping.workspace is disabled: no Cartesian guard")
        return
    kin, guard, _ = built
    T_base_flange = kin.fk(q)
    why = guard.outside(T_base_flange)
    if why is not None:
        rep.add("workspace", CheckLevel.ERROR, f"{why}: move the arm into servo.mapping.workspace first")
        return
    gap, what = guard.clearance(T_base_flange)
    rep.add(
        "workspace",
        CheckLevel.OK,
        f"inside servo.mapping.workspace, nearest boundary {1e3 * gap:.0f} mm ({what})",
    )


def _workspace_goal(rep: PreflightReport, cfg: AppConfig, q: np.ndarray, T_camera_object: np.ndarray) -> None:
    """The desired camera pose for the block seen at ``T_camera_object`` is reachable and inside."""
    built = _workspace_guard(cfg)
    if built is None:
        return
    kin, guard, X = built
    from servo_app.loop.wiring import symmetry_group

    choice = choose_desired(
        cfg.servo.T_cdes_object,
        T_camera_object,
        symmetry_group(cfg),
        cfg.servo.law_params().symmetry_rotation_weight,
    )
    T_base_cdes = kin.fk(q) @ X @ T_camera_object @ invert(choice.T_cdes_object)
    problem = guard.goal_problem(T_base_cdes @ invert(X))
    if problem is not None:
        rep.add("desired pose", CheckLevel.ERROR, str(problem))
    else:
        xyz = np.round(T_base_cdes[:3, 3], 3).tolist()
        rep.add("desired pose", CheckLevel.OK, f"camera goal at {xyz} m (base frame): reachable, inside")


def preflight(
    cfg: AppConfig,
    devices: Devices,
    estimator=None,
    *,
    frame_timeout_s: float = 2.0,
    log_dir: str | Path | None = None,
) -> PreflightReport:
    """Run every check (see module docstring); never moves anything.

    ``log_dir`` (the run record's directory, None = no record) is checked with :func:`log_dir_check`.
    """
    rep = PreflightReport()
    if log_dir is not None:
        rep.checks.append(log_dir_check(log_dir))
    # -- devices ------------------------------------------------------------------------
    frame = None
    try:
        frame = devices.camera.read(timeout=frame_timeout_s)
        rep.add(
            "camera",
            CheckLevel.OK,
            f"{devices.camera.info().model}: frame {frame.index} "
            f"{frame.color.shape[1]}x{frame.color.shape[0]}{' + depth' if frame.depth is not None else ''}",
        )
    except (DriverError, ValueError) as exc:
        rep.add("camera", CheckLevel.ERROR, f"no frame within {frame_timeout_s} s: {exc}")
    q = None
    try:
        st = devices.robot.state()
        q = st.q
        if st.error:
            rep.add("robot", CheckLevel.ERROR, f"arm is in error state {st.error!r}: recover it first")
        else:
            rep.add(
                "robot", CheckLevel.OK, f"{devices.robot.info().model}: q = {np.round(q, 3).tolist()} rad"
            )
    except DriverError as exc:
        rep.add("robot", CheckLevel.ERROR, f"cannot read the arm state: {exc}")
    if devices.agv is not None:
        try:
            status = devices.agv.status()
            rep.add(
                "agv",
                CheckLevel.OK if status.link_ok else CheckLevel.ERROR,
                "link up" if status.link_ok else f"link down (faults {status.faults})",
            )
        except DriverError as exc:
            rep.add("agv", CheckLevel.ERROR, f"no status: {exc}")
    # -- calibration ----------------------------------------------------------------------
    he = cfg.hand_eye
    if he is None:
        level = CheckLevel.ERROR if cfg.real_robot else CheckLevel.WARNING
        rep.add("calibration", level, "no hand_eye section: the camera-to-flange transform is unknown")
    elif he.file is not None:
        if not Path(he.file).is_file():
            rep.add("calibration", CheckLevel.ERROR, f"hand-eye file {he.file} does not exist")
        else:
            intr = None
            with contextlib.suppress(DriverError):
                intr = devices.camera.intrinsics
            errors, warnings = _hand_eye_problems(Path(he.file), intr)
            for e in errors:
                rep.add("calibration", CheckLevel.ERROR, e)
            for w in warnings:
                rep.add("calibration", CheckLevel.WARNING, w)
            if not errors and not warnings:
                rep.add("calibration", CheckLevel.OK, f"{he.file}: calibrated and within thresholds")
    else:
        rep.add("calibration", CheckLevel.WARNING, "inline T_flange_camera (not a calibration file)")
    # -- limits ---------------------------------------------------------------------------
    lim = devices.robot.limits
    P = PANDA_LIMITS
    over = [
        name
        for name in ("dq_max", "ddq_max", "dddq_max")
        if np.any(np.asarray(getattr(lim, name)) > np.asarray(getattr(P, name)) * (1 + 1e-9))
    ]
    if np.any(lim.q_min < P.q_min - 1e-9) or np.any(lim.q_max > P.q_max + 1e-9):
        over.append("q range")
    if over:
        rep.add("limits", CheckLevel.ERROR, f"arm limits exceed the Panda's: {', '.join(over)}")
    else:
        rep.add("limits", CheckLevel.OK, "arm limits within the Panda's (Franka docs)")
    m, sf = cfg.servo.mapping, cfg.servo.smoother.safety_factor
    caps = []
    if m.v_max > PANDA_CARTESIAN_LIMITS["v_max"]:
        caps.append(f"v_max {m.v_max} > {PANDA_CARTESIAN_LIMITS['v_max']} m/s")
    if m.omega_max > PANDA_CARTESIAN_LIMITS["omega_max"]:
        caps.append(f"omega_max {m.omega_max} > {PANDA_CARTESIAN_LIMITS['omega_max']} rad/s")
    if not 0 < sf <= 1:
        caps.append(f"safety_factor {sf} outside (0, 1]")
    rep.add(
        "servo caps",
        CheckLevel.ERROR if caps else CheckLevel.OK,
        "; ".join(caps) or f"v_max {m.v_max} m/s, omega_max {m.omega_max} rad/s, safety {sf}",
    )
    if q is not None:
        margin = m.joint_margin_rad
        bad = [i + 1 for i in range(len(q)) if not (lim.q_min[i] + margin <= q[i] <= lim.q_max[i] - margin)]
        rep.add(
            "joint margin",
            CheckLevel.ERROR if bad else CheckLevel.OK,
            f"joints {bad} within {margin} rad of a limit: move them away first"
            if bad
            else f"all joints at least {margin} rad inside their limits",
        )
        _workspace_now(rep, cfg, q)
    # -- target -----------------------------------------------------------------------------
    if estimator is not None and frame is not None:
        pose = estimator.estimate(frame)
        if pose.found:
            t = pose.T_camera_object[:3, 3]
            rep.add("target", CheckLevel.OK, f"block found at {np.round(t, 3).tolist()} m (camera frame)")
            if q is not None:
                _workspace_goal(rep, cfg, q, pose.T_camera_object)
        else:
            rep.add("target", CheckLevel.ERROR, f"block not found in the first frame ({pose.quality.reason})")
        estimator.reset()
    return rep


def dry_run(session, duration_s: float = 3.0, out: TextIO = sys.stdout) -> dict:
    """Perception + law + mapping + smoother on live frames for ``duration_s``; nothing is commanded."""
    from servo_app.control import check_stream

    s = session
    cam, robot, worker = s.devices.camera, s.devices.robot, s.worker
    t0 = time.monotonic()
    frames = found = 0
    stream = []
    smoother = s.smoother
    while time.monotonic() - t0 < duration_s:
        try:
            frame = cam.read(timeout=1.0)
        except DriverError as exc:
            print(f"dry-run: camera: {exc}", file=out)
            continue
        st = robot.state()
        frames += 1
        r = worker.process(frame, st.q, frame.t_host)
        if not r.fused:
            print(f"dry-run frame {r.index}: {r.status} ({r.reason})", file=out)
            continue
        found += 1
        line = (
            f"dry-run frame {r.index}: e = {1e3 * r.translation_error:.1f} mm "
            f"{math.degrees(r.rotation_error):.2f} deg"
        )
        if s.servo is not None and r.estimate is not None:
            try:
                out_ = s.servo.update(st.q, r.t_frame, r.estimate)
            except UnreachableGoal as exc:
                print(f"{line}  {exc.kind}: {exc}", file=out)
                continue
            smoother.set_target(out_.dq)
            for _ in range(33):
                stream.append(smoother.update(st.q))  # computed, never sent
            line += (
                f"  v_c = {np.round(out_.v_c, 3).tolist()}  dq = {np.round(out_.dq, 3).tolist()} rad/s"
                f"  limited: {','.join(out_.joint.report.limited) or '-'}"
            )
        elif r.dq_target is not None:
            line += f"  dq = {np.round(r.dq_target, 3).tolist()} rad/s"
        print(line, file=out)
    violations = check_stream(np.array(stream), smoother.limits, smoother.dt) if stream else []
    return {
        "frames": frames,
        "found": found,
        "stream_samples": len(stream),
        "limit_violations": len(violations),
        "commands_sent": 0,
    }


def confirm(prompt: str, *, input_fn: Callable[[str], str] = input, interactive: bool | None = None) -> bool:
    """Ask the operator to type ``yes``; refuses without a terminal."""
    if interactive is None:
        interactive = sys.stdin.isatty()
    if not interactive:
        return False
    try:
        return input_fn(f"{prompt} Type 'yes' to move the robot: ").strip().lower() == "yes"
    except EOFError:
        return False
