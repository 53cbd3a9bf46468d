"""Write RealSense ``.bag`` recordings from numpy frames (no camera needed).

A librealsense ``software_device`` with a Z16 depth sensor and an RGB8 colour
sensor (given intrinsics, depth scale and depth->colour extrinsics) is wrapped
in an ``rs.recorder``; every frame pushed into it lands in the bag, which
``SR300Camera(playback_file=...)`` (or RealSense Viewer) replays. librealsense
2.54 writes ``.bag`` (2.59 writes only ``.db3``) and finalises the file only
when the Python sensor, recorder and queue objects are gone, so
:func:`write_bag` builds them in an inner scope and runs ``gc.collect()``.

Library use::

    from drivers.realsense_synth import SynthDevice, plane_with_box, write_bag
    dev = SynthDevice(color_intrinsics=Intrinsics(617, 617, 319.5, 239.5, 640, 480))
    depth_m, color = plane_with_box(dev.color_intrinsics, n_frames=10)
    write_bag("scene.bag", depth_m, color, dev)

Command line::

    python -m drivers.realsense_synth out.bag --demo 10
    python -m drivers.realsense_synth out.bag --npz frames.npz --fx 617 --fy 617 --cx 319.5 --cy 239.5

where ``frames.npz`` holds ``depth`` (N x H x W, float metres with NaN/0 =
invalid, or uint16 Z16 units) and ``color`` (N x H x W x 3 uint8 RGB).
"""

from __future__ import annotations

import argparse
import gc
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

from drivers.realsense import intrinsics_to_rs, load_pyrealsense2
from drivers.types import DEFAULT_TARGET, Intrinsics

#: Depth unit of an SR300 (metres per Z16 count): 1/8 mm.
SR300_DEPTH_SCALE_M = 0.000125


@dataclass(frozen=True)
class SynthDevice:
    """What the recorded "camera" claims to be.

    Attributes:
        color_intrinsics: colour stream intrinsics (pixels).
        depth_intrinsics: depth stream intrinsics; None = same as colour (registered).
        depth_scale_m: metres per Z16 unit.
        fps: nominal frame rate of both streams (frames/s); timestamps are k/fps.
        T_color_depth: 4x4 pose of the depth camera in the colour camera frame (m);
            None = identity. Stored as librealsense depth->colour extrinsics.
        name, serial, firmware: ``camera_info`` of the recorded device.
    """

    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics | None = None
    depth_scale_m: float = SR300_DEPTH_SCALE_M
    fps: int = 30
    T_color_depth: np.ndarray | None = field(default=None, compare=False)
    name: str = "Intel RealSense SR300"
    serial: str = "SYNTH0000001"
    firmware: str = "3.26.1.0"

    @property
    def depth_intr(self) -> Intrinsics:
        return self.depth_intrinsics if self.depth_intrinsics is not None else self.color_intrinsics


def depth_to_units(depth: np.ndarray, scale_m: float) -> np.ndarray:
    """Metres (NaN / <= 0 = invalid) -> uint16 Z16 units (0 = invalid); uint16 input passes through."""
    d = np.asarray(depth)
    if d.dtype == np.uint16:
        return np.ascontiguousarray(d)
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth must be float metres or uint16 units, got {d.dtype}")
    valid = np.isfinite(d) & (d > 0)
    units = np.zeros(d.shape, dtype=np.float64)
    units[valid] = np.rint(d[valid] / scale_m)
    if units.max(initial=0) > 65535:
        raise ValueError(f"depth {float(np.nanmax(d)):.3f} m exceeds the Z16 range at {scale_m} m/unit")
    return units.astype(np.uint16)


def _check_frames(depth: Sequence[np.ndarray], color: Sequence[np.ndarray], dev: SynthDevice) -> None:
    if len(depth) != len(color) or not depth:
        raise ValueError(
            f"need the same, non-zero number of depth and colour frames, got {len(depth)}/{len(color)}"
        )
    di, ci = dev.depth_intr, dev.color_intrinsics
    for k, (d, c) in enumerate(zip(depth, color, strict=True)):
        if np.shape(d) != (di.height, di.width):
            raise ValueError(f"depth frame {k} is {np.shape(d)}, expected {(di.height, di.width)}")
        if np.shape(c) != (ci.height, ci.width, 3) or np.asarray(c).dtype != np.uint8:
            raise ValueError(
                f"colour frame {k} must be uint8 {(ci.height, ci.width, 3)}, got "
                f"{np.asarray(c).dtype} {np.shape(c)}"
            )


def _record(
    rs: ModuleType, path: Path, depth_units: list[np.ndarray], color: list[np.ndarray], dev: SynthDevice
) -> None:
    """Build the software device, record every frame; all rs objects die with this scope."""
    sd = rs.software_device()
    for key, value in (
        (rs.camera_info.name, dev.name),
        (rs.camera_info.serial_number, dev.serial),
        (rs.camera_info.firmware_version, dev.firmware),
    ):
        # register_info appends to an existing entry (the default name "Software-Device")
        (sd.update_info if sd.supports(key) else sd.register_info)(key, value)
    depth_sensor = sd.add_sensor("Depth")
    color_sensor = sd.add_sensor("Color")
    depth_sensor.add_read_only_option(rs.option.depth_units, float(dev.depth_scale_m))

    def stream(kind: object, uid: int, intr: Intrinsics, fmt: object, bpp: int) -> object:
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, dev.fps, bpp, fmt
        vs.intrinsics = intrinsics_to_rs(rs, intr)
        return vs

    depth_profile = depth_sensor.add_video_stream(
        stream(rs.stream.depth, 1, dev.depth_intr, rs.format.z16, 2)
    )
    color_profile = color_sensor.add_video_stream(
        stream(rs.stream.color, 2, dev.color_intrinsics, rs.format.rgb8, 3)
    )
    T = np.eye(4) if dev.T_color_depth is None else np.asarray(dev.T_color_depth, dtype=np.float64)
    extr = rs.extrinsics()
    extr.rotation = [float(v) for v in T[:3, :3].flatten(order="F")]  # librealsense: column-major
    extr.translation = [float(v) for v in T[:3, 3]]
    depth_profile.register_extrinsics_to(color_profile, extr)

    recorder = rs.recorder(str(path), sd)
    queue = rs.frame_queue(4)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    try:
        for k, (d, c) in enumerate(zip(depth_units, color, strict=True)):
            for sensor, profile, pixels, bpp in (
                (depth_sensor, depth_profile, d, 2),
                (color_sensor, color_profile, c, 3),
            ):
                f = rs.software_video_frame()
                f.pixels = pixels
                f.bpp = bpp
                f.stride = pixels.shape[1] * bpp
                f.timestamp = k * 1000.0 / dev.fps
                f.domain = rs.timestamp_domain.hardware_clock
                f.frame_number = k + 1
                f.profile = profile.as_video_stream_profile()
                sensor.on_video_frame(f)
            while queue.poll_for_frame():  # keep the pool free; the recorder already has them
                pass
    finally:
        depth_sensor.stop()
        color_sensor.stop()
        depth_sensor.close()
        color_sensor.close()
        recorder.pause()
    del recorder, queue, depth_sensor, color_sensor, depth_profile, color_profile, sd


def write_bag(
    path: str | Path,
    depth: Sequence[np.ndarray],
    color: Sequence[np.ndarray],
    device: SynthDevice,
) -> Path:
    """Record ``depth``/``color`` frame pairs into a playable ``.bag``.

    Args:
        path: output file (``.bag``); overwritten.
        depth: per frame, ``H x W`` float metres (NaN/<=0 invalid) or uint16 Z16 units,
            at the depth intrinsics' size.
        color: per frame, ``H x W x 3`` uint8 RGB at the colour intrinsics' size.
        device: intrinsics, depth scale, extrinsics and identity to record.

    Frame ``k`` (0-based) gets frame number ``k + 1`` and timestamp ``k / fps`` s.
    """
    rs = load_pyrealsense2()
    out = Path(path)
    _check_frames(depth, color, device)
    units = [depth_to_units(d, device.depth_scale_m) for d in depth]
    rgb = [np.ascontiguousarray(c, dtype=np.uint8) for c in color]
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        out.unlink()
    _record(rs, out, units, rgb, device)
    gc.collect()  # the bag is indexed/closed when the recorder's last reference goes
    if not out.is_file() or out.stat().st_size == 0:
        raise RuntimeError(f"librealsense did not write {out}")
    return out


def plane_with_box(
    intr: Intrinsics,
    n_frames: int,
    plane_m: float = 0.5,
    box_m: float = 0.45,
    box_px: tuple[int, int, int, int] | None = None,
    invalid_px: Sequence[tuple[int, int]] = ((0, 0), (1, 0), (0, 1)),
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A fronto-parallel plane at ``plane_m`` with a box face at ``box_m`` (metres).

    ``box_px`` = (x0, y0, x1, y1) pixel rectangle of the box face (default: the
    central quarter). ``invalid_px`` (x, y) pixels get depth NaN (no return).
    Colour: grey plane, target-coloured box; frame ``k`` is tagged by
    ``color[0, k % W] = (255, 255, 255)`` so frames can be told apart.
    """
    w, h = intr.width, intr.height
    x0, y0, x1, y1 = box_px if box_px is not None else (w // 4, h // 4, 3 * w // 4, 3 * h // 4)
    depths, colors = [], []
    for k in range(n_frames):
        d = np.full((h, w), plane_m, dtype=np.float32)
        d[y0:y1, x0:x1] = box_m
        for x, y in invalid_px:
            d[y, x] = np.nan
        c = np.full((h, w, 3), 128, dtype=np.uint8)
        c[y0:y1, x0:x1] = DEFAULT_TARGET.color_rgb
        c[0, k % w] = (255, 255, 255)
        depths.append(d)
        colors.append(c)
    return depths, colors


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.realsense_synth", description=__doc__.split("\n")[0])
    ap.add_argument("out", help="output .bag")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--npz", help="npz with 'depth' (N,H,W) and 'color' (N,H,W,3)")
    src.add_argument(
        "--demo", type=int, metavar="N", help="N frames of a plane at 0.5 m with a box at 0.45 m"
    )
    ap.add_argument("--fx", type=float, default=617.0, help="pixels")
    ap.add_argument("--fy", type=float, default=617.0, help="pixels")
    ap.add_argument("--cx", type=float, help="pixels (default: image centre)")
    ap.add_argument("--cy", type=float, help="pixels (default: image centre)")
    ap.add_argument("--width", type=int, default=640, help="demo only (pixels)")
    ap.add_argument("--height", type=int, default=480, help="demo only (pixels)")
    ap.add_argument("--depth-scale", type=float, default=SR300_DEPTH_SCALE_M, help="metres per Z16 unit")
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--serial", default="SYNTH0000001")
    a = ap.parse_args(argv)
    if a.npz:
        data = np.load(a.npz)
        depth, color = list(data["depth"]), list(data["color"])
        h, w = color[0].shape[:2]
    else:
        w, h = a.width, a.height
    intr = Intrinsics(
        fx=a.fx,
        fy=a.fy,
        cx=a.cx if a.cx is not None else (w - 1) / 2,
        cy=a.cy if a.cy is not None else (h - 1) / 2,
        width=w,
        height=h,
    )
    if a.demo:
        depth, color = plane_with_box(intr, a.demo)
    dev = SynthDevice(color_intrinsics=intr, depth_scale_m=a.depth_scale, fps=a.fps, serial=a.serial)
    out = write_bag(a.out, depth, color, dev)
    print(f"wrote {out} ({len(color)} frames, {w}x{h}, {out.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
