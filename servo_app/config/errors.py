"""What is wrong with a config: :class:`Problem` (key path, line, message) and :class:`ConfigError`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

Loc = tuple[str | int, ...]


def dotted(loc: Sequence[str | int]) -> str:
    """``("servo", "pbvs", "gain")`` -> ``"servo.pbvs.gain"``; list items as ``[i]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a config.

    ``path`` is the dotted key path (``""`` for the whole document), ``line``
    the 1-based line in the file when known, ``message`` what was found and
    what is expected.
    """

    path: str
    message: str
    line: int | None = None

    def __str__(self) -> str:
        where = self.path or "<document>"
        if self.line is not None:
            where += f" (line {self.line})"
        return f"{where}: {self.message}"


class ConfigError(ValueError):
    """An invalid config file; the message lists every problem found."""

    def __init__(self, source: str, problems: Sequence[Problem]):
        self.source = source
        self.problems: tuple[Problem, ...] = tuple(problems)
        super().__init__(self._format())

    @property
    def paths(self) -> list[str]:
        """Dotted key paths of the problems (for tests and tooling)."""
        return [p.path for p in self.problems]

    def _format(self) -> str:
        if len(self.problems) == 1:
            return f"invalid config {self.source}: {self.problems[0]}"
        lines = [f"invalid config {self.source} ({len(self.problems)} problems):"]
        lines += [f"  - {p}" for p in self.problems]
        return "\n".join(lines)
