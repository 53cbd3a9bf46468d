"""Joint margins hold in closed loop: mapper + smoother at 1 kHz from starts near the limits.

The mapper and the smoother are built exactly as a run builds them
(``build_mapper`` / ``build_smoother`` on the mock config), the arm integrates
the 1 ms command samples (``q += dq·dt``), and every sample's distance (rad) to
each joint's position limit must stay at least ``servo.mapping.joint_margin_rad``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drivers.transforms import make_T
from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control import PandaKinematics, check_stream
from servo_app.control.joint_mapping import BrakingSpeed, JointMapper, braking_speed
from servo_app.loop.wiring import build_mapper, build_smoother
from tests.fakes.configs import mock_config

DT = 1e-3  # s
SEGMENT_TICKS = 500  # each random camera twist is held for 0.5 s
X = make_T(np.diag([1.0, -1.0, -1.0]), [0.05, 0.0, 0.05])  # T_flange_camera, m
CFG = mock_config()
MARGIN = CFG.servo.mapping.joint_margin_rad
KIN = PandaKinematics()
#: 6 values in [-1, 1] scaled to a camera twist beyond the caps: m/s (v), rad/s (ω)
TWIST_SCALE = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])

unit = st.floats(-1.0, 1.0, allow_nan=False)
twists = st.lists(st.lists(unit, min_size=6, max_size=6), min_size=2, max_size=6)


def start_near_limit(offsets: list[float], joint: int, upper: bool, distance: float) -> np.ndarray:
    """Ready pose + ``offsets`` (rad), joint ``joint`` ``distance`` (rad) outside its margin."""
    q = PANDA_Q_READY + np.array(offsets)
    lo, hi = PANDA_LIMITS.q_min + MARGIN, PANDA_LIMITS.q_max - MARGIN
    q = np.clip(q, lo, hi)
    q[joint] = hi[joint] - distance if upper else lo[joint] + distance
    return q


def drive(q0: np.ndarray, segments: list[list[float]]) -> tuple[np.ndarray, np.ndarray, object]:
    """Run the twists at 1 kHz; (minimum distance to the limits per joint (rad), samples, smoother)."""
    mapper = build_mapper(CFG, KIN, PANDA_LIMITS, X)
    smoother = build_smoother(CFG, PANDA_LIMITS, q0)
    q = q0.copy()
    d_min = np.full(7, np.inf)
    samples = []
    for v in segments:
        v_c = np.array(v) * TWIST_SCALE
        for _ in range(SEGMENT_TICKS):
            smoother.set_target(mapper.map(v_c, q).dq)
            dq = smoother.update(q)
            samples.append(dq)
            q = q + dq * DT
            d_min = np.minimum(d_min, np.minimum(q - PANDA_LIMITS.q_min, PANDA_LIMITS.q_max - q))
    return d_min, np.array(samples), smoother


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    offsets=st.lists(st.floats(-0.4, 0.4), min_size=7, max_size=7),
    joint=st.integers(0, 6),
    upper=st.booleans(),
    distance=st.floats(0.0, 0.3),
    segments=twists,
)
# found by a random search: with the smoother's guard at 0.01 rad (before the fix) joint 4 braked
# late under time synchronisation and came 0.030 rad from its limit
@example(
    offsets=[-0.08, 0.349, 0.045, -0.208, 0.193, 0.14, 0.147],
    joint=4,
    upper=False,
    distance=0.067,
    segments=[
        [0.28, -0.79, 0.38, 0.27, -0.25, 0.6],
        [-0.61, -0.22, 0.6, -0.24, 0.43, 0.23],
        [0.88, 0.98, 0.45, 0.62, -0.69, 0.43],
    ],
)
def test_every_joint_stays_outside_the_margin(offsets, joint, upper, distance, segments):
    q0 = start_near_limit(offsets, joint, upper, distance)
    d_min, samples, smoother = drive(q0, segments)
    assert d_min.min() >= MARGIN - 1e-9, f"joint {int(np.argmin(d_min)) + 1} came {d_min.min():.4f} rad"
    assert check_stream(samples, smoother.limits, DT) == []


def test_pushing_into_a_limit_stops_on_the_margin_not_before():
    """A constant spin drives joint 7 onto its margin: it ends within 1 mrad of it, never inside."""
    q0 = PANDA_Q_READY.copy()
    q0[6] = PANDA_LIMITS.q_max[6] - MARGIN - 0.4
    d_min, _, _ = drive(q0, [[0, 0, 0, 0, 0, -1.0]] * 6)
    assert MARGIN - 1e-9 <= d_min[6] <= MARGIN + 1e-3


def test_braking_speed_is_the_inverse_of_the_stop_distance():
    """``braking_speed(d)`` is the speed whose jerk-limited stop (A, J) travels exactly ``d``."""
    A, J = np.full(4, 3.75), np.full(4, 1875.0)
    v = np.array([1e-3, 0.005, A[0] ** 2 / J[0], 1.0])  # both branches and their boundary, rad/s
    stop = np.where(v <= A**2 / J, v * np.sqrt(v / J), v / 2 * (v / A + A / J))
    np.testing.assert_allclose(braking_speed(stop, A, J), v, rtol=1e-9)
    assert np.all(braking_speed(np.array([-1.0, 0.0, 0, 0]), A, J) == 0.0)


def test_braking_speed_of_stacked_distances_is_row_by_row():
    """``BrakingSpeed`` (the limits' constants computed once) on a (2, n) stack of distances gives
    each row's :func:`braking_speed`, bit for bit; the mapper's bounds use it for both directions."""
    A, J = np.array([3.75, 7.5, 1.0]), np.array([1875.0, 3750.0, 10.0])
    d = np.array([[-0.1, 1e-6, 0.2], [0.0, 0.05, 1e-3]])
    both = BrakingSpeed(A, J)(d)
    for row in range(2):
        assert np.array_equal(both[row], braking_speed(d[row], A, J))
    mapper = JointMapper(PandaKinematics(), np.eye(4), limits=PANDA_LIMITS)
    q = PANDA_Q_READY.copy()
    q[3] = PANDA_LIMITS.q_max[3] - 0.06  # 1 cm of margin left towards the upper bound
    lower, upper = mapper.bounds(q)
    h = mapper.params.limit_horizon_s
    d_hi, d_lo = np.maximum(0.0, mapper.q_hi - q), np.maximum(0.0, q - mapper.q_lo)
    b_hi = braking_speed(d_hi, mapper.brake_accel, mapper.brake_jerk)
    b_lo = braking_speed(d_lo, mapper.brake_accel, mapper.brake_jerk)
    assert np.array_equal(upper, np.minimum(mapper.dq_max, np.minimum(d_hi / h, b_hi)))
    assert np.array_equal(lower, -np.minimum(mapper.dq_max, np.minimum(d_lo / h, b_lo)))
    assert 0.0 < upper[3] < mapper.dq_max[3]
