"""MockRobot: integration, limit checks and records, error/recover, faults, ruckig stop."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from drivers import registry
from drivers.errors import DeviceNotOpen, LimitViolation, NotActive, RobotError
from drivers.mock.robot import (
    ACCELERATION_DISCONTINUITY,
    POSITION_LIMITS,
    VELOCITY_DISCONTINUITY,
    MockRobot,
    MockRobotParams,
)
from drivers.robot import Robot
from drivers.types import PANDA_JOINT_NAMES, PANDA_LIMITS, PANDA_Q_READY

DT = 1e-3


def robot(**kw) -> MockRobot:
    return MockRobot(MockRobotParams(**kw))


def ramp(r: MockRobot, target: np.ndarray, scale: float = 0.5) -> int:
    """Drive to joint velocity ``target`` with a jerk-limited ruckig profile; returns samples sent."""
    n = r.n_joints
    otg, inp, out = Ruckig(n, DT), InputParameter(n), OutputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = r.state().q.tolist()
    inp.current_velocity = r.state().dq.tolist()
    inp.current_acceleration = [0.0] * n
    inp.target_velocity = list(target)
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = r.limits.dq_max.tolist()
    inp.max_acceleration = (r.limits.ddq_max * scale).tolist()
    inp.max_jerk = (r.limits.dddq_max * scale).tolist()
    k = 0
    while True:
        res = otg.update(inp, out)
        r.command_velocity(np.asarray(out.new_velocity))
        out.pass_to_input(inp)
        k += 1
        if res == Result.Finished:
            return k


V = np.array([0.5, -0.3, 0.2, 0.4, -0.5, 0.6, 0.8])


def test_lifecycle_open_is_readable_but_only_active_moves() -> None:
    with robot() as r:
        q0 = r.state().q.copy()
        assert r.is_open and not r.is_active
        with pytest.raises(NotActive, match="activate"):
            r.command_velocity(np.zeros(7))
        assert r.commands_executed == 0
        r.activate()
        r.activate()  # idempotent
        ramp(r, V)
        assert r.is_active and np.any(r.state().dq != 0)
        r.deactivate()  # a jerk-limited stop, then commands are refused again
        assert not r.is_active and np.all(r.state().dq == 0) and not np.allclose(r.state().q, q0)
        n = r.commands_executed
        with pytest.raises(NotActive):
            r.command_velocity(np.zeros(7))
        assert r.commands_executed == n
        r.deactivate()  # idempotent
        r.activate()
        ramp(r, V)
    h = r.history()
    assert not r.is_active and not r.is_open  # close() deactivated (stopped) first
    assert h.kind[-1] == "stop" and np.all(h.dq[-1] == 0)
    assert np.all(np.abs(h.dddq) <= PANDA_LIMITS.dddq_max * (1 + 1e-6))


def test_activate_refuses_an_arm_in_error() -> None:
    with robot(faults={"errors": [{"at_command": 0}]}) as r:
        r.activate()
        with pytest.raises(RobotError):
            r.command_velocity(np.zeros(7))
        r.deactivate()
        with pytest.raises(RobotError, match="recover"):
            r.activate()
        r.recover()
        r.activate()
        r.command_velocity(np.zeros(7))


def test_defaults_are_the_panda() -> None:
    assert registry.resolve("robot", "mock") is MockRobot and issubclass(MockRobot, Robot)
    with robot() as r:
        r.activate()
        assert r.joint_names == PANDA_JOINT_NAMES and r.n_joints == 7 and r.control_period == DT
        for name in ("q_min", "q_max", "dq_max", "ddq_max", "dddq_max"):
            assert np.array_equal(getattr(r.limits, name), getattr(PANDA_LIMITS, name))
        s = r.state()
        assert np.allclose(s.q, PANDA_Q_READY) and not s.dq.any() and s.t == 0.0 and s.error is None
        assert r.info().backend == "mock" and r.error() is None
    assert MockRobot.find()[0].serial == "mock-robot-0"
    with pytest.raises(DeviceNotOpen):
        r.command_velocity(np.zeros(7))


def test_integrates_velocity_and_keeps_history() -> None:
    with robot() as r:
        r.activate()
        k = ramp(r, V)
        for _ in range(20):
            r.command_velocity(V)
        h = r.history()
        s = r.state()
    assert len(h) == 1 + k + 20 and h.kind[0] == "initial" and set(h.kind[1:]) == {"command"}
    assert h.q.shape == (len(h), 7) and h.dq.shape == (len(h), 7)
    assert np.allclose(h.q[-1], PANDA_Q_READY + DT * h.dq[1:].sum(axis=0), atol=1e-12)
    assert np.allclose(np.diff(h.t), DT) and s.t == pytest.approx((k + 20) * DT)
    assert np.array_equal(s.q, h.q[-1]) and np.allclose(s.dq, V)
    assert r.commands_executed == k + 20 and r.violations == []


def test_shape_and_velocity_limit_are_refused_and_recorded() -> None:
    with robot() as r:
        r.activate()
        with pytest.raises(ValueError, match="shape"):
            r.command_velocity(np.zeros(6))
        dq = np.zeros(7)
        dq[4] = 3.0
        with pytest.raises(LimitViolation, match="panda_joint5"):
            r.command_velocity(dq)
        assert r.error() == "joint_velocity_violation"
        (v,) = r.violations
        assert (v.name, v.joint, v.value, v.limit, v.raised) == (
            "joint_velocity_violation",
            4,
            3.0,
            2.61,
            True,
        )
        with pytest.raises(RobotError, match="recover"):
            r.command_velocity(np.zeros(7))
        r.recover()
        r.command_velocity(np.zeros(7))
        dq[4] = np.nan
        with pytest.raises(LimitViolation):
            r.command_velocity(dq)
        assert r.error() == "non_finite_command" and r.violations[-1].name == "non_finite_command"
        assert len(r.history()) == 1 + 1 + 1, "refused samples are not executed"


def test_velocity_discontinuity_raises_and_does_not_move() -> None:
    with robot() as r:
        r.activate()
        q0 = r.state().q
        with pytest.raises(LimitViolation, match=VELOCITY_DISCONTINUITY):
            r.command_velocity(np.full(7, 0.1))  # 0.1 rad/s in 1 ms = 100 rad/s^2
        assert r.error() == VELOCITY_DISCONTINUITY and np.array_equal(r.state().q, q0)
        names = {v.name for v in r.violations}
        assert names == {VELOCITY_DISCONTINUITY, ACCELERATION_DISCONTINUITY}


def test_acceleration_discontinuity_alone() -> None:
    with robot() as r:
        r.activate()
        dq = np.zeros(7)
        dq[0] = 0.01  # 10 rad/s^2 < 15, but 1e4 rad/s^3 > 7500
        with pytest.raises(LimitViolation, match=ACCELERATION_DISCONTINUITY):
            r.command_velocity(dq)
        (v,) = r.violations
        assert v.name == ACCELERATION_DISCONTINUITY and v.joint == 0 and v.value == pytest.approx(1e4)


def test_record_mode_executes_and_records() -> None:
    with robot(discontinuity="record") as r:
        r.activate()
        r.command_velocity(np.full(7, 0.1))
        r.command_velocity(np.zeros(7))
        assert r.error() is None and len(r.history()) == 3
        assert all(not v.raised for v in r.violations)
        assert [v.k for v in r.violations if v.name == VELOCITY_DISCONTINUITY] == [1, 2]


def test_position_limit_stops_at_the_limit() -> None:
    q0 = np.array(PANDA_Q_READY)
    q0[0] = PANDA_LIMITS.q_max[0] - 0.01
    with robot(q0=tuple(q0)) as r:
        r.activate()
        target = np.zeros(7)
        target[0] = 0.5
        with pytest.raises(LimitViolation, match=POSITION_LIMITS):
            ramp(r, target)
        s = r.state()
        assert s.q[0] == PANDA_LIMITS.q_max[0] and s.error == POSITION_LIMITS and not s.dq.any()
        assert np.all(r.history().q[:, 0] <= PANDA_LIMITS.q_max[0])
        assert r.violations[-1].name == POSITION_LIMITS and r.history().kind[-1] == "reflex"
        r.recover()
        ramp(r, -target)  # moving away works again
        assert r.state().q[0] < PANDA_LIMITS.q_max[0] and r.error() is None


def test_injected_error_at_command_count() -> None:
    with robot(faults={"errors": [{"at_command": 5}]}) as r:
        r.activate()
        for _ in range(5):
            r.command_velocity(np.zeros(7))
        with pytest.raises(RobotError, match="communication_constraints_violation"):
            r.command_velocity(np.zeros(7))
        assert r.error() == "communication_constraints_violation"
        assert r.state().error == "communication_constraints_violation"
        r.recover()
        r.command_velocity(np.zeros(7))
        assert r.error() is None and r.commands_executed == 6
        assert r.error_log == [(pytest.approx(0.005), "communication_constraints_violation")]


def test_injected_error_at_time_and_at_runtime() -> None:
    with robot(faults={"errors": [{"name": "cartesian_reflex", "at_time": 0.010}]}) as r:
        r.activate()
        for _ in range(10):
            r.command_velocity(np.zeros(7))
        assert r.error() == "cartesian_reflex"
        with pytest.raises(RobotError):
            r.command_velocity(np.zeros(7))
        r.recover()
        r.faults.inject_error("joint_reflex")
        with pytest.raises(RobotError, match="joint_reflex"):
            r.command_velocity(np.zeros(7))


def test_error_while_moving_stops_the_arm() -> None:
    with robot() as r:
        r.activate()
        ramp(r, V)
        r.faults.inject_error()
        assert r.error() is not None
        assert not r.state().dq.any() and r.history().kind[-1] == "reflex"
        r.stop()  # no-op in error state
        r.recover()
        s = r.state()
        assert r.error() is None and not s.dq.any()


@pytest.mark.parametrize("scale", [0.9, 0.5])
def test_stop_is_jerk_limited_sample_by_sample(scale: float) -> None:
    with robot(stop_scale=scale) as r:
        r.activate()
        ramp(r, V, scale=0.5)
        for _ in range(10):
            r.command_velocity(V)
        t0 = r.state().t
        r.stop()
        h = r.history()
        s = r.state()
    assert not s.dq.any() and r.violations == [] and s.t > t0
    stop = np.nonzero(h.kind == "stop")[0]
    assert len(stop) > 10
    first = stop[0]
    ddq = h.ddq[first - 1 :]  # accelerations of every stop sample (incl. the first)
    dddq = h.dddq[first - 2 :]
    assert np.all(np.abs(ddq) <= scale * PANDA_LIMITS.ddq_max * (1 + 1e-9))
    assert np.all(np.abs(dddq) <= scale * PANDA_LIMITS.dddq_max * (1 + 1e-9))
    usage = np.max(np.abs(ddq).max(axis=0) / PANDA_LIMITS.ddq_max)
    assert usage >= 0.9 * scale, "the stop is time-optimal: the slowest joint reaches its limit"
    # duration is about the time-optimal one of the slowest joint
    t_stop = len(stop) * DT
    a = scale * PANDA_LIMITS.ddq_max
    assert t_stop >= np.max(np.abs(V) / a)


def test_stop_at_rest_is_a_no_op() -> None:
    with robot() as r:
        r.activate()
        r.stop()
        assert len(r.history()) == 1 and r.state().t == 0.0


def test_determinism() -> None:
    def run() -> tuple[np.ndarray, np.ndarray]:
        with robot() as r:
            r.activate()
            ramp(r, V)
            r.stop()
            h = r.history()
            return h.q, h.t

    (q1, t1), (q2, t2) = run(), run()
    assert np.array_equal(q1, q2) and np.array_equal(t1, t2)


def test_wall_clock_stamps() -> None:
    with robot(clock="wall") as r:
        r.activate()
        t0 = r.state().t
        r.command_velocity(np.zeros(7))
        assert r.state().t >= t0 and r.history().t[-1] >= t0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"q0": (0.0,) * 6}, "q0 has 6 entries"),
        ({"q0": (3.5, *PANDA_Q_READY[1:])}, "outside the position limits"),
        ({"dq_max": (0.0,) * 7}, "dq_max must be > 0"),
        ({"control_period": 0}, "greater than 0"),
        ({"discontinuity": "ignore"}, "raise"),
        ({"stop_scale": 1.5}, "less than or equal"),
        ({"faults": {"errors": [{"name": "x"}]}}, "exactly one"),
    ],
)
def test_invalid_params(kw: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        MockRobotParams(**kw)


def test_close_finishes_a_stop_cut_short_by_an_interrupt(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C during deactivate() cuts the stop; close() still decelerates the arm to rest."""
    r = robot()
    r.open()
    r.activate()
    ramp(r, V, scale=0.5)
    for _ in range(10):
        r.command_velocity(V)
    real_step, stops = r._step, [0]

    def step(dq: np.ndarray, kind: str) -> None:
        if kind == "stop":
            stops[0] += 1
            if stops[0] == 20:
                raise KeyboardInterrupt
        real_step(dq, kind)

    monkeypatch.setattr(r, "_step", step)
    with pytest.raises(KeyboardInterrupt):
        r.deactivate()
    assert not r.is_active and np.any(r.state().dq != 0), "the stop was not cut short"
    r.close()
    h = r.history()
    stop = np.nonzero(h.kind == "stop")[0]
    assert len(stop) > 30 and np.array_equal(h.dq[-1], np.zeros(7)) and h.kind[-1] == "stop"
    first = stop[0]
    assert np.all(np.abs(h.ddq[first - 1 :]) <= 0.9 * PANDA_LIMITS.ddq_max * (1 + 1e-9))
    assert np.all(np.abs(h.dddq[first - 2 :]) <= 0.9 * PANDA_LIMITS.dddq_max * (1 + 1e-6))
    assert r.violations == []


@pytest.mark.parametrize(
    ("key", "joint", "panda"), [("dq_max", 4, 2.61), ("ddq_max", 1, 7.5), ("dddq_max", 6, 1e4)]
)
def test_limits_above_the_pandas_are_refused_naming_the_key(key: str, joint: int, panda: float) -> None:
    values = list(getattr(PANDA_LIMITS, key))
    values[joint] = panda * 1.01
    with pytest.raises(ValidationError) as info:
        MockRobotParams(**{key: tuple(values)})
    (err,) = info.value.errors()
    assert err["loc"] == (key,)
    assert f"{key}[{joint}] (panda_joint{joint + 1})" in err["msg"] and f"Panda's {panda:g}" in err["msg"]
    assert "\n" not in err["msg"]
    values[joint] = panda  # at the Panda's limit, and below it, is fine
    assert getattr(MockRobotParams(**{key: tuple(values)}), key)[joint] == panda


def test_limits_of_an_arm_with_other_joints_are_capped_by_the_pandas_largest() -> None:
    two = {"joint_names": ("a", "b"), "q_min": (-1.0, -1.0), "q_max": (1.0, 1.0), "q0": (0.0, 0.0)}
    ok = MockRobotParams(**two, dq_max=(2.61, 1.0), ddq_max=(20.0, 1.0), dddq_max=(1e4, 1.0))
    assert ok.dq_max == (2.61, 1.0)
    with pytest.raises(
        ValidationError, match=r"dddq_max\[1\] \(b\) = 5e\+08 rad/s\^3 is above the Panda's 10000"
    ):
        MockRobotParams(**two, dq_max=(1.0, 1.0), ddq_max=(1.0, 1.0), dddq_max=(1.0, 5e8))
