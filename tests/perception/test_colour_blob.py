"""The colour blob finder: exclusion of other objects of the block's colour, the memory of the
other blobs seen, and the size rules that keep fragments out (synthetic frames, camera at the
base origin looking along +z)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.types import Frame, Intrinsics
from servo_app.perception.colour_blob import (
    MAX_RADIUS_M,
    BlobPlace,
    BlobSettings,
    ColourBlobFinder,
    blob_place,
    same_object,
)
from servo_app.perception.types import BlobObservation

PINK = (255, 140, 210)
GREY = (120, 118, 112)
INTR = Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)
#: the block's faces (0.10 x 0.05 x 0.03 m): the largest and the smallest
SETTINGS = BlobSettings(face_area_m2=0.005, min_face_area_m2=0.0015)


def frame(squares: list[tuple[int, int, int, int]], depth_m: float | None = 0.3, index: int = 0) -> Frame:
    """A grey 640x480 frame with pink rectangles ``(u0, v0, u1, v1)`` (px, exclusive ends), depth
    ``depth_m`` everywhere (None: a colour-only camera)."""
    color = np.empty((480, 640, 3), np.uint8)
    color[:] = GREY
    for u0, v0, u1, v1 in squares:
        color[v0:v1, u0:u1] = PINK
    depth = None if depth_m is None else np.full((480, 640), depth_m, np.float32)
    return Frame(color, depth, INTR, index, 0.0)


def T_at(x: float = 0.0) -> np.ndarray:
    """Camera pose: at (x, 0, 0) in the base frame, optical axis along base +z."""
    T = np.eye(4)
    T[0, 3] = x
    return T


A = (100, 200, 200, 280)  # 8000 px, left
B = (420, 200, 500, 260)  # 4800 px, right


def test_without_exclusions_the_largest_blob_is_found():
    f = ColourBlobFinder(PINK, SETTINGS)
    b = f.find(frame([A, B]), T_at())
    assert b is not None and b.area_px == 8000 and not b.touches_border
    assert b.depth_m == pytest.approx(0.3)


def test_an_excluded_blob_is_skipped_from_a_moved_camera_and_the_other_is_taken():
    f = ColourBlobFinder(PINK, SETTINGS)
    fr = frame([A, B])
    a = f.find(fr, T_at())
    assert a is not None
    f.exclude(a, INTR, T_at())
    b = f.find(fr, T_at())
    assert b is not None and b.area_px == 4800
    # the camera moved 2 cm to the right: blob A shifts 40 px left in the image, still excluded
    shift = round(600 * 0.02 / 0.3)
    moved = frame([(A[0] - shift, A[1], A[2] - shift, A[3]), (B[0] - shift, B[1], B[2] - shift, B[3])])
    b2 = f.find(moved, T_at(0.02))
    assert b2 is not None and b2.area_px == 4800
    # without the camera pose no exclusion applies (a fresh exclusion forgets the tracked blob)
    f.exclude(b2, INTR, T_at(0.02))
    a_again = f.find(fr)
    assert a_again is not None and a_again.area_px == 8000
    f.reset()
    assert f.excluded == [] and f.find(fr, T_at()).area_px == 8000  # type: ignore[union-attr]


def test_the_other_blobs_are_remembered_and_recalled_after_an_exclusion():
    f = ColourBlobFinder(PINK, SETTINGS)
    a = f.find(frame([A, B]), T_at())
    assert a is not None and f.n_others == 1
    # B leaves the view; A alone is in the next frame, then it is excluded: nothing in view
    only_a = frame([A])
    a = f.find(only_a, T_at())
    assert a is not None and f.n_others == 1  # B is still remembered where it was seen
    f.exclude(a, INTR, T_at())
    assert f.find(only_a, T_at()) is None
    seen = f.recall()
    assert seen is not None and seen.blob.area_px == 4800
    np.testing.assert_allclose(seen.T_base_camera, T_at())
    # once B is excluded too there is nothing left to recall
    f.exclude(seen.blob, seen.intrinsics, seen.T_base_camera)
    assert f.recall() is None and f.n_others == 0


def test_fragments_and_side_faces_are_not_remembered_as_other_candidates():
    f = ColourBlobFinder(PINK, SETTINGS)
    fragment = (202, 230, 210, 240)  # 80 px next to A's right edge: a highlight of the same object
    small = (420, 200, 436, 216)  # 256 px far from A: 0.00064 m² at 0.3 m, < 30 % of the smallest face
    a = f.find(frame([A, fragment, small]), T_at())
    assert a is not None and a.area_px == 8000
    assert f.n_others == 0, [s.blob for s in f.seen]
    # a blob cut by the image border is kept whatever its size (the block half out of view)
    sliver = (630, 50, 640, 90)
    f.reset()
    f.find(frame([A, sliver]), T_at())
    assert f.n_others == 1 and f.seen[0].blob.touches_border


def test_a_small_blob_clear_of_the_border_is_not_the_block():
    """Smaller than the block's smallest face at max_range_m: a fragment, never a candidate."""
    f = ColourBlobFinder(PINK, SETTINGS)
    min_px = 0.0015 * 600 * 600 / 1.5**2  # 240 px
    side = int(math.sqrt(min_px)) - 2  # 13 x 13 = 169 px
    assert f.find(frame([(300, 200, 300 + side, 200 + side)]), T_at()) is None
    assert f.find(frame([(300, 200, 300 + side + 4, 200 + side + 4)]), T_at()) is not None
    # the same small blob cut by the border is kept
    assert f.find(frame([(640 - side, 200, 640, 200 + side)]), T_at()) is not None


def test_a_colour_only_blob_is_placed_at_the_range_of_the_largest_face_and_excluded_by_its_line_of_sight():
    f = ColourBlobFinder(PINK, SETTINGS)
    fr = frame([A, B], depth_m=None)
    a = f.find(fr, T_at())
    assert a is not None and math.isnan(a.depth_m)
    place = blob_place(a, INTR, T_at(), 0.005)
    assert not place.measured
    assert place.point[2] == pytest.approx(600 * math.sqrt(0.005 / 8000), rel=1e-6)
    f.exclude(a, INTR, T_at())
    # a pose of that object fitted 40 % farther along the same line of sight is on it
    assert f.excludes(place.point * 1.4, T_at()[:3, 3])
    # a point 10 cm to the side is not
    assert not f.excludes(place.point + np.array([0.10, 0.0, 0.0]), T_at()[:3, 3])


def test_exclude_point_skips_the_blob_on_that_line_of_sight():
    f = ColourBlobFinder(PINK, SETTINGS)
    fr = frame([A, B], depth_m=None)
    a = f.find(fr, T_at())
    assert a is not None
    ray = np.array([(a.u - INTR.cx) / INTR.fx, (a.v - INTR.cy) / INTR.fy, 1.0])
    f.exclude_point(0.9 * ray)  # a planar pose of A at 0.9 m
    assert f.excludes_blob(a, INTR, T_at())
    b = f.find(fr, T_at())
    assert b is not None and b.area_px == 4800


def test_same_object_compares_points_with_depth_and_lines_of_sight_without():
    o = np.zeros(3)
    a = BlobPlace(np.array([0.0, 0.0, 0.3]), 0.02, True)
    assert same_object(a, BlobPlace(np.array([0.03, 0.0, 0.3]), 0.01, True), 0.04, o)
    assert not same_object(a, BlobPlace(np.array([0.0, 0.0, 0.36]), 0.01, True), 0.04, o)
    # without depth: only the distance from the line of sight counts, not the range along it
    far = BlobPlace(np.array([0.0, 0.01, 0.9]), 0.01, False)
    assert same_object(far, a, 0.04, o) and same_object(a, far, 0.04, o)
    assert not same_object(BlobPlace(np.array([0.0, 0.0, -0.3]), 0.0, False), a, 0.04, o)  # behind
    # a blob's radius is its half diagonal at its range, at most MAX_RADIUS_M
    b = BlobObservation(320.0, 240.0, 100, (0, 0, 639, 479), True, float("nan"), 640, 480)
    assert blob_place(b, INTR, np.eye(4), 0.005).radius_m == MAX_RADIUS_M
