"""Test helper: a calibration board rendered by MuJoCo in the simulator's fixed stereo head.

The board is a textured plane on a mocap body (the MuJoCo robot scene has no textures); the two
cameras are placed and given intrinsics exactly as ``drivers.mujoco.cameras.StereoModel`` defines
the simulated head, so the true ``T_right_left`` is the model's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.target import CalibrationTarget
from drivers.mujoco.cameras import StereoModel, apply_intrinsics, mujoco_cam_pose, quat_wxyz_from_R
from drivers.transforms import compose, invert, make_T

#: Texture resolution (px per m) and white margin around the pattern (m).
PX_PER_M = 4000.0
MARGIN_M = 0.02


class StereoBoardScene:
    """Renders ``target`` at a pose in the left camera frame in both cameras of ``head``."""

    def __init__(self, target: CalibrationTarget, head: StereoModel, workdir: Path) -> None:
        import cv2
        import mujoco

        self.target, self.head = target, head
        img, _ = target.image(PX_PER_M, MARGIN_M)
        tex = workdir / "board_texture.png"
        cv2.imwrite(str(tex), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        w, h = target.size_m
        W, H = w + 2 * MARGIN_M, h + 2 * MARGIN_M
        xml = f"""<mujoco>
  <asset>
    <texture name="board" type="2d" file="{tex}"/>
    <material name="board" texture="board" texrepeat="1 1" texuniform="false"/>
  </asset>
  <visual>
    <headlight ambient="0.85 0.85 0.85" diffuse="0.1 0.1 0.1" specular="0 0 0"/>
    <quality shadowsize="0"/>
  </visual>
  <worldbody>
    <body name="board" mocap="true">
      <geom type="plane" size="{W / 2} {H / 2} 0.01" material="board" rgba="1 1 1 1"/>
    </body>
    <camera name="left"/>
    <camera name="right"/>
  </worldbody>
</mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.intrinsics = head.intrinsics()
        for side in ("left", "right"):
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, side)
            pos, quat = mujoco_cam_pose(head.T_base_camera(side))
            self.model.cam_pos[cid], self.model.cam_quat[cid] = pos, quat
            apply_intrinsics(self.model, cid, self.intrinsics)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, self.intrinsics.height, self.intrinsics.width)
        # Plane frame: centre of the texture, x along the target's x, y against it, normal toward the viewer.
        self.T_target_plane = make_T(np.diag([1.0, -1.0, -1.0]), np.array([w / 2, h / 2, 0.0]))

    @property
    def T_right_left(self) -> np.ndarray:
        """True pose of the left camera optical frame in the right camera optical frame (4x4, m)."""
        return compose(invert(self.head.T_base_camera("right")), self.head.T_base_camera("left"))

    def render(self, T_left_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) HxWx3 uint8 RGB images of the board at ``T_left_target`` (m)."""
        import mujoco

        T = compose(self.head.T_base_camera("left"), T_left_target, self.T_target_plane)
        self.data.mocap_pos[0] = T[:3, 3]
        self.data.mocap_quat[0] = quat_wxyz_from_R(T[:3, :3])
        mujoco.mj_forward(self.model, self.data)
        out = []
        for side in ("left", "right"):
            self.renderer.update_scene(self.data, camera=side)
            out.append(self.renderer.render().copy())
        return out[0], out[1]

    def close(self) -> None:
        self.renderer.close()
