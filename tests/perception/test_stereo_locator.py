"""Paper 2's multi-class stereo locator on drawn pairs: the fast labels, the S-stretched classes, the
blobs' pixels and which class is in front."""

from __future__ import annotations

import cv2
import numpy as np

from servo_app.perception.hsv import rgb_to_hs
from servo_app.perception.stereo import projection_matrices
from servo_app.perception.stereo_objects import FastLabels, StereoObjectLocator, classifier_from_colours

COLOURS = {"green": (40, 160, 60), "cyan": (40, 190, 200), "marker": (120, 40, 200)}
F, B = 700.0, 0.0635


def _P(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    s = width / 640
    K = np.array([[F * s, 0.0, (width - 1) / 2], [0.0, F * s, (height - 1) / 2], [0.0, 0.0, 1.0]])
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -B
    return projection_matrices(K, K, T_right_left)


def _pair(
    width: int, height: int, discs: list[tuple[str, np.ndarray, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """Both views of spheres (name, centre in the left frame m, radius m), far to near."""
    views = []
    for P in _P(width, height):
        img = np.full((height, width, 3), 90, np.uint8)
        for name, c, r in sorted(discs, key=lambda d: -float(np.linalg.norm(d[1]))):
            h = P @ np.append(c, 1.0)
            uv = h[:2] / h[2]
            cv2.circle(
                img,
                tuple(round(float(v) * 16) for v in uv),
                round(16 * float(P[0, 0]) * r / float(c[2])),
                COLOURS[name],
                -1,
                cv2.LINE_8,
                4,
            )
        views.append(img)
    return views[0], views[1]


def test_the_fast_labels_are_exactly_the_classifiers() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    for clf in (classifier_from_colours(COLOURS), classifier_from_colours(COLOURS, 10.0, s_spread=20.0)):
        fast = FastLabels(clf)
        assert np.array_equal(fast(img), clf.predict_labels(img))
        assert np.array_equal(fast(img[7:50, 13:90]), clf.predict_labels(img[7:50, 13:90]))


def test_a_class_stretched_along_s_takes_the_dark_rim_and_keeps_its_hue_tight() -> None:
    h0, s0, _ = rgb_to_hs(np.array([COLOURS["marker"]], np.uint8))
    # a dark rim pixel of the marker (V ~ 60): its S scatters ~20 off the nominal
    hsv = np.array([[[h0[0], s0[0] - 18, 60], [h0[0] + 12, s0[0], 160]]], np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    _, dark_s, _ = rgb_to_hs(rgb[:, :1].reshape(-1, 3))
    assert abs(int(dark_s[0]) - int(s0[0])) > 14
    k = list(COLOURS).index("marker")
    plain = classifier_from_colours(COLOURS, 14.0).predict_labels(rgb)[0]
    stretched = classifier_from_colours(COLOURS, 10.0, s_spread=20.0).predict_labels(rgb)[0]
    assert plain[0] != k and stretched[0] == k
    assert stretched[1] != k  # 12 off in hue is not the marker


def test_found_classes_carry_their_blobs_in_full_image_pixels_at_both_sizes() -> None:
    discs = [("green", np.array([0.02, 0.01, 0.8]), 0.025), ("marker", np.array([-0.05, -0.03, 0.7]), 0.018)]
    clf = classifier_from_colours(COLOURS, 10.0, s_spread=20.0)
    for w, h in ((320, 240), (640, 480)):
        left, right = _pair(w, h, discs)
        scene = StereoObjectLocator(clf, *_P(w, h), detect_width=320).locate(left, right)
        assert scene.missing(("cyan",)) == ["cyan: not in the left or the right view"]
        for name in ("green", "marker"):
            cp = scene.points[name]
            assert cp.found and cp.blob_left is not None and cp.blob_right is not None
            for b, img, area, uv in (
                (cp.blob_left, left, cp.area_px[0], cp.uv_left),
                (cp.blob_right, right, cp.area_px[1], cp.uv_right),
            ):
                assert int(b.mask.sum()) == area
                ys, xs = np.nonzero(b.mask)
                # the class's pixels (its mask is closed: a notch of the outline may be filled)
                assert np.mean(np.all(img[ys + b.y0, xs + b.x0] == COLOURS[name], axis=1)) > 0.99
                np.testing.assert_allclose([xs.mean() + b.x0, ys.mean() + b.y0], uv, atol=1e-9)
                assert b.foreign is None or not b.foreign.any()  # nothing coloured in front of either


def test_the_pixels_of_a_class_in_front_are_foreign_to_the_one_behind() -> None:
    discs = [("cyan", np.array([0.0, 0.0, 0.9]), 0.025), ("marker", np.array([0.012, 0.0, 0.75]), 0.018)]
    left, right = _pair(640, 480, discs)
    scene = StereoObjectLocator(classifier_from_colours(COLOURS, 10.0, s_spread=20.0), *_P(640, 480)).locate(
        left, right
    )
    behind, front = scene.points["cyan"], scene.points["marker"]
    assert front.blob_left is not None and front.blob_left.foreign is None
    b = behind.blob_left
    assert b is not None and b.foreign is not None
    ys, xs = np.nonzero(b.foreign)
    assert len(ys) > 0 and np.all(left[ys + b.y0, xs + b.x0] == COLOURS["marker"])
