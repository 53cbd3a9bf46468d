"""``rgbd-servo`` command line.

Each sub-command lives in its own module under ``servo_app.commands`` and
exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` as the handler. ``COMMANDS`` maps each command name to
its module. When the command line names a sub-command, only that module is
imported (``rgbd-servo perceive --help`` does not pay for the servo loop's
imports); ``rgbd-servo --help`` and a bad command name import them all.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable, Sequence

from servo_app import __version__

#: Sub-command name -> module that registers it, in the order ``--help`` lists them.
COMMANDS: dict[str, str] = {
    "run": "servo_app.commands.run",
    "perceive": "servo_app.commands.perceive",
    "hsv-train": "servo_app.commands.hsv_train",
    "demo": "servo_app.commands.demo",
    "devices": "servo_app.commands.devices",
    "config": "servo_app.commands.config_cmd",
    "calibrate": "servo_app.commands.calibrate",
    "bench": "servo_app.commands.bench",
}


def selected_command(argv: Sequence[str] | None) -> str | None:
    """The sub-command ``argv`` names (its first positional word), or None (help, version, unknown)."""
    for word in argv or ():
        if word == "--":
            return None
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``rgbd-servo`` parser: every sub-command, or only the one ``argv`` names.

    Args:
        argv: the arguments to be parsed (without the program name); None registers every command.
    """
    parser = argparse.ArgumentParser(
        prog="rgbd-servo",
        description="Position-based visual servoing with an RGB-D camera on a Franka Panda.",
    )
    parser.add_argument("--version", action="version", version=f"rgbd-servo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    name = selected_command(argv)
    modules: Iterable[str] = COMMANDS.values() if name is None else (COMMANDS[name],)
    registered = 0
    for module_name in modules:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:  # command not shipped in this build
                continue
            raise
        module.register(sub)
        registered += 1
    if name is not None and not registered:  # let argparse list the commands this build has
        return build_parser(None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the sub-command; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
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
