"""SE(3) helpers with the project's frame convention.

``T_a_b`` is the pose of frame *b* expressed in frame *a* (4x4 float64,
metres). Composition chains names: ``T_a_c = compose(T_a_b, T_b_c)``.
Twists are 6-vectors ``[v (m/s), w (rad/s)]`` (linear first, like pinocchio).

Rotations go through ``scipy.spatial.transform.Rotation`` and the SE(3)
exponential/logarithm through pinocchio (``pin.exp6`` / ``pin.log6``). The one
exception is :func:`thetau_from_R`, called at the 1 kHz control rate: for a proper
rotation it evaluates scipy's own algorithm (Markley's quaternion, then the rotation
vector) on Python floats, bit-identical to ``Rotation.from_matrix(R).as_rotvec()`` at a
fortieth of the cost, and hands anything else to scipy.

Euler angles follow paper 000, eqs. 16-17: ``R = Rz(gamma) @ Ry(beta) @ Rx(alpha)``
with (alpha, beta, gamma) = (atan2(r32, r33), asin(-r31), atan2(r21, r11)), i.e.
intrinsic Z-Y'-X'' (yaw-pitch-roll). That equals scipy's extrinsic ``"xyz"``
sequence with angles (alpha, beta, gamma).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

ArrayLike = np.ndarray | Sequence[float]

_EULER_SEQ = "xyz"  # extrinsic x, then y, then z == R = Rz(gamma) Ry(beta) Rx(alpha)

#: Read-only 3x3 identity for the checks (``np.eye`` allocates a new one on every call).
_I3 = np.eye(3)
_I3.setflags(write=False)
#: Last row of a homogeneous transform.
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_LAST_ROW.setflags(write=False)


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
    out = np.empty((4, 4))
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    out[3] = _LAST_ROW
    return out


def vector_norm(v: ArrayLike) -> float:
    """Euclidean norm of a float vector (any units), equal bit for bit to ``float(np.linalg.norm(v))``.

    The same operations as numpy's (``sqrt(x·x)`` of the flattened float64 array) without the
    dispatch of ``np.linalg.norm``, which costs several times the arithmetic on a 3- or 6-vector.
    """
    x = np.asarray(v, dtype=np.float64).ravel(order="K")
    return math.sqrt(float(x.dot(x)))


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
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    # np.allclose(arr[3], [0, 0, 0, 1], atol=tol) (its rtol 1e-5 applies to the 1), on floats
    a, b, c, d = arr[3].tolist()
    if not (abs(a) <= tol and abs(b) <= tol and abs(c) <= tol and abs(d - 1.0) <= tol + 1e-5):
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    err = float(np.abs(R.T @ R - _I3).max())
    if err > tol:
        raise ValueError(f"{name} rotation is not orthonormal (max |R^T R - I| = {err:.2e} > {tol:.0e})")
    det = _det3(R.tolist())  # R is orthonormal here: det is +-1 and only its sign matters
    if det < 0:
        raise ValueError(f"{name} rotation has det {det:+.3f}: a reflection, not a rotation")
    return arr


def _det3(r: list[list[float]]) -> float:
    """Determinant of a 3x3 matrix given as nested lists (cofactor expansion along the first row)."""
    (a, b, c), (d, e, f), (g, h, i) = r
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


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
    """Axis-angle vector θu (rad), |θu| = θ in [0, π].

    Equal, bit for bit, to ``Rotation.from_matrix(R).as_rotvec()``: a proper rotation
    (``R Rᵀ = I`` within scipy's own tolerance, det > 0) goes through :func:`_thetau_rotation`,
    anything else (not orthogonal: scipy projects it onto SO(3) first; a reflection: scipy
    raises ``ValueError``; a stack of matrices) through scipy.
    """
    M = np.asarray(R, dtype=np.float64)
    if M.shape == (3, 3):
        r = M.tolist()
        if _is_rotation(r):
            return _thetau_rotation(r)
    return Rotation.from_matrix(M).as_rotvec()


def _is_rotation(r: list[list[float]]) -> bool:
    """scipy's test that ``Rotation.from_matrix`` may use a 3x3 matrix (nested lists) as it is.

    ``np.isclose(R Rᵀ, I, atol=1e-12)`` element-wise (rtol 1e-5 of the ones on the diagonal)
    and det > 0; False for NaN or inf entries.
    """
    r0, r1, r2 = r
    g00, g11, g22 = _dot3(r0, r0), _dot3(r1, r1), _dot3(r2, r2)
    g01, g02, g12 = _dot3(r0, r1), _dot3(r0, r2), _dot3(r1, r2)
    diag, off = 1e-12 + 1e-5, 1e-12
    return (
        abs(g00 - 1.0) <= diag
        and abs(g11 - 1.0) <= diag
        and abs(g22 - 1.0) <= diag
        and abs(g01) <= off
        and abs(g02) <= off
        and abs(g12) <= off
        and _det3(r) > 0.0
    )


def _dot3(a: list[float], b: list[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _thetau_rotation(r: list[list[float]]) -> np.ndarray:
    """θu (rad) of a proper rotation matrix given as nested lists: scipy's algorithm on floats.

    Quaternion by Markley's method (the largest of the trace and the diagonal picks the
    formula, so there is no cancellation near θ = 0 or θ = π), normalised, with w >= 0; then
    θ = 2 atan2(‖xyz‖, w) and θu = (θ / sin(θ/2)) xyz, with the Taylor series of
    θ / sin(θ/2) for θ <= 1e-3 rad. The same operations in the same order as scipy's
    ``from_matrix`` / ``as_rotvec``, hence the same rounding.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    # np.argmax over (r00, r11, r22, trace): the first maximum wins
    if r00 >= r11 and r00 >= r22 and r00 >= tr:
        x, y, z, w = 1.0 - tr + 2.0 * r00, r10 + r01, r20 + r02, r21 - r12
    elif r11 >= r22 and r11 >= tr:
        x, y, z, w = r01 + r10, 1.0 - tr + 2.0 * r11, r21 + r12, r02 - r20
    elif r22 >= tr:
        x, y, z, w = r02 + r20, r12 + r21, 1.0 - tr + 2.0 * r22, r10 - r01
    else:
        x, y, z, w = r21 - r12, r02 - r20, r10 - r01, 1.0 + tr
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        scale = angle / math.sin(angle / 2.0)
    return np.array([scale * x, scale * y, scale * z])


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
    dt = vector_norm(T_a[:3, 3] - T_b[:3, 3])
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    return dt, vector_norm(thetau_from_R(dR))


def interpolate(T_0: np.ndarray, T_1: np.ndarray, s: float) -> np.ndarray:
    """Geodesic interpolation on SE(3): s=0 -> T_0, s=1 -> T_1."""
    return compose(T_0, exp6(s * log6(compose(invert(T_0), T_1))))
