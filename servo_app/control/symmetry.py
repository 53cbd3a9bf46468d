"""Symmetry group of the box target and the choice among equivalent poses.

A box with three distinct edge lengths looks the same after a rotation by π
about any of its three axes (4 proper rotations, the Klein group D2); with two
equal edges it gains the quarter turns about the third axis and the half turns
about the diagonals (8, D4); a cube has 24. All of them are the signed
permutation matrices with det +1 that map the edge-length vector onto itself,
which is how :func:`box_symmetry_group` builds them.

If ``S`` is in the group, measuring ``T_c_o`` or ``T_c_o @ S`` is the same
observation, so the desired pose ``T_cdes_o`` is equivalent to every
``T_cdes_o @ Sᵀ``. Picking the one nearest to the current pose at the start
avoids the "block flip" (a 180° turn of the camera to reach a pose that looks
identical to a nearby one).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.transforms import invert, thetau_from_R, vector_norm

#: Default weight (m per rad) of the rotation in the pose distance: 1 rad ~ 10 cm.
DEFAULT_ROTATION_WEIGHT = 0.1


def box_symmetry_group(size: Sequence[float], rel_tol: float = 1e-3) -> tuple[np.ndarray, ...]:
    """Proper rotations (3x3) mapping a box with edge lengths ``size`` (m) onto itself.

    Edges whose lengths differ by less than ``rel_tol`` (relative) count as equal.
    The identity is always element 0.
    """
    s = np.asarray(size, dtype=np.float64)
    if s.shape != (3,) or not np.all(s > 0):
        raise ValueError(f"box size must be three positive lengths (m), got {size}")
    group: list[np.ndarray] = []
    for perm in itertools.permutations(range(3)):
        if not np.allclose(s[list(perm)], s, rtol=rel_tol, atol=0.0):
            continue
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[np.arange(3), list(perm)] = signs
            if np.linalg.det(P) > 0:
                group.append(P)
    group.sort(key=lambda P: (not np.allclose(P, np.eye(3)), float(np.linalg.norm(thetau_from_R(P)))))
    return tuple(group)


def describe_rotation(R: np.ndarray) -> str:
    """Human-readable rotation, e.g. ``"180° about object +z"`` or ``"identity"``."""
    tu = thetau_from_R(R)
    theta = float(np.linalg.norm(tu))
    if theta < 1e-9:
        return "identity"
    u = tu / theta
    k = int(np.argmax(np.abs(u)))
    if abs(abs(u[k]) - 1.0) < 1e-9:
        # Half turns have no sign: report the + axis.
        sign = "+" if u[k] > 0 or abs(theta - np.pi) < 1e-9 else "-"
        axis = f"{sign}{'xyz'[k]}"
    else:
        axis = "(" + ", ".join(f"{c:+.3f}" for c in u) + ")"
    return f"{np.degrees(theta):.0f}° about object {axis}"


def pose_distance(
    T_a: np.ndarray, T_b: np.ndarray, rotation_weight: float = DEFAULT_ROTATION_WEIGHT
) -> float:
    """Scalar distance ``‖Δt‖ + w·Δθ`` (m) between two poses of one frame."""
    dT = invert(T_a) @ np.asarray(T_b, dtype=np.float64)
    return vector_norm(dT[:3, 3]) + rotation_weight * vector_norm(thetau_from_R(dT[:3, :3]))


@dataclass(frozen=True)
class SymmetryChoice:
    """Which equivalent desired pose was chosen at the start, and why.

    Attributes:
        index: element of the symmetry group that was applied (0 = identity).
        R_sym: that rotation (3x3, object frame).
        T_cdes_object: the equivalent desired pose that is used (4x4, m).
        distance_nominal: pose distance (m, see :func:`pose_distance`) current -> nominal desired.
        distance_chosen: the same for the chosen equivalent.
        message: one log line saying what was chosen.
    """

    index: int
    R_sym: np.ndarray
    T_cdes_object: np.ndarray
    distance_nominal: float
    distance_chosen: float
    message: str


def _with_rotation(T: np.ndarray, R_right: np.ndarray) -> np.ndarray:
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = out[:3, :3] @ R_right
    return out


def choose_desired(
    T_cdes_object: np.ndarray,
    T_camera_object: np.ndarray,
    group: Sequence[np.ndarray],
    rotation_weight: float = DEFAULT_ROTATION_WEIGHT,
) -> SymmetryChoice:
    """Equivalent desired pose ``T_cdes_object @ Sᵀ`` (S in ``group``) nearest to the current camera pose.

    The distance is between the desired and the current camera pose, both in
    the object frame (equivalently ``‖c*t_c‖ + w·θ`` of the PBVS error).
    """
    T_o_c = invert(T_camera_object)
    costs = []
    for S in group:
        T_cand = _with_rotation(T_cdes_object, S.T)
        costs.append(pose_distance(invert(T_cand), T_o_c, rotation_weight))
    best = int(np.argmin(costs))
    # Prefer the nominal pose on ties (within 1 µm).
    if costs[0] <= costs[best] + 1e-6:
        best = 0
    S = np.asarray(group[best])
    T_used = _with_rotation(T_cdes_object, S.T)
    if best == 0:
        msg = f"symmetry: kept the nominal desired pose (distance {costs[0]:.4f} m-equiv.)"
    else:
        msg = (
            f"symmetry: desired pose rotated by {describe_rotation(S)} "
            f"(distance {costs[0]:.4f} -> {costs[best]:.4f} m-equiv., of {len(group)} equivalents)"
        )
    return SymmetryChoice(best, S, T_used, costs[0], costs[best], msg)


def align_to_reference(
    T_camera_object: np.ndarray, T_camera_object_ref: np.ndarray, group: Sequence[np.ndarray]
) -> tuple[np.ndarray, int]:
    """Relabel a measurement as the equivalent ``T_c_o @ S`` nearest in rotation to a reference.

    Used frame to frame so that an estimator that flips between equivalent
    labellings of the block does not make the servo error jump by 180°.
    Returns (aligned pose, group index used).
    """
    R_ref_T = np.asarray(T_camera_object_ref)[:3, :3].T
    R = np.asarray(T_camera_object)[:3, :3]
    # trace(R_refᵀ R S) is maximal for the smallest relative rotation (R_refᵀ R once for all S).
    R_rel = R_ref_T @ R
    scores = [float((R_rel @ S).trace()) for S in group]
    best = int(np.argmax(scores))
    if scores[0] >= scores[best] - 1e-9:
        best = 0
    if best == 0:
        return np.asarray(T_camera_object, dtype=np.float64), 0
    return _with_rotation(T_camera_object, np.asarray(group[best])), best
