"""Paper 001's HS classifier, connected components, contour vertices and centroids."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.types import DEFAULT_TARGET, Frame, Intrinsics
from servo_app.perception.components import (
    centroid,
    contour_vertices,
    freeman_chain,
    freeman_vertices,
    largest_component,
    outer_contour,
    touches_border,
)
from servo_app.perception.hsv import (
    ColourClass,
    HSClassifier,
    MonoImageError,
    circular_mean_hue,
    hs_distance,
    rgb_to_hs,
    sample_pixels,
    segment_target,
    segment_target_with_reason,
)
from servo_app.perception.synthetic import Lighting, look_at_box_pose, target_scene

PINK, VIOLET, GREEN = (235, 110, 170), (150, 80, 205), (60, 160, 80)


def _noisy(rgb, n, rng, sigma=3.0, scale=(0.5, 1.0)):
    """n samples of one colour under random brightness and noise (Nx3 uint8)."""
    k = rng.uniform(*scale, size=(n, 1))
    return np.clip(np.asarray(rgb, float) * k + rng.normal(0, sigma, (n, 3)), 0, 255).astype(np.uint8)


def _fitted(rng) -> HSClassifier:
    return HSClassifier().fit(
        {"pink": _noisy(PINK, 100, rng), "violet": _noisy(VIOLET, 100, rng), "green": _noisy(GREEN, 100, rng)}
    )


# --- H-S geometry -------------------------------------------------------------------------------
def test_hue_wraps_and_circular_mean():
    cls = ColourClass("red", h=179.0, s=200.0, radius=5.0)
    assert hs_distance(np.array([1.0]), np.array([200.0]), cls)[0] == pytest.approx(2.0)
    m = circular_mean_hue(np.array([178.0, 2.0]))
    assert min(m, 180.0 - m) == pytest.approx(0.0, abs=1e-9)
    assert circular_mean_hue(np.array([170.0, 176.0])) == pytest.approx(173.0)


def test_hs_ignores_value():
    h1, s1, v1 = rgb_to_hs(np.array([[200, 100, 150]], np.uint8))
    h2, s2, v2 = rgb_to_hs(np.array([[100, 50, 75]], np.uint8))
    assert abs(int(h1[0]) - int(h2[0])) <= 1 and abs(int(s1[0]) - int(s2[0])) <= 2
    assert v1[0] != v2[0]


# --- classifier ---------------------------------------------------------------------------------
def test_fit_learns_centre_and_a_covering_radius():
    rng = np.random.default_rng(0)
    samples = _noisy(PINK, 100, rng)
    clf = HSClassifier(coverage=0.9, radius_margin=1.0, min_radius=0.0).fit({"pink": samples})
    c = clf.classes["pink"]
    h, s, _ = rgb_to_hs(samples)
    assert c.n_samples == 100
    h0, s0, _ = rgb_to_hs(np.array([PINK], np.uint8))
    assert abs(c.h - float(h0[0])) < 2.0 and abs(c.s - float(s0[0])) < 6.0
    inside = hs_distance(h, s, c) <= c.radius
    assert inside.mean() == pytest.approx(0.9, abs=0.02)


def test_predict_masks_separates_similar_hues_and_is_brightness_invariant():
    rng = np.random.default_rng(1)
    clf = _fitted(rng)
    img = np.zeros((30, 90, 3), np.uint8)
    img[:, :30], img[:, 30:60], img[:, 60:] = PINK, VIOLET, GREEN
    for gain in (1.0, 0.6):  # a darker scene: same hue and saturation
        masks = clf.predict_masks((img * gain).astype(np.uint8))
        assert set(masks) == {"pink", "violet", "green"}
        assert masks["pink"][:, :30].all() and not masks["pink"][:, 30:].any()
        assert masks["violet"][:, 30:60].all() and not masks["violet"][:, :30].any()
        assert masks["green"][:, 60:].all()


def test_dark_and_grey_pixels_are_not_classified():
    rng = np.random.default_rng(2)
    clf = _fitted(rng)
    dark = np.array([[[8, 3, 6]]], np.uint8)  # pink hue but V < min_value
    assert clf.predict_labels(dark)[0, 0] == -1
    clf0 = HSClassifier(min_value=0).fit({"pink": _noisy(PINK, 100, rng)})
    assert clf0.predict_labels(np.array([[PINK]], np.uint8))[0, 0] == 0
    grey = np.full((2, 2, 3), 128, np.uint8)
    assert (clf.predict_labels(grey) == -1).all()


def test_exclusive_assignment_goes_to_the_nearest_centre():
    clf = HSClassifier(min_value=0)
    clf.set_classes([ColourClass("a", 100.0, 150.0, 30.0), ColourClass("b", 120.0, 150.0, 30.0)])
    for h, expected in ((105, 0), (116, 1)):
        hsv = np.array([[[h, 150, 200]]], np.uint8)
        rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        assert clf.predict_labels(rgb)[0, 0] == expected


def test_serialisation_round_trip_and_errors():
    rng = np.random.default_rng(3)
    clf = _fitted(rng)
    clone = HSClassifier.from_dict(clf.to_dict())
    img = _noisy(PINK, 200, rng).reshape(10, 20, 3)
    assert np.array_equal(clone.predict_labels(img), clf.predict_labels(img))
    with pytest.raises(MonoImageError):
        clf.predict_masks(np.zeros((10, 10), np.uint8))
    with pytest.raises(RuntimeError):
        HSClassifier().predict_labels(img)
    with pytest.raises(ValueError):
        HSClassifier().fit({"x": np.zeros((0, 3), np.uint8)})
    with pytest.raises(KeyError):
        clf.predict_mask(img, "nope")


def test_sample_pixels_draws_from_the_mask():
    img = np.zeros((20, 20, 3), np.uint8)
    img[5:10, 5:10] = PINK
    mask = np.zeros((20, 20), bool)
    mask[5:10, 5:10] = True
    s = sample_pixels(img, mask, n=100, seed=0)
    assert len(s) == 25 and (s == PINK).all()  # fewer pixels than n: all of them
    assert len(sample_pixels(img, np.zeros_like(mask))) == 0


# --- segmentation of a rendered frame -----------------------------------------------------------
K = Intrinsics(600.0, 600.0, 239.5, 179.5, 480, 360)


@pytest.mark.parametrize("lighting", [Lighting(), Lighting(gain=0.6), Lighting(direction=(-0.8, 0.2, 0.5))])
def test_segment_target_precision_recall_under_lighting(lighting):
    rng = np.random.default_rng(4)
    T = look_at_box_pose(0.4, rng)
    sc = target_scene(K, T, DEFAULT_TARGET, lighting=lighting, seed=4)
    mask = segment_target(sc.frame, DEFAULT_TARGET, method="threshold")
    truth = sc.masks[0]
    tp = (mask & truth).sum()
    assert tp / mask.sum() > 0.98 and tp / truth.sum() > 0.95
    # the HS classifier trained on the nominal frame's pixels works as a segmenter too
    clf = HSClassifier().fit({"target": sample_pixels(sc.frame.color, truth, 100)})
    m2 = segment_target(sc.frame, method="hsv", classifier=clf)
    assert (m2 & truth).sum() / truth.sum() > 0.95


def test_segment_target_bad_frames():
    mono = Frame(np.zeros((360, 480), np.uint8), None, K, 0, 0.0)
    mask, reason = segment_target_with_reason(mono)
    assert not mask.any() and reason.startswith("mono_frame")
    zeros = Frame(np.zeros((360, 480, 3), np.uint8), None, K, 0, 0.0)
    mask, reason = segment_target_with_reason(zeros)
    assert not mask.any() and reason.startswith("empty_mask")
    mask, reason = segment_target_with_reason(zeros, method="hsv")
    assert reason.startswith("bad_config")


# --- components ---------------------------------------------------------------------------------
def test_largest_component_and_min_area():
    m = np.zeros((40, 40), bool)
    m[2:5, 2:7] = True  # 15 px
    m[20:22, 20:27] = True  # 14 px
    assert largest_component(m, 15).sum() == 15
    assert largest_component(m, 16).sum() == 0
    m[30:38, 30:38] = True  # 64 px
    big = largest_component(m)
    assert big.sum() == 64 and big[33, 33]
    assert not largest_component(np.zeros((5, 5), bool)).any()


def test_freeman_chain_and_vertices_match_opencv_simple():
    m = np.zeros((50, 60), np.uint8)
    cv2.fillPoly(m, [np.array([[10, 10], [40, 8], [50, 30], [20, 42]])], 1)
    c = outer_contour(m)
    code = freeman_chain(c)
    steps = np.roll(c, -1, axis=0) - c
    from servo_app.perception.components import FREEMAN_STEPS

    assert np.array_equal(FREEMAN_STEPS[code], steps)
    simple, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    assert {tuple(p) for p in freeman_vertices(c)} == {tuple(p) for p in simple[0].reshape(-1, 2)}
    with pytest.raises(ValueError):
        freeman_chain(np.array([[0, 0], [5, 5]]))


def test_contour_vertices_poly_of_a_rotated_rectangle():
    m = np.zeros((100, 100), np.uint8)
    box = cv2.boxPoints(((50.0, 50.0), (60.0, 30.0), 25.0))
    cv2.fillPoly(m, [np.rint(box).astype(np.int32)], 1)
    v = contour_vertices(m, "poly")
    assert len(v) == 4
    d = np.linalg.norm(v[:, None].astype(float) - box[None], axis=2).min(1)
    assert d.max() < 2.0
    assert len(contour_vertices(m, "freeman")) > 4
    assert len(contour_vertices(np.zeros((5, 5)), "poly")) == 0
    with pytest.raises(ValueError):
        contour_vertices(m, "bogus")  # type: ignore[arg-type]


def test_centroid_and_border():
    m = np.zeros((30, 40), bool)
    m[10:20, 5:15] = True
    assert centroid(m) == pytest.approx((9.5, 14.5))
    assert centroid(np.zeros((3, 3))) is None
    assert not touches_border(m) and touches_border(m, margin=6)


def test_overexposed_pixels_use_the_relaxed_metric():
    from servo_app.perception.hsv import target_threshold_classifier

    clipped = np.array([[[246, 166, 246]]], np.uint8)  # pink face with R and B clipped (MuJoCo, 1.3x light)
    clf = target_threshold_classifier(DEFAULT_TARGET)  # H-S circle of radius 28 around the block colour
    assert clf.predict_labels(clipped)[0, 0] == 0
    strict = HSClassifier(clip_value=256)
    strict.set_classes(clf.classes.values())
    assert strict.predict_labels(clipped)[0, 0] == -1
    white = np.full((1, 1, 3), 250, np.uint8)  # bright but grey: still rejected
    assert clf.predict_labels(white)[0, 0] == -1
