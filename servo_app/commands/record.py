"""``rgbd-servo record``: record the configured camera and the robot's joint state to one MCAP file.

    rgbd-servo record --config sim|lab|FILE --out FILE.mcap [--duration S] [--frames N]
                      [--decimate N] [--color-format jpeg|png] [--jpeg-quality Q]
                      [--depth-encoding raw|png] [--chunk-size BYTES] [--set KEY=VALUE ...]

Nothing moves: the robot is opened to read its state and never activated (no
command is ever sent). In the simulation the world runs (its clock, the AGV if
the config has one) and the true poses of the camera and the block are
recorded too (``/pose/true/T_base_camera``, ``/pose/true/T_base_object``).

The file layout is ``servo_app.record.format`` (Foxglove opens it as it is);
``--decimate N`` keeps every N-th camera frame; the joint state is recorded
with each kept frame. Ctrl-C (or SIGTERM) stops the recording and closes the
file properly; a crash leaves a file that replays up to the last written chunk
(``camera.backend: replay``). Prints one JSON line: frames, why it stopped,
recorded seconds (the frames' clock), MB and MB per minute.

Size at the defaults (jpeg q90 colour, raw 16-bit depth in mm, zstd chunks),
the simulated SR300 at 640x480 and 30 Hz: about 300 MB per minute (a 16-bit PNG
depth, ``--depth-encoding png``, about 380 MB per minute and four times the
encoding time); the noise of the depth image is most of it.

Exit status: 0 recorded (also when interrupted), 1 a device failed (the file
holds what was recorded), 2 bad config, options or output path.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from servo_app.cli import number
from servo_app.record import format as fmt

if TYPE_CHECKING:
    from servo_app.config import AppConfig
    from servo_app.devices import Devices
    from servo_app.record.writer import RecordingWriter


def _override(text: str) -> tuple[str, Any]:
    from servo_app.config import parse_override

    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``record`` parser to ``sub``."""
    p = sub.add_parser(
        "record",
        help="record camera frames and robot state to an MCAP file (no motion)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--config", default="sim", metavar="FILE|NAME", help="config file or name (default: sim)")
    p.add_argument("--out", required=True, type=Path, help="the .mcap file to write (a new file)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--duration", type=number(float, gt=0, le=86400, unit="s"), default=None, help="stop after S seconds"
    )
    p.add_argument("--frames", type=number(int, gt=0), default=None, help="stop after N recorded frames")
    p.add_argument("--decimate", type=number(int, ge=1, le=1000), default=1, help="keep every N-th frame")
    p.add_argument("--color-format", choices=("jpeg", "png"), default="jpeg")
    p.add_argument("--jpeg-quality", type=number(int, ge=1, le=100), default=90)
    p.add_argument(
        "--depth-encoding",
        choices=("raw", "png"),
        default="raw",
        help="16UC1 raw image (zstd in the chunk; default) or 16-bit PNG, both in mm",
    )
    p.add_argument("--chunk-size", type=number(int, ge=1024, unit="bytes"), default=2 * 1024 * 1024)
    p.add_argument(
        "--set", dest="overrides", action="append", type=_override, metavar="KEY=VALUE", help="override a key"
    )
    p.set_defaults(func=run)


def resolved_config_yaml(cfg: AppConfig) -> str:
    """The resolved configuration (every default filled in) as YAML, as a recording attaches it."""
    from servo_app.commands.config_cmd import to_yaml
    from servo_app.config import dump_config

    return to_yaml(dump_config(cfg))


class _StopFlag:
    """SIGINT and SIGTERM set a flag instead of raising or killing.

    The loop then stops between records, never inside a write, and the file is closed
    properly (summary and footer).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.stop = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        for sig in self.SIGNALS:
            # outside the main thread this is refused: KeyboardInterrupt still closes the file
            with contextlib.suppress(ValueError):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.stop = True

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()


@dataclass
class RecordResult:
    """How a recording ended.

    Attributes:
        reason: ``duration``, ``frames``, ``interrupted`` (Ctrl-C) or ``camera_ended`` (a replayed
            file ran out, or the camera went away).
        frames: camera frames written.
        t_first, t_last: ``t_host`` (s) of the first and last frame written (None without frames).
    """

    reason: str
    frames: int = 0
    t_first: float | None = None
    t_last: float | None = None

    @property
    def seconds(self) -> float:
        """Recorded time (s): the frames' span plus one mean frame period (0 without frames)."""
        if self.t_first is None or self.t_last is None or self.frames == 0:
            return 0.0
        span = self.t_last - self.t_first
        return span + (span / (self.frames - 1) if self.frames > 1 else 0.0)


def _period(result: RecordResult) -> float:
    """Mean frame period (s) of the frames recorded so far (0 before the second)."""
    if result.t_first is None or result.t_last is None or result.frames < 2:
        return 0.0
    return (result.t_last - result.t_first) / (result.frames - 1)


def record_devices(
    devices: Devices,
    writer: RecordingWriter,
    *,
    duration_s: float | None = None,
    max_frames: int | None = None,
    stop: _StopFlag | None = None,
) -> RecordResult:
    """Record frames (and joint states, true poses in the sim) until a limit.

    ``duration_s`` (s) is measured on the frames' clock (``t_host``: simulated time in
    lockstep): frames are kept while ``t_host`` is less than ``duration_s`` minus half a frame
    period after the first (30 frames for 1 s at 30 Hz). The robot is only read
    (``state()``), never activated.
    """
    from drivers.errors import DeviceDisconnected, FrameTimeout

    camera, robot = devices.camera, devices.robot
    world = getattr(camera, "world", None)
    sim_camera = str(getattr(camera.params, "camera", "sr300"))
    names = robot.joint_names
    out = RecordResult("interrupted")

    def done(reason: str, t: float) -> RecordResult:
        writer.write_event(t, "record_stop", reason=reason, frames=writer.frames_written)
        out.reason, out.frames = reason, writer.frames_written
        return out

    while True:
        if stop is not None and stop.stop:
            return done("interrupted", out.t_last if out.t_last is not None else 0.0)
        try:
            frame = camera.read(timeout=1.0)
        except FrameTimeout:
            continue
        except DeviceDisconnected:
            return done("camera_ended", out.t_last if out.t_last is not None else 0.0)
        if out.t_first is None:
            out.t_first = frame.t_host
            writer.write_event(
                frame.t_host, "record_start", camera=camera.backend_name, robot=robot.backend_name
            )
        if duration_s is not None and frame.t_host - out.t_first >= duration_s - 0.5 * _period(out):
            return done("duration", frame.t_host)
        if not writer.write_frame(frame):
            continue
        out.t_last, out.frames = frame.t_host, writer.frames_written
        writer.write_joint_state(robot.state(), names, t_log=frame.t_host)
        if world is not None:
            truth = world.truth
            t, i = frame.t_host, frame.index
            writer.write_pose(fmt.POSE_TRUE_CAMERA, truth.T_base_camera(sim_camera), t, "base", "camera", i)
            writer.write_pose(fmt.POSE_TRUE_OBJECT, truth.T_base_object(), t, "base", "object", i)
        if max_frames is not None and writer.frames_written >= max_frames:
            return done("frames", frame.t_host)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rgbd-servo record``: exit 0 recorded, 1 a device failed, 2 bad config or options."""
    from drivers.errors import DriverError
    from servo_app.config import ConfigError
    from servo_app.devices import open_devices
    from servo_app.record.writer import RecordingWriter, RecordOptions

    try:
        cfg, path = _load(args.config, dict(args.overrides or []))
    except (ConfigError, FileNotFoundError) as exc:
        print(f"rgbd-servo record: {exc}", file=sys.stderr)
        return 2
    options = RecordOptions(
        decimate=args.decimate,
        color_format=args.color_format,
        jpeg_quality=args.jpeg_quality,
        depth_encoding=args.depth_encoding,
        chunk_size=args.chunk_size,
    )
    meta = {
        "config_file": str(path),
        "camera_backend": cfg.camera.backend,
        "robot_backend": cfg.robot.backend,
    }
    t0 = time.monotonic()
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        writer = RecordingWriter(
            args.out, options, config_yaml=resolved_config_yaml(cfg), metadata=meta, overwrite=args.force
        )
    except OSError as exc:
        print(f"rgbd-servo record: cannot write {args.out}: {exc}", file=sys.stderr)
        return 2
    try:
        with writer, _StopFlag() as stop, open_devices(cfg) as devices:
            try:
                result = record_devices(
                    devices, writer, duration_s=args.duration, max_frames=args.frames, stop=stop
                )
            except KeyboardInterrupt:  # outside the main thread's handler: still close the file
                result = RecordResult("interrupted", writer.frames_written)
    except DriverError as exc:
        print(
            f"rgbd-servo record: {type(exc).__name__}: {exc} ({args.out} holds what was recorded)",
            file=sys.stderr,
        )
        return 1
    size_mb = args.out.stat().st_size / 1e6
    seconds = result.seconds
    report = {
        "file": str(args.out),
        "frames": result.frames,
        "stopped": result.reason,
        "seconds": round(seconds, 3),
        "mb": round(size_mb, 3),
        "mb_per_min": round(size_mb * 60.0 / seconds, 1) if seconds > 0 else None,
        "wall_s": round(time.monotonic() - t0, 2),
    }
    print(json.dumps(report))
    return 0


def _load(config: str, overrides: dict[str, Any]) -> tuple[AppConfig, Path]:
    """The validated config (a file or a shipped name) with ``overrides``, and its path."""
    from servo_app.config import apply_overrides, load_config, resolve_config_arg

    path = resolve_config_arg(config)
    return apply_overrides(load_config(path), overrides), path
