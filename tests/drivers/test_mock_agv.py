"""MockAGV: unicycle integration, acceleration limits, battery, link loss, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.agv import AGV
from drivers.device import BackendContext
from drivers.errors import DeviceDisconnected, DeviceNotOpen
from drivers.mock.agv import MockAGV, MockAGVParams
from drivers.mock.robot import MockRobot


def agv(**kw) -> MockAGV:
    return MockAGV(MockAGVParams(**kw))


def test_interface_basics() -> None:
    assert registry.resolve("agv", "mock") is MockAGV and issubclass(MockAGV, AGV)
    assert MockAGV.find()[0].backend == "mock"
    a = agv(x0=1.0, y0=2.0, theta0=0.5)
    with pytest.raises(DeviceNotOpen):
        a.odometry()
    with a:
        o = a.odometry()
        assert (o.x, o.y, o.theta, o.v, o.omega, o.t) == (1.0, 2.0, 0.5, 0.0, 0.0, 0.0)
        assert a.info().serial == "mock-agv-0"
        st = a.status()
        assert (
            st.link_ok and st.faults == () and st.battery_frac == 1.0 and st.battery_v == pytest.approx(25.2)
        )
        T = a.odometry().T_odom_agv
        assert T[0, 3] == 1.0 and T[0, 0] == pytest.approx(math.cos(0.5))


def test_straight_line_with_acceleration_ramp() -> None:
    with agv() as a:
        a.command(0.2, 0.0)
        o = a.step(5.0)
    # v ramps at 0.5 m/s^2 for 0.4 s: 0.04 m less than at constant speed
    assert o.x == pytest.approx(0.2 * 5.0 - 0.5 * 0.2 * 0.4, abs=1e-9)
    assert o.y == 0.0 and o.theta == 0.0 and o.v == pytest.approx(0.2) and o.t == pytest.approx(5.0)


def test_acceleration_limits_are_respected() -> None:
    with agv(a_max=0.4, alpha_max=1.0) as a:
        a.command(0.5, 2.0)
        samples = [a.step(0.01) for _ in range(150)]
        a.command(-0.5, -2.0)
        samples += [a.step(0.01) for _ in range(400)]
    v = np.array([s.v for s in samples])
    w = np.array([s.omega for s in samples])
    assert np.max(np.abs(np.diff(v))) <= 0.4 * 0.01 + 1e-12
    assert np.max(np.abs(np.diff(w))) <= 1.0 * 0.01 + 1e-12
    assert v[-1] == pytest.approx(-0.5) and w[-1] == pytest.approx(-2.0)


def test_circle_has_radius_v_over_omega() -> None:
    with agv() as a:
        a.command(0.2, 0.5)
        a.step(2.0)  # past the ramps
        odo = [a.step(0.5) for _ in range(12)]
    pts = np.array([[o.x, o.y] for o in odo])
    A = np.c_[2 * pts, np.ones(len(pts))]  # least-squares circle fit
    b = (pts**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(A, b, rcond=None)[0]
    assert math.sqrt(c + cx**2 + cy**2) == pytest.approx(0.2 / 0.5, rel=1e-4)
    dtheta = np.diff([o.theta for o in odo])
    assert np.allclose(dtheta, 0.5 * 0.5) and odo[-1].omega == pytest.approx(0.5)


def test_motion_does_not_depend_on_query_rate() -> None:
    def run(n: int) -> tuple:
        with agv() as a:
            a.command(0.3, 0.7)
            for _ in range(n):
                a.step(2.0 / n)
            o = a.odometry()
            return (o.x, o.y, o.theta, o.v, o.omega)

    assert run(1) == run(1000) == run(8)  # steps that land on the 1 ms grid


def test_command_validation_and_stop() -> None:
    with agv(v_max=0.3) as a:
        with pytest.raises(ValueError, match="outside"):
            a.command(0.4, 0.0)
        with pytest.raises(ValueError):
            a.command(float("nan"), 0.0)
        a.command(0.3, 1.0)
        a.step(1.0)
        a.stop()
        o = a.step(0.3)
        assert 0 < o.v < 0.3, "stop decelerates at a_max, not instantly"
        o = a.step(1.0)
        assert o.v == 0.0 and o.omega == 0.0
        assert [c.v for c in a.commands] == [0.3, 0.0]


def test_battery_drains_and_reports_low_and_empty() -> None:
    with agv(battery_drain_idle=0.001, battery_drain_per_mps=0.0) as a:
        a.step(100.0)
        st = a.status()
    assert st.battery_frac == pytest.approx(0.9) and st.battery_v == pytest.approx(21.0 + 0.9 * 4.2)
    with agv(battery_frac0=0.1) as a:
        assert "battery_low" in a.status().faults
    with agv(battery_frac0=0.01, battery_drain_idle=0.01) as a:
        a.command(0.2, 0.0)
        a.step(0.5)
        assert a.odometry().v > 0
        a.step(2.0)
        st = a.status()
        assert st.battery_frac == 0.0 and "battery_empty" in st.faults
        assert a.odometry().v == 0.0, "an empty AGV brakes to rest"


def test_moving_drains_faster() -> None:
    with agv() as a, agv() as b:
        a.command(0.5, 0.0)
        a.step(10.0)
        b.step(10.0)
        assert a.status().battery_frac < b.status().battery_frac < 1.0


def test_link_loss_from_params() -> None:
    with agv(faults={"link_loss": [{"start": 1.0, "end": 2.0}]}) as a:
        a.command(0.2, 0.0)
        a.step(1.5)
        a.command(0.0, 0.0)  # not delivered
        o = a.odometry()
        st = a.status()
        assert o.t == pytest.approx(1.0 - 1e-3) and o.x < 0.2, "stale odometry from before the loss"
        assert not st.link_ok and "link_lost" in st.faults and st.last_rx_age == pytest.approx(0.501)
        assert a.commands[-1].delivered is False and a.commands[0].delivered is True
        assert st.link_fault == "link_lost" and st.stopped_by_link_loss and st.link_losses == 1
        with pytest.raises(DeviceDisconnected, match="link lost"):
            a.command(0.1, 0.0)  # a motion command is refused while the link is down
        assert len(a.commands) == 2, "a refused command is not sent"
        assert a.odometry().v == pytest.approx(0.2), "the AGV keeps going while the stop cannot reach it"
        o = a.step(1.0)
        st = a.status()
        assert st.link_ok and o.t == pytest.approx(2.5) and st.link_fault is None
        assert o.v == 0.0, "the stop sent during the loss arrived when the link came back"
        assert st.stopped_by_link_loss and (st.link_losses, st.last_link_fault) == (1, "link_lost")
        assert a.step(1.0).v == 0.0, "motion does not resume by itself"
        a.command(0.1, 0.0)
        assert a.step(1.0).v == pytest.approx(0.1) and not a.status().stopped_by_link_loss
        assert [e.kind for e in a.faults.events] == ["link_lost", "link_restored"]


def test_runtime_link_loss_with_watchdog() -> None:
    with agv(watchdog_timeout=0.2) as a:
        a.command(0.2, 0.0)
        a.step(1.0)
        a.lose_link()
        for _ in range(10):
            with pytest.raises(DeviceDisconnected):
                a.command(0.2, 0.0)  # keep-alives refused
            a.stop()  # accepted, not delivered
            a.step(0.1)
        assert not a.commands[-1].delivered
        a.restore_link()
        assert a.odometry().v == 0.0, "watchdog braked the AGV"
        for _ in range(10):
            a.command(0.1, 0.0)  # keep-alives within the watchdog timeout
            o = a.step(0.1)
        assert o.v == pytest.approx(0.1)
        a.lose_link(duration=0.5)
        assert not a.status().link_ok
        a.step(0.5)
        assert a.status().link_ok


def test_watchdog_off_by_default() -> None:
    with agv() as a:
        a.command(0.1, 0.0)
        assert a.step(10.0).v == pytest.approx(0.1)


def test_status_faults_windows() -> None:
    with agv(faults={"status_faults": [{"name": "motor_overtemp", "start": 1.0, "end": 2.0}]}) as a:
        assert a.status().faults == ()
        a.step(1.5)
        assert a.status().faults == ("motor_overtemp",)
        a.faults.add_status_fault("bumper", a.clock.now())
        a.step(1.0)
        assert a.status().faults == ("bumper",)


def test_shared_clock_with_robot() -> None:
    ctx = BackendContext()
    with MockAGV(context=ctx) as a, MockRobot(context=ctx) as r:
        r.activate()
        a.command(0.1, 0.0)
        for _ in range(1000):
            r.command_velocity(np.zeros(7))
        o = a.odometry()
    assert o.t == pytest.approx(1.0) and o.x == pytest.approx(0.1 * 1.0 - 0.5 * 0.1 * 0.2)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"a_max": 0.0}, "greater than 0"),
        ({"battery_v_empty": 30.0}, "battery_v_empty"),
        ({"watchdog_timeout": -1}, "greater than 0"),
        ({"faults": {"link_loss": [{"start": 2, "end": 1}]}}, "must be > start"),
        ({"speed": 1}, "Extra inputs"),
    ],
)
def test_invalid_params(kw: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        MockAGVParams(**kw)
