"""Step response of the pose laws (the ``step`` section of ``rgbd-servo bench servo``).

The camera starts displaced from its desired pose c* by a step of
``translation_m`` along a fixed direction and ``rotation_deg`` about a fixed
axis (both in c*), and is driven by the law at 1 kHz on its true pose, as the
predictive servo update does (``servo_app.loop.servo_update``: the law sees
``FK(q)`` and the target estimate, so the loop has no vision delay). The plant
between the law's twist and the camera motion:

* the mapping's Cartesian caps (``servo.mapping.v_max`` / ``omega_max``, direction kept);
* a first-order lag of ``lag_s`` (the smoother's jerk-limited response and the arm);
* optionally a constant disturbance twist ``bias`` (camera frame, m/s and rad/s) added to
  what the camera does, e.g. a calibration or velocity-tracking bias, or a slow target drift
  without feed-forward.

Reported per law and for translation and rotation separately, on the error
projected onto the step direction (``y = 1 - e·ê₀/|e₀|``, 0 at the start, 1 at c*):
rise time (10 % -> 90 %), overshoot (``max y - 1``, % of the step), settling time
(last exit from the ±2 % band, s) and the steady-state error (mean of ‖e‖ over the
last 0.5 s: m and rad).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from drivers.transforms import R_from_thetau, compose, exp6, invert, make_T
from servo_app.config import AppConfig
from servo_app.control.joint_mapping import cap_twist
from servo_app.control.law import PoseServoLaw
from servo_app.control.pbvs import PBVS, PBVSParams
from servo_app.control.pid import PID, PIDParams

#: Step directions in the desired camera frame c*: translation (unit), rotation axis (unit).
STEP_DIRECTION = np.array([1.0, -1.0, 0.5]) / 1.5
STEP_AXIS = np.array([0.0, 0.6, 0.8])
#: Band of the settling time, fraction of the step.
SETTLE_BAND = 0.02


def _metrics(t: np.ndarray, y: np.ndarray, e_norm: np.ndarray, tail_s: float = 0.5) -> dict[str, Any]:
    """Rise time (s), overshoot (%), settling time (s) of ``y`` (0 -> 1) and the final ‖e‖."""

    def first(mask: np.ndarray) -> float | None:
        idx = np.flatnonzero(mask)
        return None if not idx.size else float(t[idx[0]])

    t10, t90 = first(y >= 0.1), first(y >= 0.9)
    outside = np.flatnonzero(np.abs(1.0 - y) > SETTLE_BAND)
    settled = outside.size == 0 or outside[-1] < len(t) - 1
    t_settle = 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, len(t) - 1)])
    tail = t >= t[-1] - tail_s
    return {
        "rise_time_s": None if t10 is None or t90 is None else round(t90 - t10, 4),
        "overshoot_pct": round(100.0 * max(0.0, float(y.max()) - 1.0), 3),
        "settling_time_s": round(t_settle, 4) if settled else None,
        "steady_state_error": float(f"{float(e_norm[tail].mean()):.4g}"),
    }


def step_response(
    law: PoseServoLaw,
    T_cdes_object: np.ndarray,
    *,
    translation_m: float = 0.05,
    rotation_deg: float = 10.0,
    v_max: float = 0.25,
    omega_max: float = 0.5,
    lag_s: float = 0.03,
    bias: np.ndarray | None = None,
    duration_s: float = 8.0,
    dt: float = 1e-3,
) -> dict[str, Any]:
    """The law's step response (see module docstring); units m, rad, s, m/s, rad/s."""
    T_cdes_c = make_T(R_from_thetau(math.radians(rotation_deg) * STEP_AXIS), translation_m * STEP_DIRECTION)
    T_o_c = compose(invert(T_cdes_object), T_cdes_c)  # camera pose in the object frame
    d = np.zeros(6) if bias is None else np.asarray(bias, dtype=np.float64)
    v_cam = np.zeros(6)
    alpha = dt / (lag_s + dt) if lag_s > 0 else 1.0
    n = round(duration_s / dt) + 1
    t = np.arange(n) * dt
    e = np.zeros((n, 6))
    law.reset()
    for k in range(n):
        cmd = law.compute(invert(T_o_c), float(t[k]))
        e[k] = cmd.features.e
        v_cmd, _ = cap_twist(cmd.v_c, v_max, omega_max)
        v_cam = v_cam + alpha * (v_cmd - v_cam)
        T_o_c = compose(T_o_c, exp6((v_cam + d) * dt))
    out: dict[str, Any] = {}
    for name, sl in (("translation", slice(0, 3)), ("rotation", slice(3, 6))):
        e0 = e[0, sl]
        y = 1.0 - e[:, sl] @ e0 / float(e0 @ e0)
        out[name] = _metrics(t, y, np.linalg.norm(e[:, sl], axis=1))
    return out


def laws_to_compare(cfg: AppConfig) -> dict[str, PoseServoLaw]:
    """``pid``: the config's ``servo.pid``; ``pbvs_constant``: PBVS with the constant gain the PID's
    defaults used to reproduce (0.5 1/s); ``pbvs``: the config's ``servo.pbvs`` (adaptive by default)."""
    T = cfg.servo.T_cdes_object
    pid = cfg.servo.law_params("pid")
    assert isinstance(pid, PIDParams)
    pbvs = cfg.servo.law_params("pbvs")
    assert isinstance(pbvs, PBVSParams)
    return {
        "pid": PID(T, pid),
        "pbvs_constant": PBVS(T, PBVSParams(gain=0.5, smooth_start_s=pbvs.smooth_start_s)),
        "pbvs": PBVS(T, pbvs),
    }


def bench_step(
    cfg: AppConfig,
    *,
    translation_m: float = 0.05,
    rotation_deg: float = 10.0,
    bias: tuple[float, ...] = (0.002, -0.002, 0.0, 0.0, 0.0, math.radians(0.5)),
) -> dict[str, Any]:
    """Step response of pid vs pbvs, without and with a constant disturbance ``bias`` (m/s, rad/s)."""
    m = cfg.servo.mapping
    common = {
        "translation_m": translation_m,
        "rotation_deg": rotation_deg,
        "v_max": m.v_max,
        "omega_max": m.omega_max,
    }
    res: dict[str, Any] = {
        "step": {"translation_m": translation_m, "rotation_deg": rotation_deg},
        "plant": {"lag_s": 0.03, "v_max": m.v_max, "omega_max": m.omega_max, "rate_hz": 1000},
        "settle_band": SETTLE_BAND,
        "bias": list(bias),
        "pid_params": cfg.servo.law_params("pid").model_dump(mode="json"),
    }
    for case, b in (("nominal", None), ("bias", np.array(bias))):
        res[case] = {
            name: step_response(law, cfg.servo.T_cdes_object, bias=b, **common)
            for name, law in laws_to_compare(cfg).items()
        }
    return res
