"""Joint mapping: twist realised, caps keep direction, DLS bounded at a singularity, limits never crossed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.transforms import R_from_euler_paper, adjoint, compose, invert, log6, make_T
from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control.joint_mapping import JointMapper, JointMappingParams, dls
from servo_app.control.kinematics import PandaKinematics

X = make_T(R_from_euler_paper(0.05, -0.03, np.pi / 2), [0.05, -0.03, 0.06])  # T_flange_camera
#: rank-deficient configuration inside the limits (found by minimising σ_min over q4)
Q_SINGULAR = np.array([0.0, 0.2, 0.0, -0.46700242143, 0.0, 0.5, 0.0])


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


@pytest.fixture(scope="module")
def mapper(kin) -> JointMapper:
    return JointMapper(kin, X)


def _q_near_ready(rng):
    return PANDA_Q_READY + rng.uniform(-0.3, 0.3, 7)


def test_joint_velocities_realise_the_camera_twist(kin, mapper):
    rng = np.random.default_rng(0)
    Ad_inv = adjoint(invert(X))
    for _ in range(20):
        q = _q_near_ready(rng)
        v_c = np.concatenate([rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.2, 0.2, 3)])
        cmd = mapper.map(v_c, q)
        assert cmd.report.limited == ()
        J = kin.jacobian(q)
        np.testing.assert_allclose(J @ cmd.dq, cmd.V_flange, atol=1e-9)
        np.testing.assert_allclose(Ad_inv @ J @ cmd.dq, v_c, atol=1e-9)
        # independent check through FK: the camera frame really moves with twist v_c
        h = 1e-6
        T_b_c0 = compose(kin.fk(q), X)
        T_b_c1 = compose(kin.fk(q + cmd.dq * h), X)
        np.testing.assert_allclose(log6(invert(T_b_c0) @ T_b_c1) / h, v_c, atol=1e-5)


def test_cartesian_caps_keep_the_direction(kin, mapper):
    rng = np.random.default_rng(1)
    for _ in range(10):
        v_c = rng.normal(size=6) * np.array([1, 1, 1, 3, 3, 3])
        cmd = mapper.map(v_c, PANDA_Q_READY)
        achieved = adjoint(invert(X)) @ kin.jacobian(PANDA_Q_READY) @ cmd.dq
        k = cmd.report.cartesian_scale
        assert k < 1.0 and "cartesian_cap" in cmd.report.limited
        np.testing.assert_allclose(achieved, k * v_c, atol=1e-9)  # same direction, scaled
        nv, nw = np.linalg.norm(achieved[:3]), np.linalg.norm(achieved[3:])
        assert nv <= 0.25 + 1e-9 and nw <= 0.5 + 1e-9
        assert max(nv / 0.25, nw / 0.5) == pytest.approx(1.0)  # one of the two caps is active


def test_dls_bound():
    rng = np.random.default_rng(2)
    for _ in range(20):
        J = rng.normal(size=(6, 7))
        J[:, 0] = J[:, 1]  # make it rank deficient
        J[:, 2] = J[:, 3]
        J[:, 4] = 2 * J[:, 5]
        V = rng.normal(size=6)
        mu = 0.05
        assert np.linalg.norm(dls(J, V, mu)) <= np.linalg.norm(V) / (2 * mu) + 1e-9


def test_dls_bounded_at_a_singularity(kin, mapper):
    J = kin.jacobian(Q_SINGULAR)
    assert np.linalg.svd(J, compute_uv=False)[-1] < 1e-6  # precondition: singular
    rng = np.random.default_rng(3)
    for _ in range(10):
        v_c = rng.normal(size=6) * 0.05
        cmd = mapper.map(v_c, Q_SINGULAR)
        assert cmd.report.damping == pytest.approx(mapper.params.dls_damping, rel=0.01)
        assert np.all(np.isfinite(cmd.dq))
        assert np.all(np.abs(cmd.dq) <= mapper.dq_max + 1e-12)
        assert np.linalg.norm(cmd.dq) < 0.5 * np.linalg.norm(np.linalg.pinv(J, rcond=1e-15) @ cmd.V_flange)
    # continuity: approaching the singularity the command stays bounded
    v_c = np.array([0.05, 0.0, 0.02, 0.0, 0.1, 0.0])
    e4 = np.eye(7)[3]
    norms = [np.linalg.norm(mapper.map(v_c, Q_SINGULAR + d * e4).dq) for d in (0.1, 0.01, 1e-4, 0)]
    assert max(norms) < 3 * np.linalg.norm(mapper.map(v_c, PANDA_Q_READY).dq) + 1.0


def test_limits_never_crossed_while_pushing_into_a_limit(kin):
    params = JointMappingParams(joint_margin_rad=0.05, limit_horizon_s=0.1)
    mapper = JointMapper(kin, X, params=params)
    q = PANDA_Q_READY.copy()
    dt = 1 / 30  # vision-rate integration, <= horizon
    lo, hi = PANDA_LIMITS.q_min + 0.05, PANDA_LIMITS.q_max - 0.05
    v_push = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # keep spinning about the optical axis
    first_clamp = None
    for k in range(600):
        cmd = mapper.map(v_push, q)
        lower, upper = mapper.bounds(q)
        assert np.all(cmd.dq <= upper + 1e-12) and np.all(cmd.dq >= lower - 1e-12)
        if first_clamp is None and cmd.report.clamped_joints:
            first_clamp = (k, cmd.report.clamped_joints, cmd.report.twist_residual)
        q = q + cmd.dq * dt
        assert np.all(q <= hi + 1e-12) and np.all(q >= lo - 1e-12)
    assert first_clamp is not None  # the push did reach limits
    _, joints, residual = first_clamp
    assert joints == (6,)  # joint 7 first: the spin is mostly its job
    assert hi[6] - q[6] < 1e-6  # it was driven onto the margin, approaching it asymptotically
    assert residual < 0.01 * 0.5  # redundancy: the other joints still realise the twist


def test_beyond_margin_only_motion_away_is_allowed(kin, mapper):
    q = PANDA_Q_READY.copy()
    q[3] = PANDA_LIMITS.q_max[3] - 0.01  # inside the 0.05 margin
    lower, upper = mapper.bounds(q)
    assert upper[3] == 0.0 and lower[3] < 0.0


@settings(max_examples=40, deadline=None)
@given(
    q_frac=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
    v=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
)
def test_bounds_hold_for_any_q_and_twist(q_frac, v):
    mapper = _MAPPER
    q = PANDA_LIMITS.q_min + np.array(q_frac) * (PANDA_LIMITS.q_max - PANDA_LIMITS.q_min)
    cmd = mapper.map(np.array(v), q)
    lower, upper = mapper.bounds(q)
    assert np.all(cmd.dq <= upper + 1e-12) and np.all(cmd.dq >= lower - 1e-12)
    assert np.all(np.isfinite(cmd.dq))


_MAPPER = JointMapper(PandaKinematics(), X)


def test_bad_inputs(mapper):
    with pytest.raises(ValueError):
        mapper.map(np.full(6, np.nan), PANDA_Q_READY)
    with pytest.raises(ValueError):
        mapper.map(np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError):
        JointMapper(mapper.kin, np.eye(3))
