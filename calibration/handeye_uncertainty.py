"""Leave-one-out error, jackknife uncertainty and noise-model limits of a hand-eye solution.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4, metres).
``G_i = T_base_flange`` (FK), ``C_i = T_camera_target`` (solvePnP), ``X = T_flange_camera``,
``B = T_base_target``.

* :func:`prediction_error`: how well the solutions fitted without pose ``k`` predict
  pose ``k`` -- the deviation of ``G_k X_(-k) C_k`` from ``B_(-k)``, RMS over ``k``, as a
  score in mm (translation + rotation at :data:`~calibration.handeye_checks.SCORE_LEVER_M`).
  The solver keeps the joint estimate only when its score is no worse than the best
  linear method's.
* :func:`jackknife`: the covariance of ``X`` from leave-one-out estimates,
  ``(n - 1) / n * sum (x_k - mean)(x_k - mean)^T`` in ``X``'s tangent (rad, m).
* :func:`linear_loo`: leave-one-out solutions of one OpenCV method.
* :func:`consistency_limits`: the RMS spread of ``G_i X C_i`` that the noise model allows
  for these poses (robot sigma, each image's PnP covariance), at the 99.9 % chi-square
  bound for ``n`` poses, times ``consistency_slack``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from calibration.handeye_checks import SCORE_LEVER_M, consistency, deviation
from calibration.handeye_inputs import HandEyeSample, NoiseModel, Thresholds, rms
from drivers.transforms import invert, make_T
from drivers.types import Intrinsics

__all__ = ["consistency_limits", "jackknife", "linear_loo", "prediction_error", "tangent"]


def tangent(X: np.ndarray, Xk: np.ndarray) -> np.ndarray:
    """``Xk`` relative to ``X`` in ``X``'s frame: (rotation vector rad, translation m)."""
    D = invert(X) @ Xk
    return np.concatenate([Rotation.from_matrix(D[:3, :3]).as_rotvec(), X[:3, :3] @ D[:3, 3]])


def exp_right(X: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``X`` moved by the tangent ``d`` (rotation vector rad, translation m): inverse of :func:`tangent`."""
    return X @ make_T(Rotation.from_rotvec(d[:3]).as_matrix(), X[:3, :3].T @ d[3:])


def jackknife(offsets: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Jackknife covariance (6x6) of leave-one-out tangents ``(n, 6)``; and its 1 sigma (mm, deg).

    The 1 sigma values are ``sqrt(trace)`` of the translation and rotation blocks: the RMS
    length of the error vector.
    """
    n = len(offsets)
    dev = offsets - offsets.mean(axis=0)
    cov = (n - 1) / n * dev.T @ dev
    return cov, _std_mm(cov), _std_deg(cov)


def _std_mm(cov: np.ndarray) -> float:
    return math.sqrt(max(float(np.trace(cov[3:6, 3:6])), 0.0)) * 1e3


def _std_deg(cov: np.ndarray) -> float:
    return math.degrees(math.sqrt(max(float(np.trace(cov[:3, :3])), 0.0)))


def prediction_error(
    G: np.ndarray, C: np.ndarray, Xs: Sequence[np.ndarray], Bs: Sequence[np.ndarray]
) -> float:
    """Leave-one-out score (mm): pose ``k`` predicted by ``Xs[k]``, ``Bs[k]`` (fitted without it)."""
    dt, dr = np.zeros(len(G)), np.zeros(len(G))
    for k in range(len(G)):
        t, r = deviation(G[k : k + 1], C[k : k + 1], Xs[k], Bs[k])
        dt[k], dr[k] = t[0], r[0]
    return rms(dt) + math.radians(rms(dr)) * SCORE_LEVER_M * 1e3


def linear_loo(
    G: np.ndarray, C: np.ndarray, solve: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Leave-one-out ``X`` and ``T_base_target`` of a linear method ``solve(G, C) -> X``."""
    Xs, Bs = [], []
    idx = np.arange(len(G))
    for k in idx:
        keep = idx != k
        X = solve(G[keep], C[keep])
        Xs.append(X)
        Bs.append(consistency(G[keep], C[keep], X).T_base_target)
    return Xs, Bs


def pnp_covariance(s: HandEyeSample, intrinsics: Intrinsics, pixel_sigma: float) -> np.ndarray:
    """6x6 covariance of ``s.T_camera_target`` from its image points (rvec rad, tvec m; OpenCV order)."""
    M = np.asarray(s.T_camera_target, dtype=np.float64)
    rvec = cv2.Rodrigues(M[:3, :3].copy())[0]
    obj = np.asarray(s.object_points, dtype=np.float64).reshape(-1, 1, 3)
    _, J = cv2.projectPoints(obj, rvec, M[:3, 3].copy(), intrinsics.K, intrinsics.dist)
    J = J[:, :6]
    return pixel_sigma**2 * np.linalg.pinv(J.T @ J)


def consistency_limits(
    samples: Sequence[HandEyeSample],
    X: np.ndarray,
    noise: NoiseModel,
    thresholds: Thresholds,
    intrinsics: Intrinsics | None = None,
) -> tuple[float, float]:
    """Largest RMS spread of ``G_i X C_i`` (mm, deg) the noise model allows (see module doc).

    Per pose, the expected squared deviation of the target origin is ``3 s_t^2 +
    2 s_R^2 |lever|^2 + trace(cov of C_i's translation)`` (lever: flange origin to target
    origin) and of its rotation ``3 s_R^2 + trace(cov of C_i's rotation)``; their mean over
    the poses, times the 99.9 % quantile of chi-square with ``3 (n - 1)`` degrees of
    freedom over ``n``, times ``consistency_slack``. A configured limit overrides.
    """
    n = len(samples)
    s_t, s_r = noise.robot_translation_m, noise.robot_rotation_rad
    e_t, e_r = [], []
    for s in samples:
        C = np.asarray(s.T_camera_target, dtype=np.float64)
        lever = X[:3, 3] + X[:3, :3] @ C[:3, 3]
        vt = 3 * s_t**2 + 2 * s_r**2 * float(lever @ lever)
        vr = 3 * s_r**2
        if intrinsics is not None and s.has_points and noise.pixel_sigma is not None:
            cov = pnp_covariance(s, intrinsics, noise.pixel_sigma)
            vt += float(np.trace(cov[3:, 3:]))
            vr += float(np.trace(cov[:3, :3]))
        e_t.append(vt)
        e_r.append(vr)
    dof = max(3 * (n - 1), 1)
    bound = math.sqrt(float(chi2.ppf(0.999, dof)) / max(n, 1)) * thresholds.consistency_slack
    lim_mm = math.sqrt(float(np.mean(e_t))) / math.sqrt(3) * bound * 1e3
    lim_deg = math.degrees(math.sqrt(float(np.mean(e_r))) / math.sqrt(3) * bound)
    th = thresholds
    return (
        th.max_consistency_mm if th.max_consistency_mm is not None else lim_mm,
        th.max_consistency_deg if th.max_consistency_deg is not None else lim_deg,
    )
