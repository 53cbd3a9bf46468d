"""``rgbd-servo demo``: open every configured device, read frames, print them.

A smoke test of a configuration end to end without moving anything: the arm
is only read (``state()``), never commanded, and the AGV is not driven.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from drivers.errors import DriverError
from servo_app.config import ConfigError, load_config, resolve_config_arg
from servo_app.devices import open_devices


def summarize_frame(frame) -> dict:
    """A compact JSON-able description of one Frame (units in the keys)."""
    pixels = np.asarray(frame.color).reshape(-1, 1 if frame.is_mono else 3)
    out = {
        "index": frame.index,
        "t_device_s": round(frame.t_device, 4),
        "color": f"{frame.color.shape[1]}x{frame.color.shape[0]}{' mono' if frame.is_mono else ''}",
        "mean_rgb": [round(float(v), 1) for v in pixels.mean(0)],
    }
    if frame.depth is not None:
        valid = np.isfinite(frame.depth)
        out["depth_valid_frac"] = round(float(valid.mean()), 3)
        out["depth_median_m"] = round(float(np.median(frame.depth[valid])), 4) if valid.any() else None
    return out


def run_demo(config: str, frames: int, timeout: float) -> dict:
    cfg = load_config(resolve_config_arg(config))
    report: dict = {"config": cfg.source, "frames": []}
    with open_devices(cfg) as dev:
        report["camera"] = dev.camera.info().__dict__
        report["robot"] = dev.robot.info().__dict__
        report["agv"] = dev.agv.info().__dict__ if dev.agv is not None else None
        intr = dev.camera.intrinsics
        report["intrinsics"] = {k: getattr(intr, k) for k in ("fx", "fy", "cx", "cy", "width", "height")}
        t0 = time.perf_counter()
        for _ in range(frames):
            report["frames"].append(summarize_frame(dev.camera.read(timeout=timeout)))
        report["read_ms_per_frame"] = round(1e3 * (time.perf_counter() - t0) / max(frames, 1), 2)
        st = dev.robot.state()
        report["robot_q_rad"] = [round(float(v), 4) for v in st.q]
        if dev.agv is not None:
            odo = dev.agv.odometry()
            report["agv_odometry"] = {"x_m": odo.x, "y_m": odo.y, "theta_rad": odo.theta}
            report["agv_status"] = dev.agv.status().__dict__
    return report


def _run(args: argparse.Namespace) -> int:
    try:
        report = run_demo(args.config, args.frames, args.timeout)
    except (ConfigError, FileNotFoundError) as exc:
        print(exc, file=sys.stderr)
        return 2
    except DriverError as exc:
        print(f"device error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(report, indent=2, default=str))
        return 0
    print(f"config {report['config']}")
    for kind in ("camera", "robot", "agv"):
        info = report[kind]
        if info:
            print(f"  {kind:<6} {info['backend']}: {info['model']} serial {info['serial']}")
    i = report["intrinsics"]
    print(
        f"  intrinsics fx={i['fx']:.1f} fy={i['fy']:.1f} cx={i['cx']:.1f} cy={i['cy']:.1f} "
        f"{i['width']}x{i['height']}"
    )
    for f in report["frames"]:
        depth = ""
        if "depth_valid_frac" in f:
            depth = f" depth valid {100 * f['depth_valid_frac']:.1f}% median {f['depth_median_m']} m"
        head = f"  frame {f['index']:>4} t={f['t_device_s']:.3f}s {f['color']}"
        print(f"{head} mean rgb {f['mean_rgb']}{depth}")
    print(f"  {report['read_ms_per_frame']} ms per frame; robot q = {report['robot_q_rad']}")
    if report.get("agv_odometry"):
        print(f"  agv odometry {report['agv_odometry']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="open the configured devices, read a few frames, print them (no motion)")
    p.add_argument("--config", default="mock", help="config file or name in config/ (default: mock)")
    p.add_argument("--frames", type=int, default=5, help="frames to read (default 5)")
    p.add_argument("--timeout", type=float, default=2.0, help="per-frame timeout in seconds")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_run)
