"""VelocityFollower and WireCheck on their own (no robot): the wire after the zero substitution.

Every check here recomputes the finite differences of the follower's output
with numpy (``_ratios``), independently of ``WireCheck``, so a bug in the check
cannot hide a bug in the follower.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from drivers.ruckig_velocity import Deceleration, VelocityStep
from drivers.types import PANDA_LIMITS, RobotLimits
from drivers.velocity_follower import VelocityFollower, WireCheck

DT = 1e-3
EPS = 1e-6  # the Franka backends' ZERO_VELOCITY_EPS


def _ratios(sent: np.ndarray, limits: RobotLimits) -> np.ndarray:
    """Largest |velocity|, |acceleration|, |jerk| over their limits of a stream sent from rest."""
    v = np.vstack([np.zeros(limits.n), sent])
    a = np.diff(v, axis=0) / DT
    j = np.diff(np.vstack([np.zeros(limits.n), a]), axis=0) / DT
    return np.array(
        [
            np.max(np.abs(v) / limits.dq_max),
            np.max(np.abs(a) / limits.ddq_max),
            np.max(np.abs(j) / limits.dddq_max),
        ]
    )


def _run(follower: VelocityFollower, pushes: list[np.ndarray | None]) -> np.ndarray:
    """One tick per entry (``None``: no sample that cycle), starting with libfranka's 0-cycle tick."""
    out = [follower.tick(0)]
    for dq in pushes:
        if dq is not None:
            follower.push(dq)
        out.append(follower.tick(1))
    return np.array(out)


def _stop(follower: VelocityFollower, max_cycles: int = 5000) -> np.ndarray:
    follower.request_stop()
    out = []
    for _ in range(max_cycles):
        out.append(follower.tick(1))
        if follower.finished:
            return np.array(out)
    raise AssertionError("the follower did not come to rest")


# -- the resync from rest: the case the zero substitution used to break ------------------------------


@pytest.mark.parametrize("safety_factor", [1.0, 0.5, 0.05])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_resync_from_rest_at_full_jerk_stays_within_the_limits_after_the_substitution(safety_factor, sign):
    limits = PANDA_LIMITS.scaled(safety_factor)
    f = VelocityFollower(limits, DT, timeout_s=0.02, zero_substitute=EPS)
    target = sign * 0.5 * limits.dq_max  # a step: only a resync (ruckig at full jerk) can reach it
    sent = _run(f, [None] * 30 + [target] * 600)  # the gap >= timeout_s leaves the follower at rest first
    assert f.stats().resyncs == 1 and f.stats().mode == "track"
    assert np.all(sent[1:25] == EPS)  # at rest the wire carries the substitute, not exact zeros
    assert np.array_equal(sent[-1], target)
    r = _ratios(sent, limits)
    assert r[2] <= 1.0, f"jerk on the wire {r[2]:.6f} x the limit"
    assert r[1] <= 1.0 and r[0] <= 1.0
    # ruckig restarts at the jerk limit less the room for the substitution (2 rad/s^3): the case is exercised
    assert r[2] > 0.98, "the restart did not use the jerk budget"


def test_planning_limits_leave_room_for_the_substitution():
    f = VelocityFollower(PANDA_LIMITS, DT, zero_substitute=EPS)
    v_max, a_max, j_max = f.planning_limits
    assert np.array_equal(v_max, PANDA_LIMITS.dq_max)
    assert np.all(PANDA_LIMITS.ddq_max - a_max >= EPS / DT)
    assert np.all(PANDA_LIMITS.dddq_max - j_max >= 2 * EPS / DT**2)
    assert np.all(PANDA_LIMITS.dddq_max - j_max < 2.01 * EPS / DT**2)  # and no more than that
    plain = VelocityFollower(PANDA_LIMITS, DT)  # no substitution: only the snap to rest needs room
    assert np.allclose(plain.planning_limits[2], PANDA_LIMITS.dddq_max, rtol=0, atol=5e-3)


def test_limits_too_small_for_the_substitution_are_refused():
    with pytest.raises(ValueError, match="zero_substitute"):
        VelocityFollower(PANDA_LIMITS.scaled(1e-3), DT, zero_substitute=EPS)


def test_output_substitutes_exact_zeros_until_the_motion_is_finished():
    f = VelocityFollower(PANDA_LIMITS, DT, zero_substitute=EPS)
    dq = np.array([0.0, 1e-4, 0.0, -1e-4, 0.0, 0.0, 0.0])
    sent = _run(f, [dq, dq])
    assert np.array_equal(sent[0], np.full(7, EPS))  # the 0-cycle tick at rest
    assert np.array_equal(sent[-1], np.where(dq == 0.0, EPS, dq))
    assert np.array_equal(f.velocity, dq)  # the plan itself is not substituted
    stop = _stop(f)
    assert np.array_equal(stop[-1], np.zeros(7)) and f.finished  # the last sample is exactly zero
    assert np.array_equal(f.tick(1), np.zeros(7))


def _jerk_profile(jerks: list[float]) -> np.ndarray:
    """Joint-1 velocities (rad/s) whose finite-difference jerks from rest are ``jerks`` (rad/s^3)."""
    a = np.cumsum(np.asarray(jerks) * DT)
    out = np.zeros((len(jerks), 7))
    out[:, 0] = np.cumsum(a * DT)
    return out


@pytest.mark.parametrize(("jerk_share", "forwarded"), [(0.999, True), (1.0, False)])
def test_tracking_is_decided_on_the_sample_as_sent(jerk_share, forwarded):
    """Joint 1 leaves rest at ``jerk_share`` x its jerk limit (up to its acceleration limit).

    At rest the wire carries ``EPS``, not 0: leaving it adds ``EPS / dt**2`` = 1 rad/s^3 to the second
    sample's jerk. At 0.999 x the limit that still fits and the stream is forwarded unchanged; exactly
    at the limit it would not, so the follower resyncs instead of forwarding a sample over the limit.
    """
    j = jerk_share * PANDA_LIMITS.dddq_max[0]
    stream = _jerk_profile([j, j] + [0.0] * 10 + [-j, -j] + [0.0] * 20)
    f = VelocityFollower(PANDA_LIMITS, DT, zero_substitute=EPS)
    sent = _run(f, list(stream))
    assert (f.stats().resyncs == 0) == forwarded
    if forwarded:
        assert np.array_equal(sent[1:, 0], stream[:, 0])
    assert _ratios(sent, PANDA_LIMITS)[2] <= 1.0 + 1e-6


# -- every stream a producer can send ---------------------------------------------------------------

_levels = st.lists(
    st.one_of(st.just(0.0), st.floats(-1.0, 1.0, allow_nan=False)), min_size=7, max_size=7
).map(np.array)
_event = st.tuples(
    st.sampled_from(["push", "push", "push", "gap", "jump", "burst", "missed"]),
    _levels,
    st.integers(1, 30),
)


# Shrinking a stream of hundreds of cycles takes minutes: a failure is reported as generated.
@settings(max_examples=60, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(st.sampled_from([1.0, 0.5, 0.1]), st.lists(_event, min_size=1, max_size=25))
def test_no_producer_stream_puts_the_wire_over_a_limit(safety_factor, events):
    """Steps, gaps >= the timeout, bursts (dropped samples), missed cycles, exact zeros, then stop."""
    limits = PANDA_LIMITS.scaled(safety_factor)
    f = VelocityFollower(limits, DT, timeout_s=0.02, zero_substitute=EPS)
    sent = [f.tick(0)]
    level = np.zeros(7)
    for kind, new_level, count in events:
        if kind == "jump":
            level = new_level * limits.dq_max
        for _ in range(count if kind != "missed" else 1):
            if kind == "gap":
                sent.append(f.tick(1))
                continue
            f.push(level)
            if kind == "burst":
                f.push(level)
            sent.append(f.tick(1))
    sent.extend(_stop(f))
    r = _ratios(np.array(sent), limits)
    assert np.all(r <= 1.0 + 1e-6), r
    assert np.array_equal(sent[-1], np.zeros(7))


# -- WireCheck ---------------------------------------------------------------------------------------


def test_wire_check_uses_libfranka_finite_differences_and_names_the_violation():
    limits = PANDA_LIMITS
    w = WireCheck(limits, DT, joint_names=[f"j{i}" for i in range(1, 8)])
    ok = np.zeros(7)
    ok[0] = 3e-3  # 3 rad/s^2, 3000 rad/s^3 from rest: inside joint 1's 15 / 7500
    assert w.fits(ok) and w.send(ok) is None
    # sending it again: no velocity change, so the acceleration drops from 3 rad/s^2 to 0 (-3000 rad/s^3)
    assert w.ratios(ok) == pytest.approx([3e-3 / 2.175, 0.0, 3000.0 / 7500.0])
    bad = ok.copy()
    bad[1] = 5e-3  # joint 2: 5 rad/s^2 (< 7.5) but 5000 rad/s^3 (> 3750)
    assert not w.fits(bad)
    problem = w.send(bad)
    assert problem is not None and "j2 jerk" in problem and "3750" in problem
    s = w.stats()
    assert s.samples == 2 and s.violations == 1 and s.first_violation == problem
    assert s.max_jerk_ratio == pytest.approx(5000.0 / 3750.0)
    w.reset()
    assert w.stats().samples == 0 and w.fits(ok)


def test_wire_check_takes_missed_cycles_into_account():
    w = WireCheck(PANDA_LIMITS, DT)
    w.send(np.zeros(7))
    step = np.full(7, 0.5 * PANDA_LIMITS.ddq_max.min() * 2 * DT)  # 2 cycles at half the smallest acceleration
    assert w.fits(step, cycles=2)
    assert w.ratios(step, cycles=2)[1] == pytest.approx(
        0.5 * PANDA_LIMITS.ddq_max.min() / PANDA_LIMITS.ddq_max.min()
    )
    assert w.ratios(step, cycles=1)[1] == pytest.approx(2 * w.ratios(step, cycles=2)[1])


# -- the shared stop -----------------------------------------------------------------------------------


def test_deceleration_ends_exactly_at_rest_within_its_limits():
    planner = VelocityStep(PANDA_LIMITS.dq_max, PANDA_LIMITS.ddq_max, PANDA_LIMITS.dddq_max, DT)
    v0 = np.array([1.0, -0.5, 0.3, 0.0, 2.0, -2.5, 0.1])
    a0 = np.array([5.0, 0.0, -3.0, 0.0, 10.0, -19.0, 0.0])
    decel = Deceleration(planner, v0, a0, max_duration_s=2.0)
    samples = np.array(list(decel))
    assert decel.done and np.array_equal(samples[-1], np.zeros(7))
    v = np.vstack([v0 - a0 * DT, v0, samples])  # the stop continues a motion with acceleration a0
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    assert np.all(np.abs(a[1:]) <= PANDA_LIMITS.ddq_max * (1 + 1e-9))
    assert np.all(np.abs(j) <= PANDA_LIMITS.dddq_max * (1 + 1e-6))
    assert 10 < len(samples) < 500
    assert list(Deceleration(planner, np.zeros(7), np.zeros(7))) == []  # at rest: nothing to send
    with pytest.raises(RuntimeError, match="not at rest"):
        list(Deceleration(planner, v0, a0, max_duration_s=0.01))
