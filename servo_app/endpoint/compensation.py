"""Paper 2's "single transformation to compensate the vision errors": vision points mapped onto FK.

A fixed head calibrated to a few mm and degrees sees the gripper marker where FK
does not put it. Over a short automatic motion the marker's positions measured by
vision (base frame through the head calibration, m) are paired with the FK
positions of the marker; the rigid transform ``T`` minimising
``sum |T p_vision - p_fk|^2`` (Kabsch, ``scipy.spatial.transform.Rotation.align_vectors``
on the centred points) is the compensation, applied to every vision point after
(objects and marker alike). The end-point loop does not need it to converge -- the
gripper and the object are measured by the same cameras -- but it removes the
head's error from where the object is believed to be, so the approach is straight
and the pre-grasp point is where FK puts it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

#: Fewer pairs cannot fix a rotation reliably.
MIN_PAIRS = 4


@dataclass(frozen=True)
class Compensation:
    """A rigid correction of vision points (base frame, m) and how much it helped."""

    T: np.ndarray  # 4x4, corrected = T @ [p_vision; 1]
    rms_before_m: float
    rms_after_m: float
    n: int

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Corrected point(s): (3,) or (N, 3) in the base frame (m)."""
        p = np.asarray(p, dtype=np.float64)
        return p @ self.T[:3, :3].T + self.T[:3, 3]

    def to_dict(self) -> dict:
        return {
            "T": self.T.tolist(),
            "rms_before_m": self.rms_before_m,
            "rms_after_m": self.rms_after_m,
            "pairs": self.n,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Compensation:
        T = np.asarray(d["T"], dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"compensation T: expected a finite 4x4 matrix, got shape {T.shape}")
        return cls(T, float(d["rms_before_m"]), float(d["rms_after_m"]), int(d["pairs"]))

    @classmethod
    def identity(cls) -> Compensation:
        return cls(np.eye(4), float("nan"), float("nan"), 0)


def fit_compensation(p_vision: np.ndarray, p_fk: np.ndarray) -> Compensation:
    """The rigid ``T`` with ``T p_vision ~ p_fk`` (both (N, 3), base frame, m), N >= ``MIN_PAIRS``.

    Raises ``ValueError`` for too few or non-finite pairs, or points that do not
    span two directions (a rotation is then not determined).
    """
    a = np.asarray(p_vision, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(p_fk, dtype=np.float64).reshape(-1, 3)
    if a.shape != b.shape:
        raise ValueError(f"need as many vision as FK points, got {len(a)} and {len(b)}")
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    a, b = a[ok], b[ok]
    if len(a) < MIN_PAIRS:
        raise ValueError(f"need at least {MIN_PAIRS} finite point pairs, got {len(a)}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    sv = np.linalg.svd(a - ca, compute_uv=False)
    if sv[1] < 1e-3 * np.sqrt(len(a)):  # the points lie on a line (< 1 mm off it)
        raise ValueError(
            "the motion's points lie on a line: a rotation cannot be fitted; move in 2-3 directions"
        )
    rot, _ = Rotation.align_vectors(b - cb, a - ca)
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = cb - T[:3, :3] @ ca
    before = float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))
    after_res = a @ T[:3, :3].T + T[:3, 3] - b
    after = float(np.sqrt(np.mean(np.sum(after_res**2, axis=1))))
    return Compensation(T, before, after, len(a))
