"""Paper 2's stereo perception for several colour classes at once: objects and the gripper marker.

Per stereo pair (``StereoObjectLocator.locate``), for every class of an H-S
classifier (four objects and the marker in paper 2):

1. the classifier labels each image once (one lookup per pixel for all classes);
2. per class: the class mask, closed (``close_px``), its largest 8-connected
   component of at least ``min_area_px`` px (the paper's "largest connected
   component" and noise filter); two objects of one colour: the larger blob in
   the left image wins, and its partner in the right image is the blob nearest the
   left one's epipolar line;
3. its area centroid in both images, an epipolar check (``max_epipolar_px``), and
   linear triangulation with the two projection matrices (``cv2.triangulatePoints``).

Frames: ``P_left = K_left [I | 0]``, ``P_right = K_right [R | t]`` as in
:mod:`servo_app.perception.stereo`, so the points are in the *left camera optical
frame* (m). A class missing from one view is reported per class, with the view
("not in the right view"), so the caller can hold and say which.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from servo_app.perception.hsv import HSClassifier, rgb_to_hs
from servo_app.perception.stereo import epipolar_distance, fundamental_from_projections, triangulate_points

#: A connected component: area (px), area centroid (u, v) (px) and bounding box (x, y, w, h) (px).
_Blob = tuple[int, tuple[float, float], tuple[int, ...]]


@dataclass(frozen=True)
class ClassPoint:
    """One class in one stereo pair: its 3D point (left optical frame, m) or why there is none."""

    name: str
    p_left: np.ndarray | None
    reason: str = ""
    uv_left: tuple[float, float] | None = None
    uv_right: tuple[float, float] | None = None
    area_px: tuple[int, int] = (0, 0)
    epipolar_px: float = float("nan")

    @property
    def found(self) -> bool:
        return self.p_left is not None


@dataclass
class StereoScene:
    """All classes of one pair, and the time it took (ms per stage)."""

    points: dict[str, ClassPoint]
    timings_ms: dict[str, float] = field(default_factory=dict)

    def missing(self, names: list[str] | tuple[str, ...]) -> list[str]:
        """ "name: reason" for each of ``names`` without a point."""
        return [f"{n}: {self.points[n].reason}" for n in names if not self.points[n].found]


def classifier_from_colours(
    colours: dict[str, tuple[int, int, int]], radius: float = 14.0, min_value: int = 30
) -> HSClassifier:
    """An H-S classifier with one circle per class around its nominal sRGB colour.

    ``radius`` (H-S units, OpenCV scale: H 0..180, S 0..255) covers the shading of a
    matte object; a trained classifier (``rgbd-servo hsv-train``) replaces it in a lab.
    """
    from servo_app.perception.hsv import ColourClass

    circles = []
    for name, rgb in colours.items():
        h, s, _ = rgb_to_hs(np.asarray([rgb], dtype=np.uint8))
        circles.append(ColourClass(name, float(h[0]), float(s[0]), radius))
    clf = HSClassifier(min_value=min_value, min_saturation=60)
    clf.set_classes(circles)
    return clf


class StereoObjectLocator:
    """Locate every class of ``classifier`` in a rectified or general stereo pair (module doc)."""

    def __init__(
        self,
        classifier: HSClassifier,
        P_left: np.ndarray,
        P_right: np.ndarray,
        *,
        min_area_px: int = 15,
        max_epipolar_px: float = 4.0,
        close_px: int = 1,
        detect_width: int = 320,
    ) -> None:
        self.classifier = classifier
        self.names = tuple(classifier.names)
        self.P_left = np.asarray(P_left, dtype=np.float64)
        self.P_right = np.asarray(P_right, dtype=np.float64)
        self.F = fundamental_from_projections(self.P_left, self.P_right)
        self.min_area_px = int(min_area_px)
        self.max_epipolar_px = float(max_epipolar_px)
        self.detect_width = int(detect_width)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        self._close = close_px > 0

    def _components(self, labels: np.ndarray, k: int) -> list[_Blob]:
        """Components of class ``k``: (area px, centroid (u, v), box (x, y, w, h) px), largest first."""
        m = (labels == k).view(np.uint8)
        if self._close:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel)
        n, _, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
        blobs = [
            (int(stats[i, cv2.CC_STAT_AREA]), (float(cents[i, 0]), float(cents[i, 1])), tuple(stats[i, :4]))
            for i in range(1, n)
        ]
        blobs.sort(key=lambda b: -b[0])
        return blobs

    def _blobs(self, rgb: np.ndarray) -> list[list[tuple[int, tuple[float, float]]]]:
        """Per class, its components (area px, centroid (u, v)) of at least ``min_area_px``, largest first.

        Images wider than ``detect_width`` are searched at that width first (INTER_AREA);
        each blob's area and centroid are then measured at full resolution in its box.
        """
        f = max(1, int(rgb.shape[1] // self.detect_width))
        if f == 1:
            labels = self.classifier.predict_labels(rgb)
            return [
                [(a, c) for a, c, _ in self._components(labels, k) if a >= self.min_area_px]
                for k in range(len(self.names))
            ]
        small = cv2.resize(rgb, (rgb.shape[1] // f, rgb.shape[0] // f), interpolation=cv2.INTER_AREA)
        labels = self.classifier.predict_labels(small)
        out = []
        H, W = rgb.shape[:2]
        for k in range(len(self.names)):
            found = []
            for a, _, (x, y, w, h) in self._components(labels, k):
                if a * f * f < self.min_area_px / 2:
                    continue
                x0, y0 = max(0, (x - 2) * f), max(0, (y - 2) * f)
                x1, y1 = min(W, (x + w + 2) * f), min(H, (y + h + 2) * f)
                full = self._components(self.classifier.predict_labels(rgb[y0:y1, x0:x1]), k)
                if full and full[0][0] >= self.min_area_px:
                    area, (u, v), _ = full[0]
                    found.append((area, (u + x0, v + y0)))
            found.sort(key=lambda b: -b[0])
            out.append(found)
        return out

    def locate(self, left: np.ndarray, right: np.ndarray) -> StereoScene:
        """Every class's point in the left optical frame (m), from two RGB uint8 images."""
        t0 = time.perf_counter()
        bl, br = self._blobs(left), self._blobs(right)
        t1 = time.perf_counter()
        points: dict[str, ClassPoint] = {}
        for name, cand_l, cand_r in zip(self.names, bl, br, strict=True):
            if not cand_l or not cand_r:
                view = "left" if not cand_l else "right"
                if not cand_l and not cand_r:
                    view = "left or the right"
                points[name] = ClassPoint(name, None, f"not in the {view} view")
                continue
            area_l, uv_l = cand_l[0]
            uv_r_all = np.array([c[1] for c in cand_r])
            d = epipolar_distance(self.F, np.repeat([uv_l], len(cand_r), axis=0), uv_r_all)
            j = int(np.argmin(d))
            area_r, uv_r = cand_r[j]
            if d[j] > self.max_epipolar_px:
                points[name] = ClassPoint(
                    name,
                    None,
                    f"the two views disagree ({d[j]:.1f} px from the epipolar line)",
                    uv_l,
                    uv_r,
                    (area_l, area_r),
                    float(d[j]),
                )
                continue
            p = triangulate_points(self.P_left, self.P_right, np.array([uv_l]), np.array([uv_r]))[0]
            points[name] = ClassPoint(name, p, "", uv_l, uv_r, (area_l, area_r), float(d[j]))
        t2 = time.perf_counter()
        return StereoScene(points, {"segment": (t1 - t0) * 1e3, "match": (t2 - t1) * 1e3})
