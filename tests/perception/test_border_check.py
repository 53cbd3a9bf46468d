"""An object that runs off the image although its mask stops short of the border."""

from __future__ import annotations

import numpy as np

from servo_app.perception.border_check import runs_off_image
from servo_app.perception.support_plane import Plane
from tests.fakes.perception_synth import K

PINK = np.array([235, 110, 170], np.uint8)
RG = PINK[:2].astype(float) / PINK.sum()
TABLE = Plane(np.array([0.0, 0.0, -1.0]), 0.6, 1000)  # z = 0.6 m, normal towards the camera


def _scene(table_rgb, object_depth: float):
    H, W = K.height, K.width
    color = np.empty((H, W, 3), np.uint8)
    color[:] = table_rgb
    depth = np.full((H, W), 0.6, np.float32)
    color[200:260, W - 60 :] = PINK  # an object running off the right edge
    depth[200:260, W - 60 :] = object_depth
    mask = np.zeros((H, W), bool)
    mask[200:260, W - 60 : W - 6] = True  # its mask stops 5 px short of the border
    return color, depth, mask


def _runs(color, depth, mask, plane=TABLE, near=12):
    return runs_off_image(mask, (0, 0), color, depth, K, plane, RG, near, 0.1, 0.006)


def test_the_target_colour_up_to_the_border_runs_off_the_image() -> None:
    color, depth, mask = _scene((128, 128, 128), 0.55)
    assert _runs(color, depth, mask)
    assert _runs(color, depth, mask, plane=None)
    assert not _runs(color, depth, mask, near=4)  # farther from the border than near_px: not checked


def test_a_window_of_the_mask_is_placed_by_its_origin() -> None:
    color, depth, mask = _scene((128, 128, 128), 0.55)
    win = mask[190:270, 500:]
    assert runs_off_image(win, (500, 190), color, depth, K, TABLE, RG, 12, 0.1, 0.006)


def test_a_table_of_the_block_colour_at_the_border_is_not_an_object() -> None:
    color, depth, mask = _scene((128, 128, 128), 0.6)  # the pink patch lies on the table: paint, not a box
    assert not _runs(color, depth, mask)
    color, depth, mask = _scene((128, 128, 128), 0.55)
    color[200:260, -6:] = (128, 128, 128)  # the gap is table-coloured: the object ends there
    assert not _runs(color, depth, mask)
