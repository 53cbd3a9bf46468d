"""The mask outline whose outside stands off the table is not fitted as the block's silhouette."""

from __future__ import annotations

import numpy as np

from drivers.types import Intrinsics
from servo_app.perception.raised_outline import raised_contour
from servo_app.perception.register import outer_contour
from servo_app.perception.support_plane import Plane

K = Intrinsics(600.0, 600.0, 160.0, 120.0, 320, 240)
TABLE = Plane(np.array([0.0, 0.0, -1.0]), 0.5, 10000)  # z = 0.5 m, facing the camera


def _scene(right_raised: bool) -> tuple[np.ndarray, np.ndarray]:
    """A block's top-face mask on a table at 0.5 m; the strip right of it is 3 cm high when asked."""
    depth = np.full((K.height, K.width), 0.5, np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[80:160, 100:200] = True
    depth[mask] = 0.46
    if right_raised:  # e.g. the block's own side face in shadow (not the target's colour)
        depth[80:160, 200:215] = 0.47
    return mask, depth


def test_only_the_outline_next_to_a_raised_outside_is_flagged() -> None:
    mask, depth = _scene(right_raised=True)
    contour = outer_contour(mask)
    flagged = raised_contour(contour, mask, depth, K, TABLE)
    u = contour[:, 0]
    right = u >= 199
    left = u <= 100
    assert flagged[right & (contour[:, 1] > 90) & (contour[:, 1] < 150)].all()
    assert not flagged[left].any()
    assert flagged.mean() < 0.4  # the top, bottom and left edges meet the table


def test_a_block_on_the_bare_table_keeps_its_whole_outline() -> None:
    mask, depth = _scene(right_raised=False)
    contour = outer_contour(mask)
    assert not raised_contour(contour, mask, depth, K, TABLE).any()


def test_invalid_depth_outside_is_no_evidence() -> None:
    mask, depth = _scene(right_raised=False)
    depth[~mask] = np.nan  # holes all round (IR shadow, dropout): nothing says "raised"
    contour = outer_contour(mask)
    assert not raised_contour(contour, mask, depth, K, TABLE).any()


def test_a_window_origin_moves_the_rays_not_the_answer() -> None:
    mask, depth = _scene(right_raised=True)
    win = (slice(60, 180), slice(80, 240))
    sub_mask, sub_depth = mask[win], depth[win]
    contour = outer_contour(sub_mask)
    full = raised_contour(outer_contour(mask), mask, depth, K, TABLE)
    part = raised_contour(contour, sub_mask, sub_depth, K, TABLE, (80, 60))
    assert part.sum() == full.sum()


def test_a_block_on_a_deck_keeps_its_outline_against_the_deck() -> None:
    """On an AGV deck 8 cm above the table the deck round the block is its floor, not raised."""
    mask, depth = _scene(right_raised=False)
    depth[~mask] = 0.42  # the deck, 8 cm above the table plane
    depth[mask] = 0.38  # the block's top, 4 cm above the deck
    contour = outer_contour(mask)
    assert raised_contour(contour, mask, depth, K, TABLE).all()  # from the table: all "raised"
    assert not raised_contour(contour, mask, depth, K, TABLE, floor_m=0.08).any()
