"""AgvWatch: the AGV's status() read at its period, link loss and faults -> holds (mock AGV faults)."""

from __future__ import annotations

import numpy as np

from drivers.errors import DeviceDisconnected
from drivers.mock.agv import MockAGV, MockAGVParams
from drivers.types import PANDA_LIMITS, PANDA_Q_READY, AGVStatus
from servo_app.control import JointSmoother, SmootherMode
from servo_app.loop.agv_watch import AgvWatch, judge
from servo_app.loop.control_thread import ControlCore
from servo_app.loop.status import EventKind, Hold

DT = 1e-3


def core() -> ControlCore:
    return ControlCore(JointSmoother(PANDA_LIMITS, DT, 0.5, q0=PANDA_Q_READY), None)


def advance(agv: MockAGV, watch: AgvWatch, c: ControlCore, seconds: float) -> None:
    """Let ``seconds`` pass on the AGV's clock, polling and ticking the core every ms."""
    for _ in range(round(seconds / DT)):
        agv.step(DT)
        t = agv.clock.now()
        watch.poll(t)
        c.tick(PANDA_Q_READY, t)


def test_judge_splits_link_holding_and_advisory_faults():
    v = judge(AGVStatus(24.0, 0.5, ("battery_low", "motor", "estop"), True, 0.01))
    assert v.link_ok and v.faults == ("estop", "motor") and v.advisory == ("battery_low",)
    v = judge(AGVStatus(None, None, ("link_timeout",), False, 0.62))
    assert not v.link_ok and v.faults == () and "last message 0.62 s ago" in v.link_detail


def test_mock_link_loss_holds_the_arm_and_its_return_releases_it():
    params = MockAGVParams(faults={"link_loss": [{"start": 0.2, "end": 0.5}]})
    with MockAGV(params) as agv:
        c = core()
        watch = AgvWatch(agv, c, period_s=0.05)
        advance(agv, watch, c, 0.19)
        assert not c.holds and watch.reads == 4  # every 50 ms, from the first poll at 1 ms
        advance(agv, watch, c, 0.06)
        assert Hold.AGV_LINK in c.holds and "AGV link lost" in c.holds[Hold.AGV_LINK]
        assert c.smoother.mode is not SmootherMode.TRACKING
        stop = [e for e in c.events if e.kind is EventKind.STOP]
        assert len(stop) == 1 and stop[0].detail.startswith("agv_link: AGV link lost (faults link_lost")
        advance(agv, watch, c, 0.30)
        assert not c.holds and c.counters.resumes == 1
        assert watch.summary()["link_losses"] == 1 and watch.summary()["last"]["link_ok"]


def test_mock_status_fault_holds_until_it_clears_and_advisory_faults_only_note():
    faults = {"status_faults": [{"name": "motor", "start": 0.1, "end": 0.3}]}
    with MockAGV(MockAGVParams(faults=faults, battery_frac0=0.1)) as agv:  # battery_low throughout
        c = core()
        watch = AgvWatch(agv, c, period_s=0.02)
        advance(agv, watch, c, 0.05)
        assert not c.holds
        notes = [e.detail for e in c.events if e.kind is EventKind.NOTE]
        assert notes == ["AGV reports battery_low (advisory: the arm keeps servoing)"]
        advance(agv, watch, c, 0.1)
        assert c.holds == {Hold.AGV_FAULT: "AGV fault: motor"}
        advance(agv, watch, c, 0.2)
        assert not c.holds and c.smoother.mode is SmootherMode.TRACKING
        assert watch.summary()["faults_seen"] == ["motor"] and watch.summary()["fault_holds"] == 1


class Unreadable:
    """An AGV whose status cannot be read (``status()`` raises)."""

    def status(self):
        raise DeviceDisconnected("serial port gone")


def test_an_unreadable_status_is_a_lost_link():
    c = core()
    watch = AgvWatch(Unreadable(), c)  # type: ignore[arg-type]
    watch.poll(0.0)
    c.tick(PANDA_Q_READY, 0.0)
    assert c.holds == {Hold.AGV_LINK: "AGV status unreadable: DeviceDisconnected: serial port gone"}
    assert np.all(c.last_dq == 0.0)
