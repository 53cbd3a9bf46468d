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

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

#: Fewer pairs cannot fix a rotation reliably.
MIN_PAIRS = 4
#: Largest deviation from orthonormality of a stored ``T``'s rotation block.
RIGID_TOL = 1e-6


@dataclass(frozen=True)
class Compensation:
    """A rigid correction of vision points (base frame, m) and how much it helped.

    ``rms_before_m`` / ``rms_after_m``: RMS distance (m) of the fitted vision points from their FK
    partners without and with ``T``; ``n``: the pairs fitted.
    """

    T: np.ndarray  # 4x4, corrected = T @ [p_vision; 1]
    rms_before_m: float
    rms_after_m: float
    n: int

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Corrected point(s): (3,) or (N, 3) in the base frame (m)."""
        p = np.asarray(p, dtype=np.float64)
        return p @ self.T[:3, :3].T + self.T[:3, 3]

    def to_dict(self) -> dict:
        """The stored form: ``T`` (4x4 rows, m), ``rms_before_m``, ``rms_after_m`` (m), ``pairs``."""
        return {
            "T": self.T.tolist(),
            "rms_before_m": self.rms_before_m,
            "rms_after_m": self.rms_after_m,
            "pairs": self.n,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Compensation:
        """The compensation of :meth:`to_dict`'s form; ``ValueError`` naming the first bad field (``T``
        not a finite rigid 4x4 transform, residuals not finite and >= 0 m, fewer than ``MIN_PAIRS``)."""
        if not isinstance(d, dict):
            raise ValueError(
                f"compensation: expected a mapping with T, rms_before_m, rms_after_m, pairs, got {d!r}"
            )
        missing = [k for k in ("T", "rms_before_m", "rms_after_m", "pairs") if k not in d]
        if missing:
            raise ValueError(f"compensation: missing {', '.join(missing)}")
        try:
            T = np.asarray(d["T"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("compensation T: expected a 4x4 matrix of numbers") from None
        if T.shape != (4, 4):
            raise ValueError(f"compensation T: expected a 4x4 matrix, got shape {T.shape}")
        if not np.all(np.isfinite(T)):
            raise ValueError("compensation T: not finite (NaN or inf entries)")
        R = T[:3, :3]
        if (
            np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOL
            or np.linalg.det(R) < 0
            or np.any(T[3] != [0, 0, 0, 1])
        ):
            raise ValueError(
                "compensation T: not a rigid transform (rotation block orthonormal, last row 0 0 0 1)"
            )
        values = {}
        for key in ("rms_before_m", "rms_after_m"):
            v = d[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"compensation {key}: expected a finite number >= 0 (m), got {v!r}")
            values[key] = float(v)
        n = d["pairs"]
        if isinstance(n, bool) or not isinstance(n, int) or n < MIN_PAIRS:
            raise ValueError(f"compensation pairs: expected an integer >= {MIN_PAIRS}, got {n!r}")
        return cls(T, values["rms_before_m"], values["rms_after_m"], n)

    @classmethod
    def identity(cls) -> Compensation:
        """No correction (no fit: residuals NaN, 0 pairs)."""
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
