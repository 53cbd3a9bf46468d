"""``rgbd-servo`` command line.

Each sub-command lives in its own module under ``servo_app.commands`` and
exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` as the handler. Modules are listed in ``COMMANDS``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from servo_app import __version__

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = (
    "servo_app.commands.run",
    "servo_app.commands.perceive",
    "servo_app.commands.hsv_train",
    "servo_app.commands.demo",
    "servo_app.commands.devices",
    "servo_app.commands.config_cmd",
    "servo_app.commands.calibrate",
    "servo_app.commands.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rgbd-servo",
        description="Position-based visual servoing with an RGB-D camera on a Franka Panda.",
    )
    parser.add_argument("--version", action="version", version=f"rgbd-servo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # command not shipped in this build
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
