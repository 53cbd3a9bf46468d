"""Contract test, AGVs: driving within limits, stopping, refusing commands beyond the limits.

Rigs (how each backend case is built and driven without hardware): ``tests/fakes/contract_rigs.py``.
"""

from __future__ import annotations

import math

import pytest

from drivers.agv import AGV
from drivers.types import AGVOdometry, AGVStatus
from tests.fakes.contract_rigs import AGVRig, params_of, rig_fixture, wait_until

agv_rig = pytest.fixture(params=params_of("agv"))(rig_fixture)


@pytest.fixture
def open_agv(agv_rig: AGVRig) -> AGV:
    """A new AGV of ``agv_rig``, opened (closed by the rig's teardown)."""
    return agv_rig.make_open()


def _check_odometry(o: AGVOdometry) -> None:
    assert isinstance(o, AGVOdometry)
    assert all(math.isfinite(v) for v in (o.x, o.y, o.theta, o.v, o.omega, o.t))


def test_agv_drives_within_limits_and_stops(agv_rig, open_agv):
    rig, agv = agv_rig, open_agv
    step = lambda: rig.advance(agv)  # noqa: E731
    assert wait_until(lambda: agv.status().link_ok, step)
    st = agv.status()
    assert isinstance(st, AGVStatus) and isinstance(st.faults, tuple)
    assert all(isinstance(f, str) for f in st.faults)
    start = agv.odometry()
    _check_odometry(start)
    v, w = 0.5 * agv.v_max, 0.25 * agv.omega_max
    agv.command(v, w)
    assert wait_until(lambda: rig.sent(agv)[-1:] == [(v, w)], step), rig.sent(agv)[-3:]
    assert wait_until(lambda: agv.odometry().v > 0.5 * v and agv.odometry().omega > 0.5 * w, step)
    agv.stop()
    assert wait_until(lambda: rig.sent(agv)[-1:] == [(0.0, 0.0)], step)
    assert wait_until(lambda: abs(agv.odometry().v) < 1e-3 and abs(agv.odometry().omega) < 1e-3, step)
    end = agv.odometry()
    _check_odometry(end)
    assert math.hypot(end.x - start.x, end.y - start.y) > 0.01 and end.t > start.t
    assert isinstance(agv.status(), AGVStatus)


def test_agv_refuses_commands_beyond_its_limits_and_sends_nothing(agv_rig, open_agv):
    rig, agv = agv_rig, open_agv
    n = len(rig.sent(agv))
    vm, wm = agv.v_max, agv.omega_max
    bad = [
        (1.01 * vm, 0.0),
        (-1.5 * vm, 0.0),
        (0.0, 1.01 * wm),
        (0.0, -2.0 * wm),
        (math.nan, 0.0),
        (0.0, math.nan),
        (math.inf, 0.0),
        (0.0, -math.inf),
    ]
    for v, w in bad:
        with pytest.raises(ValueError, match="outside"):
            agv.command(v, w)
    agv.stop()  # a marker: once it has arrived, anything sent before it has arrived too
    assert wait_until(lambda: len(rig.sent(agv)) > n, lambda: rig.advance(agv))
    assert rig.sent(agv)[n:] == [(0.0, 0.0)], "a refused command reached the AGV"
    odo = agv.odometry()
    assert abs(odo.v) < 1e-3 and abs(odo.omega) < 1e-3  # still at rest
