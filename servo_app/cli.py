"""``rgbd-servo`` command line.

Each sub-command lives in its own module under ``servo_app.commands`` and
exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` as the handler. ``COMMANDS`` maps each command name to
its module. When the command line names a sub-command, only that module is
imported (``rgbd-servo perceive --help`` does not pay for the servo loop's
imports); ``rgbd-servo --help`` and a bad command name import them all.

A bad option is one line on stderr, ``rgbd-servo run: error: argument
--max-time: got '-1'; expected a number > 0 and <= 3600 (s)``, exit status 2
(:class:`OneLineErrorParser`); :func:`number` builds the ``type=`` of a
numeric option with its allowed range.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NoReturn, TypeVar

from servo_app import __version__
from servo_app.threads import pin_numeric_threads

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
    "record": "servo_app.commands.record",
    "replay": "servo_app.commands.replay",
    "experiment": "servo_app.commands.experiment",
}


N = TypeVar("N", int, float)


class OneLineErrorParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line (no usage block), exit status 2.

    Sub-command parsers inherit the class (``add_subparsers`` uses the parent's type).
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def describe_range(
    gt: float | None = None, ge: float | None = None, lt: float | None = None, le: float | None = None
) -> str:
    """``"> 0 and <= 3600"`` for the given bounds (``""`` without any)."""
    parts = [f"{op} {v:g}" for op, v in ((">", gt), (">=", ge), ("<", lt), ("<=", le)) if v is not None]
    return " and ".join(parts)


def number(
    kind: Callable[[str], N],
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
) -> Callable[[str], N]:
    """An argparse ``type=``: the text as ``kind`` (int or float), finite and within the bounds.

    Anything else raises ``ArgumentTypeError`` naming the allowed range, e.g.
    ``got '-1'; expected a number > 0 and <= 3600 (s)``.
    """
    what = "an integer" if kind is int else "a number"
    bounds = describe_range(gt, ge, lt, le)
    expected = f"{what}{' ' + bounds if bounds else ''}{f' ({unit})' if unit else ''}"

    def parse(text: str) -> N:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"got {text!r}; expected {expected}") from None
        ok = math.isfinite(value) and all(
            bound is None or test(value, bound)
            for bound, test in (
                (gt, lambda v, b: v > b),
                (ge, lambda v, b: v >= b),
                (lt, lambda v, b: v < b),
                (le, lambda v, b: v <= b),
            )
        )
        if not ok:
            raise argparse.ArgumentTypeError(f"got {text!r}; expected {expected}")
        return value

    parse.__name__ = what.split()[-1]  # argparse names the type in "invalid <name> value" messages
    return parse


def field_bounds(model: Any, name: str) -> dict[str, float]:
    """``{"gt": 0, "le": 3600}``: the numeric bounds a pydantic model declares on field ``name``."""
    out: dict[str, float] = {}
    for meta in model.model_fields[name].metadata:
        for key in ("gt", "ge", "lt", "le"):
            value = getattr(meta, key, None)
            if value is not None:
                out[key] = float(value)
    return out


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
    parser = OneLineErrorParser(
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
    pin_numeric_threads()  # before a sub-command imports numpy (``servo_app.threads``)
    try:
        parser = build_parser(argv)  # imports the sub-command and its libraries
    except (KeyboardInterrupt, ImportError) as exc:
        # Ctrl-C while a library imports (open3d's raises ImportError from the interrupt)
        if not isinstance(exc, KeyboardInterrupt) and not isinstance(
            exc.__cause__ or exc.__context__, KeyboardInterrupt
        ):
            raise
        print("interrupted during start-up: nothing was moved", file=sys.stderr)
        return 130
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
