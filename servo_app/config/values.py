"""Value types of config keys: rigid transforms, and config-relative file paths.

A pose key accepts a 4x4 matrix (4 rows of 4 numbers, metres) or
``{xyz: [m], rpy: [rad]}`` with ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, BeforeValidator, Field, ValidationInfo, create_model

from drivers.transforms import T_from_xyz_rpy

BaseModelT = TypeVar("BaseModelT", bound=BaseModel)

#: Maximum plausible camera offset from the flange (m) for a hand-eye transform.
HAND_EYE_MAX_TRANSLATION_M = 0.5
#: Tolerance on max |R^T R - I| for a rotation part read from YAML.
ROTATION_TOL = 1e-4


def show(value: Any, limit: int = 70) -> str:
    """``repr(value)`` cut to ``limit`` characters (NaN/inf as written)."""
    text = repr(value)
    if isinstance(value, float) and not math.isfinite(value):
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def suggest(name: Any, choices: Sequence[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    close = difflib.get_close_matches(str(name), list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_matrix4(value: Any) -> tuple[tuple[float, ...], ...]:
    """Accept a 4x4 nested list/array of numbers, or ``{xyz: [m], rpy: [rad]}``.

    ``rpy`` (optional, default zeros) follows ``drivers.transforms.T_from_xyz_rpy``:
    R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    if isinstance(value, Mapping):
        extra = sorted(map(str, set(value) - {"xyz", "rpy"}))
        xyz, rpy = value.get("xyz"), value.get("rpy", (0.0, 0.0, 0.0))
        ok = not extra and all(
            isinstance(v, (list, tuple)) and len(v) == 3 and all(map(is_number, v)) for v in (xyz, rpy)
        )
        if not ok:
            raise ValueError(
                f"got {show(dict(value))}; expected a pose {{xyz: [x, y, z] (m), rpy: [roll, pitch, yaw] "
                "(rad, optional)}} or a 4x4 matrix"
            )
        value = T_from_xyz_rpy(np.asarray(xyz, dtype=float), np.asarray(rpy, dtype=float))
    rows = value.tolist() if isinstance(value, np.ndarray) else value
    ok = isinstance(rows, (list, tuple)) and len(rows) == 4
    ok = ok and all(isinstance(r, (list, tuple)) and len(r) == 4 for r in rows)
    ok = ok and all(is_number(x) for r in rows for x in r)
    if not ok:
        shape = np.shape(rows) if isinstance(rows, (list, tuple)) else type(rows).__name__
        raise ValueError(
            f"got {show(value)} (shape {shape}); expected a 4x4 homogeneous transform "
            "written as 4 rows of 4 numbers, or {xyz: [m], rpy: [rad]}"
        )
    T = np.asarray(rows, dtype=float)
    if not np.all(np.isfinite(T)):
        raise ValueError("got a matrix with NaN/inf entries; expected finite numbers")
    return tuple(tuple(float(x) for x in r) for r in T)


def rigid_transform_problem(T: np.ndarray, max_translation_m: float) -> str | None:
    """Why ``T`` is not a proper rigid transform (or None when it is one)."""
    T = np.asarray(T, dtype=float)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        return f"last row is {T[3].tolist()}; expected [0, 0, 0, 1]"
    R = T[:3, :3]
    dev = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if dev > ROTATION_TOL:
        return (
            f"rotation part is not orthonormal (max |R^T R - I| = {dev:.2g}, tolerance "
            f"{ROTATION_TOL:g}); expected a rotation matrix"
        )
    det = float(np.linalg.det(R))
    if det < 0:
        return f"rotation part has det(R) = {det:+.3f} (a reflection); expected a proper rotation, det +1"
    norm = float(np.linalg.norm(T[:3, 3]))
    if norm > max_translation_m:
        return (
            f"translation is {norm:.3f} m long; expected under {max_translation_m} m "
            "(translations are in metres, not millimetres)"
        )
    return None


def _rigid(max_translation_m: float):
    def check(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        why = rigid_transform_problem(np.asarray(value), max_translation_m)
        if why:
            raise ValueError(f"got a matrix that is not a rigid transform: {why}")
        return value

    return check


Matrix4 = Annotated[tuple[tuple[float, ...], ...], BeforeValidator(_as_matrix4)]
HandEyeMatrix = Annotated[Matrix4, AfterValidator(_rigid(HAND_EYE_MAX_TRANSLATION_M))]


def _in_front(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    z = value[2][3]
    if z <= 0.05:
        raise ValueError(
            f"got a desired pose with the block at z = {z} m; expected it in front of the camera "
            "(z > 0.05 m along the optical axis)"
        )
    return value


DesiredPoseMatrix = Annotated[Matrix4, AfterValidator(_rigid(2.0)), AfterValidator(_in_front)]


#: Desired pose default: block 0.3 m in front of the camera, its +z (top face)
#: facing the camera (object z = -camera z, object x = camera x): Rx(pi).
DEFAULT_T_CDES_OBJECT: tuple[tuple[float, ...], ...] = (
    (1.0, 0.0, 0.0, 0.0),
    (0.0, -1.0, 0.0, 0.0),
    (0.0, 0.0, -1.0, 0.3),
    (0.0, 0.0, 0.0, 1.0),
)


def resolve_config_relative(value: Path | None, info: ValidationInfo) -> Path | None:
    """A file key's path: ``~`` expanded, relative ones joined to the config's ``base_dir``."""
    if value is None:
        return None
    base = (info.context or {}).get("base_dir")
    value = value.expanduser()
    if not value.is_absolute() and base is not None:
        value = Path(base) / value
    return value.resolve() if value.is_absolute() else value


#: Device-param keys with these suffixes hold paths; relative ones are resolved
#: against the config file's directory (like ``hand_eye.file``).
PATH_KEY_SUFFIXES = ("_file", "_dir")


def resolve_param_paths(params: Mapping[str, Any], base_dir: Path) -> dict[str, Any]:
    """Copy of ``params`` with relative ``*_file`` / ``*_dir`` strings made absolute under ``base_dir``."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            value = resolve_param_paths(value, base_dir)
        elif isinstance(key, str) and key.endswith(PATH_KEY_SUFFIXES) and isinstance(value, str) and value:
            path = Path(value).expanduser()
            value = str(path if path.is_absolute() else (base_dir / path).resolve())
        out[key] = value
    return out


def registry_sections(
    model_name: str,
    base: type[BaseModelT],
    classes: Mapping[str, Any],
    selector: str,
    default: str,
    what: str,
) -> type[BaseModelT]:
    """A config model with a ``selector`` key naming one of ``classes`` and one section per class.

    ``classes`` maps registry names to classes with a ``Params`` model: the section
    ``<name>`` is validated against it (its defaults when absent), as a device's
    ``params`` are against its backend's ``Params``.
    """
    names = tuple(classes)
    fields: dict[str, Any] = {
        selector: (Literal[names], Field(default, description=f"{what}: {' | '.join(names)}")),  # type: ignore[valid-type]
    }
    for name, cls in classes.items():
        fields[name] = (
            cls.Params,
            Field(default_factory=cls.Params, description=f"parameters of the {name} {what}"),
        )
    return create_model(model_name, __base__=base, **fields)
