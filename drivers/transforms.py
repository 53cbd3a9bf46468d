"""SE(3) helpers with the project's frame convention.

``T_a_b`` is the pose of frame *b* expressed in frame *a* (4x4 float64,
metres). Composition chains names: ``T_a_c = compose(T_a_b, T_b_c)``.
Twists are 6-vectors ``[v (m/s), w (rad/s)]`` (linear first, like pinocchio).

Rotations go through ``scipy.spatial.transform.Rotation`` and the SE(3)
exponential/logarithm through pinocchio (``pin.exp6`` / ``pin.log6``): nothing
here re-derives trigonometry by hand.

Euler angles follow paper 000, eqs. 16-17: ``R = Rz(gamma) @ Ry(beta) @ Rx(alpha)``
with (alpha, beta, gamma) = (atan2(r32, r33), asin(-r31), atan2(r21, r11)), i.e.
intrinsic Z-Y'-X'' (yaw-pitch-roll). That equals scipy's extrinsic ``"xyz"``
sequence with angles (alpha, beta, gamma).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

ArrayLike = np.ndarray | Sequence[float]

_EULER_SEQ = "xyz"  # extrinsic x, then y, then z == R = Rz(gamma) Ry(beta) Rx(alpha)


def make_T(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Homogeneous 4x4 from a 3x3 rotation and a translation (m)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def look_at(eye: ArrayLike, target: ArrayLike, roll: float = 0.0) -> np.ndarray:
    """``T_world_camera`` of an OpenCV optical frame at ``eye`` (m) with +z toward ``target``.

    ``roll`` (rad) turns the camera about its optical axis; the unrolled x axis is
    perpendicular to world x (world y when looking along x).
    """
    z = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    z /= np.linalg.norm(z)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    return make_T(np.stack([c * x + s * y, -s * x + c * y, z], axis=1), eye)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``invert(T_a_b) == T_b_a``."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Product of transforms left to right: ``compose(T_a_b, T_b_c) == T_a_c``."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map Nx3 points expressed in frame b into frame a."""
    p = np.atleast_2d(np.asarray(p_b, dtype=np.float64))
    T = np.asarray(T_a_b, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True if ``T`` is a finite 4x4 rigid transform (orthonormal R, det +1)."""
    try:
        validate_T(T, "T", tol=tol)
    except ValueError:
        return False
    return True


def validate_T(T: object, name: str = "T", tol: float = 1e-6) -> np.ndarray:
    """Return ``T`` as a float64 4x4 array or raise ``ValueError`` saying what is wrong."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol:
        raise ValueError(f"{name} rotation is not orthonormal (max |R^T R - I| = {err:.2e} > {tol:.0e})")
    det = float(np.linalg.det(R))
    if det < 0:
        raise ValueError(f"{name} rotation has det {det:+.3f}: a reflection, not a rotation")
    return arr


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection), for matrices read from text files."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


# -- rotation conversions ---------------------------------------------------
def quat_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 from a rotation matrix."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return q if q[3] >= 0 else -q


def R_from_quat_xyzw(q: ArrayLike) -> np.ndarray:
    """Rotation matrix from a quaternion (x, y, z, w); it is normalised first."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has zero or non-finite norm")
    return Rotation.from_quat(q / n).as_matrix()


def thetau_from_R(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector θu (rad), |θu| = θ in [0, π]."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def R_from_thetau(tu: ArrayLike) -> np.ndarray:
    """Rotation matrix from an axis-angle vector θu (rad)."""
    return Rotation.from_rotvec(np.asarray(tu, dtype=np.float64)).as_matrix()


def euler_paper_from_R(R: np.ndarray) -> tuple[float, float, float]:
    """(alpha, beta, gamma) in rad per paper 000 eq. 17 (R = Rz(γ) Ry(β) Rx(α)).

    beta is in [-π/2, π/2]; at gimbal lock (|beta| = π/2) alpha is set to 0.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
        a, b, g = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_euler(_EULER_SEQ)
    return float(a), float(b), float(g)


def R_from_euler_paper(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Rotation ``Rz(gamma) @ Ry(beta) @ Rx(alpha)`` (paper 000 eq. 16), angles in rad."""
    return Rotation.from_euler(_EULER_SEQ, [alpha, beta, gamma]).as_matrix()


def T_from_xyz_rpy(xyz: ArrayLike, rpy: ArrayLike) -> np.ndarray:
    """Transform from a translation (m) and roll-pitch-yaw (rad), R = Rz(y) Ry(p) Rx(r).

    This is the URDF ``<origin xyz rpy>`` convention (and the paper's eq. 16).
    """
    r, p, y = (float(v) for v in rpy)
    return make_T(R_from_euler_paper(r, p, y), xyz)


def xyz_rpy_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``T_from_xyz_rpy``: (translation m, (roll, pitch, yaw) rad)."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), np.array(euler_paper_from_R(T[:3, :3]))


def T_from_pos_quat(p: ArrayLike, q_xyzw: ArrayLike) -> np.ndarray:
    """Transform from a position (m) and a quaternion (x, y, z, w)."""
    return make_T(R_from_quat_xyzw(q_xyzw), p)


def pos_quat_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position m, quaternion xyzw with w >= 0) of a transform."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), quat_xyzw_from_R(T[:3, :3])


# -- SE(3) exponential map --------------------------------------------------
def log6(T: np.ndarray) -> np.ndarray:
    """SE(3) logarithm as a twist 6-vector [v, w] (pinocchio ``log6``)."""
    import pinocchio as pin

    T = np.asarray(T, dtype=np.float64)
    return np.array(pin.log6(pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())).vector)


def exp6(xi: ArrayLike) -> np.ndarray:
    """SE(3) exponential of a twist 6-vector [v, w] (pinocchio ``exp6``)."""
    import pinocchio as pin

    return np.array(pin.exp6(pin.Motion(np.asarray(xi, dtype=np.float64))).homogeneous)


def adjoint(T_a_b: np.ndarray) -> np.ndarray:
    """6x6 adjoint mapping a twist [v; w] expressed in frame b to frame a.

    ``V_a = adjoint(T_a_b) @ V_b`` for twists of the same rigid body, with
    ``Ad = [[R, [t]x R], [0, R]]``. Same as pinocchio ``SE3.action``.
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[:3, 3:] = tx @ R
    Ad[3:, 3:] = R
    return Ad


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation distance m, rotation angle rad) between two poses of one frame."""
    T_a = np.asarray(T_a, dtype=np.float64)
    T_b = np.asarray(T_b, dtype=np.float64)
    dt = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    return dt, float(np.linalg.norm(thetau_from_R(dR)))


def interpolate(T_0: np.ndarray, T_1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation on SE(3): s=0 -> T_0, s=1 -> T_1."""
    return compose(T_0, exp6(s * log6(compose(invert(T_0), T_1))))
