"""Fuzzy (Sugeno) law: memberships, symmetry, saturation, braking, closed loop, allocation, config errors."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from pydantic import ValidationError

from servo_app.control.fuzzy import Fuzzy, FuzzyParams, _Memberships
from servo_app.control.registry import LAWS
from tests.fakes.control_sim import T_CDES_OBJECT, offset_pose, run_law

T0 = offset_pose(np.array([0.08, -0.05, 0.03]), np.radians([10.0, -6.0, 20.0]))
DT = 1 / 30


def _law(**kw) -> Fuzzy:
    return Fuzzy(T_CDES_OBJECT, FuzzyParams(smooth_start_s=0.0, **kw))


def test_memberships_are_triangles_summing_to_one() -> None:
    m = _Memberships((-1.0, -0.5, 0.0, 0.5, 1.0))
    x = np.array([-1.0, -0.75, 0.0, 0.2, 0.5, 1.0])
    mu = m.evaluate(x)
    np.testing.assert_allclose(mu.sum(axis=1), 1.0)
    np.testing.assert_allclose(mu[1], [0.5, 0.5, 0, 0, 0])
    np.testing.assert_allclose(mu[3], [0, 0, 0.6, 0.4, 0])
    assert mu[0, 0] == 1.0 and mu[5, 4] == 1.0


def test_output_is_odd_saturates_and_is_proportional_near_zero() -> None:
    law = _law()
    rng = np.random.default_rng(1)
    for _ in range(20):
        e, r = rng.normal(0, 0.05, 6), rng.normal(0, 0.1, 6)
        np.testing.assert_allclose(law.evaluate(e, r).copy(), -law.evaluate(-e, -r))
    big = law.evaluate(np.full(6, 10.0), np.zeros(6)).copy()
    np.testing.assert_allclose(big, [0.15, 0.15, 0.15, 0.5, 0.5, 0.5])
    e = np.array([1e-3, 0, 0, 0, 0, 0])
    slope = law.evaluate(e, np.zeros(6))[0] / 1e-3
    assert slope == pytest.approx(law._small_signal_gain(), rel=1e-6)
    assert slope == pytest.approx(0.4 / 0.5 * 0.15 / 0.05)


def test_it_brakes_when_the_error_already_shrinks() -> None:
    law = _law()
    e = np.full(6, 0.02)
    steady = law.evaluate(e, np.zeros(6))[0]
    shrinking = law.evaluate(e, np.full(6, -0.05))[0]
    growing = law.evaluate(e, np.full(6, 0.05))[0]
    assert shrinking < steady < growing


def test_closed_loop_converges_without_overshoot() -> None:
    law = _law()
    hist = np.array([cmd.e for _, cmd in run_law(law, T0, 12.0, DT)])
    e0 = hist[0]
    assert np.linalg.norm(hist[-1][:3]) < 5e-4 and np.linalg.norm(hist[-1][3:]) < np.radians(0.5)
    overshoot = np.max(-hist * np.sign(e0), axis=0)
    assert np.all(overshoot < 0.05 * np.abs(e0) + 1e-4)


def test_evaluation_allocates_nothing_per_call() -> None:
    law = _law()
    e, r = np.full(6, 0.01), np.full(6, -0.02)
    out = law.evaluate(e, r)
    tracemalloc.start()
    try:
        law.evaluate(e, r)
        base, _ = tracemalloc.get_traced_memory()
        for _ in range(500):
            assert law.evaluate(e, r) is out  # the same buffer, rewritten
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert now - base < 1024 and peak - base < 8 * 1024  # views only, no per-call arrays kept


def test_the_law_is_registered_and_its_config_is_checked() -> None:
    assert LAWS.resolve("fuzzy") is Fuzzy
    with pytest.raises(ValidationError, match="rules: expected 5 rows"):
        FuzzyParams(rules=((0.0, 0.0, 0.0),))
    with pytest.raises(ValidationError, match="strictly increasing"):
        FuzzyParams(error_sets=(-1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValidationError, match="in \\[-1, 1\\]"):
        FuzzyParams(rules=tuple((2.0, 0.0, 0.0) for _ in range(5)))
