"""Which of the block's equivalent poses an estimator reports (``target.symmetry``).

A box looks the same after a half turn about an axis (and more for a square
cross-section), so every estimate stands for a set of equivalent poses
``T_camera_object @ S``. Which one is reported matters to the servo law: the
law compares it with the desired pose.

* ``nearest_previous``: the one nearest the previous estimate while tracking, the
  one nearest the desired pose on a cold start;
* ``nearest_desired``: always the one nearest the desired pose;
* ``none``: the block is treated as having no symmetry. Nothing about the
  desired pose is used: a cold start reports the canonical pose (object +z as
  close as possible to pointing at the camera, then object +x nearest camera
  +x), and tracking keeps the one nearest the previous estimate. The law then
  uses no symmetry either, so a desired pose that is only reached through a
  symmetry (e.g. the camera under the block) is never declared reached.

Rotations are 3x3, poses 4x4 in the camera optical frame, metres.
"""

from __future__ import annotations

from dataclasses import replace
from typing import get_args

import numpy as np

from servo_app.perception.block_model import box_symmetries
from servo_app.perception.types import ObjectPose, SymmetryMode

SYMMETRY_MODES: tuple[str, ...] = get_args(SymmetryMode)


def symmetry_reference(
    mode: SymmetryMode, T_previous: np.ndarray | None, T_desired: np.ndarray | None
) -> tuple[np.ndarray | None, str]:
    """The pose the reported equivalent is chosen nearest, and its name (None: canonical).

    Args:
        mode: ``target.symmetry``.
        T_previous: the previous reported ``T_camera_object`` (None on a cold start).
        T_desired: the desired ``T_camera_object`` (None when not known).
    """
    if mode not in SYMMETRY_MODES:
        raise ValueError(f"symmetry mode must be one of {SYMMETRY_MODES}, got {mode!r}")
    if mode == "nearest_desired" and T_desired is not None:
        return T_desired, "desired"
    if T_previous is not None:
        return T_previous, "previous"
    if mode == "none" or T_desired is None:
        return None, "canonical"
    return T_desired, "desired"


def equivalent_near(
    T_camera_object: np.ndarray, symmetries: list[np.ndarray], T_reference: np.ndarray | None
) -> tuple[np.ndarray, int]:
    """The equivalent ``T_camera_object @ S`` nearest ``T_reference`` in rotation (canonical if None).

    Returns (pose, index into ``symmetries``).
    """
    R = T_camera_object[:3, :3]
    cands = [R @ S for S in symmetries]
    if T_reference is not None:
        R_ref = T_reference[:3, :3]
        # the rotation angle grows as the trace of R_ref^T R falls: the largest trace is nearest
        k = int(np.argmax([float(np.trace(R_ref.T @ Rc)) for Rc in cands]))
    else:
        k = max(range(len(cands)), key=lambda i: (-cands[i][2, 2], cands[i][0, 0]))
    T = np.array(T_camera_object, dtype=np.float64)
    T[:3, :3] = cands[k]
    return T, k


def choose_equivalent(
    pose: ObjectPose,
    size: tuple[float, float, float],
    mode: SymmetryMode,
    T_previous: np.ndarray | None,
    T_desired: np.ndarray | None,
) -> ObjectPose:
    """``pose`` with its orientation replaced by the equivalent ``mode`` asks for (module doc).

    A pose that was not found is returned as it is. ``quality.symmetry`` says which
    equivalent was chosen and nearest what.
    """
    if pose.T_camera_object is None:
        return pose
    syms = box_symmetries(size)
    ref, name = symmetry_reference(mode, T_previous, T_desired)
    T, k = equivalent_near(pose.T_camera_object, syms, ref)
    label = f"{k + 1}/{len(syms)} {'canonical (+z toward camera)' if ref is None else 'nearest ' + name}"
    return ObjectPose(T, replace(pose.quality, symmetry=label), pose.t_frame)
