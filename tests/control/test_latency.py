"""LatencyGovernor: the stale limit and the gain follow the measured vision latency."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from servo_app.control import JointSmoother, SafetyParams
from servo_app.control.latency import LatencyGovernor, LatencyParams
from servo_app.loop.control_thread import ControlCore
from servo_app.loop.status import EventKind
from tests.loop.test_control import DT, result


def _feed(gov: LatencyGovernor, age: float, interval: float, n: int) -> list[bool]:
    return [gov.observe(k * interval + age, k * interval) for k in range(n)]


def test_nominal_latency_keeps_the_fixed_limit_and_full_gain() -> None:
    gov = LatencyGovernor(LatencyParams(), stale_frame_s=0.1)
    assert not any(_feed(gov, 0.03, 1 / 30, 40))
    assert gov.stale_limit_s == 0.1 and gov.gain_factor == 1.0 and not gov.reduced_once


def test_late_poses_widen_the_limit_and_reduce_the_gain_once() -> None:
    gov = LatencyGovernor(LatencyParams(), stale_frame_s=0.1)
    said = _feed(gov, 0.24, 1 / 15, 40)
    assert said.count(True) == 1  # "say so once"
    r = gov.report()
    assert r.latency_s == pytest.approx(0.24) and r.interval_s == pytest.approx(1 / 15)
    assert gov.stale_limit_s == pytest.approx(1.5 * (0.24 + 1 / 15))
    assert gov.gain_factor == pytest.approx(0.1 / 0.24)
    assert "vision latency 240 ms" in r.describe() and "gain reduced to 0.42x" in r.describe()


def test_very_late_poses_are_bounded_by_the_hard_limits() -> None:
    gov = LatencyGovernor(LatencyParams(max_stale_s=0.5, min_gain_factor=0.2), stale_frame_s=0.1)
    _feed(gov, 2.0, 0.5, 20)
    assert gov.stale_limit_s == 0.5 and gov.gain_factor == 0.2


def test_adaptation_can_be_switched_off() -> None:
    gov = LatencyGovernor(LatencyParams(adapt=False), stale_frame_s=0.1)
    assert not any(_feed(gov, 0.3, 0.1, 30))
    assert gov.stale_limit_s == 0.1 and gov.gain_factor == 1.0


def _core(adapt: bool) -> ControlCore:
    sm = JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY)
    return ControlCore(sm, None, safety=SafetyParams(stale_frame_s=0.1), latency=LatencyParams(adapt=adapt))


@pytest.mark.parametrize("adapt", [True, False])
def test_the_core_holds_between_late_poses_only_without_adaptation(adapt: bool) -> None:
    """Poses 150 ms late at 10 Hz: a fixed 100 ms limit holds between every pair of them."""
    c = _core(adapt)
    target = np.full(7, 0.2)
    stale_ticks = 0
    arrivals = [(k * 0.1 + 0.15, k * 0.1) for k in range(30)]  # (arrival, capture) times, s
    for i in range(3000):  # 3 s of ticks
        t = i * DT
        while arrivals and arrivals[0][0] <= t:
            _, t_frame = arrivals.pop(0)
            c.apply(result(t_frame, dq=target), t)
        c.tick(PANDA_Q_READY, t)
        stale_ticks += "stale" in c.holds
    notes = [e.detail for e in c.events if e.kind is EventKind.NOTE and "vision latency" in e.detail]
    if adapt:
        assert len(notes) == 1 and "gain reduced" in notes[0]
        assert stale_ticks < 400  # only until the first few poses were measured
        assert c.latency.stale_limit_s > 0.25
    else:
        assert notes == [] and stale_ticks > 1000  # held between every pair of poses
