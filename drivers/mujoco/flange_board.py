"""A printed calibration board carried by the flange, for eye-to-hand calibration in the simulator.

``sim.flange_board`` (no board by default, so the other worlds are unchanged): with ``image``
(a PNG of the printed board, e.g. written by ``rgbd-servo calibrate board``), a plate of
``size`` (width, height of the whole image, m) showing that image is fixed to ``panda_link8`` at
``T_flange_board``. A fixed camera of the world (the stereo head's ``stereo_left`` /
``stereo_right``) then sees the board move with the arm: the eye-to-hand setup, whose ground
truth is the camera's ``T_base_camera`` (``world.truth.T_base_camera``) and this mount.

Board frame (``T_flange_board``, 4x4, m): origin at the centre of the image, x along the image's
rows (to the right as printed), y down its columns, z into the plate (away from the printed
face) -- the axes of the calibration target frame, so a board's ``T_flange_target`` is
``T_flange_board`` translated by the target origin's offset from the image centre.

The plate (2 mm thick) is visual only: no collision, no mass. It is lit by its own emission as
well as the scene's lights, so the pattern keeps its contrast however it is turned.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from pydantic import Field, field_validator

from drivers.device import BackendParams
from drivers.mujoco.cameras import quat_wxyz_from_R
from drivers.panda_model import FLANGE_LINK
from drivers.transforms import T_from_xyz_rpy, validate_T

#: Geom / texture / material name of the plate in the compiled model.
BOARD_GEOM = "flange_board"
#: Plate thickness (m), behind the printed face.
THICKNESS_M = 0.002
#: Rotation from the board frame (z into the plate) to the MuJoCo plane/box frame (z out of the face).
R_BOARD_PLANE = np.diag([1.0, -1.0, -1.0])


def _default_mount() -> tuple[tuple[float, float, float, float], ...]:
    """A paddle beside the hand: the board's plane holds the flange z axis, its printed face looks
    along flange (x + y) / sqrt(2) -- the base frame's -y at the ready pose, with the image's x
    along the base frame's +x and its y down -- centred 15 cm to that side and 10 cm out along z."""
    s = math.sqrt(0.5)
    return (
        (s, 0.0, -s, 0.15 * s),
        (-s, 0.0, -s, 0.15 * s),
        (0.0, 1.0, 0.0, 0.10),
        (0.0, 0.0, 0.0, 1.0),
    )


class FlangeBoardParams(BackendParams):
    """``sim.flange_board``: a printed board on the flange (none by default)."""

    image: str | None = Field(
        None, description="PNG of the printed board (path; relative to the working folder); null = no board"
    )
    size: tuple[float, float] = Field(
        (0.3, 0.22), description="width and height of the whole image as printed, margins included (m)"
    )
    T_flange_board: tuple[tuple[float, float, float, float], ...] = Field(
        default_factory=_default_mount,
        description="board frame (image centre, x right, y down, z into the plate) in panda_link8 "
        "(4x4, or {xyz, rpy}; m, rad)",
    )

    @field_validator("size")
    @classmethod
    def _positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(s > 0 for s in v):
            raise ValueError(f"got {list(v)}; expected a positive width and height (m)")
        return v

    @field_validator("T_flange_board", mode="before")
    @classmethod
    def _matrix(cls, v: Any) -> Any:
        if isinstance(v, dict):
            unknown = set(v) - {"xyz", "rpy"}
            if unknown or "xyz" not in v:
                raise ValueError("expected a 4x4 matrix or {xyz: [x, y, z], rpy: [r, p, y]}")
            v = T_from_xyz_rpy(v["xyz"], v.get("rpy", (0.0, 0.0, 0.0)))
        T = validate_T(np.asarray(v, dtype=np.float64), "T_flange_board")
        return tuple(tuple(float(x) for x in row) for row in T)

    def T_flange_board_array(self) -> np.ndarray:
        """``T_flange_board`` as a 4x4 float64 array (m)."""
        return np.array(self.T_flange_board, dtype=np.float64)


def add_flange_board(spec: mujoco.MjSpec, p: FlangeBoardParams) -> None:
    """Add the textured plate to ``panda_link8`` of ``spec`` (nothing without ``p.image``).

    Raises ``ValueError`` naming the file when the image does not exist.
    """
    if p.image is None:
        return
    path = Path(p.image).expanduser().resolve()
    if not path.is_file():
        raise ValueError(f"sim.flange_board.image: {path} does not exist (a PNG of the printed board)")
    tex = spec.add_texture()
    tex.name = BOARD_GEOM
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.file = str(path)
    mat = spec.add_material()
    mat.name = BOARD_GEOM
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = BOARD_GEOM
    mat.texrepeat = [1.0, 1.0]
    mat.texuniform = False
    mat.specular = 0.0
    mat.shininess = 0.0
    mat.reflectance = 0.0
    mat.emission = 0.6
    T = p.T_flange_board_array()
    R = T[:3, :3] @ R_BOARD_PLANE  # plane frame: z out of the printed face
    w, h = p.size
    g = spec.body(FLANGE_LINK).add_geom()
    g.name = BOARD_GEOM
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = [w / 2, h / 2, THICKNESS_M / 2]
    g.pos = [float(v) for v in T[:3, 3] - R[:, 2] * (THICKNESS_M / 2)]  # the printed face at the board frame
    g.quat = [float(v) for v in quat_wxyz_from_R(R)]
    g.material = BOARD_GEOM
    g.rgba = [1.0, 1.0, 1.0, 1.0]
    g.contype, g.conaffinity = 0, 0
    g.density = 0.0  # the arm's dynamics stay those of the configured world
