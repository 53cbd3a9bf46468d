"""The Cartesian workspace guard alone: slows and stops before a boundary, free away from it, goal checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from drivers.transforms import R_from_euler_paper, make_T
from drivers.types import PANDA_Q_READY
from servo_app.control import JointMapper, JointMappingParams, PandaKinematics
from servo_app.control.workspace import (
    PANDA_REACH_M,
    HalfSpace,
    WorkspaceBox,
    WorkspaceGuard,
    WorkspaceParams,
    boundaries,
)

#: A camera 0.1 m along the flange z axis (T_flange_camera), axes aligned.
X = make_T(np.eye(3), [0.0, 0.0, 0.1])
V_MAX = 0.25
#: Only a wall at y <= 0.5 m (no box, table far below): one boundary to reason about.
WALL = WorkspaceParams(
    box=None, half_spaces=(HalfSpace(name="wall", n=(0.0, -2.0, 0.0), d=1.0),), table_z_m=-1.5
)


def guard(params: WorkspaceParams = WALL) -> WorkspaceGuard:
    return WorkspaceGuard(params, X, V_MAX)


def at(p: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
    """``T_base_flange`` with the flange at ``p`` (m)."""
    return make_T(np.eye(3) if R is None else R, p)


def twist(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.concatenate([np.asarray(v, float), np.asarray(w, float)])


def test_boundaries_of_a_box_half_spaces_and_the_table() -> None:
    params = WorkspaceParams(
        box=WorkspaceBox(min=(-0.1, -0.2, 0.0), max=(0.8, 0.3, 1.0)),
        half_spaces=(HalfSpace(name="wall", n=(0.0, 0.0, 3.0), d=-0.6),),  # z >= 0.2 m, unnormalised
        table_z_m=0.05,
        min_camera_height_m=0.1,
    )
    b = boundaries(params)
    assert len(b) == 6 + 1 + 1
    g = WorkspaceGuard(params, X, V_MAX)
    d = g.distances(np.array([0.4, 0.0, 0.5]))
    np.testing.assert_allclose(d, [0.5, 0.4, 0.2, 0.3, 0.5, 0.5, 0.3, 0.35])  # m, the unit normals
    assert "wall" in b[6].label and "table" in b[7].label and "0.15 m" in b[7].label


def test_approaching_a_plane_slows_down_and_stops_before_it() -> None:
    g = guard()
    p, dt = np.array([0.3, 0.3, 0.5]), 1e-3  # flange 0.2 m from the wall; the camera is at the same y
    push = twist(v=(0.0, V_MAX, 0.0))
    speeds, gaps = [], []
    for _ in range(3000):
        gaps.append(0.5 - p[1])
        u = g.limit(at(p), push).V[:3]  # no rotation, identity orientation: both points move with v
        speeds.append(u[1])
        p = p + u * dt
    gaps_a, speeds_a = np.array(gaps), np.array(speeds)
    assert np.all(gaps_a > 0.0) and 0.5 - p[1] > 0.0  # never at or beyond the wall
    assert gaps_a[-1] < 1e-3  # but it got there
    assert speeds_a[0] == pytest.approx(V_MAX)  # full speed far from it
    assert np.all(np.diff(speeds_a) <= 1e-12)  # then only slower
    inside = gaps_a < WALL.margin_m
    np.testing.assert_allclose(speeds_a[inside], V_MAX * gaps_a[inside] / WALL.margin_m, rtol=1e-9)


def test_moving_away_or_along_the_boundary_is_free() -> None:
    g = guard()
    T = at(np.array([0.3, 0.49, 0.5]))  # 10 mm from the wall
    for V in (twist(v=(0.0, -0.2, 0.0)), twist(v=(0.2, 0.0, 0.1)), twist(w=(0.0, 0.0, 0.4))):
        res = g.limit(T, V)
        np.testing.assert_allclose(res.V, V)
        assert res.limited == ()
    # into the wall and along it: only the part towards it is limited
    res = g.limit(at(np.array([0.3, 0.5, 0.5])), twist(v=(0.2, 0.1, -0.05)))  # at the wall
    np.testing.assert_allclose(res.V[:3], [0.2, 0.0, -0.05], atol=1e-9)
    assert res.limited and all("wall" in name for name in res.limited)


def test_inside_the_box_far_from_every_boundary_nothing_changes() -> None:
    g = guard(WorkspaceParams())
    T = at(np.array([0.3, 0.0, 0.6]), R_from_euler_paper(np.pi, 0.0, 0.0))
    rng = np.random.default_rng(0)
    for _ in range(20):
        V = np.concatenate([rng.uniform(-0.25, 0.25, 3), rng.uniform(-0.5, 0.5, 3)])
        res = g.limit(T, V)
        np.testing.assert_array_equal(res.V, V)
        assert res.limited == () and g.feasible_scale(T, V) == 1.0


def test_a_rotation_that_swings_the_camera_into_the_wall_is_limited() -> None:
    g = guard()
    T = at(np.array([0.3, 0.49, 0.5]))  # flange and camera (0.1 m above it) 10 mm from the wall
    w = twist(w=(-1.0, 0.0, 0.0))  # about base x: moves the camera towards +y at 0.1 m/s, not the flange
    r = X[:3, 3]

    def towards_wall(V: np.ndarray, point: np.ndarray) -> float:
        return float((V[:3] + np.cross(V[3:], point))[1])  # identity orientation: base = flange axes

    assert towards_wall(w, r) == pytest.approx(0.1)
    res = g.limit(T, w)
    allowed = V_MAX * 0.01 / WALL.margin_m
    assert towards_wall(res.V, r) == pytest.approx(allowed)  # the camera approaches no faster than allowed
    assert towards_wall(res.V, np.zeros(3)) <= 0.0  # the flange does not approach either
    assert res.V[3] == pytest.approx(-1.0, rel=0.01)  # and the rotation itself is kept
    assert res.limited == ("camera: half-space 'wall'",)


def test_every_constraint_holds_after_the_guard_at_a_box_corner() -> None:
    params = WorkspaceParams(box=WorkspaceBox(min=(0.0, -0.5, 0.0), max=(0.5, 0.5, 1.0)), table_z_m=0.0)
    g = WorkspaceGuard(params, X, V_MAX)
    T = at(np.array([0.49, 0.49, 0.5]))  # 10 mm from two faces
    res = g.limit(T, twist(v=(0.2, 0.2, 0.0)))
    G, b = g.constraints(T)
    assert np.all(G @ res.V + b >= -1e-9)
    assert np.linalg.norm(res.V) < np.linalg.norm([0.2, 0.2])


@settings(max_examples=60, deadline=None)
@given(
    p=st.tuples(st.floats(-0.4, 1.0), st.floats(-0.8, 0.8), st.floats(-0.1, 1.3)),
    rpy=st.tuples(st.floats(-3.2, 3.2), st.floats(-1.5, 1.5), st.floats(-3.2, 3.2)),
    V=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
)
def test_the_guarded_twist_always_satisfies_every_constraint(p, rpy, V) -> None:
    g = guard(WorkspaceParams())
    T = at(np.array(p), R_from_euler_paper(*rpy))
    V = np.array(V)
    res = g.limit(T, V)
    G, b = g.constraints(T)
    assert np.all(G @ res.V + b >= -1e-6)
    assert np.linalg.norm(res.V) <= np.linalg.norm(V) + 1e-9  # never faster than asked
    assert 0.0 <= g.feasible_scale(T, V) <= 1.0


def test_out_of_reach_and_outside_goals() -> None:
    g = guard(WorkspaceParams())
    ok = at(np.array([0.45, 0.0, 0.45]))
    assert g.goal_problem(ok) is None
    far = at(np.array([1.0, 0.3, 0.8]))
    problem = g.goal_problem(far)
    need = np.linalg.norm(np.array([1.0, 0.3, 0.8]) - [0.0, 0.0, 0.333])
    assert problem is not None and problem.kind == "out_of_reach"
    assert str(problem) == f"target out of reach: needs {need:.2f} m, reach 0.85 m"
    low = at(np.array([0.45, 0.0, 0.12]), R_from_euler_paper(np.pi, 0.0, 0.0))  # camera at 0.02 m
    problem = g.goal_problem(low)
    assert problem is not None and problem.kind == "outside_workspace"
    assert str(problem).startswith("desired camera pose outside the workspace: the camera at [0.450, ")
    assert "130 mm beyond the minimum height above the table (z >= 0.15 m)" in str(problem)
    assert "\n" not in str(problem)


def test_the_mapping_keeps_the_camera_above_the_table_and_keeps_sliding() -> None:
    kin = PandaKinematics()
    mapper = JointMapper(kin, X)
    floor = mapper.params.workspace.min_camera_height_m
    q, dt = PANDA_Q_READY.copy(), 1e-3
    heights, xs = [], []
    for _ in range(4000):
        T_bc = kin.fk(q) @ X
        v_base = np.array([0.03, 0.0, -0.25])  # down into the table, a little forward
        cmd = mapper.map(np.concatenate([T_bc[:3, :3].T @ v_base, np.zeros(3)]), q)
        q = q + cmd.dq * dt
        T_bc = kin.fk(q) @ X
        heights.append(T_bc[2, 3])
        xs.append(T_bc[0, 3])
    assert min(heights) >= floor and heights[-1] < floor + 1e-3
    assert xs[-1] - xs[-500] > 0.03 * 0.5 * dt * 500  # along the table it still moves
    assert "workspace" in cmd.report.limited


def test_without_the_guard_the_same_command_goes_through_the_table_height() -> None:
    kin = PandaKinematics()
    mapper = JointMapper(kin, X, params=JointMappingParams(workspace=WorkspaceParams(enabled=False)))
    assert mapper.workspace is None
    q = PANDA_Q_READY.copy()
    for _ in range(2500):
        T_bc = kin.fk(q) @ X
        q = q + mapper.map(np.concatenate([T_bc[:3, :3].T @ [0, 0, -0.25], np.zeros(3)]), q).dq * 1e-3
    assert (kin.fk(q) @ X)[2, 3] < 0.15
    mapper.check_goal(make_T(np.eye(3), [5.0, 0.0, 0.0]))  # no goal check either


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"box": {"min": [0.5, 0, 0], "max": [0.4, 1, 1]}}, "expected min < max on every axis (not on x)"),
        ({"half_spaces": [{"name": "wall", "n": [0, 0, 0], "d": 1.0}]}, "expected a non-zero normal"),
        ({"table_z_m": 0.5, "min_camera_height_m": 0.8}, "room between the table and the top of the box"),
        ({"reach_m": 1.2}, "less than or equal to 0.855"),
        ({"margin_m": 0.0}, "greater than 0"),
    ],
)
def test_bad_workspaces_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        WorkspaceParams.model_validate(kwargs)


def test_defaults_hold_the_ready_pose_and_the_documented_reach() -> None:
    p = WorkspaceParams()
    assert p.enabled and p.reach_m == PANDA_REACH_M == 0.855 and p.min_camera_height_m == 0.15
    g = WorkspaceGuard(p, X, V_MAX)
    T_ready = PandaKinematics().fk(PANDA_Q_READY)
    assert g.outside(T_ready) is None
    gap, _ = g.clearance(T_ready)
    assert gap > p.margin_m  # the guard does not act at the start
