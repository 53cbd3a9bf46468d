"""Paper 2's compensation: the motion that collects the pairs (mock arm), the fit's refusals, the file."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.mock.robot import MockRobot
from drivers.transforms import T_from_xyz_rpy
from servo_app.control.kinematics import PandaKinematics
from servo_app.endpoint.compensation_motion import (
    MarkerMeasurement,
    MarkerPose,
    MotionOptions,
    PosePair,
    collect_pairs,
    compensation_document,
    fit_pairs,
    save_compensation,
)
from servo_app.endpoint.estimator import EndpointParams, load_compensation

#: The marker 0.16 m along the flange z (config/stereo-sim.yaml's hand_eye).
X = T_from_xyz_rpy((0.0, 0.0, 0.16), (0.0, 0.0, 0.0))
#: A head error as a rigid map of the true points (base frame): what the head "sees".
T_HEAD = T_from_xyz_rpy((0.02, -0.01, 0.005), np.radians([1.0, -1.5, 2.0]))
FAST = MotionOptions(speed_factor=0.5, settle_s=0.05, frames=2)


class _Camera:
    """Hands out placeholder frames: the measurement below does not look at them."""

    def __init__(self) -> None:
        self.reads = 0

    def read(self, timeout: float = 1.0) -> object:
        self.reads += 1
        return object()


def _plan(kin: PandaKinematics, q0: np.ndarray, n: int) -> list[MarkerPose]:
    rng = np.random.default_rng(3)
    out = []
    for _ in range(n):
        q = q0 + rng.uniform(-0.15, 0.15, 7)
        T = kin.fk(q)
        out.append(MarkerPose(q, T, (T @ X)[:3, 3]))
    return out


def _pairs(n: int, lost: frozenset[int] = frozenset()) -> list[PosePair]:
    """``n`` pairs on a spread of FK points with the head error applied, ``lost`` ones skipped."""
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        p_fk = rng.uniform([0.3, -0.5, 0.18], [0.6, -0.1, 0.33])
        if k in lost:
            out.append(PosePair(f"pose {k + 1}/{n}", reason="marker: not in the left view"))
            continue
        p_vis = T_HEAD[:3, :3] @ p_fk + T_HEAD[:3, 3] + rng.normal(0, 2e-4, 3)
        out.append(PosePair(f"pose {k + 1}/{n}", p_vis, p_fk, np.zeros(7)))
    return out


def test_the_arm_moves_through_the_poses_measures_each_and_returns_to_its_start() -> None:
    kin = PandaKinematics()
    robot, camera = MockRobot(), _Camera()
    robot.open()
    try:
        q0 = robot.state().q.copy()
        plan = _plan(kin, q0, 5)
        visits: list[np.ndarray] = []

        def measure(frame: object) -> MarkerMeasurement:
            q = robot.state().q
            visits.append(q.copy())
            if np.max(np.abs(q - plan[1].q)) < 3e-3:  # at the second pose the arm hides the marker
                return MarkerMeasurement(None, "marker: partly hidden in the right view (blob 40 px, 31%)")
            p = (kin.fk(q) @ X)[:3, 3]
            return MarkerMeasurement(T_HEAD[:3, :3] @ p + T_HEAD[:3, 3])

        asked: list[str] = []
        pairs = collect_pairs(
            robot,
            camera,  # type: ignore[arg-type]
            plan,
            measure,
            lambda q: (kin.fk(q) @ X)[:3, 3],
            options=FAST,
            confirm=lambda text: asked.append(text) or True,
            say=lambda _text: None,
        )
        assert pairs is not None and len(asked) == 1 and "5 poses" in asked[0]
        assert [p.used for p in pairs] == [True, False, True, True, True]
        assert pairs[1].reason.startswith("marker: partly hidden in the right view")
        for pose, pair in zip(plan, pairs, strict=True):
            if pair.used:
                assert pair.q is not None and np.max(np.abs(pair.q - pose.q)) < 3e-3
                np.testing.assert_allclose(pair.p_fk, (kin.fk(pair.q) @ X)[:3, 3])
        np.testing.assert_allclose(robot.state().q, q0, atol=3e-3)  # back at the start
        assert not robot.is_active
        assert robot.violations == []  # every 1 ms sample within the Panda's rate limits
    finally:
        robot.close()


def test_nothing_moves_when_the_motion_is_not_confirmed() -> None:
    kin = PandaKinematics()
    robot, camera = MockRobot(), _Camera()
    robot.open()
    try:
        q0 = robot.state().q.copy()
        n_samples = len(robot.history())
        pairs = collect_pairs(
            robot,
            camera,  # type: ignore[arg-type]
            _plan(kin, q0, 4),
            lambda f: MarkerMeasurement(None, "unused"),
            lambda q: np.zeros(3),
            options=FAST,
            confirm=lambda text: False,
        )
        assert pairs is None
        assert not robot.is_active and len(robot.history()) == n_samples and camera.reads == 0
        np.testing.assert_array_equal(robot.state().q, q0)
    finally:
        robot.close()


def test_the_fit_removes_the_head_error_and_reports_every_pose() -> None:
    fit = fit_pairs(_pairs(8, lost=frozenset({2})))
    c = fit.compensation
    assert c.n == 7 and c.rms_before_m > 0.015 and c.rms_after_m < 5e-4
    assert len(fit.before_m) == len(fit.after_m) == 7 and max(fit.after_m) < 1e-3
    text = fit.summary()
    assert re.search(r"pose 3/8 +skipped: marker: not in the left view", text)
    assert "residual before: RMS" in text and "after: RMS" in text and "(7 pairs, 1 skipped)" in text


def test_too_few_usable_poses_is_one_clear_error_naming_the_skipped_ones() -> None:
    with pytest.raises(ValueError, match=r"only 3 usable pose\(s\) of 6; the fit needs at least 4") as exc:
        fit_pairs(_pairs(6, lost=frozenset({0, 2, 5})))
    assert "pose 1/6: marker: not in the left view" in str(exc.value)
    line = [PosePair(f"p{k}", np.array([0.3 + 0.02 * k, -0.2, 0.2]), np.zeros(3)) for k in range(6)]
    with pytest.raises(ValueError, match="on a line"):
        fit_pairs(line)


def test_the_stored_file_round_trips_through_the_estimators_loader(tmp_path: Path) -> None:
    fit = fit_pairs(_pairs(8))
    path = save_compensation(tmp_path / "comp.yaml", compensation_document(fit, {"config": "x.yaml"}))
    back = load_compensation(path)
    np.testing.assert_allclose(back.T, fit.compensation.T)
    assert back.n == 8 and back.rms_after_m == pytest.approx(fit.compensation.rms_after_m)
    doc = yaml.safe_load(path.read_text())
    assert len(doc["poses"]) == 8 and doc["config"] == "x.yaml"
    with pytest.raises(FileExistsError, match="--force replaces it"):
        save_compensation(path, compensation_document(fit))
    save_compensation(path, compensation_document(fit), overwrite=True)


@pytest.mark.parametrize(
    ("T", "why"),
    [
        ([[np.nan, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "not finite"),
        ([[1, 0, 0, np.inf], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "not finite"),
        ([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "not a rigid transform"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], "expected a 4x4 matrix, got shape"),
    ],
)
def test_a_compensation_that_is_not_finite_and_rigid_is_refused_and_not_written(
    tmp_path: Path, T: list, why: str
) -> None:
    doc = compensation_document(fit_pairs(_pairs(6)))
    doc["compensation"]["T"] = T
    path = tmp_path / "comp.yaml"
    with pytest.raises(ValueError, match=why):
        save_compensation(path, doc)
    assert not path.exists()
    path.write_text(yaml.safe_dump(doc))  # written by something else: the estimator refuses it
    with pytest.raises(ValueError, match=f"compensation_file: {path}: not a compensation file.*{why}"):
        load_compensation(path)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("compensation: [1, 2\n", "not valid YAML: expected ',' or ']'"),
        ("just some words\n", "no 'compensation' mapping at its top level"),
        ("", "no 'compensation' mapping at its top level"),
        ("compensation:\n  T: [[1, 0, 0, 0]]\n", "missing rms_before_m, rms_after_m, pairs"),
        (
            "compensation: {T: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], rms_before_m: 0.01, "
            "rms_after_m: -1, pairs: 6}\n",
            "rms_after_m: expected a finite number >= 0",
        ),
        (
            "compensation: {T: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], rms_before_m: 0.01, "
            "rms_after_m: 0.001, pairs: 2}\n",
            "pairs: expected an integer >= 4",
        ),
    ],
)
def test_a_garbled_compensation_yaml_is_a_clear_error_at_config_time(
    tmp_path: Path, text: str, why: str
) -> None:
    path = tmp_path / "comp.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=why):
        load_compensation(path)
    # the config names it: refused when the config is validated, before any device opens
    with pytest.raises(ValueError, match=f"(?s)compensation_file.*got '{path}': .*{why}"):
        EndpointParams.model_validate({"compensation_file": str(path)})
    with pytest.raises(ValueError, match="the file does not exist"):
        EndpointParams.model_validate({"compensation_file": str(tmp_path / "missing.yaml")})


def test_the_planned_poses_are_spread_in_both_views_within_the_limits_and_their_moves_are_safe() -> None:
    from drivers.mujoco.cameras import look_at_T
    from drivers.types import PANDA_LIMITS, PANDA_Q_READY, Intrinsics
    from servo_app.control.workspace import WorkspaceGuard, WorkspaceParams
    from servo_app.endpoint.compensation_motion import HeadView, path_problem, plan_marker_poses, rest_to_rest

    kin = PandaKinematics()
    intr = Intrinsics(700.0, 700.0, 319.5, 239.5, 640, 480)
    T_left_right = T_from_xyz_rpy((0.0635, 0.0, 0.0), (0.0, 0.0, 0.0))
    view = HeadView(
        look_at_T(np.array([0.45, -1.0, 0.65]), np.array([0.46, -0.3, 0.12])), intr, intr, T_left_right
    )
    guard = WorkspaceGuard(WorkspaceParams(min_camera_height_m=0.1), X, 0.25)
    limits = PANDA_LIMITS.scaled(0.2)
    q0 = np.asarray(PANDA_Q_READY, dtype=np.float64)
    R = np.diag([1.0, -1.0, -1.0])  # flange z down
    plan = plan_marker_poses(
        kin, q0, X, view, R, 8, np.random.default_rng(0), limits=limits, guard=guard,
        z_range=(0.18, 0.33), min_path_z=0.13, marker_radius_m=0.018,
    )  # fmt: skip
    assert len(plan) == 8
    p = np.array([pose.p_marker for pose in plan])
    assert np.all((p[:, 2] > 0.18 - 1e-3) & (p[:, 2] < 0.33 + 1e-3))
    assert np.ptp(p[:, 0]) > 0.2 and np.ptp(p[:, 1]) > 0.2 and np.ptp(p[:, 2]) > 0.08  # spread in 3-D
    for pose in plan:
        assert view.in_view(pose.p_marker, 0.018, 0.1)
        assert np.all(pose.q > PANDA_LIMITS.q_min + 0.099) and np.all(pose.q < PANDA_LIMITS.q_max - 0.099)
        np.testing.assert_allclose(pose.T_base_flange[:3, :3], R, atol=1e-2)
    qs = [q0, *(pose.q for pose in plan), q0]
    for a, b in itertools.pairwise(qs):
        assert path_problem(kin, rest_to_rest(a, b, limits), X, guard, 0.13) is None


def test_the_unattended_fit_refuses_a_real_arm() -> None:
    from servo_app.config import load_config
    from servo_app.endpoint.compensation_motion import fit_in_sim

    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / "lab.yaml")
    with pytest.raises(ValueError, match=re.escape("robot.backend 'panda' is not simulated")):
        fit_in_sim(cfg)
