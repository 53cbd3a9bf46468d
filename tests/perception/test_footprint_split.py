"""The footprint split: a block and a touching same-coloured object, one mask, two pieces."""

from __future__ import annotations

import numpy as np

from drivers.types import DEFAULT_TARGET, BoxTarget
from servo_app.perception.footprint_split import footprint_pieces
from servo_app.perception.register import mask_iou
from servo_app.perception.support_plane import Plane
from tests.fakes.perception_synth import box_pose, distractor_beside, render_frame, table_under


def _table(T: np.ndarray) -> Plane:
    T_p = table_under(T, DEFAULT_TARGET.size)
    n = T_p[:3, 2] if T_p[2, 2] < 0 else -T_p[:3, 2]
    return Plane(n, float(-n @ T_p[:3, 3]), 10000)


def _rg(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, np.float32)
    return rgb[..., :2] / np.maximum(rgb.sum(axis=-1, keepdims=True), 1.0)


def _colour_mask(frame) -> np.ndarray:
    """The pixels of the block's chromaticity (both objects share it; the table does not)."""
    return np.linalg.norm(_rg(frame.color) - _rg(DEFAULT_TARGET.color_rgb), axis=-1) < 0.04


def _touching(other_size, offset, seed=3):
    T = box_pose(0.45, (0.0, 0.0), 0.0, (0.15, 0.05))
    other = distractor_beside(T, other_size, DEFAULT_TARGET.color_rgb, offset)
    frame, block = render_frame(T, distractors=(other,), seed=seed)
    return T, frame, block


def test_a_taller_touching_box_is_cut_off_at_the_block_footprint() -> None:
    T, frame, block = _touching((0.06, 0.06, 0.06), (0.0805, 0.0))  # 0.5 mm gap: one mask in the image
    union = _colour_mask(frame)
    assert mask_iou(union, block) < 0.7  # the mask really holds both
    pieces = footprint_pieces(union, frame.depth, frame.intrinsics, (0, 0), _table(T), DEFAULT_TARGET.size)
    assert pieces, "no footprint piece"
    assert mask_iou(pieces[0], block) > 0.9


def test_a_window_offset_gives_the_same_piece() -> None:
    T, frame, block = _touching((0.06, 0.06, 0.06), (0.0805, 0.0))
    union = _colour_mask(frame)
    ys, xs = np.nonzero(union)
    y0, x0 = ys.min() - 5, xs.min() - 5
    win = (slice(y0, ys.max() + 5), slice(x0, xs.max() + 5))
    pieces = footprint_pieces(
        union[win], frame.depth[win], frame.intrinsics, (int(x0), int(y0)), _table(T), DEFAULT_TARGET.size
    )
    assert pieces and mask_iou(pieces[0], block[win]) > 0.9


def test_nothing_of_the_block_s_size_gives_no_piece() -> None:
    """A lone box of another size: no top patch has the block's face, so no piece."""
    T = box_pose(0.45, (0.0, 0.0), 0.0, (0.15, 0.05))
    other = BoxTarget(size=(0.06, 0.07, 0.045), color_rgb=DEFAULT_TARGET.color_rgb)
    frame, _ = render_frame(T, target=other, seed=4)
    union = _colour_mask(frame)
    assert union.sum() > 1000
    plane = _table(box_pose(0.45, (0.0, 0.0), 0.0, (0.15, 0.05)))
    assert footprint_pieces(union, frame.depth, frame.intrinsics, (0, 0), plane, DEFAULT_TARGET.size) == []


def test_a_thin_strip_at_the_top_face_height_does_not_hide_the_face() -> None:
    """A touching taller object's side crosses the block's top height in a strip 2 px wide."""
    from drivers.types import Intrinsics

    K = Intrinsics(600.0, 600.0, 160.0, 120.0, 320, 240)
    table = Plane(np.array([0.0, 0.0, -1.0]), 0.5, 10000)  # z = 0.5 m, facing the camera
    size = DEFAULT_TARGET.size
    H = max(size)  # standing on its smallest face: the top face is the other two edges
    z_top = 0.5 - H
    a, b = (round(e * K.fx / z_top) for e in sorted(size)[:2])
    depth = np.full((K.height, K.width), 0.5, np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[60 : 60 + b, 80 : 80 + a] = True
    depth[mask] = z_top
    strip = (slice(60 + b // 2, 62 + b // 2), slice(80 + a, 80 + a + 60))
    mask[strip] = True
    depth[strip] = z_top
    pieces = footprint_pieces(mask, depth, K, (0, 0), table, size)
    assert pieces, "the strip widened the patch's rectangle out of the face's size"
    top = np.zeros_like(mask)
    top[60 : 60 + b, 80 : 80 + a] = True
    assert mask_iou(pieces[0], top) > 0.9
