"""Franka backends.

* ``PandaRobot`` runs against a fake ``panda_py`` (libfranka 0.9 cannot run
  here; ``tests/fakes/libfranka.py``, installed by the ``fake_libfranka``
  fixture of ``conftest.py``): it mirrors the panda_py.libfranka API the
  backend uses and, like libfranka, aborts with the real error strings when a
  sample breaks the velocity / acceleration / jerk limits. It is clocked by the
  test (lockstep) or free-running.
* Connection errors go through the real panda_py (libfranka 0.9.2) and
  pylibfranka (0.21.3).
* ``FR3Robot`` (slow) runs against franky-sim, a MuJoCo FR3 that speaks the
  libfranka protocol on a loopback address (``franky_sim`` fixture, ``conftest.py``).
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
import time

import numpy as np
import pydantic
import pytest

from drivers import franka, registry
from drivers.errors import BackendUnavailable, DeviceNotFound, LimitViolation, NotActive, RobotError
from drivers.franka import FR3Robot, PandaRobot
from drivers.types import PANDA_LIMITS, PANDA_Q_READY
from tests.fakes.libfranka import PANDA_FAKE_PARAMS

#: Longest wait for the fake arm to finish a stop (s); a wait ends as soon as it has (loaded CI machine).
WAIT_S = 10.0

DT = 1e-3


def _panda(**kw) -> PandaRobot:
    return PandaRobot(PandaRobot.Params(**(PANDA_FAKE_PARAMS | kw)))


@pytest.fixture
def panda(fake_libfranka):
    robot = _panda()
    robot.open()
    robot.activate()
    yield robot
    if robot.motion_active:
        fake_libfranka.free_run()
    robot.close()


def _ramp(v_peak: float, n: int) -> np.ndarray:
    """A smooth (sin^2) velocity ramp 0 -> v_peak over n samples, well inside the Panda limits."""
    t = np.arange(1, n + 1) / n
    return v_peak * np.sin(0.5 * math.pi * t) ** 2


def _assert_within_limits(stream: np.ndarray, limits=PANDA_LIMITS, tol=1e-6) -> None:
    v = np.vstack([np.zeros(7), stream])
    a = np.diff(v, axis=0) / DT
    j = np.diff(np.vstack([np.zeros(7), a]), axis=0) / DT
    assert np.all(np.abs(v) <= limits.dq_max * (1 + tol))
    assert np.all(np.abs(a) <= limits.ddq_max * (1 + tol)), np.max(np.abs(a) / limits.ddq_max)
    assert np.all(np.abs(j) <= limits.dddq_max * (1 + tol)), np.max(np.abs(j) / limits.dddq_max)


# -- Panda through the fake ----------------------------------------------------------------------


def test_registry_and_params():
    assert registry.resolve("robot", "panda") is PandaRobot
    assert registry.resolve("robot", "fr3") is FR3Robot
    with pytest.raises(pydantic.ValidationError, match="ip"):
        PandaRobot.Params()
    with pytest.raises(pydantic.ValidationError, match="cutoff_frequency_hz"):
        PandaRobot.Params(ip="x", cutoff_frequency_hz=2000)
    with pytest.raises(pydantic.ValidationError, match="realtime_config"):
        PandaRobot.Params(ip="x", realtime_config="sometimes")
    with pytest.raises(pydantic.ValidationError, match="limit_rate"):
        FR3Robot.Params(ip="x", limit_rate=True)  # a Panda-only key
    scaled = _panda(safety_factor=0.5)
    assert np.allclose(scaled.limits.ddq_max, PANDA_LIMITS.ddq_max * 0.5)
    assert np.allclose(scaled.limits.q_max, PANDA_LIMITS.q_max)
    _panda(safety_factor=0.01)  # the smallest factor still leaves the follower room for the zero substitute
    with pytest.raises(pydantic.ValidationError, match="safety_factor"):
        PandaRobot.Params(ip="x", safety_factor=0.005)
    with pytest.raises(pydantic.ValidationError, match="command_timeout_s"):
        PandaRobot.Params(ip="x", command_timeout_s="0.02")  # strict: no string for a number


def test_command_stream_reaches_libfranka_unchanged(fake_libfranka, panda):
    assert panda.state().q == pytest.approx(PANDA_Q_READY)
    profile = np.outer(
        np.concatenate([_ramp(0.8, 150), _ramp(0.8, 150)[::-1]]), [1, -0.5, 0.3, 0.2, -1, 0.6, 1]
    )
    for dq in profile:
        panda.command_velocity(dq)
        fake_libfranka.step()
    fake_libfranka.step()  # libfranka's first cycle (duration 0) only echoes; the stream lags by one cycle
    assert fake_libfranka.control_calls[0][1:] == (True, 100.0)
    sent = np.array(fake_libfranka.sent[1:])
    assert sent.shape == profile.shape
    assert np.allclose(
        sent, profile, rtol=0, atol=franka.ZERO_VELOCITY_EPS
    )  # exact, up to the zero workaround
    stats = panda.stream_stats()
    assert stats.tracked == len(profile) and stats.dropped == 0 and stats.resyncs == 0
    # the measured state seen by the caller is the fake robot's
    assert panda.state().q == pytest.approx(fake_libfranka.q)
    assert panda.state().dq == pytest.approx(profile[-1], abs=1e-3)


def test_missing_samples_are_bridged_smoothly(fake_libfranka, panda):
    ramp = _ramp(1.0, 200)
    for k, v in enumerate(ramp):
        if k % 7 != 3:  # every 7th sample is late / missing
            panda.command_velocity(np.full(7, v))
        fake_libfranka.step()
    sent = np.array(fake_libfranka.sent)
    _assert_within_limits(sent)  # the fake would have raised otherwise
    assert panda.error() is None
    assert panda.stream_stats().held > 0
    assert np.max(np.abs(sent[1:, 0] - ramp[: len(sent) - 1])) < 0.02  # stays on the intended ramp


def test_timeout_decelerates_to_zero_within_limits(fake_libfranka, panda):
    for v in _ramp(1.5, 250):
        panda.command_velocity(np.array([v, 0, 0, 0, 0, 0, v]))
        fake_libfranka.step()
    n_before = len(fake_libfranka.sent)
    fake_libfranka.step(400)  # the caller went silent
    after = np.array(fake_libfranka.sent[n_before:])
    timeout_cycles = round(panda.params.command_timeout_s / DT)
    # holds the last command until the timeout, then brakes to rest
    assert np.allclose(after[: timeout_cycles - 1, 0], 1.5, atol=1e-6)
    assert after[timeout_cycles + 5, 0] < 1.5
    assert np.all(np.abs(after[-50:]) <= franka.ZERO_VELOCITY_EPS)
    _assert_within_limits(np.array(fake_libfranka.sent))
    assert panda.stream_stats().timeouts == 1 and panda.error() is None
    # a fresh stream from rest is tracked exactly again (same motion: no start-up lag)
    for v in _ramp(0.3, 100):
        panda.command_velocity(np.full(7, v))
        fake_libfranka.step()
    assert np.array(fake_libfranka.sent[-100:])[:, 1] == pytest.approx(_ramp(0.3, 100), abs=1e-12)


def test_stop_is_jerk_limited_and_ends_the_motion(fake_libfranka, panda):
    peak = np.array([2.0, -1.2, 1.0, 0.8, -2.4, 2.4, 2.5])
    for s in _ramp(1.0, 400):
        panda.command_velocity(peak * s)
        fake_libfranka.step()
    fake_libfranka.free_run()
    t0 = time.monotonic()
    panda.stop()
    assert time.monotonic() - t0 < 2.0
    assert not panda.motion_active and fake_libfranka.finished_flags[-1]
    sent = np.array(fake_libfranka.sent)
    _assert_within_limits(sent)
    decel = sent[400:]
    # time-optimal-ish: at the limits, braking from these speeds takes well under 0.5 s
    assert 50 < len(decel) < 500
    assert np.all(sent[-1] == 0.0)
    a = np.diff(sent, axis=0) / DT
    assert np.max(np.abs(a[400:]) / PANDA_LIMITS.ddq_max) > 0.5  # it actually used the acceleration budget


def _wire_ratios(stream: np.ndarray, limits=PANDA_LIMITS) -> np.ndarray:
    """Largest |velocity|, |acceleration|, |jerk| over ``limits`` of a stream received from rest."""
    v = np.vstack([np.zeros(7), stream])
    a = np.diff(v, axis=0) / DT
    j = np.diff(np.vstack([np.zeros(7), a]), axis=0) / DT
    return np.array(
        [
            np.max(np.abs(v) / limits.dq_max),
            np.max(np.abs(a) / limits.ddq_max),
            np.max(np.abs(j) / limits.dddq_max),
        ]
    )


@pytest.mark.parametrize("lead_in", ["zeros", "ramp"])
@pytest.mark.parametrize("safety_factor", [1.0, 0.5])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_resync_from_rest_at_full_jerk_through_libfranka(fake_libfranka, lead_in, safety_factor, sign):
    """The follower at rest (exact zeros, sent as ZERO_VELOCITY_EPS), then a gap >= command_timeout_s,
    then a step, re-joined by ruckig at full jerk. The substitution once added 1 rad/s^3 to that
    restart (1.00027 x joint 2's limit) and libfranka aborted with
    joint_motion_generator_acceleration_discontinuity. Now every sample libfranka receives is within
    the limits. ``lead_in``: the motion starts with zeros (the servo loop's first samples), or with a
    ramp that the timeout brakes to rest."""
    fake = fake_libfranka
    robot = _panda(safety_factor=safety_factor)
    robot.open()
    robot.activate()
    try:
        lead = np.zeros(10) if lead_in == "zeros" else _ramp(0.3 * safety_factor, 100)
        for v in lead:
            robot.command_velocity(np.full(7, sign * v))
            fake.step()
        fake.step(80)  # the caller is silent: hold, then the timeout (brakes to rest)
        at_rest = len(fake.sent)
        assert np.all(np.array(fake.sent[at_rest - 10 :]) == franka.ZERO_VELOCITY_EPS)
        target = sign * 0.5 * robot.limits.dq_max
        for _ in range(400):
            robot.command_velocity(target)
            fake.step()
        assert fake.aborted is None and robot.error() is None and robot.motion_active
        stats = robot.stream_stats()
        assert stats.timeouts == 1 and stats.resyncs >= 1 and stats.mode == "track"
        sent = np.array(fake.sent)
        assert np.array_equal(sent[-1], target)  # back on the stream, forwarded unchanged
        ratios = _wire_ratios(sent, robot.limits)
        assert np.all(ratios <= 1.0), ratios  # strictly: no tolerance needed
        assert ratios[2] > 0.99, "the restart did not use the jerk budget: the case is not exercised"
        # the backend's own check saw exactly what libfranka received
        wire = robot.wire_stats()
        assert wire.violations == 0 and wire.samples == len(sent)
        assert wire.max_jerk_ratio == pytest.approx(ratios[2], rel=1e-12)
        assert fake.max_ratio["jerk"] == pytest.approx(ratios[2] * safety_factor, rel=1e-12)
    finally:
        fake.free_run()
        robot.close()
    assert fake.aborted is None and fake.finished_flags[-1] and np.all(fake.sent[-1] == 0.0)
    _assert_within_limits(np.array(fake.sent), robot.limits)


def test_a_sample_over_a_limit_on_the_wire_is_caught_and_stops_the_arm(fake_libfranka, monkeypatch):
    """The wire check runs on the values handed to libfranka, after every transformation.

    A fault downstream of the follower (injected: a 5 mrad/s offset on joint 1 from one cycle on)
    gives 5000 rad/s^3: within the Panda's 7500 (libfranka would not stop), over the backend's
    limit at safety_factor 0.5 (3750). The backend enters wire_limit_violation and brakes."""
    fake = fake_libfranka
    robot = _panda(safety_factor=0.5)
    robot.open()
    robot.activate()
    for v in np.concatenate([_ramp(0.2, 50), np.full(20, 0.2)]):  # then steady: no acceleration
        robot.command_velocity(np.full(7, v))
        fake.step()
    follower, real_tick = robot._follower, robot._follower.tick
    offset = np.zeros(7)
    offset[0] = 5e-3

    def faulty_tick(n: int = 1) -> np.ndarray:
        out = real_tick(n)
        return out if follower.finished else out + offset

    monkeypatch.setattr(follower, "tick", faulty_tick)
    robot.command_velocity(np.full(7, 0.2))
    fake.step()
    assert robot.error() == franka.WIRE_LIMIT_VIOLATION
    wire = robot.wire_stats()
    assert wire.violations >= 1 and "panda_joint1 jerk" in (wire.first_violation or "")
    with pytest.raises(RobotError, match=r"wire_limit_violation.*panda_joint1 jerk.*recover\(\)"):
        robot.command_velocity(np.full(7, 0.2))
    fake.free_run()
    deadline = time.monotonic() + WAIT_S
    while robot.motion_active and time.monotonic() < deadline:
        time.sleep(0.001)
    assert not robot.motion_active and fake.finished_flags[-1]
    assert fake.aborted is None  # libfranka saw a jerk-limited stop (its limits are the Panda's)
    robot.recover()
    assert robot.error() is None
    robot.close()


def test_reflex_maps_to_robot_error_and_recover_clears_it(fake_libfranka, panda):
    fake_libfranka.reflex_at = (
        20,
        'libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]',
    )
    for v in _ramp(0.2, 21):
        panda.command_velocity(np.full(7, v))
        fake_libfranka.step()
    deadline = time.monotonic() + WAIT_S
    while panda.motion_active and time.monotonic() < deadline:
        time.sleep(0.001)
    assert panda.error() == "cartesian_reflex"
    assert panda.state().error == "cartesian_reflex"
    with pytest.raises(RobotError, match=r"cartesian_reflex.*collision.*recover\(\)"):
        panda.command_velocity(np.zeros(7))
    fake_libfranka.reflex_at = None
    panda.recover()
    assert fake_libfranka.recover_calls == 1 and panda.error() is None
    for v in _ramp(0.2, 20):  # a new motion starts from rest
        panda.command_velocity(np.full(7, v))
        fake_libfranka.step()
    assert len(fake_libfranka.control_calls) == 2 and panda.error() is None


def test_limit_violation_enters_error_and_brakes(fake_libfranka, panda):
    for v in _ramp(0.5, 100):
        panda.command_velocity(np.full(7, v))
        fake_libfranka.step()
    bad = np.full(7, 0.5)
    bad[1] = 3.0
    with pytest.raises(LimitViolation, match="panda_joint2"):
        panda.command_velocity(bad)
    fake_libfranka.free_run()
    deadline = time.monotonic() + WAIT_S
    while panda.motion_active and time.monotonic() < deadline:
        time.sleep(0.001)
    assert not panda.motion_active and panda.error() == "joint_velocity_violation"
    assert all(abs(v[1]) < 0.51 for v in fake_libfranka.sent)  # the bad sample never reached the robot
    _assert_within_limits(np.array(fake_libfranka.sent))
    panda.recover()
    assert panda.error() is None


def test_connect_errors_and_collision_settings(fake_libfranka):
    fake_libfranka.connect_error = RuntimeError(
        "Incompatible library version (server version: 10, library version: 5)"
    )
    with pytest.raises(DeviceNotFound, match=r"FR3.*use backend 'fr3'"):
        _panda().open()
    fake_libfranka.connect_error = None
    thresholds = {
        "lower_torque_nm": (20,) * 7,
        "upper_torque_nm": (40,) * 7,
        "lower_force": (10,) * 6,
        "upper_force": (30,) * 6,
    }
    robot = _panda(collision=thresholds, control_mode="cartesian_impedance", cutoff_frequency_hz=50.0)
    with robot:
        assert fake_libfranka.collision_calls == [([20] * 7, [40] * 7, [10] * 6, [30] * 6)]
        assert robot.info().extra["server_version"] == "5"
        with pytest.raises(NotActive):  # open = connected and readable; nothing moves before activate()
            robot.command_velocity(np.zeros(7))
        assert not robot.motion_active and fake_libfranka.control_calls == []
        robot.activate()
        robot.command_velocity(np.zeros(7))
        fake_libfranka.step(3)
        assert (
            fake_libfranka.control_calls[0][0].name == "kCartesianImpedance"
            and fake_libfranka.control_calls[0][2] == 50.0
        )
        fake_libfranka.free_run()


def test_missing_vendor_package_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "panda_py", None)  # import panda_py -> ImportError
    with pytest.raises(BackendUnavailable, match="panda-python"):
        _panda().open()


@pytest.mark.parametrize(
    ("message", "backend", "kind", "name", "text"),
    [
        (
            "libfranka: Move command aborted: motion aborted by reflex! "
            '["communication_constraints_violation"]',
            "panda",
            RobotError,
            "communication_constraints_violation",
            "PREEMPT_RT",
        ),
        (
            "libfranka: Move command aborted: motion aborted by reflex! "
            '["joint_motion_generator_velocity_discontinuity", '
            '"joint_motion_generator_acceleration_discontinuity"]',
            "fr3",
            RobotError,
            "joint_motion_generator_velocity_discontinuity",
            "jumped",
        ),
        (
            "Incompatible library version (server version: 5, library version: 10)",
            "fr3",
            DeviceNotFound,
            "incompatible_version",
            "Panda.*use backend 'panda'",
        ),
        (
            "libfranka: incorrect object size",
            "panda",
            DeviceNotFound,
            "incompatible_version",
            "use backend 'fr3'",
        ),
        (
            "libfranka: Running kernel does not have realtime capabilities.",
            "fr3",
            BackendUnavailable,
            "",
            "ignore",
        ),
    ],
)
def test_error_translation(message, backend, kind, name, text):
    err, got_name = franka.translate_franka_error(
        RuntimeError(message), backend=backend, ip="10.0.0.2", during="control"
    )
    assert isinstance(err, kind)
    assert name in got_name
    assert re.search(text, str(err)) and "10.0.0.2" in str(err)


# -- real vendor runtimes ------------------------------------------------------------------------


@pytest.mark.vendor
@pytest.mark.parametrize("backend", [PandaRobot, FR3Robot])
def test_real_libfranka_reports_missing_fci(backend):
    """Nothing listens on this loopback address: libfranka's real error becomes DeviceNotFound."""
    robot = backend(backend.Params(ip="127.0.213.7", realtime_config="ignore"))
    with pytest.raises(DeviceNotFound, match=r"127\.0\.213\.7.*FCI"):
        robot.open()
    assert not robot.is_open


@pytest.mark.slow
def test_fr3_follows_a_smooth_profile_on_franky_sim(franky_sim):
    # This test is about following; a loaded CI machine may stall the producer thread for tens
    # of ms, so the stall timeout is raised (timeout braking is tested with the Panda fake).
    robot = FR3Robot(FR3Robot.Params(ip=franky_sim, realtime_config="ignore", command_timeout_s=0.3))
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    with robot:
        # libfranka's constructor raises its calling thread to SCHED_FIFO 99; open() undoes that
        assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
        assert np.all(robot.limits.dq_max == franka.FR3_LIMITS_RECTANGULAR.dq_max)
        q0 = robot.state().q
        T, n = 0.8, 800
        amp = np.array([0.0, 0.15, 0.0, -0.2, 0.0, 0.25, 0.0])  # joints 2, 4, 6 (joint 7 chatters)
        robot.activate()
        robot.command_velocity(np.zeros(7))
        cmd_q, meas_q = [], []
        integ = np.zeros(7)
        for k in range(1, n + 1):
            assert robot.wait_cycle(0.5), "franky-sim stopped cycling"
            dq = amp * math.sin(math.pi * k / n) ** 2
            robot.command_velocity(dq)
            integ = integ + dq * DT
            cmd_q.append(integ.copy())
            meas_q.append(robot.state().q - q0)
        robot.stop()
        assert robot.error() is None and not robot.motion_active
        stats = robot.stream_stats()
        assert stats.timeouts == 0 and stats.dropped == 0
        # every sample was followed; the last one or two may still be queued when stop() lands
        assert stats.tracked + stats.held + 5 * stats.resyncs >= n - 2
        cmd_q, meas_q = np.array(cmd_q), np.array(meas_q)
        final = robot.state().q - q0
    expected = amp * T / 2  # integral of amp * sin^2 over T
    slack = stats.held * np.abs(amp) * DT  # a held cycle (producer late) repeats at most |amp| for 1 ms
    for j in (1, 3, 5):
        assert abs(final[j] - expected[j]) <= 0.1 * abs(expected[j]) + slack[j]
        # the measured joint follows the commanded integral, allowing a few cycles of lag
        assert np.max(np.abs(meas_q[:, j] - cmd_q[:, j])) < 0.1 * abs(expected[j]) + 2e-3 + slack[j]
    for j in (0, 2, 4):
        assert abs(final[j]) < 5e-3  # joints not commanded stay put


@pytest.mark.slow
def test_panda_backend_refuses_an_fr3(franky_sim):
    """Real panda_py (libfranka 0.9.2) against the FR3 sim: told to use backend 'fr3'."""
    with pytest.raises(DeviceNotFound, match="use backend 'fr3'"):
        PandaRobot(PandaRobot.Params(ip=franky_sim, realtime_config="ignore")).open()


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="POSIX scheduling")
def test_keep_thread_scheduling_restores_a_raised_thread():
    from drivers.franka import keep_thread_scheduling

    def body() -> tuple[tuple[int, int], tuple[int, int]] | None:
        before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        try:
            with keep_thread_scheduling():
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # what libfranka does (99)
        except PermissionError:
            return None
        return before, (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)

    out: list = []
    t = threading.Thread(target=lambda: out.append(body()))  # never touch the test runner's thread
    t.start()
    t.join()
    if out[0] is None:
        pytest.skip("SCHED_FIFO not permitted here")
    before, after = out[0]
    assert after == before == (os.SCHED_OTHER, 0)
