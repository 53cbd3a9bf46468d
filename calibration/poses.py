"""Calibration pose proposals: camera orbits around the board, made reachable with IK.

:func:`orbit_poses` rotates the camera about a pivot (the board centre) so
the board stays centred: a tilt of 10-35 deg about an axis perpendicular to
the viewing ray (axes spread by the golden angle, so consecutive poses tilt in
different directions), a roll about the ray, a little translation jitter.
:func:`plan_poses` turns them into joint positions with damped-least-squares
IK on the Panda model, keeps those within the joint limits (with a margin)
that keep the whole board in the image (predicted with the initial hand-eye
guess), and orders them to keep the travel between poses short.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.target import CalibrationTarget
from drivers.transforms import compose, invert, make_T
from drivers.types import Intrinsics

__all__ = ["PlannedPose", "describe_move", "orbit_poses", "plan_poses"]


def orbit_poses(
    T_base_camera0: np.ndarray,
    pivot_camera: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    max_tilt_rad: float = np.radians(35.0),
    min_tilt_rad: float = np.radians(10.0),
    max_roll_rad: float = np.radians(30.0),
    jitter_m: float = 0.02,
) -> list[np.ndarray]:
    """``n`` camera poses (base frame) around ``T_base_camera0`` that keep looking at a pivot.

    Each pose rotates the camera about the pivot (a point ``pivot_camera`` in
    the first camera's frame, e.g. the board centre) by a tilt in
    [min_tilt, max_tilt] about an axis perpendicular to the viewing ray, then
    rolls it about the ray by up to ``max_roll``, then shifts it by up to
    ``jitter_m``.
    """
    T0 = np.asarray(T_base_camera0, dtype=np.float64)
    pivot = np.asarray(pivot_camera, dtype=np.float64)
    T_c0_p = make_T(np.eye(3), pivot)
    out = []
    for k in range(n):
        phi = k * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(-0.3, 0.3)  # golden-angle spread of tilt axes
        axis = np.array([np.cos(phi), np.sin(phi), 0.0])
        tilt = rng.uniform(min_tilt_rad, max_tilt_rad)
        roll = rng.uniform(-max_roll_rad, max_roll_rad)
        R = Rotation.from_rotvec(axis * tilt).as_matrix() @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
        T_p_c = make_T(R, -R @ pivot + rng.uniform(-jitter_m, jitter_m, size=3))
        out.append(compose(T0, T_c0_p, T_p_c))
    return out


@dataclass(frozen=True)
class PlannedPose:
    """A reachable calibration pose: joints (rad), flange and camera poses (base frame, m)."""

    q: np.ndarray
    T_base_flange: np.ndarray
    T_base_camera: np.ndarray
    tilt_deg: float  # rotation of the camera from the start pose
    hint: str  # how to get there by hand, relative to the start pose


def _board_visible(
    T_camera_target: np.ndarray, target: CalibrationTarget, intrinsics: Intrinsics, margin: float
) -> bool:
    p = target.outline() @ T_camera_target[:3, :3].T + T_camera_target[:3, 3]
    if np.any(p[:, 2] < 0.1):
        return False
    uv = intrinsics.project(p)
    mx, my = margin * intrinsics.width, margin * intrinsics.height
    return bool(
        np.all(uv[:, 0] >= mx)
        and np.all(uv[:, 0] <= intrinsics.width - 1 - mx)
        and np.all(uv[:, 1] >= my)
        and np.all(uv[:, 1] <= intrinsics.height - 1 - my)
    )


def _near(T: np.ndarray, others: Sequence[np.ndarray], mm: float, deg: float) -> bool:
    """Whether ``T`` is within ``mm`` and ``deg`` of one of ``others`` (all 4x4, m)."""
    for other in others:
        P = np.asarray(other, dtype=np.float64)
        dt = float(np.linalg.norm(P[:3, 3] - T[:3, 3])) * 1e3
        ang = float(np.degrees(np.linalg.norm(Rotation.from_matrix(P[:3, :3].T @ T[:3, :3]).as_rotvec())))
        if dt < mm and ang < deg:
            return True
    return False


def describe_move(T_camera0_camera: np.ndarray) -> str:
    """Operator hint for a camera pose relative to the start pose (camera axes: x right, y down, z ahead)."""
    t = T_camera0_camera[:3, 3] * 100.0
    words = []
    for value, pos, neg in ((t[0], "right", "left"), (t[1], "down", "up"), (t[2], "closer", "back")):
        if abs(value) >= 1.0:
            words.append(f"{abs(value):.0f} cm {pos if value > 0 else neg}")
    roll = float(np.degrees(np.arctan2(T_camera0_camera[1, 0], T_camera0_camera[0, 0])))
    move = ", ".join(words) if words else "in place"
    return f"move the camera {move}, keep it aimed at the board centre, roll {roll:+.0f} deg"


def plan_poses(
    kinematics,
    q0: np.ndarray,
    T_flange_camera_guess: np.ndarray,
    T_camera_target0: np.ndarray,
    target: CalibrationTarget,
    intrinsics: Intrinsics,
    n: int,
    rng: np.random.Generator,
    *,
    q_min: np.ndarray,
    q_max: np.ndarray,
    min_tilt_deg: float = 10.0,
    max_tilt_deg: float = 35.0,
    max_roll_deg: float = 30.0,
    joint_margin_rad: float = 0.1,
    max_joint_travel_rad: float = 1.5,
    image_margin: float = 0.03,
    max_candidates_factor: int = 6,
    avoid: Sequence[np.ndarray] = (),
    avoid_mm: float = 10.0,
    avoid_deg: float = 3.0,
) -> list[PlannedPose]:
    """Up to ``n`` reachable poses that keep the board in view (see module doc), short-travel order.

    ``avoid``: flange poses ``T_base_flange`` already recorded (4x4, m, e.g. of a resumed
    session); a candidate within ``avoid_mm`` and ``avoid_deg`` of one of them, or of an
    already chosen pose, is skipped, so a resumed session adds new poses.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    X = np.asarray(T_flange_camera_guess, dtype=np.float64)
    lo, hi = np.asarray(q_min) + joint_margin_rad, np.asarray(q_max) - joint_margin_rad
    T_base_camera0 = compose(kinematics.fk(q0), X)
    T_base_target = compose(T_base_camera0, T_camera_target0)
    pivot = T_camera_target0[:3, :3] @ target.center + T_camera_target0[:3, 3]
    cands = orbit_poses(
        T_base_camera0,
        pivot,
        n * max_candidates_factor,
        rng,
        max_tilt_rad=np.radians(max_tilt_deg),
        min_tilt_rad=np.radians(min_tilt_deg),
        max_roll_rad=np.radians(max_roll_deg),
    )
    found: list[PlannedPose] = []
    for T_base_camera in cands:
        sol = kinematics.ik(
            compose(T_base_camera, invert(X)),
            q0,
            q_min=lo,
            q_max=hi,
            posture_gain=0.1,
            damping=0.05,
            max_step=0.2,
            tol=1e-6,
            max_iter=200,
        )
        q, dt, dr = sol.q, sol.translation_error, sol.rotation_error
        if dt > 1e-3 or dr > np.radians(0.5) or np.max(np.abs(q - q0)) > max_joint_travel_rad:
            continue
        T_bf = kinematics.fk(q)
        if _near(T_bf, [*avoid, *(p.T_base_flange for p in found)], avoid_mm, avoid_deg):
            continue
        T_bc = compose(T_bf, X)
        if not _board_visible(compose(invert(T_bc), T_base_target), target, intrinsics, image_margin):
            continue
        rel = compose(invert(T_base_camera0), T_bc)
        tilt = float(np.degrees(np.linalg.norm(Rotation.from_matrix(rel[:3, :3]).as_rotvec())))
        found.append(PlannedPose(q, T_bf, T_bc, tilt, describe_move(rel)))
        if len(found) == n:
            break
    # Greedy nearest-neighbour order in joint space, starting from q0.
    ordered, current, rest = [], q0, list(found)
    while rest:
        k = int(np.argmin([np.max(np.abs(p.q - current)) for p in rest]))
        current = rest[k].q
        ordered.append(rest.pop(k))
    return ordered
