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
   Each found class also carries its two blobs' pixels (:class:`BlobMask`), for a
   sub-pixel model fit by the caller.

Images wider than ``detect_width`` are searched at that width first; each blob is then
measured at full resolution in its box, so the blobs are those of a full-resolution search.

Frames: ``P_left = K_left [I | 0]``, ``P_right = K_right [R | t]`` as in
:mod:`servo_app.perception.stereo`, so the points are in the *left camera optical
frame* (m). A class missing from one view is reported per class, with the view
("not in the right view"), so the caller can hold and say which.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from servo_app.perception.hsv import HSClassifier, rgb_to_hs
from servo_app.perception.stereo import epipolar_distance, fundamental_from_projections, triangulate_points

#: Pixels of margin around a blob's bounding box in its :class:`BlobMask` (where known).
BLOB_MARGIN_PX = 3


@dataclass(frozen=True)
class BlobMask:
    """A blob's pixels: ``mask`` (bool, h x w) covers the box whose top-left pixel is (``x0``, ``y0``)
    of the full image (px): the blob's bounding box ``box`` (x, y, w, h px of the full image) with up
    to ``BLOB_MARGIN_PX`` px of margin; ``labels`` (int16, h x w) are the class indices of that box
    (-1: unclassified) and ``foreign`` (bool, h x w) marks its pixels of the classes in front of this
    one (nearer to the left camera): where the blob borders them, its boundary is an occluding
    contour, not its outline."""

    x0: int
    y0: int
    mask: np.ndarray
    labels: np.ndarray
    box: tuple[int, int, int, int]
    foreign: np.ndarray | None = None


#: A connected component: area (px), area centroid (u, v) (px) and its pixels.
_Blob = tuple[int, tuple[float, float], BlobMask]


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
    blob_left: BlobMask | None = None
    blob_right: BlobMask | None = None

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
    colours: dict[str, tuple[int, int, int]],
    radius: float = 14.0,
    min_value: int = 30,
    s_spread: float = 0.0,
) -> HSClassifier:
    """An H-S classifier with one circle per class around its nominal sRGB colour.

    ``radius`` (H-S units, OpenCV scale: H 0..180, S 0..255) covers the shading of a
    matte object; a trained classifier (``rgbd-servo hsv-train``) replaces it in a lab.
    ``s_spread`` > 0 stretches each class along S: the class is the union of circles of
    ``radius`` whose centres run from S - ``s_spread`` to S + ``s_spread`` (at most ``radius``
    apart), for the S scatter of dark pixels (camera noise over a small V, on the shaded rim of a
    sphere or cylinder), while the hue stays as tight as ``radius``.
    """
    from servo_app.perception.hsv import ColourClass

    circles = []
    k = int(np.ceil(2.0 * s_spread / radius)) if s_spread > 0 else 0
    for name, rgb in colours.items():
        h, s, _ = rgb_to_hs(np.asarray([rgb], dtype=np.uint8))
        for ds in np.linspace(-s_spread, s_spread, k + 1) if k else (0.0,):
            sc = float(min(255.0, max(0.0, float(s[0]) + ds)))
            circles.append(ColourClass(name, float(h[0]), sc, radius))
    clf = HSClassifier(min_value=min_value, min_saturation=60)
    clf.set_classes(circles)
    return clf


class FastLabels:
    """``classifier.predict_labels`` in one table look-up per pixel: (V band, H, S) -> class index.

    The classifier's two H-S tables (normal and over-exposed pixels) and its V gate (``min_value``)
    are folded into one table indexed by the V band of the pixel (too dark / normal / clipped), so
    labelling costs one colour conversion and one gather; the labels are exactly the classifier's
    (its tables as they are when this is built). A classifier without those tables is asked to
    label the image itself.
    """

    def __init__(self, classifier: HSClassifier) -> None:
        self.classifier = classifier
        lut = getattr(classifier, "_lut", None)
        clipped = getattr(classifier, "_lut_clipped", None)
        self._table: np.ndarray | None = None
        if lut is None or lut.shape != (180, 256):
            return
        use_clipped = classifier.clip_value <= 255 and clipped is not None
        over = clipped if use_clipped and clipped is not None else lut
        table = np.stack([np.full_like(lut, -1), lut, over]).astype(np.int16)
        v = np.arange(256)
        band = np.where(v >= classifier.clip_value, 2, 1) if use_clipped else np.ones(256, int)
        if classifier.min_value > 0:
            band = np.where(v >= classifier.min_value, band, 0)
        self._table = table.reshape(-1)
        self._offset = (band * 180 * 256).astype(np.int32)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """``H x W`` int16 class index (the classifier's ``names`` order), -1 for unclassified pixels."""
        if self._table is None:
            return self.classifier.predict_labels(rgb)
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        idx = self._offset[hsv[..., 2]]
        idx += hsv[..., 0].astype(np.int32) << 8
        idx += hsv[..., 1]
        return self._table[idx]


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
        self._labels = FastLabels(classifier)
        self.P_left = np.asarray(P_left, dtype=np.float64)
        self.P_right = np.asarray(P_right, dtype=np.float64)
        self.F = fundamental_from_projections(self.P_left, self.P_right)
        self.min_area_px = int(min_area_px)
        self.max_epipolar_px = float(max_epipolar_px)
        self.detect_width = int(detect_width)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        self._close = close_px > 0

    def _components(
        self, labels: np.ndarray, k: int, min_area: float, x0: int = 0, y0: int = 0
    ) -> list[_Blob]:
        """Components of class ``k`` of at least ``min_area`` px in ``labels`` (whose top-left pixel is
        (``x0``, ``y0``) of the full image): (area px, centroid (u, v) px, pixels), largest first (ties:
        first in raster order)."""
        m = (labels == k).view(np.uint8)
        if self._close:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel)
        # the components lie in the bounding box of the class's pixels: label only that
        rx, ry, rw, rh = cv2.boundingRect(m)
        if rw == 0 or rh == 0:
            return []
        n, lab, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(
            np.ascontiguousarray(m[ry : ry + rh, rx : rx + rw]), 8, cv2.CV_32S, cv2.CCL_GRANA
        )
        blobs = []
        H, W = labels.shape
        for i in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[i])
            if area < min_area:
                continue
            x, y = x + rx, y + ry
            bx0, by0 = max(0, x - BLOB_MARGIN_PX), max(0, y - BLOB_MARGIN_PX)
            bx1, by1 = min(W, x + w + BLOB_MARGIN_PX), min(H, y + h + BLOB_MARGIN_PX)
            mask = np.zeros((by1 - by0, bx1 - bx0), dtype=bool)
            # the part of the margin box inside the labelled region (the rest is not this blob)
            ix0, iy0 = max(bx0, rx), max(by0, ry)
            ix1, iy1 = min(bx1, rx + rw), min(by1, ry + rh)
            mask[iy0 - by0 : iy1 - by0, ix0 - bx0 : ix1 - bx0] = (
                lab[iy0 - ry : iy1 - ry, ix0 - rx : ix1 - rx] == i
            )
            blob = BlobMask(bx0 + x0, by0 + y0, mask, labels[by0:by1, bx0:bx1], (x + x0, y + y0, w, h))
            centroid = (float(cents[i, 0]) + rx + x0, float(cents[i, 1]) + ry + y0)
            blobs.append((area, centroid, blob))
        blobs.sort(key=lambda b: -b[0])
        return blobs

    def _blobs(self, rgb: np.ndarray) -> list[list[_Blob]]:
        """Per class, its components (area px, centroid (u, v), pixels) of at least ``min_area_px``,
        largest first.

        Images wider than ``detect_width`` are searched at that width first (INTER_AREA);
        each blob's area and centroid are then measured at full resolution in its box.
        """
        f = max(1, int(rgb.shape[1] // self.detect_width))
        if f == 1:
            labels = self._labels(rgb)
            return [self._components(labels, k, self.min_area_px) for k in range(len(self.names))]
        small = cv2.resize(rgb, (rgb.shape[1] // f, rgb.shape[0] // f), interpolation=cv2.INTER_AREA)
        labels = self._labels(small)
        out = []
        H, W = rgb.shape[:2]
        for k in range(len(self.names)):
            found = []
            for _, _, b in self._components(labels, k, self.min_area_px / (2 * f * f)):
                x, y, w, h = b.box
                x0, y0 = max(0, (x - 2) * f), max(0, (y - 2) * f)
                x1, y1 = min(W, (x + w + 2) * f), min(H, (y + h + 2) * f)
                crop = self._labels(rgb[y0:y1, x0:x1])
                full = self._components(crop, k, self.min_area_px, x0, y0)
                if full:
                    found.append(full[0])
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
            area_l, uv_l, blob_l = cand_l[0]
            uv_r_all = np.array([c[1] for c in cand_r])
            d = epipolar_distance(self.F, np.repeat([uv_l], len(cand_r), axis=0), uv_r_all)
            j = int(np.argmin(d))
            area_r, uv_r, blob_r = cand_r[j]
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
            points[name] = ClassPoint(name, p, "", uv_l, uv_r, (area_l, area_r), float(d[j]), blob_l, blob_r)
        _mark_occluders(points, self.names)
        t2 = time.perf_counter()
        return StereoScene(points, {"segment": (t1 - t0) * 1e3, "match": (t2 - t1) * 1e3})


#: A class is in front of another when its point is this much nearer to the left camera (m).
IN_FRONT_M = 0.02


def _mark_occluders(points: dict[str, ClassPoint], names: tuple[str, ...]) -> None:
    """Give each found class's blobs their ``foreign`` pixels: those of the classes in front of it."""
    dist = {n: float(np.linalg.norm(cp.p_left)) for n, cp in points.items() if cp.p_left is not None}
    for name, d in dist.items():
        front = np.zeros(len(names) + 1, dtype=bool)  # indexed by label + 1 (-1: unclassified)
        for k, n in enumerate(names):
            front[k + 1] = n in dist and dist[n] < d - IN_FRONT_M
        if not front.any():
            continue
        cp = points[name]
        blobs = []
        for b in (cp.blob_left, cp.blob_right):
            assert b is not None, "a found class has both blobs"
            blobs.append(replace(b, foreign=front[b.labels + 1]))
        points[name] = replace(cp, blob_left=blobs[0], blob_right=blobs[1])
