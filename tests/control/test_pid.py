"""PID law on the pose error: equivalence with PBVS, step response, integral action, anti-windup, filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.transforms import invert, make_T
from servo_app.control.pbvs import PBVS, PBVSParams
from servo_app.control.pid import PID, PIDParams
from tests.fakes.control_sim import T_CDES_OBJECT, offset_pose, run_law

T0 = offset_pose(np.array([0.1, -0.06, 0.04]), np.radians([12.0, -8.0, 25.0]))
DT = 1 / 30


def test_p_only_equals_pbvs_constant_gain():
    pid = PID(T_CDES_OBJECT, PIDParams(kp=0.9, ki=0.0, smooth_start_s=0.0))
    pbvs = PBVS(T_CDES_OBJECT, PBVSParams(gain=0.9, smooth_start_s=0.0))
    for (_, a), (_, b) in zip(run_law(pid, T0, 1.0, DT), run_law(pbvs, T0, 1.0, DT), strict=True):
        np.testing.assert_allclose(a.v_c, b.v_c, atol=1e-12)
        assert a.law == "pid" and b.law == "pbvs"


def test_step_response_converges_with_bounded_overshoot():
    pid = PID(T_CDES_OBJECT, PIDParams(kp=2.0, ki=0.8, kd=0.05, integral_limit=1.0, integral_zone=None))
    e0 = None
    hist = []
    for _, cmd in run_law(pid, T0, 20.0, DT):
        e0 = cmd.e if e0 is None else e0
        hist.append(cmd.e)
    hist = np.array(hist)
    # every component goes to zero and overshoots by < 25 % of its initial value
    assert np.all(np.abs(hist[-1]) < 1e-3 * np.abs(e0).max())
    overshoot = np.max(-hist * np.sign(e0), axis=0)
    assert np.all(overshoot < 0.25 * np.abs(e0) + 1e-9)


def _drifting_object(v):
    return lambda t: make_T(np.eye(3), np.asarray(v) * t)


@pytest.mark.parametrize("ki", [0.0, 0.5])
def test_integral_removes_steady_state_error_of_a_moving_target(ki):
    kp, speed = 1.0, 0.02  # object drifts 2 cm/s along world x
    pid = PID(T_CDES_OBJECT, PIDParams(kp=kp, ki=ki, integral_limit=1.0, integral_zone=None))
    T_start = offset_pose(np.zeros(3), np.zeros(3))
    cmds = list(run_law(pid, T_start, 30.0, DT, _drifting_object([speed, 0, 0])))
    final = cmds[-1][1].translation_error
    if ki == 0.0:  # P on an integrator with a ramp input: constant lag speed/kp
        assert final == pytest.approx(speed / kp, rel=0.05)
    else:
        assert final < 0.02 * speed / kp


def test_integral_term_is_clamped():
    lim = 0.01
    pid = PID(T_CDES_OBJECT, PIDParams(kp=0.0, ki=2.0, integral_limit=lim, integral_zone=None))
    T_c_o = invert(T0)
    for k in range(100):  # a constant error, the camera does not move
        cmd = pid.compute(T_c_o, k * DT)
    assert np.all(np.abs(2.0 * pid.integral) <= lim + 1e-15)
    np.testing.assert_allclose(np.abs(2.0 * pid.integral), lim)  # saturated in every component
    assert np.linalg.norm(cmd.v_c) > 0


def test_conditional_integration_while_output_saturated():
    u_lim = np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])
    pid = PID(
        T_CDES_OBJECT,
        PIDParams(kp=1.0, ki=1.0, integral_limit=10.0, output_limit=tuple(u_lim), integral_zone=None),
    )
    T = offset_pose(np.array([0.3, 0.0, 0.0]), np.zeros(3))
    ex, integral_of_e, windup = [], 0.0, []
    for _, cmd in run_law(pid, T, 15.0, DT):
        assert np.all(np.abs(cmd.v_c[:3]) <= u_lim[:3] + 1e-12)  # output limit respected
        ex.append(cmd.e[0])
        integral_of_e += cmd.e[0] * DT
        windup.append((pid.integral[0], integral_of_e))
    ex = np.array(ex)
    # during the saturated approach (first ~4 s at 5 cm/s) the integrator does not follow ∫e
    i_state, i_naive = windup[int(3.0 / DT)]
    assert i_naive > 0.3 and abs(i_state) < 0.05 * i_naive
    assert -ex.min() < 0.05 * 0.3  # overshoot below 5 % of the 30 cm step
    assert abs(ex[-1]) < 1e-3


def test_no_derivative_kick_and_filtered_derivative():
    rng = np.random.default_rng(0)
    pd = PID(T_CDES_OBJECT, PIDParams(kp=1.0, kd=0.5, derivative_tau_s=0.1))
    p = PID(T_CDES_OBJECT, PIDParams(kp=1.0))
    T_c_o = invert(T0)
    np.testing.assert_allclose(pd.compute(T_c_o, 0.0).v_c, p.compute(T_c_o, 0.0).v_c)
    raw, filt, e_prev = [], [], None
    for k in range(1, 300):
        noisy = T_c_o.copy()
        noisy[:3, 3] += rng.normal(scale=1e-3, size=3)  # 1 mm measurement noise
        cmd = pd.compute(noisy, k * DT)
        if e_prev is not None:
            raw.append((cmd.e[:3] - e_prev) / DT)
            filt.append(pd.derivative[:3].copy())
        e_prev = cmd.e[:3]
    assert np.std(filt) < 0.5 * np.std(raw)


def test_pid_rejects_negative_gains_and_vector_gains_work():
    with pytest.raises(ValueError):
        PIDParams(kp=-1.0)
    pid = PID(T_CDES_OBJECT, PIDParams(kp=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0), smooth_start_s=0.0))
    cmd = pid.compute(invert(T0), 0.0)
    assert np.allclose(cmd.v_c[3:], 0.0) and np.linalg.norm(cmd.v_c[:3]) > 0
    assert math.isfinite(cmd.gain)


def test_integral_runs_only_inside_the_zone():
    """Outside ``integral_zone`` a component's integral is held; inside, it integrates the error."""
    zone = (0.01, 0.01, 0.01, 1.0, 1.0, 1.0)
    pid = PID(T_CDES_OBJECT, PIDParams(kp=0.0, ki=1.0, integral_limit=1.0, integral_zone=zone))
    T_c_o = invert(offset_pose(np.array([0.05, 0.004, 0.0]), np.zeros(3)))  # camera does not move
    for k in range(31):
        cmd = pid.compute(T_c_o, k * DT)
    e = cmd.e
    assert abs(e[0]) > 0.01 and pid.integral[0] == 0.0  # x outside the zone: not integrated
    assert abs(e[1]) < 0.01
    np.testing.assert_allclose(pid.integral[1], 30 * DT * e[1], rtol=1e-9)  # y inside: ∫e dt


def test_default_gains_are_a_law_of_their_own():
    """The defaults are no constant-gain PBVS: a 5 cm / 10 deg step settles in under 2 s (PBVS with
    λ = 0.5 needs ~8 s), overshoots by less than 1 % of the step and 0.5 mm / 0.5 deg, and a constant
    2 mm/s, 0.5 deg/s bias leaves no steady-state error (PBVS with λ = 0.5: bias/λ)."""
    from servo_app.bench.servo_step import step_response

    bias = np.array([0.002, -0.002, 0.0, 0.0, 0.0, math.radians(0.5)])
    for b in (None, bias):
        r = step_response(PID(T_CDES_OBJECT, PIDParams()), T_CDES_OBJECT, bias=b, duration_s=6.0)
        for name, step, tol in (("translation", 0.05, 0.0005), ("rotation", math.radians(10.0), 0.00873)):
            m = r[name]  # tol: the convergence tolerance, m / rad
            assert m["settling_time_s"] is not None and m["settling_time_s"] < 2.0, (name, m)
            assert m["overshoot_pct"] < 1.0 and m["overshoot_pct"] / 100 * step < tol, (name, m)
            assert m["steady_state_error"] < 0.2 * tol, (name, m)
        ref = step_response(PBVS(T_CDES_OBJECT, PBVSParams(gain=0.5)), T_CDES_OBJECT, bias=b, duration_s=6.0)
        assert ref["translation"]["settling_time_s"] is None  # not within 2 % after 6 s
    assert ref["translation"]["steady_state_error"] > 0.9 * np.linalg.norm(bias[:3]) / 0.5  # still >= bias/λ
