"""``rgbd-servo bench NAME``: benchmarks that print one JSON document.

A benchmark is a module ``servo_app.bench.<name>`` with
``add_arguments(parser)`` (optional) and ``run(args) -> dict``. Timings are
medians and ratios measured in the same run (the machines are shared/noisy).
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time

#: benchmark name -> one-line description
BENCHMARKS: dict[str, str] = {
    "sim": "MuJoCo world: render ms per frame, physics steps/s, real-time factor",
    "perception": "pose accuracy and latency of the perception pipelines on rendered frames",
    "servo": "servo convergence, time-optimal ratio, smoother cost and 1 kHz jitter",
    "calibration": "hand-eye accuracy vs OpenCV's five methods on noisy synthetic data, 1-sigma coverage",
    "stereo": "paper 2's stereo end-point loop: PID vs fuzzy over seeded starts, stereo perception ms",
}


def _available() -> dict[str, str]:
    out = {}
    for name, text in BENCHMARKS.items():
        try:
            importlib.import_module(f"servo_app.bench.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"servo_app.bench.{name}":
                continue
            raise
        out[name] = text
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print JSON")
    bsub = p.add_subparsers(dest="bench", metavar="NAME")
    for name, text in _available().items():
        module = importlib.import_module(f"servo_app.bench.{name}")
        bp = bsub.add_parser(name, help=text, description=text)
        bp.add_argument("--out", help="also write the JSON to this file")
        if hasattr(module, "add_arguments"):
            module.add_arguments(bp)
        bp.set_defaults(func=_make_runner(name))
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _make_runner(name: str):
    def run(args: argparse.Namespace) -> int:
        module = importlib.import_module(f"servo_app.bench.{name}")
        t0 = time.perf_counter()
        result = module.run(args)
        doc = {
            "benchmark": name,
            "machine": {
                "python": platform.python_version(),
                "platform": platform.platform(),
                "processor": platform.processor() or platform.machine(),
                "cpus": _cpu_count(),
            },
            "wall_s": round(time.perf_counter() - t0, 3),
            "result": result,
        }
        text = json.dumps(doc, indent=2, default=_json_default)
        print(text)
        if args.out:
            with open(args.out, "w") as fh:
                fh.write(text + "\n")
        return 0

    return run


def _cpu_count() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def _json_default(obj: object) -> object:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
