"""drivers.faults: params validation, determinism and each injector's semantics."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.errors import DeviceDisconnected
from drivers.faults import (
    AGVFaultInjector,
    AGVFaultParams,
    CameraFaultInjector,
    CameraFaultParams,
    RobotErrorEvent,
    RobotFaultInjector,
    RobotFaultParams,
    TimeWindow,
)


# -- params ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad",
    [
        {"timeout_prob": 1.5},
        {"drop_prob": -0.1},
        {"depth_fault_fraction": 0.0},
        {"disconnect_after": -1},
        {"drop_frames": ["x"]},
        {"dropframes": [1]},  # unknown key
    ],
)
def test_camera_fault_params_reject_bad_values(bad: dict) -> None:
    with pytest.raises(ValidationError):
        CameraFaultParams(**bad)


def test_robot_error_event_needs_exactly_one_trigger() -> None:
    with pytest.raises(ValidationError, match="exactly one"):
        RobotErrorEvent(name="x")
    with pytest.raises(ValidationError, match="exactly one"):
        RobotErrorEvent(name="x", at_command=1, at_time=0.1)
    assert RobotErrorEvent(at_command=3).name == "communication_constraints_violation"


def test_time_window_order_and_contains() -> None:
    with pytest.raises(ValidationError, match="must be > start"):
        TimeWindow(start=2.0, end=1.0)
    w = TimeWindow(start=1.0, end=2.0)
    assert [w.contains(t) for t in (0.99, 1.0, 1.5, 2.0)] == [False, True, True, False]
    assert TimeWindow(start=1.0).contains(1e9)


def test_params_from_yaml_like_dicts() -> None:
    p = RobotFaultParams.model_validate({"errors": [{"name": "reflex", "at_time": 0.5}]})
    assert p.errors[0].at_time == 0.5
    a = AGVFaultParams.model_validate(
        {"link_loss": [{"start": 1, "end": 2}], "status_faults": [{"name": "x", "start": 0}]}
    )
    assert a.link_loss[0].end == 2.0 and a.status_faults[0].name == "x"


# -- camera injector ---------------------------------------------------------------
def test_listed_faults_fire_at_their_frames() -> None:
    inj = CameraFaultInjector(
        CameraFaultParams(
            timeout_frames=(2,), drop_frames=(4,), nan_depth_frames=(5,), zero_depth_frames=(6,)
        )
    )
    assert [inj.is_dropped(i) for i in range(7)] == [False] * 4 + [True, False, False]
    assert inj.take_timeout(2) and not inj.take_timeout(2), "a timeout fires once per frame"
    assert not inj.take_timeout(3)
    assert inj.depth_faults(5) == {"nan"} and inj.depth_faults(6) == {"zero"} and inj.depth_faults(7) == set()
    kinds = [(e.kind, e.at) for e in inj.events]
    assert (
        ("drop", 4) in kinds
        and ("timeout", 2) in kinds
        and ("nan_depth", 5) in kinds
        and ("zero_depth", 6) in kinds
    )


def test_random_faults_are_seeded_and_order_independent() -> None:
    p = CameraFaultParams(seed=7, drop_prob=0.3)
    a = [CameraFaultInjector(p).is_dropped(i) for i in range(400)]
    inj = CameraFaultInjector(p)
    b = [inj.is_dropped(i) for i in reversed(range(400))][::-1]
    assert a == b
    c = [CameraFaultInjector(CameraFaultParams(seed=8, drop_prob=0.3)).is_dropped(i) for i in range(400)]
    assert a != c
    assert 0.22 < np.mean(a) < 0.38


def test_probability_one_and_zero() -> None:
    inj = CameraFaultInjector(CameraFaultParams(timeout_prob=1.0, zero_depth_prob=1.0))
    assert all(inj.take_timeout(i) for i in range(20))
    assert all(inj.depth_faults(i) == {"zero"} for i in range(20))
    assert not any(CameraFaultInjector().is_dropped(i) for i in range(50))


def test_depth_application_raw_zero_and_metric_nan() -> None:
    inj = CameraFaultInjector(CameraFaultParams(depth_fault_fraction=0.25, seed=3))
    raw = np.full((60, 80), 1000, dtype=np.uint16)
    inj.apply_raw_depth(raw, 1, frozenset({"zero"}))
    frac = np.mean(raw == 0)
    assert 0.2 < frac < 0.3
    depth = np.ones((60, 80), dtype=np.float32)
    inj.apply_metric_depth(depth, 1, frozenset({"nan"}))
    assert np.array_equal(np.isnan(depth), raw == 0), "same seed + frame -> same pixel subset"
    untouched = np.ones((60, 80), dtype=np.float32)
    inj.apply_metric_depth(untouched, 1, frozenset({"zero"}))
    assert not np.isnan(untouched).any(), "a zero fault must not touch metric depth"


def test_disconnect_after_and_runtime_disconnect() -> None:
    inj = CameraFaultInjector(CameraFaultParams(disconnect_after=2))
    inj.check_connected(0)
    inj.check_connected(1)
    with pytest.raises(DeviceDisconnected):
        inj.check_connected(2)
    with pytest.raises(DeviceDisconnected):
        inj.check_connected(0)  # stays disconnected
    inj.reconnect()
    inj.check_connected(5)
    inj.disconnect()
    with pytest.raises(DeviceDisconnected):
        inj.check_connected(0)
    assert [e.kind for e in inj.events] == ["disconnect"]


def test_runtime_camera_injection() -> None:
    inj = CameraFaultInjector()
    inj.timeout_at(1, 2)
    inj.drop_at(9)
    inj.depth_fault_at("nan", 3)
    inj.depth_fault_at("zero", 3)
    assert inj.take_timeout(1) and inj.take_timeout(2) and inj.is_dropped(9)
    assert inj.depth_faults(3) == {"nan", "zero"}
    with pytest.raises(ValueError, match="'nan' or 'zero'"):
        inj.depth_fault_at("inf", 1)  # type: ignore[arg-type]


# -- robot injector ------------------------------------------------------------------
def test_robot_errors_fire_once_at_command_or_time() -> None:
    inj = RobotFaultInjector(
        RobotFaultParams(
            errors=(RobotErrorEvent(name="a", at_command=3), RobotErrorEvent(name="b", at_time=0.5))
        )
    )
    assert [inj.due_error(k, 0.0) for k in range(3)] == [None] * 3
    assert inj.due_error(3, 0.0) == "a"
    assert inj.due_error(4, 0.0) is None
    assert inj.due_error(None, 0.49) is None
    assert inj.due_error(None, 0.5) == "b"
    assert inj.due_error(None, 1.0) is None
    assert [(e.kind, e.detail) for e in inj.events] == [("robot_error", "a"), ("robot_error", "b")]


def test_robot_inject_error_now() -> None:
    inj = RobotFaultInjector()
    assert inj.due_error(0, 0.0) is None
    inj.inject_error("cartesian_reflex")
    assert inj.due_error(1, 0.0) == "cartesian_reflex"


# -- AGV injector ----------------------------------------------------------------------
def test_agv_link_windows_and_transitions() -> None:
    inj = AGVFaultInjector(AGVFaultParams(link_loss=(TimeWindow(start=1.0, end=2.0),)))
    assert [inj.link_ok(t) for t in (0.5, 1.0, 1.9, 2.0)] == [True, False, False, True]
    assert [(e.kind, e.at) for e in inj.events] == [("link_lost", 1.0), ("link_restored", 2.0)]
    inj.lose_link(5.0)
    assert not inj.link_up(100.0)
    inj.restore_link(6.0)
    assert not inj.link_up(5.5) and inj.link_up(6.0) and inj.link_up(100.0)


def test_agv_status_faults() -> None:
    inj = AGVFaultInjector()
    inj.add_status_fault("motor_overtemp", 1.0, 3.0)
    inj.add_status_fault("bumper", 2.0)
    assert inj.active_faults(0.0) == ()
    assert inj.active_faults(2.5) == ("bumper", "motor_overtemp")
    assert inj.active_faults(3.5) == ("bumper",)
