"""Reading one recorded calibration sample (``samples/sample_NNN.yaml``) without trusting it.

A session folder is data from the field: files get truncated by a crash, edited
by hand, copied half-way. :func:`read_sample` turns one sample YAML into its
values or raises :class:`SampleFileError` with one line saying what is wrong
with which file, so that the caller can skip the sample and go on.

A flange pose typed by hand with a few decimals is not exactly orthonormal.
Its rotation is projected back onto SO(3) (SVD) when ``max |R^T R - I|`` is
at most :data:`REORTHONORMALISE_TOL` and a warning says by how much it moved;
beyond that the matrix is not a rotation and the sample is skipped.

Frames: ``T_base_flange`` is the pose of the flange in the robot base frame
(4x4, m); ``q`` the joint positions (rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers.transforms import orthonormalize

__all__ = [
    "EXACT_TOL",
    "REORTHONORMALISE_TOL",
    "SampleFileError",
    "SampleValues",
    "read_sample",
    "read_yaml_mapping",
    "rigid_from_text",
]

#: Rotations read from text closer than this to orthonormal (max |R^T R - I|) are used as they are.
EXACT_TOL = 1e-4
#: ... up to this they are re-orthonormalised with a warning (3 typed decimals give ~1e-3);
#: beyond it the matrix is not a rotation.
REORTHONORMALISE_TOL = 2e-2


class SampleFileError(ValueError):
    """A sample file that cannot be used (the message names the file and the reason)."""


@dataclass(frozen=True)
class SampleValues:
    """What one sample YAML holds: joints (rad), flange pose (4x4, m), image file, metadata, warnings."""

    q: np.ndarray
    T_base_flange: np.ndarray
    image: Path
    meta: dict[str, Any]
    warnings: tuple[str, ...] = ()


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}" if mark is not None else ""
    return f"not valid YAML{where}: {getattr(exc, 'problem', None) or exc}"


def read_yaml_mapping(path: Path, what: str) -> dict[str, Any]:
    """The YAML mapping in ``path``; :class:`SampleFileError` (one line) if it is missing or not one."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SampleFileError(f"{path.name}: missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SampleFileError(f"{path.name}: cannot read it ({exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SampleFileError(f"{path.name}: {_yaml_problem(exc)}") from None
    if data is None:
        raise SampleFileError(f"{path.name}: empty file (expected {what})")
    if not isinstance(data, dict):
        raise SampleFileError(f"{path.name}: expected {what}, got a YAML {type(data).__name__}")
    return data


def rigid_from_text(value: Any, key: str) -> tuple[np.ndarray, str]:
    """A 4x4 rigid transform (m) read from text, and a warning ("" if none).

    Raises ``ValueError`` (one line) when it is not a 4x4 of finite numbers, its last row
    is not [0, 0, 0, 1], or its rotation is further than :data:`REORTHONORMALISE_TOL` from one.
    """
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{key}: expected a 4x4 matrix of numbers, got {value!r:.60}") from None
    if T.shape != (4, 4):
        raise ValueError(f"{key}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{key}: contains NaN or inf")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=EXACT_TOL):
        raise ValueError(f"{key}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if float(np.linalg.det(R)) <= 0:
        raise ValueError(f"{key}: rotation has det {np.linalg.det(R):+.3f}: a reflection, not a rotation")
    if err <= EXACT_TOL:
        T = T.copy()
        T[3] = [0.0, 0.0, 0.0, 1.0]
        return T, ""
    if err > REORTHONORMALISE_TOL:
        raise ValueError(
            f"{key}: rotation is not orthonormal (max |R^T R - I| = {err:.1e} > {REORTHONORMALISE_TOL:g})"
        )
    Rn = orthonormalize(R)
    moved = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(Rn.T @ R)) - 1.0) / 2.0))))
    out = np.eye(4)
    out[:3, :3] = Rn
    out[:3, 3] = T[:3, 3]
    return out, (
        f"{key} rotation not orthonormal (max |R^T R - I| = {err:.1e}; typed with few decimals?): "
        f"re-orthonormalised, moved by {moved:.3f} deg"
    )


def read_sample(path: Path, n_joints: int | None = None) -> SampleValues:
    """Read and check ``samples/sample_NNN.yaml``; raises :class:`SampleFileError` naming the file."""
    meta = read_yaml_mapping(path, "a mapping with q, T_base_flange and image")
    missing = [k for k in ("q", "T_base_flange", "image") if k not in meta]
    if missing:
        raise SampleFileError(f"{path.name}: missing key(s) {', '.join(missing)}")
    try:
        q = np.asarray(meta["q"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SampleFileError(
            f"{path.name}: q: expected a list of numbers (rad), got {meta['q']!r:.60}"
        ) from None
    if len(q) == 0 or not np.all(np.isfinite(q)) or (n_joints is not None and len(q) != n_joints):
        want = f"{n_joints} " if n_joints is not None else ""
        raise SampleFileError(
            f"{path.name}: q: expected {want}finite joint positions (rad), got {q.tolist()}"
        )
    try:
        T, warning = rigid_from_text(meta["T_base_flange"], "T_base_flange")
    except ValueError as exc:
        raise SampleFileError(f"{path.name}: {exc}") from None
    if not isinstance(meta["image"], str) or not meta["image"] or Path(meta["image"]).name != meta["image"]:
        raise SampleFileError(
            f"{path.name}: image: expected a file name in samples/, got {meta['image']!r:.60}"
        )
    image = path.parent / meta["image"]
    warnings = (f"{path.name}: {warning}",) if warning else ()
    return SampleValues(q, T, image, meta, warnings)
