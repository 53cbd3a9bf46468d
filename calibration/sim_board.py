"""The calibration board on the simulator's flange: eye-to-hand calibration in MuJoCo.

:func:`with_flange_board` writes the printable image of a board (``CalibrationTarget.image``, a
white margin around the pattern) to a PNG and returns the world parameters
(``drivers.mujoco.params.WorldParams``) with that image on the flange at the configured mount
``sim.flange_board.T_flange_board`` (``drivers.mujoco.flange_board``), plus the board's true pose
on the flange, ``T_flange_target`` (4x4, m): the target frame's origin is the pattern's first
corner, ``-center`` from the image centre (the margins are equal on every side).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calibration.target import CalibrationTarget
from drivers.mujoco.params import WorldParams
from drivers.transforms import compose, make_T

__all__ = ["MARGIN_M", "PX_PER_M", "board_on_flange", "with_flange_board"]

#: Texture resolution (px per m: 0.25 mm texels) and white margin around the pattern (m).
PX_PER_M = 4000.0
MARGIN_M = 0.02
#: The PNG written by :func:`with_flange_board` in the given folder.
IMAGE_NAME = "flange_board.png"


def board_on_flange(world: WorldParams, target: CalibrationTarget) -> np.ndarray:
    """True ``T_flange_target`` (4x4, m) of ``target`` printed centred on the world's flange board."""
    T_flange_board = world.flange_board.T_flange_board_array()
    return compose(T_flange_board, make_T(np.eye(3), -target.center))


def with_flange_board(
    world: WorldParams, target: CalibrationTarget, folder: str | Path
) -> tuple[WorldParams, np.ndarray]:
    """(``world`` showing ``target`` on the flange, true ``T_flange_target`` 4x4 m); writes the PNG
    into ``folder`` (it must stay until the world is built). ``OSError`` when it cannot be written."""
    img, A = target.image(PX_PER_M, MARGIN_M)
    path = Path(folder) / IMAGE_NAME
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write the board image {path}")
    h_px, w_px = img.shape[:2]
    size = (w_px / float(A[0, 0]), h_px / float(A[1, 1]))  # the whole image, margins included (m)
    board = world.flange_board.model_copy(update={"image": str(path.resolve()), "size": size})
    shown = world.model_copy(update={"flange_board": board})
    return shown, board_on_flange(shown, target)
