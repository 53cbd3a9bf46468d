"""Ground truth of the simulated world, for tests and benchmarks only.

The driver interfaces (``MujocoCamera``/``MujocoRobot``/``MujocoAGV``) expose
only what real hardware would; anything "true" is read here, explicitly:

    world = context.get("mujoco.world")      # or SimWorld(...)
    world.truth.T_base_flange()               # FK of panda_link8 in panda_link0
    world.truth.T_camera_object("sr300")      # block pose in the optical frame
    world.truth.frame("sr300", frame.index)   # the same, at that frame's capture

Frames: base = ``panda_link0`` = MuJoCo world; camera = OpenCV optical frame
of the named camera; object = block centre, axes along its edges (z up when
lying on the AGV); odom = the AGV's start pose (odometry origin).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers.mujoco.cameras import R_OPTICAL_MUJOCO
from drivers.transforms import compose, invert
from drivers.types import Intrinsics

if TYPE_CHECKING:  # pragma: no cover
    from drivers.mujoco.world import SimWorld


def _T(pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = pos
    return T


@dataclass(frozen=True)
class FrameTruth:
    """True state at the instant a frame was captured (sim time ``t`` in s)."""

    camera: str
    index: int
    t: float
    T_base_camera: np.ndarray
    T_base_object: np.ndarray
    T_base_flange: np.ndarray
    q: np.ndarray
    agv_pose: tuple[float, float, float]

    @property
    def T_camera_object(self) -> np.ndarray:
        return compose(invert(self.T_base_camera), self.T_base_object)


class Truth:
    """Read-only ground-truth queries on a ``SimWorld`` (thread-safe; reads under its lock)."""

    def __init__(self, world: SimWorld) -> None:
        self._w = world

    # -- poses -------------------------------------------------------------
    def _T_base_body(self, body: int) -> np.ndarray:
        """Pose (4x4, m) of the MuJoCo body with id ``body`` in the base frame (= MuJoCo world)."""
        w = self._w
        with w.lock:
            w.ensure_kinematics()
            return _T(w.data.xpos[body], w.data.xmat[body])

    def T_base_flange(self) -> np.ndarray:
        """Pose of ``panda_link8`` in ``panda_link0`` (m)."""
        return self._T_base_body(self._w.ids.flange_body)

    def T_flange_camera(self, camera: str = "sr300") -> np.ndarray:
        """The hand-eye transform X the calibration must recover (eye-in-hand cameras)."""
        if camera not in ("sr300", "basler"):
            raise ValueError(f"'{camera}' is not an eye-in-hand camera (sr300 | basler)")
        return self._w.params.T_flange_camera_array()

    def T_base_camera(self, camera: str = "sr300") -> np.ndarray:
        """Optical frame (OpenCV) of ``camera`` in the base frame."""
        w = self._w
        cid = w.ids.camera(camera)
        with w.lock:
            w.ensure_kinematics()
            T = _T(w.data.cam_xpos[cid], w.data.cam_xmat[cid])
        T[:3, :3] = T[:3, :3] @ R_OPTICAL_MUJOCO
        return T

    def T_base_object(self) -> np.ndarray:
        """Pose of the block (centre, edge axes) in the base frame."""
        return self._T_base_body(self._w.ids.target_body)

    def p_base_stereo_object(self, name: str) -> np.ndarray:
        """Centre (m, base frame) of the cylinder ``name`` of ``sim.stereo_task`` (static)."""
        return self._w.params.stereo_task.object(name).centre()

    def p_base_marker(self) -> np.ndarray:
        """Centre (m, base frame) of the gripper marker of ``sim.stereo_task``: FK and its offset."""
        offset = np.asarray(self._w.params.stereo_task.marker.offset, dtype=np.float64)
        T = self.T_base_flange()
        return T[:3, :3] @ offset + T[:3, 3]

    def T_camera_object(self, camera: str = "sr300") -> np.ndarray:
        """Pose of the block in the optical frame of ``camera``."""
        with self._w.lock:
            return compose(invert(self.T_base_camera(camera)), self.T_base_object())

    def T_base_odom(self) -> np.ndarray:
        """The AGV odometry origin (its start pose) in the base frame."""
        x, y, th = self._w.params.agv.start
        c, s = np.cos(th), np.sin(th)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = [x, y]
        return T

    def T_base_agv(self) -> np.ndarray:
        """Pose of the AGV chassis frame (at table height under its centre) in the base frame."""
        return self._T_base_body(self._w.ids.agv_body)

    def agv_pose(self) -> tuple[float, float, float]:
        """True planar AGV pose (x m, y m, theta rad) in the base frame."""
        T = self.T_base_agv()
        return float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0]))

    # -- joint state, cameras, frames -------------------------------------------
    def q(self) -> np.ndarray:
        """True joint positions (rad)."""
        w = self._w
        with w.lock:
            return w.data.qpos[w.ids.arm_qpos].copy()

    def dq(self) -> np.ndarray:
        """True joint velocities (rad/s)."""
        w = self._w
        with w.lock:
            return w.data.qvel[w.ids.arm_dof].copy()

    def intrinsics(self, camera: str = "sr300") -> Intrinsics:
        """Native-resolution intrinsics of ``camera`` (what the model renders with)."""
        from drivers.mujoco.scene import camera_intrinsics

        return camera_intrinsics(self._w.params, camera)

    def frame(self, camera: str, index: int) -> FrameTruth:
        """Truth recorded when frame ``index`` of ``camera`` was captured (last 256 kept)."""
        return self._w.frame_truth(camera, index)

    def target_mask(
        self, camera: str = "sr300", width: int | None = None, height: int | None = None
    ) -> np.ndarray:
        """HxW bool mask of block pixels in ``camera`` now (segmentation render, no noise)."""
        return self._w.render_segmentation(camera, width, height) == self._w.ids.target_geom

    def capture(self, camera: str) -> FrameTruth:
        """A ``FrameTruth`` of the current instant (index -1)."""
        w = self._w
        with w.lock:
            return FrameTruth(
                camera=camera,
                index=-1,
                t=w.time,
                T_base_camera=self.T_base_camera(camera),
                T_base_object=self.T_base_object(),
                T_base_flange=self.T_base_flange(),
                q=self.q(),
                agv_pose=self.agv_pose(),
            )
