"""Round-trip and convention tests for drivers.transforms (hypothesis-driven)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from drivers import transforms as tf

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
quat = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1)


@st.composite
def poses(draw) -> np.ndarray:
    return tf.T_from_pos_quat(draw(vec3), draw(quat))


def _Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(b):
    c, s = np.cos(b), np.sin(b)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(g):
    c, s = np.cos(g), np.sin(g)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@settings(max_examples=60, deadline=None)
@given(poses(), poses())
def test_invert_and_compose(T_a_b, T_b_c):
    assert np.allclose(tf.compose(T_a_b, tf.invert(T_a_b)), np.eye(4), atol=1e-12)
    T_a_c = tf.compose(T_a_b, T_b_c)
    assert np.allclose(tf.compose(tf.invert(T_a_b), T_a_c), T_b_c, atol=1e-12)
    p_c = np.array([[0.1, -0.2, 0.3]])
    assert np.allclose(tf.apply(T_a_c, p_c), tf.apply(T_a_b, tf.apply(T_b_c, p_c)), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(poses())
def test_quaternion_round_trip(T):
    p, q = tf.pos_quat_from_T(T)
    assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(tf.T_from_pos_quat(p, q), T, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(poses())
def test_thetau_round_trip(T):
    tu = tf.thetau_from_R(T[:3, :3])
    assert np.linalg.norm(tu) <= np.pi + 1e-12
    assert np.allclose(tf.R_from_thetau(tu), T[:3, :3], atol=1e-10)


def _rotations_near_0_and_pi(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Rotations about random axes by angles from 1e-12 rad to π - 1e-12 rad, and exactly 0 and π."""
    from scipy.spatial.transform import Rotation

    out = []
    for _ in range(n):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        for angle in (
            0.0,
            10 ** rng.uniform(-12, -1),
            1e-3,
            np.pi - 10 ** rng.uniform(-12, -1),
            np.pi,
        ):
            out.append(Rotation.from_rotvec(angle * u).as_matrix())
    return out


def test_thetau_equals_scipy_bit_for_bit():
    """The float path of thetau_from_R is scipy's from_matrix(R).as_rotvec(), to the last bit:
    random rotations, angles near 0 and π, half turns about the axes, products of rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    Rs = list(Rotation.random(2000, random_state=3).as_matrix())
    Rs += _rotations_near_0_and_pi(rng, 400)
    Rs += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    Rs += [np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])]  # half turn about (1, 1, 0)
    A, B = Rotation.random(300, random_state=4).as_matrix(), Rotation.random(300, random_state=5).as_matrix()
    Rs += [a.T @ b @ a for a, b in zip(A, B, strict=True)]  # rounded products, as the servo loop makes
    Rs += [(1.0 + 4e-6 * rng.uniform(-1, 1)) * a for a in A[:50]]  # within scipy's tolerance: used as is
    for R in Rs:
        expected = Rotation.from_matrix(R).as_rotvec()
        got = tf.thetau_from_R(R)
        assert got.shape == (3,) and got.dtype == np.float64
        assert np.array_equal(got, expected), (R, got, expected)
        assert np.linalg.norm(got) <= np.pi + 1e-12


def test_thetau_near_0_and_pi_is_accurate():
    """θ and the axis are recovered to ~1e-15 near 0 and to ~1e-8 (the conditioning) near π."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    for _ in range(200):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        small = 10 ** rng.uniform(-12, -3)
        np.testing.assert_allclose(
            tf.thetau_from_R(Rotation.from_rotvec(small * u).as_matrix()), small * u, rtol=1e-9
        )
        big = np.pi - 10 ** rng.uniform(-8, -2)
        tu = tf.thetau_from_R(Rotation.from_rotvec(big * u).as_matrix())
        np.testing.assert_allclose(np.linalg.norm(tu), big, atol=1e-9)
        assert abs(abs(float(tu @ u)) / np.linalg.norm(tu) - 1.0) < 1e-9
    assert np.array_equal(tf.thetau_from_R(np.eye(3)), np.zeros(3))
    tu = tf.thetau_from_R(np.diag([1.0, -1.0, -1.0]))  # half turn about x
    np.testing.assert_allclose(np.abs(tu), [np.pi, 0.0, 0.0], atol=1e-15)


def test_thetau_of_a_non_rotation_goes_through_scipy():
    """Not orthogonal: scipy's projection onto SO(3) first; a reflection: ValueError; a stack: (N, 3)."""
    from scipy.spatial.transform import Rotation

    R = tf.R_from_euler_paper(0.1, 0.2, 0.3) + 1e-4
    assert np.array_equal(tf.thetau_from_R(R), Rotation.from_matrix(R).as_rotvec())
    with pytest.raises(ValueError, match="determinant"):
        tf.thetau_from_R(np.diag([-1.0, 1.0, 1.0]))
    with pytest.raises(ValueError), np.errstate(invalid="ignore"):
        tf.thetau_from_R(np.full((3, 3), np.nan))
    stack = Rotation.random(4, random_state=0).as_matrix()
    assert np.array_equal(tf.thetau_from_R(stack), Rotation.from_matrix(stack).as_rotvec())
    assert np.array_equal(tf.thetau_from_R(np.eye(3).tolist()), np.zeros(3))


def test_vector_norm_equals_numpy_bit_for_bit():
    rng = np.random.default_rng(5)
    for n in (3, 6, 7):
        for _ in range(500):
            v = rng.normal(size=n) * 10 ** rng.uniform(-12, 3)
            assert tf.vector_norm(v) == float(np.linalg.norm(v))
    T = rng.normal(size=(4, 4))
    assert tf.vector_norm(T[:3, 3]) == float(np.linalg.norm(T[:3, 3]))  # a strided column
    assert tf.vector_norm([3, 4]) == 5.0 and tf.vector_norm(np.zeros(3)) == 0.0


@settings(max_examples=60, deadline=None)
@given(poses())
def test_invert_matches_numpy(T):
    np.testing.assert_allclose(tf.invert(T), np.linalg.inv(T), atol=1e-12)
    assert np.array_equal(tf.invert(T)[3], [0.0, 0.0, 0.0, 1.0])


@settings(max_examples=60, deadline=None)
@given(poses())
def test_log_exp_round_trip(T):
    xi = tf.log6(T)
    assert np.allclose(tf.exp6(xi), T, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-3.1, 3.1),
    st.floats(-1.5, 1.5),
    st.floats(-3.1, 3.1),
)
def test_euler_paper_convention(alpha, beta, gamma):
    R = tf.R_from_euler_paper(alpha, beta, gamma)
    # eq. 16: R = Rz(gamma) Ry(beta) Rx(alpha)
    assert np.allclose(R, _Rz(gamma) @ _Ry(beta) @ _Rx(alpha), atol=1e-12)
    # eq. 17: alpha = atan(r32/r33), beta = asin(-r31), gamma = atan(r21/r11)
    a, b, g = tf.euler_paper_from_R(R)
    assert np.isclose(a, np.arctan2(R[2, 1], R[2, 2]), atol=1e-9)
    assert np.isclose(b, np.arcsin(-R[2, 0]), atol=1e-9)
    assert np.isclose(g, np.arctan2(R[1, 0], R[0, 0]), atol=1e-9)
    assert np.allclose(tf.R_from_euler_paper(a, b, g), R, atol=1e-9)


def test_euler_explicit_values():
    R = tf.R_from_euler_paper(np.deg2rad(10), np.deg2rad(20), np.deg2rad(30))
    # r31 = -sin(beta)
    assert np.isclose(R[2, 0], -np.sin(np.deg2rad(20)))
    a, b, g = np.rad2deg(tf.euler_paper_from_R(R))
    assert np.allclose([a, b, g], [10, 20, 30])


def test_xyz_rpy_matches_urdf_convention():
    T = tf.T_from_xyz_rpy([0.1, 0.2, 0.3], [0.3, -0.2, 1.0])
    R = _Rz(1.0) @ _Ry(-0.2) @ _Rx(0.3)
    assert np.allclose(T[:3, :3], R) and np.allclose(T[:3, 3], [0.1, 0.2, 0.3])
    xyz, rpy = tf.xyz_rpy_from_T(T)
    assert np.allclose(rpy, [0.3, -0.2, 1.0]) and np.allclose(xyz, [0.1, 0.2, 0.3])


@settings(max_examples=40, deadline=None)
@given(poses(), arrays(np.float64, 6, elements=finite))
def test_adjoint_matches_pinocchio(T_a_b, twist_b):
    M = pin.SE3(T_a_b[:3, :3].copy(), T_a_b[:3, 3].copy())
    expected = M.act(pin.Motion(twist_b)).vector
    assert np.allclose(tf.adjoint(T_a_b) @ twist_b, expected, atol=1e-12)


def test_adjoint_point_velocity():
    # a pure rotation about frame b's z axis, b offset by 1 m along a's x:
    # the origin of a (on the same body) moves with v = w x (p_a - p_b) = -w x t
    T_a_b = tf.make_T(np.eye(3), [1.0, 0.0, 0.0])
    V_a = tf.adjoint(T_a_b) @ np.array([0, 0, 0, 0, 0, 1.0])
    assert np.allclose(V_a, [0, -1, 0, 0, 0, 1])


@settings(max_examples=40, deadline=None)
@given(poses(), poses())
def test_pose_error_and_interpolate(T0, T1):
    dt, dr = tf.pose_error(T0, T1)
    assert np.isclose(dt, np.linalg.norm(T0[:3, 3] - T1[:3, 3]))
    assert 0 <= dr <= np.pi + 1e-9
    assert np.allclose(tf.interpolate(T0, T1, 0.0), T0, atol=1e-9)
    assert np.allclose(tf.interpolate(T0, T1, 1.0), T1, atol=1e-7)
    _, dr_half = tf.pose_error(T0, tf.interpolate(T0, T1, 0.5))
    assert np.isclose(dr_half, dr / 2, atol=1e-6)


@pytest.mark.parametrize(
    ("T", "fragment"),
    [
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "NaN"),
        (np.diag([1.0, 1.0, 1.0, 2.0]), "last row"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "reflection"),
    ],
)
def test_validate_T_errors(T, fragment):
    with pytest.raises(ValueError, match=fragment):
        tf.validate_T(T, "T_flange_camera")
    assert not tf.is_rigid(T)


def test_validate_T_last_row_tolerance_is_allclose():
    """The last-row check keeps np.allclose's semantics: atol on the zeros, atol + 1e-5 on the one."""
    T = np.eye(4)
    T[3, 3] = 1.0 + 5e-6
    assert tf.is_rigid(T)
    T[3, 3] = 1.0 + 2e-5
    assert not tf.is_rigid(T)
    T = np.eye(4)
    T[3, 0] = 5e-7
    assert tf.is_rigid(T) and not tf.is_rigid(T, tol=1e-7)


def test_orthonormalize_and_bad_quaternion():
    R = tf.R_from_euler_paper(0.1, 0.2, 0.3) + 1e-4
    Rn = tf.orthonormalize(R)
    assert tf.is_rigid(tf.make_T(Rn, [0, 0, 0]))
    with pytest.raises(ValueError, match="norm"):
        tf.R_from_quat_xyzw([0, 0, 0, 0])
