"""``rgbd-servo replay``: rerun perception on a recording and print what changed, frame by frame.

    rgbd-servo replay FILE.mcap [--config sim|lab|FILE] [--estimator NAME] [--set KEY=VALUE ...]
                      [--out NEW.mcap] [--max-frames N] [--tol-mm MM] [--tol-deg DEG]
                      [--quiet] [--fail-on-change]

The estimator is the one ``rgbd-servo run`` and ``rgbd-servo perceive`` build
from the same config (``servo_app.loop.wiring.build_estimator``), built once and
fed every recorded frame in order, so its tracking runs as in a run.

Config: by default the configuration recorded in the file (its ``config.yaml``
attachment), else ``--config`` (a file or a shipped name); ``--set`` overrides
keys of either (``--set perception.rgbd.registration.voxel_m=0.004``).

Per frame (stdout, one line each; ``--quiet`` omits them): a change mark, the
frame index and time (s), found or lost (with the reason), and against the file:
the recorded estimate (found/lost and the pose difference, mm and deg) and the
recorded ground truth (the new pose's error to the nearest symmetry-equivalent
true pose, mm and deg), and the servo law (``servo.law``, rerun at the frame rate
on the new and on the recorded estimates) as the difference of the camera twists
it commands (mm/s, deg/s). Marks: ``=`` as recorded (within ``--tol-mm`` /
``--tol-deg``), ``~`` the pose moved beyond that, ``+`` found where the
recording had lost it, ``-`` lost where it was found, ``?`` no recorded
estimate (a file from ``rgbd-servo record``: compare with the truth, or write
``--out`` and replay that with other ``--set`` values).

Last line: a JSON summary (counts of each change, median / max differences of
the pose and of the law's twist, ``identical``). ``--out NEW.mcap`` writes a copy of the recording (images not
re-encoded) whose estimates are the new ones, with this run's config attached.

A librealsense ``.bag`` (a ROS bag from ``rs-record``, RealSense Viewer or
``drivers.realsense_synth``; recognised by its ``#ROSBAG V2.0`` header) is
replayed the same way through the SR300 backend's playback (``SR300Camera``
with ``playback_file``: the ``Camera`` interface, Z16 depth to metres, depth
aligned to colour), every frame, unpaced. A bag holds neither a configuration
nor estimates nor ground truth: the config is ``--config`` (default ``lab``, the
SR300 set-up; its ``camera.params`` depth range, alignment and
``allow_other_models`` apply when its camera is an ``sr300``), every frame is
``?`` and its line gives the new pose (``T_camera_object``: t in mm, θu in deg,
camera optical frame), and the JSON adds the bag's camera and ``lost`` (frames
without a pose). The frame time is the bag's device timestamp from its first
frame (s). ``--out NEW.mcap`` writes the bag's frames and the new estimates as
a recording (depth in mm), which later replays compare with.

A cut or damaged file is rerun up to the damage with one warning on stderr.
Exit status: 0 rerun (1 with ``--fail-on-change`` when a frame changed or had
nothing to compare with), 2 unusable input (missing file, not an MCAP file or
a librealsense bag, a bag librealsense cannot play, bad config or option).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from servo_app.cli import number

if TYPE_CHECKING:
    from servo_app.config import AppConfig


class ReplayInputError(ValueError):
    """The recording, the config or an option cannot be used (the message names it)."""


#: The config a ``.bag`` is replayed with unless ``--config`` is given (a bag records none).
BAG_CONFIG = "lab"

#: The first bytes of a ROS bag, the format librealsense 2.54 records ``.bag`` files in.
ROSBAG_MAGIC = b"#ROSBAG V2.0"


def is_bag(path: Path) -> bool:
    """``path`` is (or, by its ``.bag`` suffix, claims to be) a librealsense / ROS bag."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(ROSBAG_MAGIC))
    except OSError:
        return path.suffix.lower() == ".bag"
    return head == ROSBAG_MAGIC or path.suffix.lower() == ".bag"


def _override(text: str) -> tuple[str, Any]:
    from servo_app.config import parse_override

    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``replay`` parser to ``sub``."""
    p = sub.add_parser(
        "replay",
        help="rerun perception on a recording and print what changed per frame (JSON summary)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument(
        "file",
        type=Path,
        metavar="FILE.mcap|FILE.bag",
        help="a recording (rgbd-servo record / run --record) or a librealsense .bag",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE|NAME",
        help=f"config file or shipped name; default: the config recorded in the file ({BAG_CONFIG} "
        "for a .bag)",
    )
    p.add_argument(
        "--estimator", default=None, metavar="NAME", help="default: the config's perception.estimator"
    )
    p.add_argument(
        "--set", dest="overrides", action="append", type=_override, metavar="KEY=VALUE", help="override a key"
    )
    p.add_argument("--out", type=Path, default=None, help="write the recording with the new estimates here")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument("--max-frames", type=number(int, gt=0), default=None, help="rerun the first N frames only")
    p.add_argument(
        "--tol-mm", type=number(float, ge=0, unit="mm"), default=0.01, help="pose change that counts (mm)"
    )
    p.add_argument(
        "--tol-deg", type=number(float, ge=0, unit="deg"), default=0.01, help="pose change that counts (deg)"
    )
    p.add_argument("--quiet", action="store_true", help="print the summary only")
    p.add_argument("--fail-on-change", action="store_true", help="exit 1 unless every frame is unchanged")
    p.set_defaults(func=run)


def recorded_config(path: Path, overrides: dict[str, Any]) -> AppConfig:
    """The configuration recorded in ``path`` (its ``config.yaml``) with ``overrides`` applied.

    Raises:
        ReplayInputError: the file holds no configuration, or it (or an override) is invalid.
    """
    from servo_app.config import ConfigError, apply_overrides, parse_config
    from servo_app.config.yaml_source import parse_yaml_text
    from servo_app.record import format as fmt
    from servo_app.record.reader import read_head

    text = read_head(path).attachments.get(fmt.CONFIG_ATTACHMENT)
    if text is None:
        raise ReplayInputError(f"{path} holds no configuration ({fmt.CONFIG_ATTACHMENT}); give --config")
    source = f"{path}:{fmt.CONFIG_ATTACHMENT}"
    try:
        data, lines = parse_yaml_text(text.decode(), source)
        return apply_overrides(parse_config(data, source, lines=lines), overrides)
    except ConfigError as exc:
        raise ReplayInputError(str(exc)) from exc


def _config(args: argparse.Namespace, default: str | None = None) -> tuple[AppConfig, str]:
    """The config to rerun with and where it came from (``default``: the config name used without
    ``--config``; None = the one recorded in the file)."""
    overrides = dict(args.overrides or [])
    name = args.config if args.config is not None else default
    if name is None:
        return recorded_config(args.file, overrides), f"{args.file} (recorded)"
    from servo_app.commands.perceive import InputError, load_run_config

    try:
        cfg, path = load_run_config(name, overrides)
    except InputError as exc:
        raise ReplayInputError(str(exc)) from exc
    return cfg, str(path) if args.config is not None else f"{path} (default for a .bag)"


def _writer(
    args: argparse.Namespace, cfg: AppConfig, estimator: str, meta: dict[str, str] | None = None
) -> Any:
    """The ``--out`` writer: the input's metadata (``meta``, default: the recording's), this run's
    config and what was rerun."""
    from servo_app.commands.record import resolved_config_yaml
    from servo_app.record import format as fmt
    from servo_app.record.reader import read_head
    from servo_app.record.writer import RecordingWriter

    if args.out.resolve() == args.file.resolve():
        raise ReplayInputError(f"--out {args.out} is the recording being replayed; give another file")
    if meta is None:
        meta = dict(read_head(args.file).metadata.get(fmt.METADATA_NAME, {}))
    meta = dict(meta)
    meta |= {
        "replay_of": str(args.file),
        "replay_estimator": estimator,
        "replay_overrides": json.dumps(dict(args.overrides or []), default=str),
    }
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        return RecordingWriter(
            args.out, overwrite=args.force, config_yaml=resolved_config_yaml(cfg), metadata=meta
        )
    except OSError as exc:
        raise ReplayInputError(f"cannot write --out {args.out}: {exc}") from exc


def _has_depth(path: Path) -> bool:
    """The recording's frames carry depth (what the ``replay`` camera reports for it)."""
    from drivers.replay import ReplayCamera, ReplayCameraParams

    return ReplayCamera.capabilities(ReplayCameraParams(file=path)).has_depth


def run(args: argparse.Namespace) -> int:
    """Handler of ``rgbd-servo replay`` (exit status: see the module doc)."""
    import contextlib

    if is_bag(args.file):
        return run_bag(args)
    from servo_app.loop.wiring import build_estimator, build_law, symmetry_group
    from servo_app.perception.registry import ESTIMATORS
    from servo_app.record.reader import RecordingDamaged, check_recording
    from servo_app.record.rerun import FrameComparison, LawReplay, Tolerance, rerun_recording

    try:
        check_recording(args.file)
        cfg, source = _config(args)
        perception: Any = cfg.perception  # its sections are built at run time
        name = args.estimator or perception.estimator
        if name not in ESTIMATORS.names():
            raise ReplayInputError(f"--estimator {name!r}: expected one of {', '.join(ESTIMATORS.names())}")
        if ESTIMATORS.resolve(name).needs_depth and not _has_depth(args.file):
            raise ReplayInputError(f"estimator {name!r} needs depth, but {args.file} has colour frames only")
        estimator = build_estimator(cfg, name)
        laws = LawReplay(lambda: build_law(cfg))
        writer = _writer(args, cfg, name) if args.out is not None else None
    except (ReplayInputError, FileNotFoundError, ValueError) as exc:  # NotARecording is a ValueError
        print(f"rgbd-servo replay: error: {exc}", file=sys.stderr)
        return 2

    def show(c: FrameComparison) -> None:
        if not args.quiet:
            print(c.line(), flush=True)

    with warnings.catch_warnings(record=True) as caught, writer or contextlib.nullcontext():
        warnings.simplefilter("always", RecordingDamaged)
        summary = rerun_recording(
            args.file,
            estimator,
            name,
            symmetry_group(cfg),
            writer=writer,
            tol=Tolerance(args.tol_mm, args.tol_deg),
            max_frames=args.max_frames,
            on_frame=show,
            laws=laws,
        )
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    doc = {
        "file": str(args.file),
        "config": source,
        "estimator": name,
        "overrides": dict(args.overrides or []),
        "out": str(args.out) if args.out is not None else None,
        **summary.to_dict(),
    }
    print(json.dumps(doc, default=str))
    return 1 if args.fail_on_change and not summary.identical else 0


# -- a librealsense .bag ----------------------------------------------------------------------------
def bag_camera_params(cfg: AppConfig, path: Path) -> Any:
    """``SR300Camera.Params`` that play ``path`` every frame, unpaced, once; the config's own SR300
    depth range (m), alignment and ``allow_other_models`` when its camera is an ``sr300`` (not its
    serial, sizes or rate: the file has its own)."""
    from drivers.realsense import SR300Camera

    keep: dict[str, Any] = {}
    if cfg.camera.backend == "sr300":
        own = cfg.camera.validated
        for key in ("depth_min_m", "depth_max_m", "align_to_color", "allow_other_models"):
            keep[key] = getattr(own, key)
    return SR300Camera.Params(playback_file=path, playback_real_time=False, playback_repeat=False, **keep)


def run_bag(args: argparse.Namespace) -> int:
    """``rgbd-servo replay FILE.bag``: rerun perception on a librealsense bag (see the module doc)."""
    import contextlib

    from drivers.errors import BackendUnavailable, DriverError
    from drivers.realsense import SR300Camera
    from servo_app.loop.wiring import build_estimator
    from servo_app.perception.registry import ESTIMATORS
    from servo_app.record.reader import RecordingDamaged
    from servo_app.record.rerun import FrameComparison, rerun_camera

    def fail(message: object) -> int:
        print(f"rgbd-servo replay: error: {message}", file=sys.stderr)
        return 2

    path: Path = args.file
    try:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file")
        with open(path, "rb") as f:
            if f.read(len(ROSBAG_MAGIC)) != ROSBAG_MAGIC:
                raise ReplayInputError(
                    f"{path} is not a librealsense .bag (no {ROSBAG_MAGIC.decode()} header) "
                    "and not an MCAP recording"
                )
        cfg, source = _config(args, default=BAG_CONFIG)
        perception: Any = cfg.perception  # its sections are built at run time
        name = args.estimator or perception.estimator
        if name not in ESTIMATORS.names():
            raise ReplayInputError(f"--estimator {name!r}: expected one of {', '.join(ESTIMATORS.names())}")
        estimator = build_estimator(cfg, name)
        camera = SR300Camera(bag_camera_params(cfg, path))
    except (ReplayInputError, OSError, ValueError) as exc:
        return fail(exc)
    try:
        camera.open()  # the file's model and stream modes are checked before librealsense starts it
    except (BackendUnavailable, DriverError, RuntimeError) as exc:  # RuntimeError: librealsense's own
        return fail(exc)
    writer = None
    try:
        info = camera.info()
        if args.out is not None:
            meta = {
                "camera_backend": "sr300",
                "camera_model": info.model,
                "camera_serial": info.serial,
                "source_bag": str(path),
            }
            try:
                writer = _writer(args, cfg, name, meta)
            except (ReplayInputError, FileExistsError) as exc:
                return fail(exc)

        def show(c: FrameComparison) -> None:
            if not args.quiet:
                print(c.line(), flush=True)

        with warnings.catch_warnings(record=True) as caught, writer or contextlib.nullcontext():
            warnings.simplefilter("always", RecordingDamaged)
            summary = rerun_camera(
                camera, estimator, name, writer=writer, max_frames=args.max_frames, on_frame=show
            )
    finally:
        camera.close()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    doc = {
        "file": str(path),
        "format": "librealsense bag",
        "config": source,
        "estimator": name,
        "overrides": dict(args.overrides or []),
        "out": str(args.out) if args.out is not None else None,
        "camera": {"model": info.model, "serial": info.serial, "firmware": info.firmware},
        **summary.to_dict(),
        "lost": summary.frames - summary.found,
    }
    print(json.dumps(doc, default=str))
    return 1 if args.fail_on_change and not summary.identical else 0
