"""``rgbd-servo experiment paper``: the paper's §4 experiments (Figs. 10-14) in the MuJoCo sim.

Runs, with fixed seeds on the lockstep clock (:mod:`servo_app.experiments`): the planar and the
RGB-D pipelines from the same seeded starts (Figs. 10-11), the traditional RGB-D pipeline from
the first start (Figs. 12-13), both cameras on the static and the AGV-carried target
(Fig. 14), each with the classic constant-gain law and the project's default, and the
time-optimal bound of every static run. Writes into ``--out`` (default
``runs/experiment-paper-<time>/``): the figures (PNG), ``results.json``, ``report.md`` and each
run's log under ``runs/<case>/``.

``--quick`` runs 2 starts with the default law only, and shorter moving-target and traditional
runs (a few minutes).

Exit status: 0 every case expected to converge converged (declared by the run and the
simulator's true error within the tolerance), 1 otherwise (the cases are named on stderr and in
the report), 2 a bad config or option, 130 interrupted (Ctrl-C / SIGTERM: the current run stops
with a jerk-limited stop; no report is written).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from servo_app.cli import number
from servo_app.config import ConfigError, load_config, resolve_config_arg

#: ``experiment paper --help``.
DESCRIPTION = (
    "Re-run the paper's section 4 in the MuJoCo sim, deterministic for a seed: planar vs RGB-D from "
    "8 seeded starts of 10-20 cm / 10-30 deg (Figs. 10-11), the traditional RGB-D pipeline vs the "
    "paper's (Figs. 12-13), static and AGV-carried targets with both cameras (Fig. 14), each with "
    "the classic constant-gain law and the project's default, plus the time-optimal bound. Writes "
    "PNG figures, results.json, report.md (our numbers beside the paper's) and every run's log. "
    "Exit 0 when every case expected to converge converged (declared by the run and the "
    "simulator's true error within the tolerance), else 1, naming the cases."
)


def default_out_dir(base: str | Path = "runs") -> Path:
    """``runs/experiment-paper-<YYYYmmdd-HHMMSS>``."""
    return Path(base) / f"experiment-paper-{time.strftime('%Y%m%d-%H%M%S')}"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="re-run a paper's experiments in the sim and report")
    esub = p.add_subparsers(dest="experiment", metavar="NAME")
    pp = esub.add_parser(
        "paper",
        help="the paper's §4 (Figs. 10-14): planar vs RGB-D, traditional vs proposed, moving target",
        description=DESCRIPTION,
    )
    pp.add_argument(
        "--quick",
        action="store_true",
        help="2 starts, default law only, shorter runs (a few minutes)",
    )
    pp.add_argument(
        "--out", type=Path, default=None, help="output directory (default runs/experiment-paper-<time>)"
    )
    pp.add_argument(
        "--seed", type=number(int, ge=0), default=0, help="seed of the starts and the sim (default 0)"
    )
    pp.add_argument("--config", default="sim", help="MuJoCo sim config (default: config/sim.yaml)")
    pp.set_defaults(func=execute)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def execute(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run the experiment; returns the exit status (see the module docstring)."""
    out = out or sys.stdout
    err = err or sys.stderr
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        base = load_config(resolve_config_arg(args.config))
        if base.sim is None:
            raise ValueError(f"experiment paper needs a MuJoCo sim config; {base.source} has no sim: section")
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=err)
        return 2
    from servo_app.experiments.paper import run_experiment

    out_dir = args.out if args.out is not None else default_out_dir(base.run.log_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: cannot create --out {out_dir}: {exc}", file=err)
        return 2
    from servo_app.loop.signals import StopFlag, handle_signals

    flag = StopFlag()
    try:
        with handle_signals(flag):  # Ctrl-C / SIGTERM: the current run stops, then the experiment
            doc = run_experiment(
                base, out_dir, seed=args.seed, quick=args.quick, say=_sayer(err), stop_flag=flag
            )
    except KeyboardInterrupt as exc:
        why = str(exc) or flag.detail or "interrupt"
        print(f"interrupted ({why}): no report; the runs' logs are in {out_dir / 'runs'}", file=err)
        return 130
    chk = doc["check"]
    print(f"report: {out_dir / 'report.md'}", file=out)
    print(f"results: {out_dir / 'results.json'}", file=out)
    t = doc["timing"]
    print(f"{len(doc['runs'])} runs in {t['wall_s']:.0f} s wall ({t['cpu_s']:.0f} s CPU)", file=out)
    if chk["ok"]:
        print("check: every case expected to converge converged", file=out)
        return 0
    print("check FAILED: not converged (expected to):", file=err)
    for f in chk["failed"]:
        print(f"  {f['case']}: {f['why']}", file=err)
    return 1


def _sayer(err: TextIO) -> Callable[[str], None]:
    """A progress-line sink writing to ``err``."""

    def say(text: str) -> None:
        print(f"experiment paper: {text}", file=err, flush=True)

    return say
