"""``rgbd-servo run``: one visual-servo task, in the MuJoCo sim by default, or on hardware.

With no arguments: ``config/sim.yaml`` (MuJoCo, SR300-like RGB-D camera,
static block), the camera starting at ``DEFAULT_OFFSET`` from the desired
pose, the paper's RGB-D pipeline, live progress lines and a final summary.
Every run writes its record under ``run.log_dir`` (CSV per vision iteration,
events, summary JSON, error/velocity plots).

Real hardware (a config whose robot is ``panda``/``fr3``, e.g. ``config/lab.yaml``):
a pre-flight check (devices, calibration file, limits, target in view) runs
first; ``--dry-run`` then only computes and prints perception and commands;
otherwise the operator must type ``yes`` (or pass ``--yes``) before any motion.

Exit status: 0 converged (static target) / completed (moving target), 1 not
converged or stopped by an error (also when the run record could not be written
in full), 2 bad configuration or options, 3 pre-flight failed (including a
``run.log_dir`` that cannot be written, checked before any device opens) or
motion not confirmed, 130 interrupted (Ctrl-C / SIGTERM: during the run after a
jerk-limited stop; during start-up one line, nothing moved).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from drivers.errors import DriverError
from servo_app.cli import field_bounds, number
from servo_app.config import (
    AppConfig,
    ConfigError,
    RunConfig,
    apply_overrides,
    check_log_dir,
    load_config,
    parse_override,
    resolve_config_arg,
)
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.preflight import confirm, dry_run, log_dir_check, preflight
from servo_app.loop.scene import SceneError
from servo_app.loop.servo_update import ApproachCap
from servo_app.loop.session import DEFAULT_OFFSET, TRUTH, RunOptions, ServoSession
from servo_app.loop.signals import StopFlag, handle_signals, startup_signals, was_interrupted
from servo_app.loop.status import CheckLevel, EndReason, VisionStatus
from servo_app.perception.registry import ESTIMATORS
from servo_app.view import cli as view_cli
from servo_app.view.address import ViewError


# -- option handling --------------------------------------------------------------------------
def parse_offset(text: str) -> tuple[float, ...]:
    """``"tx ty tz rx ry rz"`` (m, deg; commas allowed) -> 6 floats."""
    parts = text.replace(",", " ").split()
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--offset {text!r}: expected 6 numbers 'tx ty tz rx ry rz'"
        ) from None
    if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"--offset {text!r}: expected 6 finite numbers 'tx ty tz rx ry rz'")
    return vals


#: ``RunOptions`` field -> the option that sets it (for messages).
OPTION_FLAGS: dict[str, str] = {
    "max_time_s": "--max-time",
    "target_speed": "--speed",
    "servo_every": "--servo-every",
    "vision_latency_s": "--latency",
    "approach": "--approach-accel",
    "log_dir": "--log-dir",
    "vision_mode": "--vision-mode",
    "servo_update": "--servo-update",
    "offset": "--offset",
}


def options_error(exc: ValidationError) -> ValueError:
    """The first problem of an invalid ``RunOptions`` as one line naming its option."""
    err = exc.errors(include_url=False)[0]
    loc = [str(k) for k in err["loc"]]
    flag = OPTION_FLAGS.get(loc[0], loc[0]) if loc else "options"
    sub = f" ({'.'.join(loc[1:])})" if len(loc) > 1 else ""
    expected = str(err["msg"]).removeprefix("Input should be ").removeprefix("Value error, ")
    return ValueError(f"{flag}{sub}: got {err.get('input')!r}; expected {expected}")


def config_overrides(cfg: AppConfig, args: argparse.Namespace) -> dict[str, Any]:
    """Dotted-key overrides implied by the command-line flags (re-validated by ``apply_overrides``)."""
    o: dict[str, Any] = {}
    for item in args.set or ():
        key, value = parse_override(item)
        o[key] = value
    if args.gain is not None:
        o["servo.pbvs.gain"] = args.gain
    if args.seed is not None:
        o["run.seed"] = args.seed
        if cfg.sim is not None:
            o["sim.seed"] = args.seed
    if args.camera == "planar":
        backend = cfg.camera.backend
        planar = cfg.camera.backend_class().colour_only_params(cfg.camera.validated)
        if planar is None:
            raise ValueError(
                f"--camera planar: the config's camera is {backend!r} (RGB-D); give a config whose camera "
                "section is a planar camera (e.g. the basler block of config/lab.yaml)"
            )
        o.update({f"camera.params.{key}": value for key, value in planar.items()})
        o["perception.estimator"] = "planar"
    if args.speed is not None and cfg.sim is not None:
        # the AGV keeps its configured start and path; --speed is the path's cruise speed
        o["sim.agv.path.speed"] = args.speed
    if args.estimator not in (None, TRUTH):
        o["perception.estimator"] = args.estimator
    if args.no_feed_forward:
        o["servo.feed_forward"] = False
    if args.object is not None:
        if (args.estimator or cfg.perception.estimator) != "endpoint":
            raise ValueError(
                "--object: only for the stereo end-point task (perception.estimator: endpoint, "
                "e.g. --config config/stereo-sim.yaml)"
            )
        o["perception.endpoint.object"] = args.object
    elif (args.estimator or cfg.perception.estimator) == "endpoint" and (
        getattr(cfg.perception.params("endpoint"), "object", None) is None
    ):
        names = [ob.name for ob in cfg.perception.params("endpoint").objects]  # type: ignore[attr-defined]
        raise ValueError(f"the stereo end-point task needs --object NAME (one of {', '.join(names)})")
    return o


def options_from_args(cfg: AppConfig, args: argparse.Namespace) -> RunOptions:
    kw: dict[str, Any] = {
        "estimator": TRUTH if args.estimator == TRUTH else None,
        "servo_update": args.servo_update,
        "target": args.target,
        "offset": None if args.no_offset else (args.offset or DEFAULT_OFFSET),
        "name": "moving" if args.target == "moving" else "static",
    }
    if args.max_time is not None:
        kw["max_time_s"] = args.max_time
    # law + mapping every ms in lockstep; every 4 ms in real time (the smoother still runs at 1 kHz):
    # same convergence in the sim, a quarter of the per-cycle Python work (see bench servo's jitter)
    default_every = 4 if cfg.run.clock == "realtime" else 1
    kw["servo_every"] = default_every if args.servo_every is None else args.servo_every
    if args.latency is not None:
        kw["vision_latency_s"] = args.latency
    if args.log_dir is not None:
        kw["log_dir"] = args.log_dir
    if args.no_log:
        kw["write_log"] = False
    if args.speed is not None:
        kw["target_speed"] = args.speed
    elif args.target == "moving" and cfg.sim_params is not None:
        kw["target_speed"] = cfg.sim_params.agv.path.speed  # type: ignore[attr-defined]
    if args.approach_accel is not None:
        kw["approach"] = {"linear_accel": args.approach_accel[0], "angular_accel": args.approach_accel[1]}
    if cfg.run.clock == "realtime":
        kw["vision_mode"] = args.vision_mode
    try:
        return RunOptions(**kw)
    except ValidationError as exc:  # one line naming the option, never pydantic's text
        raise options_error(exc) from None


# -- progress ---------------------------------------------------------------------------------
class Progress:
    """Live lines: iteration, error, vision rate, state (every ``every`` iterations and on changes)."""

    def __init__(self, out, every: int = 10) -> None:
        self.out = out
        self.every = every
        self._last_state = ""
        self._t_prev: float | None = None
        self._it_prev = 0
        self._wall0 = time.perf_counter()

    def __call__(self, row: dict[str, Any]) -> None:
        it, state = row["iteration"], row["state"]
        fused = VisionStatus(row["status"]).fused
        if it % self.every and state == self._last_state and fused:
            return
        rate = ""
        if self._t_prev is not None and row["t"] > self._t_prev:
            rate = f"{(it - self._it_prev) / (row['t'] - self._t_prev):5.1f} Hz"
        self._t_prev, self._it_prev = row["t"], it
        err = "   -- no pose --    "
        if row.get("e_t") is not None:
            err = f"{1e3 * row['e_t']:8.2f} mm {math.degrees(row['e_r']):6.2f} deg"
        wall = time.perf_counter() - self._wall0
        extra = "" if fused else f"  ({row['status']}: {row['reason']})"
        print(
            f"iter {it:4d}  t {row['t']:6.2f} s  e {err}  rate {rate or '   -    '}  "
            f"wall {wall:6.1f} s  [{state}]{extra}",
            file=self.out,
            flush=True,
        )
        self._last_state = state


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"run summary ({s['clock']}, {s['camera']} camera, {s['estimator']}, {s['law']} {s['servo_update']})"
    ]
    conv = "yes" if s["converged"] else "NO"
    if s["converged"]:
        conv += f" after {s['time_to_converge_s']:.3f} s ({s['iterations_to_converge']} iterations)"
    lines.append(f"  converged:   {conv}")
    lines.append(f"  iterations:  {s['iterations']} ({s['fused']} with a pose) in {s['time_s']:.3f} s")
    if s["final_error"]:
        fe = s["final_error"]
        lines.append(f"  final error: {fe['t_mm']:.3f} mm, {fe['r_deg']:.3f} deg (servo estimate)")
    if s.get("final_true_error"):
        te = s["final_true_error"]
        lines.append(f"  true error:  {te['t_mm']:.3f} mm, {te['r_deg']:.3f} deg (simulator ground truth)")
    lines.append(f"  ended by:    {s['terminal']}")
    loss = s.get("target_loss")
    if loss and loss["lost_frames"]:
        lines.append(
            f"  target lost: {loss['lost_frames']} of {loss['frames']} frames "
            f"({100 * loss['lost_fraction']:.0f} %), longest gap {loss['longest_gap_s']:.3f} s "
            f"({loss['longest_gap_frames']} frames)" + (", lost at the end" if loss["lost_at_end"] else "")
        )
    if s.get("failure"):
        lines.append(f"  FAILED:      {s['failure']['reason']}: {s['failure']['detail']}")
    if (s.get("latency") or {}).get("message"):
        lines.append(f"  latency:     {s['latency']['message']}")
    for st in s["stops"]:
        if st["kind"] in ("stop", "resume", "robot_error"):
            lines.append(f"  {st['kind']:>6} at {st['t']:.3f} s: {st['reason']}")
    stream = s["stream"]
    n, bad = stream["samples"], stream["limit_violations"]
    lines.append(f"  command stream: {n} samples at 1 kHz, {bad} limit violations")
    timing = s.get("timing") or {}
    if timing.get("realtime_factor") is not None:
        lines.append(
            f"  speed:       {timing['sim_s']:.3f} s simulated in {timing['wall_s']:.3f} s of wall time "
            f"({timing['realtime_factor']:.2f}x real time)"
        )
    restarts = (s.get("perception_process") or {}).get("restarts", 0)
    if restarts:
        lines.append(f"  perception process restarted {restarts} time(s)")
    if s.get("log_dir"):
        lines.append(f"  log:         {s['log_dir']}")
    for problem in (s.get("log") or {}).get("write_errors", []):
        lines.append(f"  LOG INCOMPLETE: {problem}")
    return "\n".join(lines)


# -- the command --------------------------------------------------------------------------------
class _Phase:
    """How far a run got, for the one-line interrupt message: ``start-up``, ``run`` or ``end``."""

    def __init__(self) -> None:
        self.stage = "start-up"
        self.log_dir: str | None = None

    def interrupted(self) -> str:
        """The line printed when an interrupt ends the command."""
        if self.stage == "start-up":
            return "interrupted during start-up: nothing was moved"
        record = f" (record: {self.log_dir})" if self.log_dir else ""
        return f"interrupted {'after' if self.stage == 'end' else 'during'} the run{record}"


def execute(args: argparse.Namespace, out=None, err=None, input_fn=input) -> int:
    """``rgbd-servo run``; returns the exit status (module docstring).

    An interrupt (Ctrl-C, SIGTERM) outside the run's own stop handling -- loading,
    opening devices, importing perception libraries, the confirmation prompt, the
    final print -- is one line on stderr and exit status 130, never a traceback.
    """
    out = out or sys.stdout
    err = err or sys.stderr
    phase = _Phase()
    try:
        with startup_signals():
            return _execute(args, out, err, input_fn, phase)
    except BaseException as exc:
        if not was_interrupted(exc):
            raise
        print(phase.interrupted(), file=err)
        return 130


def check_run_record(cfg: AppConfig, options: RunOptions) -> None:
    """Raise ``ConfigError`` naming ``run.log_dir`` / ``--log-dir`` when the record cannot be written."""
    if options.write_log:
        if options.log_dir is None:
            check_log_dir(cfg)
        else:
            check_log_dir(cfg, options.log_dir, "--log-dir")


def log_space_problem(cfg: AppConfig, options: RunOptions) -> str | None:
    """One line when the record's directory lacks free space (before any device opens), else None."""
    if not options.write_log:
        return None
    check = log_dir_check(cfg.run.log_dir if options.log_dir is None else options.log_dir)
    return f"run record: {check.detail}" if check.level is CheckLevel.ERROR else None


def exit_status(summary: dict[str, Any], target: str) -> int:
    """0 done (static: converged; moving: ran its time), 130 signal, 1 otherwise, a record incomplete
    or a ``failure`` (the target lost in more than ``run.max_lost_fraction`` of the frames, or at the end)."""
    if summary["end_reason"] is EndReason.SIGNAL:
        return 130
    if summary["log"]["write_errors"] or summary["stream"]["limit_violations"] or summary.get("failure"):
        return 1
    ok = summary["converged"] if target == "static" else summary["end_reason"] is EndReason.MAX_TIME
    return 0 if ok else 1


def _execute(args: argparse.Namespace, out, err, input_fn, phase: _Phase) -> int:
    try:
        cfg = load_config(resolve_config_arg(args.config))
        cfg = apply_overrides(cfg, config_overrides(cfg, args))
        options = options_from_args(cfg, args)
        check_run_record(cfg, options)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=err)
        return 2
    problem = log_space_problem(cfg, options)
    if problem is not None:
        print(f"error: {problem}", file=err)
        return 3
    progress_out = err if args.json else out
    progress = None if args.quiet else Progress(progress_out)
    realtime = cfg.run.clock == "realtime"
    process_estimator = None
    try:
        writer = _record_writer(args, cfg)
    except OSError as exc:
        print(f"error: cannot write --record {args.record}: {exc}", file=err)
        return 2
    recorder = None
    view_sink = view = None
    try:
        view_sink = view_cli.open_view(args, err if args.json else out)  # before any device opens
        with open_devices(cfg) as devices:
            estimator = None
            if realtime and options.vision_mode == "process" and options.estimator != TRUTH:
                from servo_app.loop.realtime import ProcessEstimator, estimator_factory

                process_estimator = estimator = ProcessEstimator(estimator_factory(cfg))
            session = ServoSession(
                cfg, devices, options, estimator=estimator, progress=progress, warn=_warner(err)
            )
            if writer is not None:
                recorder = _attach_recorder(session, writer)
                writer = None  # the recorder closes it
            if view_sink is not None:
                view = view_cli.attach(session, view_sink, _warner(err))
            if cfg.real_robot or args.dry_run:
                code = _preflight_and_confirm(session, args, out, err, progress_out, input_fn)
                if code is not None:
                    session.log.close()
                    return code
            phase.stage, phase.log_dir = "run", None if session.log.dir is None else str(session.log.dir)
            summary = _run(session, realtime)
            phase.stage = "end"
            if recorder is not None:
                summary["record"] = _close_recorder(recorder, session)
            if view is not None:
                summary["view"] = view.close().to_dict()
    except ViewError as exc:  # the viewer did not start or does not answer: nothing has moved
        print(f"error: {exc}", file=err)
        return 2
    except SceneError as exc:
        print(f"error: {exc}", file=err)
        return 2
    except DriverError as exc:
        print(f"device error: {exc}", file=err)
        return 1
    except OSError as exc:  # the run record cannot be created: nothing has moved
        print(f"error: cannot create the run record: {exc}", file=err)
        return 3
    finally:
        if process_estimator is not None:
            process_estimator.close()
        if recorder is not None:
            recorder.close()  # idempotent: a run that ended early still closes its file
        if writer is not None:
            writer.close()
        if view is not None:
            view.close()  # idempotent
        elif view_sink is not None:
            view_sink.close()
    if args.json:
        print(json.dumps(summary, indent=2), file=out)
    else:
        print(format_summary(summary), file=out)
        if "record" in summary:
            r = summary["record"]
            print(f"  recorded:    {r['file']} ({r['frames']} frames, {r['mb']} MB)", file=out)
    return exit_status(summary, options.target)


def _record_writer(args: argparse.Namespace, cfg: AppConfig) -> Any:
    """The ``--record`` file's writer (None without the option), created before any device opens.

    Raises:
        OSError: the file cannot be created.
    """
    if getattr(args, "record", None) is None:
        return None
    from servo_app.commands.record import resolved_config_yaml
    from servo_app.record.writer import RecordingWriter

    args.record.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "recorded_by": "rgbd-servo run",
        "camera_backend": cfg.camera.backend,
        "robot_backend": cfg.robot.backend,
    }
    return RecordingWriter(
        args.record, overwrite=args.force_record, config_yaml=resolved_config_yaml(cfg), metadata=meta
    )


def _attach_recorder(session: ServoSession, writer: Any) -> Any:
    """A ``RunRecorder`` on ``writer`` following ``session`` (its frames, commands and events)."""
    from servo_app.record.run_recorder import RunRecorder

    recorder = RunRecorder(
        writer,
        session.devices.robot.joint_names,
        session.estimator_name,
        session.cfg.servo.smoother.dt,
    )
    recorder.attach(session)
    session.recorder = recorder
    return recorder


def _close_recorder(recorder: Any, session: ServoSession) -> dict[str, Any]:
    """Close the ``--record`` file; what it holds, for the summary."""
    recorder.close(session.t_end)
    path = recorder.writer.path
    return {
        "file": str(path),
        "frames": recorder.writer.frames_written,
        "dropped": recorder.dropped,
        "error": recorder.error,
        "mb": round(path.stat().st_size / 1e6, 3) if path.exists() else 0.0,
    }


def _warner(err):
    """A session's ``warn``: one ``warning:`` line on ``err``."""

    def warn(message: str) -> None:
        print(f"warning: {message}", file=err, flush=True)

    return warn


def _preflight_and_confirm(session: ServoSession, args, out, err, progress_out, input_fn) -> int | None:
    """Hardware pre-flight, dry run and confirmation; an exit status, or None to go on and move."""
    cfg, devices = session.cfg, session.devices
    report = preflight(cfg, devices, session.estimator, log_dir=session.log.dir)
    print(report.format(), file=progress_out)
    if not report.ok:
        return 3
    if args.dry_run:
        result = dry_run(session, args.dry_run_s, progress_out)
        print(json.dumps({"dry_run": result}) if args.json else f"dry run: {result}", file=out)
        return 0
    if not args.yes and not confirm(
        f"About to servo {devices.robot.info().model} for up to {session.max_time:.0f} s.",
        input_fn=input_fn,
    ):
        print("motion not confirmed: nothing was moved (use --yes to skip the question)", file=err)
        return 3
    return None


def _run(session: ServoSession, realtime: bool) -> dict[str, Any]:
    """The runner, with Ctrl-C / SIGTERM routed to a jerk-limited stop for its duration."""
    flag = StopFlag()
    with handle_signals(flag):
        if realtime:
            from servo_app.loop.realtime import run_realtime

            return run_realtime(session, stop_flag=flag)
        return run_lockstep(session, stop_flag=flag)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="sim", help="config file or name in config/ (default: sim)")
    p.add_argument(
        "--camera", choices=("rgbd", "planar"), default="rgbd", help="RGB-D (default) or planar camera"
    )
    p.add_argument(
        "--target", choices=("static", "moving"), default="static", help="static block or on the moving AGV"
    )
    p.add_argument(
        "--speed",
        type=number(float, **field_bounds(RunOptions, "target_speed"), unit="m/s"),
        default=None,
        help="moving target: the AGV's cruise speed along sim.agv.path (m/s, default sim.agv.path.speed)",
    )
    p.add_argument(
        "--gain",
        type=number(float, gt=0, unit="1/s"),
        default=None,
        help="constant PBVS gain λ (1/s) instead of the config's",
    )
    p.add_argument("--seed", type=number(int, ge=0), default=None, help="random seed (run and sim)")
    p.add_argument(
        "--offset",
        type=parse_offset,
        default=None,
        help="initial camera offset from the desired pose 'tx ty tz rx ry rz' (m, deg); sim only",
    )
    p.add_argument("--no-offset", action="store_true", help="start where the arm is (no set-up)")
    p.add_argument(
        "--max-time",
        type=number(float, **field_bounds(RunConfig, "max_duration_s"), unit="s"),
        default=None,
        help="stop after this many seconds (instead of run.max_duration_s)",
    )
    p.add_argument(
        "--estimator",
        choices=(*ESTIMATORS.names(), TRUTH),
        default=None,
        help="pose estimator instead of the config's perception.estimator, or 'truth': the simulator's "
        "ground truth (sim and mock only)",
    )
    p.add_argument(
        "--servo-update",
        choices=("predictive", "per_frame"),
        default="predictive",
        help="law at 1 kHz on FK + target estimate (default), or the classic per-frame law",
    )
    ApproachCap.add_argument(p, None)
    p.add_argument(
        "--no-feed-forward", action="store_true", help="feedback only (no target-velocity feed-forward)"
    )
    p.add_argument(
        "--servo-every",
        type=number(int, **field_bounds(RunOptions, "servo_every")),
        default=None,
        help="control ticks between servo-law updates (default 1 in lockstep, 4 in real time)",
    )
    p.add_argument(
        "--latency",
        type=number(float, **field_bounds(RunOptions, "vision_latency_s"), unit="s"),
        default=None,
        help="lockstep: simulated vision latency (s, default 0.03)",
    )
    p.add_argument(
        "--vision-mode",
        choices=("process", "thread"),
        default="process",
        help="realtime: perception in its own process (default) or a thread",
    )
    p.add_argument(
        "--object",
        default=None,
        metavar="NAME",
        help="stereo end-point task: the object to servo above (perception.endpoint.object)",
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
    p.add_argument("--log-dir", default=None, help="write the run record here")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE.mcap",
        help="record the processed frames, estimates, true poses, joint states, events and the joint "
        "commands as sent to one MCAP file (rgbd-servo replay reruns it); an existing file is kept "
        "unless --force-record",
    )
    p.add_argument("--force-record", action="store_true", help="replace the --record file if it exists")
    view_cli.add_arguments(p)
    p.add_argument("--no-log", action="store_true", help="do not write a run record")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="pre-flight, then compute and show perception and commands without moving",
    )
    p.add_argument(
        "--dry-run-s", type=number(float, gt=0, le=3600, unit="s"), default=3.0, help="dry-run duration (s)"
    )
    p.add_argument(
        "--yes", action="store_true", help="do not ask for confirmation before moving a real robot"
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a visual-servo task (MuJoCo sim by default)",
        description=(__doc__ or "").split("\n\n")[0],
    )
    add_arguments(p)
    p.set_defaults(func=execute)
