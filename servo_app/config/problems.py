"""Pydantic's validation errors rephrased as :class:`Problem` s: key path, line, value, what is expected."""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Annotated, Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from servo_app.config.errors import Loc, Problem, dotted
from servo_app.config.values import show, suggest


def _unwrap_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``X``, ``X | None`` or ``Annotated[X, ...]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap_model(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _unwrap_model(arg)
            if found is not None:
                return found
    return None


def _field_by_key(model: type[BaseModel], key: Any) -> FieldInfo | None:
    for name, info in model.model_fields.items():
        if key in (name, info.alias):
            return info
    return None


def _model_at(root: type[BaseModel], loc: Sequence[Any]) -> type[BaseModel] | None:
    """The model class reached by following ``loc`` from ``root`` (None if not a model)."""
    model: type[BaseModel] | None = root
    for key in loc:
        if model is None:
            return None
        info = _field_by_key(model, key)
        model = _unwrap_model(info.annotation) if info is not None else None
    return model


def _keys_of(model: type[BaseModel]) -> list[str]:
    return [info.alias or name for name, info in model.model_fields.items()]


def _lookup(data: Any, loc: Sequence[Any]) -> Any:
    """The raw value at ``loc`` in ``data`` (None when absent)."""
    for key in loc:
        if isinstance(data, Mapping):
            data = data.get(key)
        elif isinstance(data, (list, tuple)) and isinstance(key, int) and 0 <= key < len(data):
            data = data[key]
        else:
            return None
    return data


def _expectation(err: Mapping[str, Any]) -> str:
    """Pydantic's message rephrased as what is expected."""
    typ, ctx = err["type"], err.get("ctx") or {}
    if typ == "too_long":
        return f"at most {ctx.get('max_length')} items"
    if typ == "too_short":
        return f"at least {ctx.get('min_length')} items"
    if typ == "tuple_type":
        return "a list"
    return err["msg"].removeprefix("Input should be ").removeprefix("Input is not ").removeprefix("Input ")


def problems_from_validation(
    exc: ValidationError,
    root: type[BaseModel],
    prefix: Loc,
    lines: Mapping[Loc, int],
    data: Any = None,
) -> list[Problem]:
    """Translate pydantic errors into precise problems (path, value, expectation, unit).

    ``data`` is the validated input (to show values pydantic does not report).
    """
    errors: list[dict[str, Any]] = []
    short: dict[Loc, int] = {}  # fixed-length list -> expected length (from "missing" items)
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            short[loc[:-1]] = max(short.get(loc[:-1], 0), loc[-1] + 1)
        else:
            errors.append(dict(err, loc=loc))
    for loc, n in short.items():
        errors.append({"type": "fixed_length", "loc": loc, "input": _lookup(data, loc), "n": n})

    out: list[Problem] = []
    for err in errors:
        loc = err["loc"]
        full = (*prefix, *loc)
        typ = err["type"]
        keys = loc
        while keys and isinstance(keys[-1], int):  # list items: describe the list's field
            keys = keys[:-1]
        parent = _model_at(root, loc[:-1]) if loc else root
        owner = _model_at(root, keys[:-1]) if keys else None
        leaf = _field_by_key(owner, keys[-1]) if (owner is not None and keys) else None
        unit = f" [{leaf.description}]" if leaf is not None and leaf.description else ""
        if typ == "extra_forbidden":
            keys = _keys_of(parent) if parent is not None else []
            allowed = f"; expected one of: {', '.join(keys)}" if keys else ""
            msg = f"unknown key {loc[-1]!r}{suggest(loc[-1], keys)}{allowed}"
        elif typ == "missing":
            msg = f"required key is missing{unit}"
        elif typ == "fixed_length":
            msg = f"got {show(err['input'])}; expected exactly {err['n']} items{unit}"
        elif typ in ("value_error", "assertion_error"):
            text = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
            msg = text if text.startswith("got ") or not loc else f"got {show(err['input'])}: {text}"
            msg += unit
        else:
            msg = f"got {show(err['input'])}; expected {_expectation(err)}{unit}"
        line = lines.get(full)
        probe = full
        while line is None and probe:
            probe = probe[:-1]
            line = lines.get(probe)
        out.append(Problem(dotted(full), msg, line))
    return out


def non_finite(data: Any, loc: Loc, lines: Mapping[Loc, int]) -> list[Problem]:
    """NaN/inf anywhere in the document (backend Params models may not reject them)."""
    if isinstance(data, float) and not math.isfinite(data):
        return [Problem(dotted(loc), f"got {data}; expected a finite number", lines.get(loc))]
    if isinstance(data, Mapping):
        return [p for k, v in data.items() for p in non_finite(v, (*loc, k), lines)]
    if isinstance(data, (list, tuple)):
        return [p for i, v in enumerate(data) for p in non_finite(v, (*loc, i), lines)]
    return []
