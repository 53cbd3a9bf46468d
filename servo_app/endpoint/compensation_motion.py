"""The short automatic motion that collects paper 2's compensation pairs, and the stored result.

``rgbd-servo calibrate compensation`` (:mod:`servo_app.commands.calibrate`) runs it:

1. :func:`plan_marker_poses` proposes ``n`` gripper poses whose marker is spread over a
   layer of the head's view above the objects: marker positions on the rays of random
   left-image points, at heights in ``z_range`` (base frame, m), kept when the marker is
   predicted inside both views (through the head calibration the estimator believes), the
   marker and the flange are inside the servo workspace (``servo.mapping.workspace``), the
   flange is turned like the goal (z down, ``goal_yaw_deg``) and IK reaches it within the
   joint limits (with a margin). The most spread-out ones (farthest-point order) are
   visited in a short joint-space order; the jerk-limited rest-to-rest trajectory of each
   move (the same ruckig profile :func:`calibration.motion.move_to` streams) is checked
   sample by sample: marker and flange stay in the workspace and the marker at least
   ``min_path_z`` high (above the objects).
2. :func:`collect_pairs` asks for confirmation once (``confirm``), activates the arm and
   drives it through the poses with :func:`calibration.motion.move_to` (the hand-eye
   wizard's motion: one jerk-limited velocity sample per control period, a hold, a trim),
   then at each pose checks that the arm holds still and measures the marker over a few
   frames (:func:`measure_marker`: the endpoint estimator's own silhouette-corrected,
   outline-fitted triangulation, base frame through the head calibration, **uncompensated**). It pairs
   the mean with the marker's FK position ``(FK(q) · T_flange_marker)`` origin (pinocchio,
   ``hand_eye.T_flange_camera``). A pose where the marker is not found, partly hidden (its
   blob smaller than ``MIN_MARKER_AREA_FRACTION`` of the sphere's silhouette) or the arm
   does not hold still is skipped with the reason. Finally the arm returns to its start
   and is deactivated (also on errors).
3. :func:`fit_pairs` fits :func:`~servo_app.endpoint.compensation.fit_compensation` on the
   pairs and gives the residual of every pose before and after (mm);
   :func:`save_compensation` writes the YAML the estimator loads
   (``perception.endpoint.compensation_file``, key ``compensation``:
   :meth:`Compensation.to_dict`) after checking it, and reads it back. The file also keeps
   the pairs, their residuals and the head calibration they were measured through
   (``T_base_left``, ``head_error`` applied): the compensation belongs to that calibration.

:func:`fit_in_sim` runs steps 1-3 unattended on a config's devices (a simulated cell: benchmarks
and tests).

Frames and units: every point is in the robot base frame (``panda_link0``), m; joints in rad.
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from drivers.camera import Camera
from drivers.errors import DriverError
from drivers.robot import Robot
from drivers.transforms import invert
from drivers.types import Frame, Intrinsics, RobotLimits, StereoFrame
from servo_app.control.kinematics import PandaKinematics
from servo_app.control.workspace import WorkspaceGuard
from servo_app.endpoint.compensation import MIN_PAIRS, Compensation, fit_compensation
from servo_app.endpoint.estimator import EndpointEstimator, EndpointParams, load_compensation

__all__ = [
    "LAYER_M",
    "MIN_MARKER_AREA_FRACTION",
    "PATH_CLEARANCE_M",
    "SIMULATED_ARMS",
    "CompensationFit",
    "HeadView",
    "MarkerMeasurement",
    "MarkerPose",
    "MotionOptions",
    "PosePair",
    "collect_pairs",
    "compensation_document",
    "fit_in_sim",
    "fit_pairs",
    "measure_marker",
    "path_problem",
    "plan_marker_poses",
    "rest_to_rest",
    "save_compensation",
]

#: A marker blob smaller than this share of the sphere's model silhouette is partly hidden.
MIN_MARKER_AREA_FRACTION = 0.85
#: Default marker layer of the motion: from the objects' tops + the pre-grasp height up by this much (m).
LAYER_M = 0.15
#: The marker keeps at least this above the objects' tops during every move (m).
PATH_CLEARANCE_M = 0.05
#: Robot backends :func:`fit_in_sim` drives without asking.
SIMULATED_ARMS = ("mujoco", "mock")
#: The arm holds still when q moved less than this (rad) over the measured frames and |dq| is below
#: ``STILL_DQ`` (rad/s): the hand-eye wizard's test.
STILL_Q = 2e-4
STILL_DQ = 5e-3


# =============================================================================
# Planning
# =============================================================================
@dataclass(frozen=True)
class HeadView:
    """What the planner knows of the fixed head: its believed calibration and both cameras.

    Attributes:
        T_base_left: left optical frame in the base frame (4x4, m), as the estimator believes it.
        left, right: the cameras' intrinsics (px).
        T_left_right: pose of the right optical frame in the left one (4x4, m).
    """

    T_base_left: np.ndarray
    left: Intrinsics
    right: Intrinsics
    T_left_right: np.ndarray

    @classmethod
    def of(cls, frame: StereoFrame, T_base_left: np.ndarray) -> HeadView:
        """The head of a stereo pair ``frame`` placed at ``T_base_left`` (4x4, m)."""
        assert frame.right_intrinsics is not None, "a StereoFrame has right intrinsics"
        return cls(
            np.asarray(T_base_left, np.float64), frame.intrinsics, frame.right_intrinsics, frame.T_left_right
        )

    def in_view(self, p_base: np.ndarray, radius_m: float, margin: float) -> bool:
        """Whether a sphere of ``radius_m`` at ``p_base`` (base frame, m) lies in both images, at least
        ``margin`` (a fraction of the width and height) inside their borders."""
        for T_base_cam, intr in (
            (self.T_base_left, self.left),
            (self.T_base_left @ self.T_left_right, self.right),
        ):
            p = invert(T_base_cam) @ np.append(p_base, 1.0)
            if p[2] < 0.1:
                return False
            u, v = intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy
            r_px = intr.fx * radius_m / p[2]
            mx, my = margin * intr.width + r_px, margin * intr.height + r_px
            if not (mx <= u <= intr.width - 1 - mx and my <= v <= intr.height - 1 - my):
                return False
        return True

    def ray_at_height(self, u: float, v: float, z: float) -> np.ndarray | None:
        """The base-frame point (m) at height ``z`` on the left camera's ray through pixel (u, v),
        or None when the ray does not reach that height in front of the camera."""
        i = self.left
        d = self.T_base_left[:3, :3] @ np.array([(u - i.cx) / i.fx, (v - i.cy) / i.fy, 1.0])
        o = self.T_base_left[:3, 3]
        if abs(d[2]) < 1e-9:
            return None
        s = (z - o[2]) / d[2]
        return o + s * d if s > 0.1 else None


@dataclass(frozen=True)
class MarkerPose:
    """A planned pose: joints (rad), flange pose and the marker's planned centre (base frame, m)."""

    q: np.ndarray
    T_base_flange: np.ndarray
    p_marker: np.ndarray


def rest_to_rest(q_a: np.ndarray, q_b: np.ndarray, limits: RobotLimits, samples: int = 40) -> np.ndarray:
    """Joint positions (``samples`` x n, rad) along the ruckig rest-to-rest trajectory from ``q_a`` to
    ``q_b`` within ``limits`` (already scaled): the profile :func:`calibration.motion.move_to` streams."""
    n = len(q_a)
    otg, inp, traj = Ruckig(n), InputParameter(n), Trajectory(n)
    inp.current_position = np.asarray(q_a, np.float64).tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = np.asarray(q_b, np.float64).tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = limits.dq_max.tolist()
    inp.max_acceleration = limits.ddq_max.tolist()
    inp.max_jerk = limits.dddq_max.tolist()
    res = otg.calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise ValueError(f"ruckig could not plan the move ({res})")
    ts = np.linspace(0.0, traj.duration, samples)
    return np.array([traj.at_time(float(t))[0] for t in ts])


def path_problem(
    kinematics: PandaKinematics,
    path: np.ndarray,
    T_flange_marker: np.ndarray,
    guard: WorkspaceGuard,
    min_path_z: float,
) -> str | None:
    """Why a sampled joint path (rad) is unsafe -- the marker or the flange leaves the workspace, or
    the marker comes lower than ``min_path_z`` (base frame, m) -- or None."""
    for q in path:
        T = kinematics.fk(q)
        why = guard.outside(T)
        if why is not None:
            return why
        z = float((T @ T_flange_marker)[2, 3])
        if z < min_path_z:
            return f"the marker would come down to z = {z:.3f} m (< {min_path_z:.3f} m, above the objects)"
    return None


def _farthest(points: np.ndarray, n: int) -> list[int]:
    """Indices of ``n`` of ``points`` (N x 3) chosen farthest-first from their centroid outwards."""
    if len(points) == 0:
        return []
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    d = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < min(n, len(points)):
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(points - points[k], axis=1))
    return chosen


def plan_marker_poses(
    kinematics: PandaKinematics,
    q0: np.ndarray,
    T_flange_marker: np.ndarray,
    view: HeadView,
    R_base_flange: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    limits: RobotLimits,
    guard: WorkspaceGuard,
    z_range: tuple[float, float],
    min_path_z: float,
    marker_radius_m: float,
    image_margin: float = 0.1,
    joint_margin_rad: float = 0.1,
    max_joint_travel_rad: float = 2.0,
    candidates_factor: int = 8,
) -> list[MarkerPose]:
    """Up to ``n`` safe marker poses spread over the head's view (module doc, step 1), in visiting order.

    Args:
        q0: the arm's joints now (rad): the first move starts there, and the last pose's move back.
        T_flange_marker: the marker's pose in the flange (4x4, m; ``hand_eye.T_flange_camera``).
        view: the head as the estimator believes it, and the cameras.
        R_base_flange: flange orientation at every pose (3x3, base frame).
        limits: the arm's limits already scaled to the motion's speed factor (rad, rad/s, ...).
        guard: the servo workspace (marker and flange must stay inside).
        z_range: lowest and highest marker centre (base frame, m).
        min_path_z: the marker never comes lower than this during a move (base frame, m).
        marker_radius_m: the marker sphere's radius (m), kept ``image_margin`` inside both images.
    """
    X = np.asarray(T_flange_marker, np.float64)
    q0 = np.asarray(q0, np.float64)
    lo = np.asarray(limits.q_min) + joint_margin_rad
    hi = np.asarray(limits.q_max) - joint_margin_rad
    z_lo, z_hi = z_range
    m = image_margin
    found: list[MarkerPose] = []
    for _ in range(n * candidates_factor):
        u = rng.uniform(m, 1.0 - m) * view.left.width
        v = rng.uniform(m, 1.0 - m) * view.left.height
        p = view.ray_at_height(u, v, float(rng.uniform(z_lo, z_hi)))
        if p is None or not view.in_view(p, marker_radius_m, m):
            continue
        T_goal = np.eye(4)
        T_goal[:3, :3] = R_base_flange
        T_goal[:3, 3] = p - R_base_flange @ X[:3, 3]  # the marker at p, the flange turned like the goal
        if guard.goal_problem(T_goal) is not None:
            continue
        # plain damped least squares from the start posture (a posture pull slows the far poses down)
        sol = kinematics.ik(
            T_goal, q0, q_min=lo, q_max=hi, damping=0.01, max_step=0.2, tol=1e-6, max_iter=300
        )
        if not sol.within(1e-3, math.radians(0.5)) or np.max(np.abs(sol.q - q0)) > max_joint_travel_rad:
            continue
        T_bf = kinematics.fk(sol.q)
        found.append(MarkerPose(sol.q, T_bf, (T_bf @ X)[:3, 3]))
    spread = [found[k] for k in _farthest(np.array([f.p_marker for f in found]).reshape(-1, 3), len(found))]
    # visit the most spread-out first choices in a short order; a pose whose move is unsafe is dropped
    chosen: list[MarkerPose] = []
    for pose in spread:
        if len(chosen) == n:
            break
        trial = _order([*chosen, pose], q0)
        if _order_problem(kinematics, trial, q0, X, guard, min_path_z, limits) is None:
            chosen = trial
    return chosen


def _order(poses: Sequence[MarkerPose], q0: np.ndarray) -> list[MarkerPose]:
    """Greedy nearest-neighbour order in joint space (largest joint travel) from ``q0``."""
    ordered, current, rest = [], q0, list(poses)
    while rest:
        k = int(np.argmin([np.max(np.abs(p.q - current)) for p in rest]))
        current = rest[k].q
        ordered.append(rest.pop(k))
    return ordered


def _order_problem(
    kinematics: PandaKinematics,
    poses: Sequence[MarkerPose],
    q0: np.ndarray,
    X: np.ndarray,
    guard: WorkspaceGuard,
    min_path_z: float,
    limits: RobotLimits,
) -> str | None:
    qs = [q0, *(p.q for p in poses), q0]
    for a, b in itertools.pairwise(qs):
        why = path_problem(kinematics, rest_to_rest(a, b, limits), X, guard, min_path_z)
        if why is not None:
            return why
    return None


# =============================================================================
# Measuring
# =============================================================================
@dataclass(frozen=True)
class MarkerMeasurement:
    """The marker in one stereo pair: its centre (base frame, m, uncompensated) or why there is none.

    ``area_px`` are its blobs' areas (left, right, px) and ``model_area_px`` those of the sphere's
    silhouette at the measured centre.
    """

    p_base: np.ndarray | None
    reason: str = ""
    area_px: tuple[int, int] = (0, 0)
    model_area_px: tuple[float, float] = (0.0, 0.0)


def measure_marker(estimator: EndpointEstimator, frame: Frame) -> MarkerMeasurement:
    """The marker's centre in ``frame`` exactly as the endpoint estimator measures it -- largest blob
    in both views, triangulated, silhouette-corrected and outline-fitted (a sphere,
    :meth:`EndpointEstimator.marker_left`), through ``estimator.T_base_left`` -- but without its
    compensation: ``T_base_left · p_left`` (base frame, m).

    Not found: the class is out of a view, the views disagree, or the blob in a view is smaller than
    ``MIN_MARKER_AREA_FRACTION`` of the sphere's silhouette (partly hidden: its centroid is biased).
    """
    name = estimator.params.marker.name
    if estimator.unusable:
        return MarkerMeasurement(None, estimator.unusable)
    if not isinstance(frame, StereoFrame):
        return MarkerMeasurement(None, "error: needs a stereo pair (camera.params.camera: stereo)")
    loc = estimator._locator_for(frame)
    cp = loc.locate(frame.color, frame.right_color).points[name]
    if not cp.found:
        return MarkerMeasurement(None, f"{name}: {cp.reason}", cp.area_px)
    p_left = estimator.marker_left(loc, cp)
    model = estimator.model_areas(loc, estimator.marker_shape(), p_left)
    for view, a, a_model in zip(("left", "right"), cp.area_px, model, strict=True):
        if a < MIN_MARKER_AREA_FRACTION * a_model:
            return MarkerMeasurement(
                None,
                f"{name}: partly hidden in the {view} view "
                f"(blob {a} px, {a / a_model:.0%} of its silhouette)",
                cp.area_px,
                model,
            )
    T = estimator.T_base_left
    return MarkerMeasurement(T[:3, :3] @ p_left + T[:3, 3], "", cp.area_px, model)


# =============================================================================
# The motion
# =============================================================================
@dataclass
class PosePair:
    """One visited pose: the marker measured by vision and by FK (base frame, m), or why it is skipped.

    ``q`` is the arm's mean joint position during the measurement (rad); ``reason`` is empty for a
    usable pair.
    """

    label: str
    p_vision: np.ndarray | None = None
    p_fk: np.ndarray | None = None
    q: np.ndarray | None = None
    reason: str = ""

    @property
    def used(self) -> bool:
        return not self.reason and self.p_vision is not None and self.p_fk is not None


@dataclass(frozen=True)
class MotionOptions:
    """How the arm moves and measures: a fraction of its limits, the hold before measuring (s), the
    frames averaged per pose, and the frame timeout (s)."""

    speed_factor: float = 0.2
    settle_s: float = 0.3
    frames: int = 3
    timeout_s: float = 2.0


def _measure_pose(
    label: str,
    robot: Robot,
    camera: Camera,
    measure: Callable[[Frame], MarkerMeasurement],
    fk_marker: Callable[[np.ndarray], np.ndarray],
    opt: MotionOptions,
) -> PosePair:
    camera.read(timeout=opt.timeout_s)  # the frame in the queue may predate the stop
    q_first = robot.state().q.copy()
    points, qs = [], []
    for _ in range(opt.frames):
        m = measure(camera.read(timeout=opt.timeout_s))
        st = robot.state()
        qs.append(st.q.copy())
        if float(np.max(np.abs(st.q - q_first))) >= STILL_Q or float(np.max(np.abs(st.dq))) >= STILL_DQ:
            return PosePair(label, q=st.q.copy(), reason="the arm did not hold still")
        if m.p_base is None:
            return PosePair(label, q=st.q.copy(), reason=m.reason)
        points.append(m.p_base)
    q = np.mean(qs, axis=0)
    return PosePair(label, np.mean(points, axis=0), fk_marker(q), q)


def collect_pairs(
    robot: Robot,
    camera: Camera,
    plan: Sequence[MarkerPose],
    measure: Callable[[Frame], MarkerMeasurement],
    fk_marker: Callable[[np.ndarray], np.ndarray],
    *,
    options: MotionOptions | None = None,
    confirm: Callable[[str], bool] | None = None,
    say: Callable[[str], None] = print,
) -> list[PosePair] | None:
    """Drive the open ``robot`` through ``plan`` and measure the marker at each pose (module doc, step 2).

    ``measure(frame)`` gives the marker's vision position (base frame, m), ``fk_marker(q)`` its FK
    position (base frame, m). ``confirm(text)`` is asked once before anything moves; False (or an
    empty plan) returns None with the arm never activated. The arm returns to where it started and
    is deactivated at the end, also after an error. A pose that cannot be reached (a robot error)
    is skipped after recovering the arm.
    """
    opt = options or MotionOptions()
    if not plan:
        return None
    if confirm is not None and not confirm(
        f"The arm will move by itself through {len(plan)} poses at {opt.speed_factor:.0%} of its limits."
    ):
        return None
    from calibration.motion import move_to

    q_start = robot.state().q.copy()
    pairs: list[PosePair] = []
    robot.activate()  # confirmed: the arm may move by itself from here on
    try:
        for k, pose in enumerate(plan, start=1):
            label = f"pose {k}/{len(plan)}"
            try:
                move_to(robot, pose.q, speed_factor=opt.speed_factor, settle_s=opt.settle_s)
            except (DriverError, ValueError) as exc:
                pairs.append(PosePair(label, reason=f"could not reach the pose: {exc}"))
                say(f"{label}: skipped: could not reach the pose: {exc}")
                _recover(robot, say)
                continue
            pair = _measure_pose(label, robot, camera, measure, fk_marker, opt)
            pairs.append(pair)
            if pair.used:
                assert pair.p_vision is not None and pair.p_fk is not None
                d = 1e3 * float(np.linalg.norm(pair.p_vision - pair.p_fk))
                say(f"{label}: marker at {_xyz(pair.p_fk)} m (FK), vision {d:.1f} mm off")
            else:
                say(f"{label}: skipped: {pair.reason}")
        try:
            move_to(robot, q_start, speed_factor=opt.speed_factor, settle_s=0.0)
        except (DriverError, ValueError) as exc:
            say(f"could not return to the start pose: {exc}")
    finally:
        try:
            robot.deactivate()
        except DriverError as exc:
            say(f"stopping the arm failed: {exc}")
    return pairs


def _recover(robot: Robot, say: Callable[[str], None]) -> None:
    try:
        if robot.error() is not None:
            robot.recover()
        robot.stop()
    except DriverError as exc:
        say(f"  recovery failed: {exc}")


def _xyz(p: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:+.3f}" for v in p) + "]"


# =============================================================================
# Fit, report, store
# =============================================================================
@dataclass(frozen=True)
class CompensationFit:
    """The fitted compensation and every pose's residual |p - p_fk| before and after it (m)."""

    compensation: Compensation
    pairs: tuple[PosePair, ...]
    before_m: tuple[float, ...]  # per used pair, in the order of ``used``
    after_m: tuple[float, ...]
    skipped: tuple[PosePair, ...] = field(default=())

    @property
    def used(self) -> tuple[PosePair, ...]:
        return tuple(p for p in self.pairs if p.used)

    def summary(self) -> str:
        """Per-pose and overall residuals (mm) and the transform, for the operator."""
        c = self.compensation
        lines = [f"{'pose':<12} {'FK marker (m)':<26} {'before mm':>9} {'after mm':>9}"]
        for p, b, a in zip(self.used, self.before_m, self.after_m, strict=True):
            assert p.p_fk is not None
            lines.append(f"{p.label:<12} {_xyz(p.p_fk):<26} {1e3 * b:9.2f} {1e3 * a:9.2f}")
        for p in self.skipped:
            lines.append(f"{p.label:<12} skipped: {p.reason}")
        lines.append(
            f"residual before: RMS {1e3 * c.rms_before_m:.2f} mm, max {1e3 * max(self.before_m):.2f} mm; "
            f"after: RMS {1e3 * c.rms_after_m:.2f} mm, max {1e3 * max(self.after_m):.2f} mm "
            f"({c.n} pairs, {len(self.skipped)} skipped)"
        )
        rot = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(c.T[:3, :3]) - 1.0) / 2.0))))
        lines.append(
            f"compensation: translation {1e3 * float(np.linalg.norm(c.T[:3, 3])):.1f} mm "
            f"{_xyz(c.T[:3, 3])} m, rotation {rot:.2f} deg"
        )
        return "\n".join(lines)


def fit_pairs(pairs: Sequence[PosePair]) -> CompensationFit:
    """Fit the compensation on the usable pairs; ``ValueError`` (naming the skipped poses) when fewer
    than ``MIN_PAIRS`` are usable, or when the fit refuses them (points on a line)."""
    used = [p for p in pairs if p.used]
    skipped = tuple(p for p in pairs if not p.used)
    if len(used) < MIN_PAIRS:
        why = "".join(f"\n  {p.label}: {p.reason}" for p in skipped)
        raise ValueError(
            f"only {len(used)} usable pose(s) of {len(pairs)}; the fit needs at least {MIN_PAIRS}"
            + (f" (skipped:{why})" if why else "")
        )
    a = np.array([p.p_vision for p in used], dtype=np.float64)
    b = np.array([p.p_fk for p in used], dtype=np.float64)
    comp = fit_compensation(a, b)
    before = np.linalg.norm(a - b, axis=1)
    after = np.linalg.norm(comp.apply(a) - b, axis=1)
    return CompensationFit(comp, tuple(pairs), tuple(map(float, before)), tuple(map(float, after)), skipped)


def compensation_document(fit: CompensationFit, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The YAML document: ``compensation`` (what the estimator loads), the pairs and ``extra`` notes."""
    poses = []
    for p, b, a in zip(fit.used, fit.before_m, fit.after_m, strict=True):
        assert p.p_vision is not None and p.p_fk is not None and p.q is not None
        poses.append(
            {
                "label": p.label,
                "p_vision_m": [float(v) for v in p.p_vision],
                "p_fk_m": [float(v) for v in p.p_fk],
                "q_rad": [float(v) for v in p.q],
                "before_mm": round(1e3 * b, 3),
                "after_mm": round(1e3 * a, 3),
            }
        )
    return {
        "format": "rgbd-servo/stereo-compensation",
        "version": 1,
        "created": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "compensation": fit.compensation.to_dict(),
        "max_before_mm": round(1e3 * max(fit.before_m), 3),
        "max_after_mm": round(1e3 * max(fit.after_m), 3),
        "poses": poses,
        "skipped": [{"label": p.label, "reason": p.reason} for p in fit.skipped],
        **(extra or {}),
    }


_HEADER = (
    "# rgbd-servo stereo-head compensation (paper 2): corrected = T @ [p_vision; 1], every vision point\n"
    "# in the robot base frame (m), fitted on the gripper marker measured by the head and by FK.\n"
    "# Written by 'rgbd-servo calibrate compensation'; used through perception.endpoint.compensation_file.\n"
)


def save_compensation(path: str | Path, document: dict[str, Any], *, overwrite: bool = False) -> Path:
    """Check ``document["compensation"]``, write ``document`` as YAML atomically, and read it back with
    the estimator's loader. ``FileExistsError`` when ``path`` exists and not ``overwrite``;
    ``ValueError`` for a compensation that cannot be used (nothing is written)."""
    import yaml

    from calibration.storage import atomic_write_text

    path = Path(path)
    Compensation.from_dict(document["compensation"])  # refuses a T that is not finite and rigid
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (--force replaces it)")
    text = _HEADER + yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110)
    atomic_write_text(path, text)
    load_compensation(path)
    return path


# =============================================================================
# The whole procedure on a config's devices (benchmarks, tests)
# =============================================================================
def fit_in_sim(
    cfg: Any,
    *,
    poses: int = 10,
    seed: int = 0,
    options: MotionOptions | None = None,
    say: Callable[[str], None] = lambda text: None,
) -> CompensationFit:
    """Plan, drive, measure and fit on the devices of ``cfg`` (an ``AppConfig`` with the endpoint
    estimator), without asking: what ``rgbd-servo calibrate compensation --yes`` does with its
    default marker layer (``LAYER_M`` above the objects' tops + the pre-grasp height, moves at least
    ``PATH_CLEARANCE_M`` above the tops), for a simulated cell whose arm may move unattended.

    The marker is measured through the config's head calibration (``T_base_left`` with
    ``head_error``) without any compensation the config names. ``ValueError`` for an arm that is not
    simulated (``SIMULATED_ARMS``: a real one moves only after the operator's confirmation, through
    the command), when the estimator cannot measure, too few poses are planned, or the fit refuses
    the pairs.
    """
    from servo_app.devices import open_devices
    from servo_app.loop.wiring import hand_eye

    if cfg.robot.backend not in SIMULATED_ARMS:
        raise ValueError(
            f"robot.backend {cfg.robot.backend!r} is not simulated: use 'rgbd-servo calibrate compensation'"
        )

    raw = cfg.perception.params("endpoint")
    params = EndpointEstimator.params_for_config(raw, cfg)
    assert isinstance(params, EndpointParams)
    params = params.model_copy(
        update={"object": params.object or params.objects[0].name, "compensation_file": None}
    )
    estimator = EndpointEstimator(params, None, np.asarray(cfg.servo.T_cdes_object, dtype=np.float64))
    if estimator.unusable:
        raise ValueError(estimator.unusable.removeprefix("error: "))
    X = hand_eye(cfg)
    ws = cfg.servo.mapping.workspace
    top = ws.table_z_m + max(o.height for o in params.objects)
    z_range = (top + params.pregrasp_height_m, top + params.pregrasp_height_m + LAYER_M)
    guard = WorkspaceGuard(ws, X, cfg.servo.mapping.v_max)
    kin = PandaKinematics()
    opt = options or MotionOptions(speed_factor=0.5)
    with open_devices(cfg) as devices:
        robot, camera = devices.robot, devices.camera
        frame = camera.read(timeout=opt.timeout_s)
        if not isinstance(frame, StereoFrame):
            raise ValueError("the camera gives no stereo pairs (camera.params.camera: stereo)")
        plan = plan_marker_poses(
            kin,
            robot.state().q,
            X,
            HeadView.of(frame, estimator.T_base_left),
            params.R_goal(),
            poses,
            np.random.default_rng(seed),
            limits=robot.limits.scaled(opt.speed_factor),
            guard=guard,
            z_range=z_range,
            min_path_z=top + PATH_CLEARANCE_M,
            marker_radius_m=params.marker.radius,
        )
        if len(plan) < MIN_PAIRS:
            raise ValueError(f"only {len(plan)} safe reachable marker poses; the fit needs {MIN_PAIRS}")
        pairs = collect_pairs(
            robot,
            camera,
            plan,
            lambda f: measure_marker(estimator, f),
            lambda q: (kin.fk(q) @ X)[:3, 3],
            options=opt,
            say=say,
        )
    assert pairs is not None, "a non-empty plan without confirmation is always driven"
    return fit_pairs(pairs)
