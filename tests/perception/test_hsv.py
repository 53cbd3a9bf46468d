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
    draw_samples,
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


def _shaded_block(rng, sigma=2.0):
    """A pink block with a lit face (V ~ 150) and a shaded face (V ~ 47), read noise ``sigma``
    (MuJoCo's colour noise), and a magenta box 3 px to its right (H-S distance ~ 28).

    Returns (RGB, truth mask, shaded-face mask, magenta mask)."""
    img = np.empty((60, 90, 3))
    img[:] = (40, 40, 45)
    truth = np.zeros((60, 90), bool)
    truth[10:50, 10:70] = True
    shaded = np.zeros_like(truth)
    shaded[10:50, 60:70] = True
    magenta = np.zeros_like(truth)
    magenta[10:50, 73:88] = True
    img[truth] = np.array(PINK) * 0.64
    img[shaded] = np.array(PINK) * 0.2
    img[magenta] = np.array((220, 80, 160)) * 0.9
    img += rng.normal(0.0, sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), truth, shaded, magenta


def test_closing_recovers_noise_scattered_dim_face_without_taking_neighbours():
    """On a dim face the read noise throws isolated pixels out of the H-S circle."""
    img, truth, shaded, magenta = _shaded_block(np.random.default_rng(0))
    h, s, _ = rgb_to_hs(np.array([PINK], np.uint8))
    circle = [ColourClass("target", float(h[0]), float(s[0]), 18.0)]  # r as learned in the bench
    raw_clf, closed_clf = HSClassifier(close_px=0), HSClassifier(close_px=1)
    raw_clf.set_classes(circle)
    closed_clf.set_classes(circle)
    raw = raw_clf.predict_mask(img, "target")
    assert raw[truth & ~shaded].all() and raw[shaded].mean() < 0.9  # the lit face is fine
    closed = closed_clf.predict_mask(img, "target")
    assert closed[shaded].mean() > 0.97 and not closed[magenta].any()
    blob = largest_component(closed, 15)
    assert (blob & truth).sum() / truth.sum() > 0.99 and not (blob & ~truth).any()
    # the alternative, a circle wide enough for the dim scatter, takes in the magenta box
    wide = HSClassifier(close_px=0)
    wide.set_classes([ColourClass("target", float(h[0]), float(s[0]), 32.0)])
    assert wide.predict_mask(img, "target")[magenta].mean() > 0.5
    assert np.array_equal(closed_clf.predict_labels(img), raw_clf.predict_labels(img))  # labels: per pixel
    with pytest.raises(ValueError):
        HSClassifier(close_px=-1)


def test_draw_samples_stratifies_over_brightness():
    rng = np.random.default_rng(5)
    pix = np.concatenate([_noisy(PINK, 950, rng, scale=(0.9, 1.0)), _noisy(PINK, 50, rng, scale=(0.2, 0.25))])
    _, _, v = rgb_to_hs(pix)
    uniform = draw_samples(pix, 100, seed=1)
    strat = draw_samples(pix, 100, seed=1, value_bins=4, min_value=25)
    assert len(uniform) == len(strat) == 100
    _, _, vu = rgb_to_hs(uniform)
    _, _, vs = rgb_to_hs(strat)
    assert (vu < 80).sum() < 15 and (vs < 80).sum() >= 40  # the rare dark pixels get their band's share
    dark = np.zeros((30, 3), np.uint8) + 5  # V < min_value: never drawn when stratified
    assert len(draw_samples(dark, 10, value_bins=4, min_value=25)) == 0
    assert len(draw_samples(pix[:20], 100, value_bins=4)) == 20  # fewer than n: all of them
    assert (v < 80).sum() == 50


def test_mixture_learns_one_circle_per_cluster():
    rng = np.random.default_rng(6)
    lit = _noisy(PINK, 70, rng, sigma=2.0, scale=(0.6, 0.7))
    clipped = _noisy((250, 162, 247), 30, rng, sigma=2.0, scale=(1.0, 1.0))  # clipped face: H 151, S 90
    one = HSClassifier(max_circles=1).fit({"pink": np.concatenate([lit, clipped])})
    two = HSClassifier(max_circles=3).fit({"pink": np.concatenate([lit, clipped])})
    assert len(one.circles["pink"]) == 1 and len(two.circles["pink"]) == 2
    assert sum(c.radius**2 for c in two.circles["pink"]) < one.classes["pink"].radius ** 2
    for samples in (lit, clipped):  # every cluster is covered by the mixture...
        assert (two.predict_labels(samples.reshape(-1, 1, 3)) == 0).mean() > 0.95
    h, _, _ = rgb_to_hs(np.concatenate([lit, clipped]))
    mid = cv2.cvtColor(np.array([[[int(np.median(h)), 95, 200]]], np.uint8), cv2.COLOR_HSV2RGB)
    assert one.predict_labels(mid)[0, 0] == 0 and two.predict_labels(mid)[0, 0] == -1  # ...not between
    compact = HSClassifier(max_circles=3).fit({"pink": lit})  # one cluster stays one circle
    assert len(compact.circles["pink"]) == 1
    old = {"classes": [{"name": "pink", "h": 166.0, "s": 136.0, "radius": 18.0}]}  # saved before mixtures
    assert HSClassifier.from_dict(old).circles["pink"] == [ColourClass("pink", 166.0, 136.0, 18.0)]
    clone = HSClassifier.from_dict(two.to_dict())  # several same-name entries = one class
    assert clone.names == ["pink"] and len(clone.circles["pink"]) == 2 and clone.close_px == two.close_px
    img = np.concatenate([lit, clipped]).reshape(10, 10, 3)
    assert np.array_equal(clone.predict_labels(img), two.predict_labels(img))


def test_hue_wrap_cluster_is_one_circle():
    hsv = np.zeros((100, 1, 3), np.uint8)
    hsv[:, 0, 0] = np.r_[np.full(50, 178), np.full(50, 2)]
    hsv[:, 0, 1], hsv[:, 0, 2] = 200, 200
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(-1, 3)
    clf = HSClassifier(max_circles=3).fit({"red": rgb})
    (c,) = clf.circles["red"]
    assert min(c.h, 180.0 - c.h) < 1.0 and c.radius < 10.0


def test_bench_training_frames_are_not_scored():
    from servo_app.bench.perception_planar import StereoSample, _precision_recall, train_classifier

    rng = np.random.default_rng(7)
    intr = Intrinsics(100.0, 100.0, 44.5, 29.5, 90, 60)
    samples = []
    for i, cond in enumerate(["nominal", "dim", "bright"] * 2):
        img, truth, _, _ = _shaded_block(rng)
        if cond == "dim":
            img = (img * 0.6).astype(np.uint8)
        f = Frame(img, None, intr, i, float(i))
        samples.append(StereoSample(f, f, np.eye(4), np.eye(4), cond, {"target": truth}))
    clf, picked = train_classifier(samples, conditions=("dim",))
    assert picked == [1, 4]  # only frames lit by a training condition
    clf, picked = train_classifier(samples, conditions=None, n_frames=6)
    assert picked == [0, 1, 2]  # at most half of the samples are used for training
    res = _precision_recall(clf, samples, "target", picked)
    assert sum(v["n"] for v in res.values()) == 3 and set(res) == {"nominal", "dim", "bright"}
    for v in res.values():
        assert v["precision_min"] > 0.99 and v["recall_min"] > 0.99
    # a same-colour object touching the target: counted against precision, but not in the "excl" one
    s = samples[3]
    img, same = s.left.color.copy(), np.zeros_like(s.masks_left["target"])
    same[20:40, 3:10] = True
    img[same] = (np.array(PINK) * 0.64).astype(np.uint8)
    f = Frame(img, None, intr, 3, 3.0)
    touching = StereoSample(f, f, np.eye(4), np.eye(4), "nominal", s.masks_left, ignore_left=same)
    (v,) = _precision_recall(clf, [touching], "target", []).values()
    assert v["precision_min"] < 0.96 and v["precision_excl_same_colour_min"] > 0.99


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
