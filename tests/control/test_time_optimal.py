"""Time-optimal bound (ruckig position interface)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control.time_optimal import time_optimal, time_optimal_duration


def test_single_joint_long_move_matches_the_closed_form():
    L = PANDA_LIMITS
    d = 2.0
    goal = PANDA_Q_READY.copy()
    goal[0] += d
    res = time_optimal(PANDA_Q_READY, goal, L)
    V, A, J = L.dq_max[0], L.ddq_max[0], L.dddq_max[0]
    # cruise at V, accelerate with trapezoidal acceleration: T = d/V + V/A + A/J
    assert res.duration == pytest.approx(d / V + V / A + A / J, rel=1e-6)
    assert res.limiting_joint == 0


def test_multi_joint_duration_is_the_slowest_joint_and_scales_with_limits():
    goal = PANDA_Q_READY + np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.2, 0.6])
    full = time_optimal(PANDA_Q_READY, goal, PANDA_LIMITS)
    assert full.duration == pytest.approx(full.independent_durations.max(), rel=1e-9)
    half = time_optimal_duration(PANDA_Q_READY, goal, PANDA_LIMITS.scaled(0.5))
    assert half > full.duration
    assert time_optimal_duration(PANDA_Q_READY, PANDA_Q_READY, PANDA_LIMITS) == 0.0


def test_bad_input():
    with pytest.raises(ValueError):
        time_optimal(np.zeros(6), np.zeros(7), PANDA_LIMITS)
    with pytest.raises(ValueError):
        time_optimal(np.zeros(7), np.full(7, np.nan), PANDA_LIMITS)
