"""drivers.mujoco.agv_path: geometry, speed profiles, keep-out and yaw-rate refusals, tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.mujoco.agv_path import (
    ArcPath,
    FigureEightPath,
    LinePath,
    LoopProfile,
    PathFollower,
    ShuttleProfile,
    build_path,
    chassis_distance,
    compose_pose,
    keepout_violation,
)
from drivers.mujoco.params import AGVParams
from servo_app.config import ConfigError, apply_overrides, load_config


def test_line_is_centred_on_the_start_along_its_heading():
    p = LinePath(0.24)
    assert (p.s_min, p.s_max, p.length) == pytest.approx((-0.12, 0.12, 0.24))
    a, b = p.point(0.05), p.point(0.5)
    assert (a.x, a.y, a.heading, a.curvature) == (0.05, 0.0, 0.0, 0.0)
    assert b.x == pytest.approx(0.12)  # clamped to the end


@pytest.mark.parametrize("radius", [0.4, -0.4])
def test_arc_is_tangent_to_the_start_and_curves_to_the_radius_sign(radius):
    p = ArcPath(radius, 0.6)
    assert p.length == pytest.approx(0.24)
    end = p.point(p.s_max)
    assert end.x == pytest.approx(abs(radius) * math.sin(0.3))
    assert end.y == pytest.approx(radius * (1 - math.cos(0.3)))
    assert end.heading == pytest.approx(math.copysign(0.3, radius))
    assert end.curvature == pytest.approx(1 / radius)
    # the centre of the circle is at (0, radius): every point is |radius| from it
    for pt in p.sample(0.01):
        assert math.hypot(pt.x, pt.y - radius) == pytest.approx(abs(radius))


def test_figure_eight_closes_crosses_at_the_start_and_has_smooth_bounded_curvature():
    p = FigureEightPath(0.40)
    start, half, lap = p.point(0.0), p.point(p.length / 2), p.point(p.length - 1e-9)
    assert (start.x, start.y, start.heading, start.curvature) == pytest.approx((0, 0, 0, 0), abs=1e-9)
    assert math.hypot(lap.x, lap.y) < 1e-6  # closed
    assert math.hypot(half.x, half.y) < 1e-6  # the second pass through the crossing
    assert abs(math.sin(half.heading)) > 0.5  # ... at an angle: a crossing, not a touch
    pts = np.array([(q.x, q.y) for q in p.sample(0.002)])
    tips = np.max(np.linalg.norm(pts[:, None] - pts[None, ::10], axis=2))
    assert tips == pytest.approx(0.40, rel=0.02)  # tip to tip
    ds = 1e-4
    for s in np.linspace(0.01, p.length - 0.01, 40):  # curvature = d heading / ds, heading = tangent
        a, b = p.point(s), p.point(s + ds)
        assert (b.heading - a.heading) / ds == pytest.approx(a.curvature, abs=0.02)
        c = p.point(s + 5e-3)  # the chord over 5 mm points along the heading half-way
        mid = p.point(s + 2.5e-3).heading
        assert math.atan2(c.y - a.y, c.x - a.x) == pytest.approx(math.remainder(mid, 2 * math.pi), abs=1e-3)
        assert abs(a.curvature) <= p.max_curvature + 1e-9
    assert p.max_curvature == pytest.approx(1 / (0.177 * 0.40), rel=0.01)


def _profile_samples(profile, t_end, dt=1e-3):
    t = np.arange(0.0, t_end, dt)
    return t, np.array([profile.state(float(x)) for x in t])


def test_shuttle_goes_end_to_end_at_the_cruise_speed_within_the_acceleration():
    prof = ShuttleProfile(-0.12, 0.12, 0.10, 0.25)
    _, st = _profile_samples(prof, 12.0)
    s, v, a = st.T
    assert s.min() == pytest.approx(-0.12, abs=1e-6) and s.max() == pytest.approx(0.12, abs=1e-6)
    assert np.abs(v).max() == pytest.approx(0.10, abs=1e-9)
    assert np.abs(a).max() <= 0.25 + 1e-9
    assert np.allclose(np.diff(s) / 1e-3, v[:-1], atol=2e-3)  # s, v and a are consistent
    assert np.allclose(np.diff(v) / 1e-3, a[:-1], atol=2e-3)
    assert np.any(v < -0.099) and np.any(v > 0.099)  # both directions


def test_short_legs_never_reach_the_speed_and_loops_cruise_for_ever():
    short = ShuttleProfile(-0.01, 0.01, 0.20, 0.25)
    _, st = _profile_samples(short, 3.0)
    assert 0.0 < np.abs(st[:, 1]).max() < 0.2 and np.abs(st[:, 0]).max() <= 0.01 + 1e-9
    loop = LoopProfile(0.10, 0.25)
    s, v, a = loop.state(30.0)
    assert v == 0.10 and a == 0.0 and s == pytest.approx(0.10 * 30.0 - 0.5 * 0.10 * loop.ramp.ramp_s)


@pytest.mark.parametrize("kind", ["line", "arc", "figure_eight"])
def test_every_default_path_clears_the_keep_out_from_the_default_start(kind):
    agv = AGVParams(path={"kind": kind})
    assert keepout_violation(agv.start, agv.size, agv.keepout_radius, agv.path) is None
    d = min(
        chassis_distance(compose_pose(agv.start, (q.x, q.y, q.heading)), agv.size)
        for q in build_path(agv.path).sample()
    )
    assert agv.keepout_radius <= d < agv.keepout_radius + 0.05  # checked, and close: a real constraint


def test_a_path_into_the_keep_out_is_one_config_error_naming_the_keys():
    cfg = load_config("config/sim.yaml")
    with pytest.raises(ConfigError) as exc:
        apply_overrides(cfg, {"sim.agv.start": [0.32, 0.0, 0.0]})
    text = str(exc.value)
    assert "sim.agv.path" in text and "sim.agv.keepout_radius" in text and "robot base" in text
    assert len(text.strip().splitlines()) == 1
    with pytest.raises(ValidationError, match="keepout_radius"):
        AGVParams(path={"kind": "arc", "radius": 0.3, "sweep": 1.2})


def test_a_speed_beyond_the_yaw_rate_or_the_limits_is_refused():
    cfg = load_config("config/sim.yaml")
    with pytest.raises(ConfigError, match=r"omega_max"):
        apply_overrides(cfg, {"sim.agv.path.kind": "figure_eight", "sim.agv.path.speed": 0.2})
    with pytest.raises(ConfigError, match=r"path\.speed.*v_max"):
        apply_overrides(cfg, {"sim.agv.path.speed": 0.6})
    with pytest.raises(ConfigError, match=r"path\.accel.*accel_max"):
        apply_overrides(cfg, {"sim.agv.path.accel": 0.8})
    with pytest.raises(ValueError, match="omega_max"):
        PathFollower(AGVParams(path={"kind": "figure_eight"}), speed=0.2)


def _unicycle(follower: PathFollower, agv: AGVParams, seconds: float, dt: float = 1e-3):
    """Kinematic differential drive with the simulator's acceleration limiter, the follower every period."""
    x = y = th = v = w = 0.0
    period = agv.path.period
    vc = wc = 0.0
    out = []
    for k in range(round(seconds / dt)):
        t = k * dt
        if k % round(period / dt) == 0:
            cmd = follower.command(t, (x, y, th), v, period, w)
            vc, wc = cmd.v, cmd.omega
            ref = follower.path.point(follower.profile.state(t)[0])
            out.append((t, x, y, th, v, ref, cmd))
        v += float(np.clip(vc - v, -agv.accel_max * dt, agv.accel_max * dt))
        w += float(np.clip(wc - w, -agv.alpha_max * dt, agv.alpha_max * dt))
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
    return out


@pytest.mark.parametrize(("kind", "speed"), [("line", 0.2), ("arc", 0.2), ("figure_eight", 0.1)])
def test_the_follower_tracks_each_path_on_a_kinematic_agv(kind, speed):
    agv = AGVParams(path={"kind": kind})
    f = PathFollower(agv, speed)
    trace = _unicycle(f, agv, 20.0)
    err = [math.hypot(x - ref.x, y - ref.y) for t, x, y, th, v, ref, cmd in trace if t > 1.0]
    assert max(err) < 2e-3, max(err)
    assert max(abs(v) for *_, v, _, _ in trace) > 0.95 * speed
    assert f.stop_reason is None


def test_the_agv_stops_short_of_the_keep_out_when_it_would_enter_it():
    agv = AGVParams(start=(0.45, 0.0, math.pi))  # the line's near end is 0.18 m from the base
    tight = agv.model_copy(update={"keepout_radius": 0.21})  # as if the path were not checked
    f = PathFollower(tight, 0.2)
    trace = _unicycle(f, tight, 4.0)
    dist = [chassis_distance(compose_pose(tight.start, (x, y, th)), tight.size) for _, x, y, th, *_ in trace]
    assert f.stop_reason is not None and "robot base" in f.stop_reason
    assert min(dist) >= 0.21 - 1e-3  # it stopped before entering
    assert trace[-1][4] == pytest.approx(0.0, abs=1e-9) and trace[-1][6].stopped  # at rest, latched
