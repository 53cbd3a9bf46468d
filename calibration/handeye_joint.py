"""Joint hand-eye estimate with the robot poses as noisy measurements beside the board's image points.

Frames: ``T_a_b`` is the pose of frame ``b`` in frame ``a`` (4x4, metres, radians).
``G_i = T_base_flange`` (FK, measured), ``X = T_flange_camera`` and ``B = T_base_target``
(both unknown and fixed). Forward kinematics is not exact: the true flange pose is
``G_i exp(d_i)`` with a small correction ``d_i = (rotation vector rad, translation m)``
in the flange frame. Point ``P_j`` (target frame) is then seen at

    ``u_ij = K * (X^-1 (G_i exp(d_i))^-1 B P_j)``.

:func:`solve_joint` minimises, with ``scipy.optimize.least_squares`` (sparse Jacobian,
robust loss), the image residuals ``(u_ij - detected_ij) / sigma_px`` together with the
robot residuals ``d_i / (sigma_rot, sigma_t)`` over ``X``, ``B`` and every ``d_i``: the
maximum-likelihood estimate under the noise model (:class:`~calibration.handeye_inputs.NoiseModel`).
With ``sigma -> 0`` it becomes the classic reprojection refinement that takes FK as exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from calibration.handeye_inputs import HandEyeSample, NoiseModel, rms
from drivers.transforms import invert, make_T
from drivers.types import Intrinsics

__all__ = [
    "JointEstimate",
    "JointProblem",
    "estimate_pixel_sigma",
    "fit_joint",
    "jackknife_joint",
    "loo_poses",
    "solve_joint",
]

#: Robust loss of the joint fit and its scale in units of sigma (residuals beyond are down-weighted).
LOSS = "soft_l1"
LOSS_SCALE = 3.0


def _exp(d: np.ndarray) -> np.ndarray:
    """``(n, 6)`` tangent vectors (rotation vector rad, translation m) -> ``(n, 4, 4)`` transforms."""
    d = np.atleast_2d(d)
    out = np.tile(np.eye(4), (len(d), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(d[:, :3]).as_matrix()
    out[:, :3, 3] = d[:, 3:]
    return out


def _inv_stack(T: np.ndarray) -> np.ndarray:
    """Inverse of every rigid transform in a ``(n, 4, 4)`` stack."""
    out = np.tile(np.eye(4), (len(T), 1, 1))
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    return out


def estimate_pixel_sigma(samples: Sequence[HandEyeSample], intrinsics: Intrinsics) -> float:
    """Per-axis image noise (px) from each image's fit of its own ``T_camera_target``.

    The PnP residual RMS (2-D distance) of ``N`` points is ``sqrt(2 (2N - 6) / 2N)`` sigma;
    the median over the images, floored at 0.05 px.
    """
    from calibration.handeye_reprojection import reprojection_rms

    vals = []
    for s in samples:
        if not s.has_points:
            continue
        n = len(s.image_points)  # type: ignore[arg-type]
        e = reprojection_rms(s, s.T_camera_target, intrinsics)
        if np.isfinite(e) and n > 3:
            vals.append(e / math.sqrt(2.0 * (2 * n - 6) / (2 * n)))
    return max(float(np.median(vals)), 0.05) if vals else 0.5


class JointProblem:
    """The image points of ``samples`` prepared for :func:`solve_joint` (undistorted, stacked)."""

    def __init__(self, samples: Sequence[HandEyeSample], intrinsics: Intrinsics) -> None:
        if not all(s.has_points for s in samples):
            raise ValueError("every sample needs image_points and object_points for the joint estimate")
        K, dist = intrinsics.K, intrinsics.dist
        obs, obj, idx = [], [], []
        for k, s in enumerate(samples):
            uv = np.asarray(s.image_points, dtype=np.float64).reshape(-1, 1, 2)
            if np.any(dist != 0):
                uv = np.asarray(cv2.undistortPoints(uv, K, dist, P=K), dtype=np.float64)
            obs.append(uv.reshape(-1, 2))
            obj.append(np.asarray(s.object_points, dtype=np.float64).reshape(-1, 3))
            idx.append(np.full(len(obs[-1]), k))
        self.samples = list(samples)
        self.intrinsics = intrinsics
        self.uv = np.concatenate(obs)
        self.P = np.concatenate(obj)
        self.pose_of = np.concatenate(idx)
        self.G = np.array([np.asarray(s.T_base_flange, dtype=np.float64) for s in samples])
        self.n = len(samples)

    def subset(self, keep: np.ndarray) -> JointProblem:
        """The problem restricted to the poses ``keep`` (indices)."""
        return JointProblem([self.samples[k] for k in keep], self.intrinsics)

    def project(self, X: np.ndarray, B: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Predicted pixels of every point with ``X``, ``B`` and flange corrections ``d`` ``(n, 6)``."""
        i = self.intrinsics
        Gc = self.G @ _exp(d)
        M = invert(X) @ _inv_stack(Gc) @ B  # (n, 4, 4): T_camera_target per pose
        pc = np.einsum("nij,nj->ni", M[self.pose_of, :3, :3], self.P) + M[self.pose_of, :3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        return np.stack([i.fx * pc[:, 0] / z + i.cx, i.fy * pc[:, 1] / z + i.cy], axis=1)


@dataclass(frozen=True)
class JointEstimate:
    """Result of :func:`solve_joint`.

    ``T_flange_camera`` (camera in the flange frame) and ``T_base_target`` (board in the
    base frame): 4x4, m. ``corrections``: ``(n, 6)`` flange corrections ``d_i`` (rotation
    vector rad, translation m, flange frame). ``robot_chi``: per-pose ``|d_i / sigma|``
    (root sum of squares of the 6 components; ~sqrt(6) when the robot noise model is right).
    ``per_pose_rms_px`` / ``rms_px``: image residuals (px).
    """

    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    corrections: np.ndarray
    robot_chi: np.ndarray
    per_pose_rms_px: np.ndarray
    rms_px: float
    pixel_sigma: float
    success: bool
    message: str
    n_evaluations: int
    noise: NoiseModel  # the robot noise it was weighted with (pixel_sigma filled in)
    x: np.ndarray  # the optimiser's parameter vector (tangent at ``X0``/``B0``, then the d_i)
    jac: Any  # the optimiser's (loss-weighted) Jacobian at the solution, sparse
    fun: np.ndarray  # the (loss-weighted) residuals at the solution
    rows_of_pose: tuple[np.ndarray, ...]  # residual rows of each pose (image, then robot)

    @property
    def correction_mm(self) -> np.ndarray:
        return np.linalg.norm(self.corrections[:, 3:], axis=1) * 1e3

    @property
    def correction_deg(self) -> np.ndarray:
        return np.degrees(np.linalg.norm(self.corrections[:, :3], axis=1))


def _sparsity(prob: JointProblem) -> lil_matrix:
    m_img, n = 2 * len(prob.uv), prob.n
    S = lil_matrix((m_img + 6 * n, 12 + 6 * n), dtype=int)
    S[:m_img, :12] = 1
    rows = np.repeat(np.arange(m_img).reshape(-1, 2), 1, axis=0)
    for k in range(n):
        r = rows[prob.pose_of == k].ravel()
        S[r[:, None], 12 + 6 * k + np.arange(6)] = 1
        S[m_img + 6 * k + np.arange(6), 12 + 6 * k + np.arange(6)] = 1
    return S


def solve_joint(
    prob: JointProblem,
    T_flange_camera: np.ndarray,
    T_base_target: np.ndarray,
    noise: NoiseModel,
    *,
    pixel_sigma: float | None = None,
    x0: np.ndarray | None = None,
) -> JointEstimate:
    """Estimate ``X``, ``T_base_target`` and the flange corrections jointly (see module doc).

    ``T_flange_camera`` / ``T_base_target``: starting values (4x4, m), e.g. a linear solution;
    ``pixel_sigma``: per-axis image noise (px), default :func:`estimate_pixel_sigma` or
    ``noise.pixel_sigma``; ``x0``: a previous parameter vector of the same poses (warm start).
    """
    n = prob.n
    X0 = np.asarray(T_flange_camera, dtype=np.float64)
    B0 = np.asarray(T_base_target, dtype=np.float64)
    s_px = pixel_sigma or noise.pixel_sigma or estimate_pixel_sigma(prob.samples, prob.intrinsics)
    w_robot = np.tile(
        [1 / noise.robot_rotation_rad] * 3 + [1 / noise.robot_translation_m] * 3, n
    )  # rotation rad, translation m

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X = X0 @ _exp(x[:6])[0]
        B = B0 @ _exp(x[6:12])[0]
        return X, B, x[12:].reshape(n, 6)

    def residuals(x: np.ndarray) -> np.ndarray:
        X, B, d = unpack(x)
        r_img = (prob.project(X, B, d) - prob.uv).ravel() / s_px
        return np.concatenate([r_img, x[12:] * w_robot])

    start = np.zeros(12 + 6 * n) if x0 is None else np.asarray(x0, dtype=np.float64)
    scale = np.concatenate([np.full(12, 1e-3), 1.0 / w_robot])
    res = least_squares(
        residuals,
        start,
        jac_sparsity=_sparsity(prob),
        method="trf",
        loss=LOSS,
        f_scale=LOSS_SCALE,
        x_scale=scale,
        xtol=1e-8,
        ftol=1e-8,
        max_nfev=200,
    )
    X, B, d = unpack(res.x)
    err = np.linalg.norm(prob.project(X, B, d) - prob.uv, axis=1)
    per_pose = np.array([rms(err[prob.pose_of == k]) for k in range(n)])
    chi = np.sqrt(np.sum((d * w_robot.reshape(n, 6)) ** 2, axis=1))
    m_img = 2 * len(prob.uv)
    img_rows = np.arange(m_img).reshape(-1, 2)
    rows = tuple(
        np.concatenate([img_rows[prob.pose_of == k].ravel(), m_img + 6 * k + np.arange(6)]) for k in range(n)
    )
    return JointEstimate(
        T_flange_camera=make_T(X[:3, :3], X[:3, 3]),
        T_base_target=make_T(B[:3, :3], B[:3, 3]),
        corrections=d.copy(),
        robot_chi=chi,
        per_pose_rms_px=per_pose,
        rms_px=rms(err),
        pixel_sigma=float(s_px),
        success=bool(res.success),
        message=str(res.message),
        n_evaluations=int(res.nfev),
        noise=replace(noise, pixel_sigma=float(s_px)),
        x=res.x.copy(),
        jac=res.jac,
        fun=np.asarray(res.fun, dtype=np.float64),
        rows_of_pose=rows,
    )


def _redundancy(est: JointEstimate, rows: np.ndarray) -> float:
    """Redundancy ``sum(1 - h_kk)`` of the residual ``rows`` (``h``: the hat matrix of the fit)."""
    J = est.jac.tocsr() if hasattr(est.jac, "tocsr") else np.asarray(est.jac)
    JtJ = (J.T @ J).toarray() if hasattr(J, "toarray") else J.T @ J
    Jr = J[rows]
    Jr = Jr.toarray() if hasattr(Jr, "toarray") else Jr
    H = np.linalg.pinv(JtJ)
    h = np.einsum("ij,jk,ik->i", Jr, H, Jr)
    return float(np.sum(1.0 - np.clip(h, 0.0, 1.0)))


#: Robot sigma the variance-component estimate may reach, relative to the configured one.
VCE_RANGE = (0.04, 10.0)


def fit_joint(
    prob: JointProblem,
    T_flange_camera: np.ndarray,
    T_base_target: np.ndarray,
    noise: NoiseModel,
    *,
    iterations: int = 3,
    adapt: bool = True,
) -> JointEstimate:
    """:func:`solve_joint`, with the robot sigma re-estimated from the data (variance components).

    Starting from ``noise`` (the configured robot sigma), each iteration scales the robot
    rotation and translation sigma by ``sqrt(sum r^2 / redundancy)`` of their residuals
    (Foerstner's variance-component estimate, the image sigma held at its PnP value), kept
    within :data:`VCE_RANGE` of the configured value, and solves again from the last
    estimate. ``adapt=False``: the configured sigma as is.
    """
    est = solve_joint(prob, T_flange_camera, T_base_target, noise)
    if not adapt:
        return est
    m_img = 2 * len(prob.uv)
    lo, hi = VCE_RANGE
    for _ in range(iterations):
        cur = est.noise
        # Robust: poses whose correction stands out (outlier candidates) do not inflate the estimate.
        chi = est.robot_chi
        inl = np.flatnonzero(chi <= max(3.0 * float(np.median(chi)), 1e-12))
        rot_rows = (m_img + 6 * inl[:, None] + np.arange(3)).ravel()
        tra_rows = rot_rows + 3
        new = []
        for r_rows, s_cur, s_cfg in (
            (rot_rows, cur.robot_rotation_rad, noise.robot_rotation_rad),
            (tra_rows, cur.robot_translation_m, noise.robot_translation_m),
        ):
            red = _redundancy(est, r_rows)
            f2 = float(np.sum(est.fun[r_rows] ** 2) / max(red, 1.0))
            new.append(float(np.clip(s_cur * math.sqrt(max(f2, 1e-6)), lo * s_cfg, hi * s_cfg)))
        nm = NoiseModel(new[1], new[0], cur.pixel_sigma)
        done = (
            abs(math.log(new[0] / cur.robot_rotation_rad)) < 0.05
            and abs(math.log(new[1] / cur.robot_translation_m)) < 0.05
        )
        est = solve_joint(prob, est.T_flange_camera, est.T_base_target, nm)
        if done:
            break
    return est


def jackknife_joint(est: JointEstimate) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-pose-out offsets of ``X`` and ``T_base_target`` (``(n, 12)``: for each, rotation
    vector rad then translation m, right perturbations).

    One Gauss-Newton step from the full solution without pose ``k``'s rows (its image
    points and its robot prior): the pose's own correction ``d_k`` is eliminated per block
    (Schur complement), so each leave-one-out costs a 12x12 solve. The values are offsets
    from the full solution, in ``X``'s own frame. Also returns the model covariance of
    ``X``'s tangent (6x6, rad^2 and m^2): the inverse reduced normal matrix, the residuals
    being normalised by their sigma.
    """
    J = est.jac.tocsr() if hasattr(est.jac, "tocsr") else np.asarray(est.jac)
    f = est.fun
    n = len(est.rows_of_pose)
    S_blocks, s_blocks = [], []
    for k, rows in enumerate(est.rows_of_pose):
        Jk = J[rows]
        Jk = Jk.toarray() if hasattr(Jk, "toarray") else Jk
        A, D, fk = Jk[:, :12], Jk[:, 12 + 6 * k : 18 + 6 * k], f[rows]
        N = D.T @ D
        P = A.T @ D @ np.linalg.pinv(N)
        S_blocks.append(A.T @ A - P @ D.T @ A)
        s_blocks.append(A.T @ fk - P @ D.T @ fk)
    S, s = sum(S_blocks), sum(s_blocks)
    out = np.zeros((n, 12))
    for k in range(n):
        out[k] = -np.linalg.lstsq(S - S_blocks[k], s - s_blocks[k], rcond=None)[0]
    # Offsets relative to the full solution (the full solution's own step is ~0 at convergence).
    full = -np.linalg.lstsq(S, s, rcond=None)[0]
    return out - full, np.linalg.pinv(S)[:6, :6]


def loo_poses(est: JointEstimate, offsets: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``X`` and ``T_base_target`` without each pose, from :func:`jackknife_joint`'s offsets."""
    Xs = [est.T_flange_camera @ _exp(o[:6])[0] for o in offsets]
    Bs = [est.T_base_target @ _exp(o[6:12])[0] for o in offsets]
    return Xs, Bs
