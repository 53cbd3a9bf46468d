"""Panda kinematics: model reduction, FK against known geometry, Jacobians against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.panda_model import ARM_JOINTS
from drivers.transforms import invert, log6, thetau_from_R
from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control.kinematics import PandaKinematics, manipulability


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


def _random_q(rng: np.random.Generator) -> np.ndarray:
    lo, hi = PANDA_LIMITS.q_min + 0.1, PANDA_LIMITS.q_max - 0.1
    return rng.uniform(lo, hi)


def test_model_has_the_seven_arm_joints_with_panda_limits(kin):
    assert kin.nq == 7
    assert tuple(kin.model.names[1:]) == ARM_JOINTS
    np.testing.assert_allclose(kin.q_min, PANDA_LIMITS.q_min)
    np.testing.assert_allclose(kin.q_max, PANDA_LIMITS.q_max)


def test_fk_matches_panda_geometry(kin):
    # q = 0: arm straight up; flange at x = a4 + ... = 0.088, z = 0.333 + 0.316 + 0.384 - 0.107
    T0 = kin.fk(np.zeros(7))
    np.testing.assert_allclose(T0[:3, 3], [0.088, 0.0, 0.926], atol=1e-6)
    np.testing.assert_allclose(T0[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)  # flange z points down
    # ready pose: the familiar 0.307 m in front, 0.59 m high, pointing down
    T = kin.fk(PANDA_Q_READY)
    np.testing.assert_allclose(T[:3, 3], [0.3069, 0.0, 0.5903], atol=1e-3)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)


#: Step of the central differences (rad).
H_FD = 1e-6


def _jacobian_cases(kin: PandaKinematics, seed: int, frame: str):
    """(J, T, steps) at 10 random configurations q: ``kin.jacobian(q, frame)``, ``kin.fk(q)`` and,
    per joint i, (T(q + h e_i), T(q - h e_i)) for central differences with h = ``H_FD``."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        q = _random_q(rng)
        steps = [(kin.fk(q + dq), kin.fk(q - dq)) for dq in H_FD * np.eye(7)]
        yield kin.jacobian(q, frame), kin.fk(q), steps


def test_local_jacobian_matches_finite_differences_of_fk(kin):
    h = H_FD
    for J, T, steps in _jacobian_cases(kin, 1, "local"):
        J_fd = np.zeros((6, 7))
        for i, (Tp, Tm) in enumerate(steps):
            J_fd[:, i] = (log6(invert(T) @ Tp) - log6(invert(T) @ Tm)) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_world_aligned_jacobian_matches_finite_differences(kin):
    h = H_FD
    for J, T, steps in _jacobian_cases(kin, 2, "local_world_aligned"):
        for i, (Tp, Tm) in enumerate(steps):
            np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-7)
            w = (thetau_from_R(Tp[:3, :3] @ T[:3, :3].T) - thetau_from_R(Tm[:3, :3] @ T[:3, :3].T)) / (2 * h)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-7)


def test_data_reuse_and_clone_are_consistent(kin):
    q = PANDA_Q_READY
    T1 = kin.fk(q)
    kin.fk(np.zeros(7))
    np.testing.assert_allclose(kin.fk(q), T1)  # reused Data does not leak state
    kin.fk(np.zeros(7))  # fk_and_jacobian must not return the previous call's pose
    T2, J2 = kin.fk_and_jacobian(q)
    np.testing.assert_allclose(T2, T1)
    np.testing.assert_allclose(J2, kin.jacobian(q), atol=1e-12)
    other = kin.clone()
    assert other.model is kin.model and other.data is not kin.data
    np.testing.assert_allclose(other.fk(q), T1)


def test_manipulability_zero_at_singularity(kin):
    assert manipulability(kin.jacobian(np.zeros(7))) < 1e-9  # all joints aligned
    assert manipulability(kin.jacobian(PANDA_Q_READY)) > 0.05


def test_bad_q_raises(kin):
    with pytest.raises(ValueError, match="shape"):
        kin.fk(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        kin.jacobian(np.full(7, np.nan))
    with pytest.raises(ValueError):
        PandaKinematics(frame="no_such_frame")
