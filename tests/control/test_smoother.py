"""1 kHz smoother: limits on EVERY sample for random target sequences, tracking, stop/hold/resume, guard."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control.smoother import JointSmoother, SmootherMode, check_stream

DT = 1e-3


def _run(sm: JointSmoother, n: int, q=None) -> np.ndarray:
    return np.array([sm.update(q) for _ in range(n)])


def _assert_invariant(sm: JointSmoother) -> None:
    """The construction's invariant: the velocity reached if q̈ ramped to 0 now is within the limit."""
    v, a = sm.velocity, sm.acceleration
    J, V = sm.limits.dddq_max, sm.limits.dq_max
    assert np.all(np.abs(v + a * np.abs(a) / (2 * J)) <= V * (1 + 1e-9))


# One event = (kind, target as a fraction of dq_max, samples to hold it).
_event = st.tuples(
    st.sampled_from(["target", "target", "target", "flip", "stop", "resume"]),
    st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=7, max_size=7),
    st.integers(1, 250),
)


@settings(max_examples=30, deadline=None)
@given(
    events=st.lists(_event, min_size=1, max_size=12),
    safety=st.sampled_from([1.0, 0.5, 0.2]),
    sync=st.sampled_from(["time", "phase", "none"]),
    guard=st.booleans(),
)
def test_every_sample_within_limits_for_random_target_sequences(events, safety, sync, guard):
    margin = 0.01
    q0 = PANDA_Q_READY if guard else None
    sm = JointSmoother(PANDA_LIMITS, DT, safety, synchronization=sync, position_margin=margin, q0=q0)
    samples = []
    last = np.zeros(7)
    for kind, frac, hold in events:
        if kind == "stop":
            sm.stop("test")
        elif kind == "resume":
            sm.resume()
        else:
            target = np.array(frac) * PANDA_LIMITS.dq_max
            if kind == "flip":  # full reversal of the previous target
                target = -last if np.any(last) else -target
            sm.set_target(target)
            last = target
        for _ in range(hold):
            samples.append(sm.update())
            _assert_invariant(sm)
    violations = check_stream(np.array(samples), sm.limits, DT)
    assert violations == [], violations[:3]
    # and with the unscaled Panda limits a fortiori
    assert check_stream(np.array(samples), PANDA_LIMITS, DT) == []
    if guard:  # the integrated command never passes the guard margin
        q = PANDA_Q_READY + DT * np.cumsum(samples, axis=0)
        assert np.all(q <= PANDA_LIMITS.q_max - margin + 1e-6)
        assert np.all(q >= PANDA_LIMITS.q_min + margin - 1e-6)


@pytest.mark.parametrize("sync", ["time", "none"])
def test_reaches_the_target(sync):
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, synchronization=sync)
    target = np.array([0.3, -0.5, 0.2, 0.8, -0.1, 0.0, 1.0])
    sm.set_target(target)
    out = _run(sm, 500)
    np.testing.assert_allclose(out[-1], target, atol=1e-9)
    assert check_stream(out, sm.limits, DT) == []
    if sync == "time":  # synchronised: every joint arrives at the same sample
        arrive = [int(np.argmax(np.abs(out[:, j] - target[j]) < 1e-9)) for j in range(7) if target[j] != 0]
        assert max(arrive) - min(arrive) <= 1


def test_target_above_limit_is_scaled_keeping_direction():
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5)
    target = np.array([4.0, -2.0, 1.0, 0.5, 0.0, 0.0, 3.0])
    k = sm.set_target(target)
    V = sm.limits.dq_max
    assert k < 1 and np.max(np.abs(k * target) / V) == pytest.approx(1.0, rel=1e-5)
    out = _run(sm, 1000)
    np.testing.assert_allclose(out[-1], k * target, atol=1e-9)
    assert np.all(np.abs(out) <= V)
    assert check_stream(out, sm.limits, DT) == []


@pytest.mark.parametrize("stopped_value", [0.0, 1e-6])
def test_stop_decelerates_to_zero_holds_and_resumes(stopped_value):
    sm = JointSmoother(PANDA_LIMITS, DT, 1.0, stopped_value=stopped_value)
    full = PANDA_LIMITS.dq_max * np.array([1, -1, 1, -1, 1, -1, 1])
    sm.set_target(full)
    cruise = _run(sm, 400)
    sm.stop("stale frame")
    assert sm.mode is SmootherMode.STOPPING and sm.stop_reason == "stale frame"
    braking = _run(sm, 400)
    assert sm.mode is SmootherMode.STOPPED
    n_brake = int(np.argmax(np.all(braking == 0.0, axis=1)))
    # time-optimal stop from full speed: v/a + a/j per joint (the slowest sets the stop)
    A, J = PANDA_LIMITS.ddq_max, PANDA_LIMITS.dddq_max
    t_opt = np.max(PANDA_LIMITS.dq_max / A + A / J)
    assert n_brake * DT == pytest.approx(t_opt, abs=2 * DT)
    sm.set_target(full)  # a target while stopped is kept but not applied
    held = _run(sm, 50)
    assert np.all(held == stopped_value)
    sm.resume()
    moving = _run(sm, 400)
    np.testing.assert_allclose(moving[-1], full * (1 - 1e-6), rtol=1e-9)
    stream = np.vstack([cruise, braking, held, moving])
    assert check_stream(stream, sm.limits, DT) == []


def test_resume_in_the_middle_of_a_stop_is_smooth():
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5)
    sm.set_target(np.full(7, 1.0))
    a = _run(sm, 300)
    sm.stop()
    b = _run(sm, 30)
    sm.resume()
    c = _run(sm, 300)
    assert check_stream(np.vstack([a, b, c]), sm.limits, DT) == []
    np.testing.assert_allclose(c[-1], np.full(7, 1.0), rtol=1e-5)


def test_check_stream_detects_violations():
    L = PANDA_LIMITS
    step = np.zeros((5, 7))
    step[2:, 0] = 0.1  # a 0.1 rad/s step: 100 rad/s² over 1 ms
    kinds = {v.kind for v in check_stream(step, L, DT)}
    assert {"acceleration", "jerk"} <= kinds
    assert check_stream(np.full((3, 7), 3.0), L, DT, v0=np.full(7, 3.0))[0].kind == "velocity"
    ramp = np.outer(np.arange(1, 20) * 7e-3, np.ones(7))  # 7 rad/s² from rest: a jerk spike only
    assert {v.kind for v in check_stream(ramp, L, DT)} == {"jerk"}
    nan = np.zeros((2, 7))
    nan[1, 3] = np.nan
    assert check_stream(nan, L, DT)[0].kind == "non_finite"
    drift = np.full((2000, 7), 2.0)
    kinds = {v.kind for v in check_stream(drift, L, DT, v0=np.full(7, 2.0), q0=PANDA_Q_READY)}
    assert kinds == {"position"}


@pytest.mark.parametrize("use_measured", [False, True])
def test_position_guard_never_crosses_the_margin(use_measured):
    margin = 0.02
    sm = JointSmoother(PANDA_LIMITS, DT, 1.0, position_margin=margin, q0=PANDA_Q_READY)
    sm.set_target(PANDA_LIMITS.dq_max * np.array([1, -1, 1, 1, 1, 1, 1]))
    q = PANDA_Q_READY.copy()
    out = []
    for _ in range(3000):
        v = sm.update(q if use_measured else None)
        q = q + v * DT  # the robot integrates the command
        out.append(v)
    out = np.array(out)
    assert check_stream(out, sm.limits, DT) == []
    hi, lo = PANDA_LIMITS.q_max - margin, PANDA_LIMITS.q_min + margin
    tol = 1e-6  # rectangle-rule integration here vs ruckig's exact one
    assert np.all(q <= hi + tol) and np.all(q >= lo - tol)
    assert np.all(np.abs(out[-1]) < 1e-9)  # every joint parked at its guard
    assert np.all(np.minimum(hi - q, q - lo) < 1e-3)


def test_bad_inputs_are_rejected_and_keep_the_previous_target():
    sm = JointSmoother(PANDA_LIMITS)
    sm.set_target(np.full(7, 0.1))
    with pytest.raises(ValueError):
        sm.set_target(np.array([np.nan] * 7))
    with pytest.raises(ValueError):
        sm.set_target(np.zeros(6))
    np.testing.assert_allclose(sm.target, 0.1)
    with pytest.raises(ValueError):
        sm.update(np.full(7, np.inf))
    with pytest.raises(ValueError):
        JointSmoother(PANDA_LIMITS, dt=0.0)
    with pytest.raises(ValueError):
        JointSmoother(PANDA_LIMITS, safety_factor=1.5)
    with pytest.raises(ValueError):
        JointSmoother(PANDA_LIMITS, synchronization="bogus")
