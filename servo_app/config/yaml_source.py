"""Reading YAML safely: duplicate keys and recursive aliases are errors, and every key keeps its line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from servo_app.config.errors import ConfigError, Loc, Problem, dotted

#: Most YAML nodes a config may expand to (guards against alias "bombs").
MAX_YAML_NODES = 100_000


class _NodeWalker:
    """Records the line of every key/item and reports duplicate keys and recursive aliases."""

    def __init__(self) -> None:
        self.lines: dict[Loc, int] = {}
        self.problems: list[Problem] = []
        self._active: set[int] = set()  # nodes on the current path (recursion check)
        self._count = 0

    def walk(self, node: yaml.Node, loc: Loc = ()) -> None:
        self._count += 1
        if self._count > MAX_YAML_NODES:
            raise _YamlTooBig(node.start_mark.line + 1)
        if id(node) in self._active:
            line = node.start_mark.line + 1
            self.problems.append(
                Problem(
                    dotted(loc),
                    f"recursive alias (refers to itself, defined at line {line}); expected plain nested data",
                    line,
                )
            )
            return
        self._active.add(id(node))
        try:
            if isinstance(node, yaml.MappingNode):
                self._mapping(node, loc)
            elif isinstance(node, yaml.SequenceNode):
                for i, item in enumerate(node.value):
                    self.lines[(*loc, i)] = item.start_mark.line + 1
                    self.walk(item, (*loc, i))
        finally:
            self._active.discard(id(node))

    def _mapping(self, node: yaml.MappingNode, loc: Loc) -> None:
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                self.walk(value_node, loc)
                continue
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else id(key_node)
            line = key_node.start_mark.line + 1
            child = (*loc, key)
            if key in seen:
                self.problems.append(
                    Problem(
                        dotted(child),
                        f"duplicate key {key!r} (first defined at line {seen[key]}); "
                        "expected each key once per mapping",
                        line,
                    )
                )
                continue
            seen[key] = line
            self.lines[child] = line
            self.walk(value_node, child)


class _YamlTooBig(Exception):
    def __init__(self, line: int) -> None:
        self.line = line


def parse_yaml_text(text: str, source: str) -> tuple[Any, dict[Loc, int]]:
    """Parse YAML safely; return (data, line map). Raises ConfigError."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        walker = _NodeWalker()
        if node is not None:
            walker.walk(node)
        if walker.problems:
            raise ConfigError(source, walker.problems)
        lines = walker.lines
        data = loader.construct_document(node) if node is not None else None
    except _YamlTooBig as exc:
        raise ConfigError(
            source,
            [Problem("", f"document expands to more than {MAX_YAML_NODES} nodes (alias bomb?)", exc.line)],
        ) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        col = f", column {mark.column + 1}" if mark is not None else ""
        what = " ".join(str(s) for s in (exc.context, exc.problem) if s)
        raise ConfigError(
            source, [Problem("", f"not valid YAML at line {line}{col}: {what}", line)]
        ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, [Problem("", f"not valid YAML: {exc}")]) from None
    finally:
        loader.dispose()
    return data, lines


def read_text(path: Path, source: str, key: str = "") -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, [Problem(key, f"file not found: {path}")]) from None
    except IsADirectoryError:
        raise ConfigError(source, [Problem(key, f"{path} is a directory; expected a YAML file")]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(source, [Problem(key, f"{path} is not UTF-8 text: {exc}")]) from None
    except OSError as exc:
        raise ConfigError(source, [Problem(key, f"cannot read {path}: {exc}")]) from None


def load_yaml(path: str | Path) -> tuple[Any, dict[Loc, int]]:
    """Read a YAML file with duplicate-key detection; return (data, line map).

    The line map takes a key path tuple (``("robot", "params", "ip")``) to its
    1-based line. Raises :class:`ConfigError` for a missing/unreadable file,
    a syntax error (with its line) or a duplicate key.
    """
    path = Path(path)
    return parse_yaml_text(read_text(path, str(path)), str(path))
