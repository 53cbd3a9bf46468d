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
true pose, mm and deg). Marks: ``=`` as recorded (within ``--tol-mm`` /
``--tol-deg``), ``~`` the pose moved beyond that, ``+`` found where the
recording had lost it, ``-`` lost where it was found, ``?`` no recorded
estimate (a file from ``rgbd-servo record``: compare with the truth, or write
``--out`` and replay that with other ``--set`` values).

Last line: a JSON summary (counts of each change, median / max differences,
``identical``). ``--out NEW.mcap`` writes a copy of the recording (images not
re-encoded) whose estimates are the new ones, with this run's config attached.

A cut or damaged file is rerun up to the damage with one warning on stderr.
Exit status: 0 rerun (1 with ``--fail-on-change`` when a frame changed or had
nothing to compare with), 2 unusable input (missing file, not an MCAP file,
bad config or option).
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
        "file", type=Path, metavar="FILE.mcap", help="a recording (rgbd-servo record / run --record)"
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE|NAME",
        help="config file or shipped name; default: the config recorded in the file",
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


def _config(args: argparse.Namespace) -> tuple[AppConfig, str]:
    """The config to rerun with and where it came from."""
    overrides = dict(args.overrides or [])
    if args.config is None:
        return recorded_config(args.file, overrides), f"{args.file} (recorded)"
    from servo_app.commands.perceive import InputError, load_run_config

    try:
        cfg, path = load_run_config(args.config, overrides)
    except InputError as exc:
        raise ReplayInputError(str(exc)) from exc
    return cfg, str(path)


def _writer(args: argparse.Namespace, cfg: AppConfig, estimator: str) -> Any:
    """The ``--out`` writer: the input's metadata, this run's config and what was rerun."""
    from servo_app.commands.record import resolved_config_yaml
    from servo_app.record import format as fmt
    from servo_app.record.reader import read_head
    from servo_app.record.writer import RecordingWriter

    if args.out.resolve() == args.file.resolve():
        raise ReplayInputError(f"--out {args.out} is the recording being replayed; give another file")
    meta = dict(read_head(args.file).metadata.get(fmt.METADATA_NAME, {}))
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

    from servo_app.loop.wiring import build_estimator, symmetry_group
    from servo_app.perception.registry import ESTIMATORS
    from servo_app.record.reader import RecordingDamaged, check_recording
    from servo_app.record.rerun import FrameComparison, Tolerance, rerun_recording

    try:
        check_recording(args.file)
        cfg, source = _config(args)
        name = args.estimator or cfg.perception.estimator
        if name not in ESTIMATORS.names():
            raise ReplayInputError(f"--estimator {name!r}: expected one of {', '.join(ESTIMATORS.names())}")
        if ESTIMATORS.resolve(name).needs_depth and not _has_depth(args.file):
            raise ReplayInputError(f"estimator {name!r} needs depth, but {args.file} has colour frames only")
        estimator = build_estimator(cfg, name)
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
