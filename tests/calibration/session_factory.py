"""Test helpers: a recorded eye-in-hand session folder built from rendered board views, and the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.storage import CalibrationSession
from calibration.synthetic import render_board, synthetic_dataset
from calibration.target import CalibrationTarget, TargetSpec
from drivers.types import Intrinsics

INTR = Intrinsics(617.0, 617.0, 319.5, 239.5, 640, 480)


def make_session(
    path: Path, n_poses: int = 12, seed: int = 4, spec: TargetSpec | None = None
) -> tuple[CalibrationSession, np.ndarray]:
    """A session of ``n_poses`` rendered views (``spec``, default ChArUco) with exact robot poses;
    returns it and the true ``T_flange_camera`` (4x4, m)."""
    rng = np.random.default_rng(seed)
    target = CalibrationTarget(spec)
    ds = synthetic_dataset(rng, n_poses, target=target, intrinsics=INTR, max_tilt_rad=np.radians(30.0))
    session = CalibrationSession.create(path, target=target.spec, intrinsics=INTR)
    for k, (G, C) in enumerate(zip(ds.T_base_flange, ds.T_camera_target_true, strict=True)):
        img = render_board(target, C, INTR, noise_std=1.0, rng=np.random.default_rng([seed, k]))
        session.add_sample(img, np.full(7, 0.1 * k), G)
    return session, ds.T_flange_camera


def cli(argv: list[str]) -> int:
    """Run ``rgbd-servo <argv>`` for the calibrate command; returns the exit status."""
    from servo_app.cli import OneLineErrorParser
    from servo_app.commands import calibrate

    parser = OneLineErrorParser(prog="rgbd-servo")
    calibrate.register(parser.add_subparsers(dest="command"))
    try:
        args = parser.parse_args(argv)
        return int(args.func(args))
    except SystemExit as exc:  # argparse and option errors exit with a message
        return exc.code if isinstance(exc.code, int) else 2


__all__ = ["INTR", "cli", "make_session"]
