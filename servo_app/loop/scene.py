"""What the loop may know about the world besides the drivers: ground truth and set-up (sim/mock only).

A :class:`Scene` gives the runners three optional services:

* ``truth(frame)`` -- the true ``T_camera_object`` of a frame (for the truth
  estimator and for the true-error columns of the log); None on hardware;
* ``place_camera(T_base_camera)`` -- set up the initial offset: the MuJoCo arm
  is moved there by inverse kinematics (teleport before the run); the mock
  scene instead moves the box so the camera sees it as from that pose;
* ``start_target_motion(speed)`` -- the moving-target task (the MuJoCo AGV
  drives the block along ``sim.agv.path`` from ``sim.agv.start``, stopping
  short of the robot base; the mock box slides in a straight line).

Frames: base = ``panda_link0``; object = block centre; camera = optical frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers.transforms import T_from_xyz_rpy, invert
from drivers.types import Frame, Intrinsics
from servo_app.control import PandaKinematics, pose_features
from servo_app.devices import Devices

if TYPE_CHECKING:
    from drivers.mujoco.agv import PathDrive


class SceneError(RuntimeError):
    """The requested set-up is impossible (unreachable offset, target not visible...)."""


def offset_transform(offset: Sequence[float]) -> np.ndarray:
    """``T_cameraDesired_camera`` from ``(tx, ty, tz, rx, ry, rz)`` in m and degrees (R = Rz Ry Rx)."""
    o = np.asarray(offset, dtype=np.float64)
    if o.shape != (6,) or not np.all(np.isfinite(o)):
        raise ValueError(f"offset must be 6 finite numbers 'tx ty tz rx ry rz' (m, deg), got {offset}")
    return T_from_xyz_rpy(o[:3], np.radians(o[3:]))


def visible(
    intr: Intrinsics,
    T_camera_object: np.ndarray,
    size: Sequence[float],
    margin_frac: float = 0.025,
    z_min: float = 0.2,
) -> bool:
    """True when all 8 block corners project inside the image at depth >= ``z_min`` (m).

    The margin is ``margin_frac`` of the image width (16 px at 640 px).
    """
    margin_px = margin_frac * intr.width
    h = np.asarray(size, dtype=float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    p = corners @ np.asarray(T_camera_object)[:3, :3].T + np.asarray(T_camera_object)[:3, 3]
    if np.any(p[:, 2] < z_min):
        return False
    uv = intr.project(p)
    return bool(
        np.all(uv[:, 0] >= margin_px)
        and np.all(uv[:, 0] <= intr.width - 1 - margin_px)
        and np.all(uv[:, 1] >= margin_px)
        and np.all(uv[:, 1] <= intr.height - 1 - margin_px)
    )


@dataclass(frozen=True)
class BlockView:
    """How much of the block a camera would see (occlusion by the block itself ignored).

    Attributes:
        corners_inside: block corners in front of the camera that project inside the image (0..8).
        surface_fraction: share of points sampled on the block's faces that are in front of the
            camera and project inside the image (0..1).
        z_min_m / z_max_m: nearest / farthest corner along the optical axis (m; negative = behind).
    """

    corners_inside: int
    surface_fraction: float
    z_min_m: float
    z_max_m: float

    @property
    def behind(self) -> bool:
        """The whole block is behind the camera (or in its plane)."""
        return self.z_max_m <= 0.0

    @property
    def refusal(self) -> str:
        """Why a start with this view cannot be servoed from (empty when some part is in view)."""
        if self.behind:
            return f"the block would be behind the camera (farthest corner at z = {self.z_max_m:.3f} m)"
        if self.surface_fraction <= 0.0:
            return "no part of the block would be in the image"
        return ""

    def as_dict(self) -> dict:
        return {
            "corners_inside": self.corners_inside,
            "surface_fraction": round(self.surface_fraction, 3),
            "z_min_m": round(self.z_min_m, 4),
            "z_max_m": round(self.z_max_m, 4),
        }


def _box_surface_points(size: Sequence[float], n: int = 7) -> np.ndarray:
    """``6 n²`` points on a grid over the faces of a box of edge lengths ``size`` (object frame, m)."""
    h = np.asarray(size, dtype=float) / 2
    g = np.linspace(-1.0, 1.0, n)
    a, b = (x.ravel() for x in np.meshgrid(g, g))
    pts = []
    for axis in range(3):
        i, j = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, axis] = sign
            p[:, i], p[:, j] = a, b
            pts.append(p * h)
    return np.vstack(pts)


def block_view(
    intr: Intrinsics, T_camera_object: np.ndarray, size: Sequence[float], z_front: float = 0.01
) -> BlockView:
    """What of a block of edge lengths ``size`` (m) at ``T_camera_object`` (4x4, m) is in the image.

    A point counts when it is at least ``z_front`` (m) in front of the camera and projects inside
    the image; the camera's range limits are ignored (a block too close is still "in view").
    """
    T = np.asarray(T_camera_object, dtype=float)
    h = np.asarray(size, dtype=float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h

    def inside(p_obj: np.ndarray) -> np.ndarray:
        p = p_obj @ T[:3, :3].T + T[:3, 3]
        front = p[:, 2] >= z_front
        ok = np.zeros(len(p), dtype=bool)
        if np.any(front):
            uv = intr.project(p[front])
            ok[front] = (
                (uv[:, 0] >= 0)
                & (uv[:, 0] <= intr.width - 1)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= intr.height - 1)
            )
        return ok

    z = corners @ T[:3, :3][2] + T[2, 3]
    surface = inside(_box_surface_points(size))
    return BlockView(int(inside(corners).sum()), float(surface.mean()), float(z.min()), float(z.max()))


def true_error(
    T_cdes_object: np.ndarray, T_camera_object: np.ndarray, group: Sequence[np.ndarray]
) -> tuple[float, float]:
    """PBVS error norms (m, rad) of a true pose, minimised over the block's symmetric desired poses."""
    best = (math.inf, math.inf)
    for S in group:
        T_des = np.array(T_cdes_object, dtype=float)
        T_des[:3, :3] = T_des[:3, :3] @ np.asarray(S).T
        f = pose_features(T_des, T_camera_object)
        if f.translation_error + 0.1 * f.rotation_error < best[0] + 0.1 * best[1]:
            best = (f.translation_error, f.rotation_error)
    return best


# -- scenes ----------------------------------------------------------------------------------------
class Scene:
    """No knowledge beyond the drivers (hardware)."""

    name = "hardware"
    has_truth = False

    def sync(self, t: float) -> None:
        """Called by the lockstep driver every tick before it polls the camera."""

    def truth(self, frame: Frame) -> np.ndarray | None:
        return None

    def capture_time(self, frame: Frame) -> float | None:
        """Capture time of ``frame`` on the run clock when the backend knows it (else None)."""
        return None

    def T_base_object(self) -> np.ndarray | None:
        return None

    def place_camera(self, T_base_camera: np.ndarray, kin: PandaKinematics, X: np.ndarray) -> np.ndarray:
        raise SceneError("the initial offset can only be set up in simulation")

    def start_target_motion(self, speed: float) -> None:
        raise SceneError("the target can only be moved in simulation")

    def stop_target_motion(self) -> None:
        pass


class MujocoScene(Scene):
    """The MuJoCo world of the devices (``drivers.mujoco``): truth, IK set-up, the AGV."""

    name = "mujoco"
    has_truth = True

    def __init__(self, devices: Devices) -> None:
        self.devices = devices
        self.world = devices.robot.world  # type: ignore[attr-defined]
        self.camera_name = devices.camera.params.camera  # type: ignore[attr-defined]
        self.drive: PathDrive | None = None  # the moving target's path controller, once started

    def truth(self, frame: Frame) -> np.ndarray | None:
        try:
            return self.world.truth.frame(self.camera_name, frame.index).T_camera_object
        except KeyError:
            return None

    def T_base_object(self) -> np.ndarray:
        return self.world.truth.T_base_object()

    def capture_time(self, frame: Frame) -> float | None:
        """``t_device`` is the sim time of the rendered state; map it to the run clock."""
        w = self.world
        with w.lock:
            offset = w.now() - w.time  # 0 in lockstep; the wall-clock origin of sim time in realtime
        return frame.t_device + offset

    def place_camera(self, T_base_camera: np.ndarray, kin: PandaKinematics, X: np.ndarray) -> np.ndarray:
        q_seed = self.world.truth.q()
        sol = kin.ik(T_base_camera @ invert(X), q_seed, margin=0.05)
        q, res = sol.q, math.hypot(sol.translation_error, sol.rotation_error)
        if res > 1e-5:
            raise SceneError(f"initial camera pose is not reachable (IK residual {res:.2e})")
        self.world.set_arm_q(q)
        return q

    def sync(self, t: float) -> None:
        """Drive the AGV along its path (a no-op until ``start_target_motion``)."""
        if self.drive is not None:
            self.drive.update()

    def start_target_motion(self, speed: float) -> None:
        """The AGV follows ``sim.agv.path`` at ``speed`` (m/s) from its configured start.

        Each ``sync`` (every control period in lockstep, every vision poll in realtime) lets
        :class:`drivers.mujoco.agv.PathDrive` send its ``(v, omega)`` once per ``path.period``.
        """
        from drivers.mujoco.agv import PathDrive

        if self.devices.agv is None:
            raise SceneError("a moving target needs the AGV (agv section of the config)")
        try:
            self.drive = PathDrive(self.devices.agv, self.world.params.agv, speed)
        except ValueError as exc:
            raise SceneError(f"moving target: {exc}") from None
        self.drive.update()

    def stop_target_motion(self) -> None:
        self.drive = None
        if self.devices.agv is not None:
            self.devices.agv.stop()


@dataclass(frozen=True)
class EndpointGoal:
    """What the stereo end-point task servos to: the chosen object and the pre-grasp point.

    Attributes:
        object: the object's name (``sim.stereo_task.objects``).
        pregrasp_height_m: marker centre above the object's top (m).
        R_base_goal: desired flange orientation in the base frame (3x3).
        T_cdes_object: ``servo.T_cdes_object`` (4x4, m): the loop's object is the pre-grasp pose
            composed with it.
    """

    object: str
    pregrasp_height_m: float
    R_base_goal: np.ndarray
    T_cdes_object: np.ndarray


class StereoTaskScene(MujocoScene):
    """Paper 2's eye-to-hand task in the MuJoCo world: the "camera" is the gripper marker.

    The servo's hand-eye ``X`` is ``T_flange_marker`` (identity rotation, the marker offset) and
    its object is the pre-grasp pose ``[R_base_goal, top + pregrasp_height · z]`` of the chosen
    cylinder composed with ``T_cdes_object`` (so the desired marker pose is the pre-grasp pose).
    ``truth(frame)`` is the true ``T_marker_goal`` at the frame's capture (from the flange pose
    recorded with the left image) and the loop's true error is
    the true marker-to-pre-grasp-point distance (m) and the flange's orientation error (rad).

    Raises:
        SceneError: the world has no stereo task, or no such object.
    """

    name = "mujoco-stereo"
    #: The start set-up checks the marker in both views, not a block in an eye-in-hand image.
    end_point = True

    def __init__(self, devices: Devices, goal: EndpointGoal) -> None:
        super().__init__(devices)
        task = self.world.params.stereo_task
        if not task.enabled:
            raise SceneError("the stereo task needs sim.stereo_task.enabled: true")
        try:
            obj = task.object(goal.object)
        except KeyError as exc:
            raise SceneError(str(exc.args[0])) from None
        self.goal = goal
        self.marker_offset = np.asarray(task.marker.offset, dtype=np.float64)
        self.T_base_goal = np.eye(4)
        self.T_base_goal[:3, :3] = goal.R_base_goal
        self.T_base_goal[:3, 3] = obj.top() + np.array([0.0, 0.0, goal.pregrasp_height_m])
        self.T_base_goal = self.T_base_goal @ np.asarray(goal.T_cdes_object, dtype=np.float64)

    def _T_base_marker(self, T_base_flange: np.ndarray) -> np.ndarray:
        T = np.array(T_base_flange, dtype=np.float64)
        T[:3, 3] = T[:3, :3] @ self.marker_offset + T[:3, 3]
        return T

    def truth(self, frame: Frame) -> np.ndarray | None:
        try:
            ft = self.world.truth.frame("stereo_left", frame.index)
        except KeyError:
            return None
        return invert(self._T_base_marker(ft.T_base_flange)) @ self.T_base_goal

    def T_base_object(self) -> np.ndarray:
        return self.T_base_goal.copy()

    def marker_pixels(self) -> dict[str, int]:
        """Pixels of the marker in each view of the head now (segmentation render)."""
        from drivers.mujoco.stereo_task import MARKER_GEOM

        w = self.world
        gid = w.mj.mj_name2id(w.model, w.mj.mjtObj.mjOBJ_GEOM, MARKER_GEOM)
        return {
            side: int((w.render_segmentation(f"stereo_{side}") == gid).sum()) for side in ("left", "right")
        }

    def place_camera(self, T_base_camera: np.ndarray, kin: PandaKinematics, X: np.ndarray) -> np.ndarray:
        """IK to put the marker frame at ``T_base_camera``; refuses a start where the head cannot see it."""
        q = super().place_camera(T_base_camera, kin, X)
        px = self.marker_pixels()
        hidden = [side for side, n in px.items() if n < 15]
        if hidden:
            raise SceneError(
                f"at the start the gripper marker would not be seen by the {' and '.join(hidden)} camera "
                f"of the stereo head ({px} px): choose another --offset"
            )
        return q


class MockScene(Scene):
    """Mock camera + mock robot: the box is kept where it is in the base frame as the arm moves.

    The mock camera renders the box at a pose given in the *camera* frame; this
    scene keeps a base-frame box pose (initially where the camera param puts it
    at the robot's start) and re-places the box before every camera poll, so
    the mock camera sees what an eye-in-hand camera on the moving arm would.
    """

    name = "mock"
    has_truth = True

    def __init__(self, devices: Devices, kin: PandaKinematics, T_flange_camera: np.ndarray) -> None:
        self.devices = devices
        self.kin = kin.clone()
        self.X = np.asarray(T_flange_camera, dtype=float)
        cam = devices.camera
        self.T_base_box0 = self._T_base_camera() @ cam.T_camera_box  # type: ignore[attr-defined]
        self.velocity = np.zeros(3)
        self.t_motion = 0.0
        self._t = 0.0

    def _T_base_camera(self) -> np.ndarray:
        return self.kin.fk(self.devices.robot.state().q) @ self.X

    def T_base_object(self, t: float | None = None) -> np.ndarray:
        t = self._t if t is None else t
        T = self.T_base_box0.copy()
        T[:3, 3] += self.velocity * max(0.0, t - self.t_motion)
        return T

    def sync(self, t: float) -> None:
        self._t = t
        self.devices.camera.set_box_pose(invert(self._T_base_camera()) @ self.T_base_object(t))  # type: ignore[attr-defined]

    def truth(self, frame: Frame) -> np.ndarray | None:
        return self.devices.camera.T_camera_box  # type: ignore[attr-defined]

    def place_camera(self, T_base_camera: np.ndarray, kin: PandaKinematics, X: np.ndarray) -> np.ndarray:
        T_camera_box = invert(T_base_camera) @ self.T_base_object()
        self.T_base_box0 = self._T_base_camera() @ T_camera_box
        self.sync(self._t)
        return self.devices.robot.state().q

    def start_target_motion(self, speed: float, direction: Sequence[float] = (0.0, 1.0, 0.0)) -> None:
        d = np.asarray(direction, dtype=float)
        self.T_base_box0 = self.T_base_object()
        self.t_motion = self._t
        self.velocity = speed * d / np.linalg.norm(d)


def make_scene(
    devices: Devices, kin: PandaKinematics, T_flange_camera: np.ndarray, goal: EndpointGoal | None = None
) -> Scene:
    """The scene matching the device backends (mujoco, mock, else hardware); ``goal`` given and the
    MuJoCo backends: the stereo end-point task (:class:`StereoTaskScene`)."""
    cam, rob = devices.camera.backend_name, devices.robot.backend_name
    if cam == "mujoco" and rob == "mujoco":
        return MujocoScene(devices) if goal is None else StereoTaskScene(devices, goal)
    if cam == "mock" and rob == "mock":
        return MockScene(devices, kin, T_flange_camera)
    return Scene()


def setup_offset(
    scene: Scene,
    kin: PandaKinematics,
    T_flange_camera: np.ndarray,
    T_cdes_object: np.ndarray,
    offset: Sequence[float],
    intrinsics: Intrinsics | None = None,
    box_size: Sequence[float] | None = None,
    *,
    require_full_view: bool = True,
) -> dict:
    """Put the camera at ``offset`` (tx ty tz m, rx ry rz deg) from the desired pose; returns a record.

    With ``require_full_view`` (no image-based acquisition phase) the whole block must be in the
    image at a safe range; without it, any visible part of the block will do (the acquisition
    phase brings it into view). The record holds the offset, the start joints and, when the
    intrinsics are known, the start ``view`` (:meth:`BlockView.as_dict`).

    Raises:
        SceneError: no truth in this scene, unreachable, or the block would not be (fully) in view;
            the message says which (behind the camera, outside the image, partly outside).
    """
    T_base_object = scene.T_base_object()
    if T_base_object is None:
        raise SceneError("the initial offset can only be set up in simulation")
    T_off = offset_transform(offset)
    T_base_camera = T_base_object @ invert(T_cdes_object) @ T_off
    record: dict = {"offset": [float(v) for v in offset]}
    if intrinsics is not None and box_size is not None:
        T_c_o = invert(T_base_camera) @ T_base_object
        view = block_view(intrinsics, T_c_o, box_size)
        record["view"] = view.as_dict()
        if require_full_view and not visible(intrinsics, T_c_o, box_size):
            raise SceneError(f"with offset {list(offset)} the block would not be fully in the image")
        if view.refusal:
            raise SceneError(f"with offset {list(offset)} {view.refusal}")
    q = scene.place_camera(T_base_camera, kin, T_flange_camera)
    record["q_start"] = [float(v) for v in q]
    return record
