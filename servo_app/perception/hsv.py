"""Paper 001's colour classifier in the H-S plane, and target segmentation by colour.

Colour space: OpenCV's 8-bit HSV of the RGB image, H in [0, 180) (degrees / 2),
S in [0, 255]. V is *not* used in the distance (paper 001: "using only H and
S components and leaving out ... the value component"), which gives
robustness to illumination level. Hue is an angle, so H differences wrap at
180 (a pink target sits next to the wrap); the distance is otherwise the
plain Euclidean distance in the (H, S) plane of the paper.

Training (paper 001): n = 100 random labelled samples per colour; the class
centre is the mean (circular mean for H); the radius covers most samples -- here
the ``coverage`` quantile of the sample distances times ``radius_margin``.

Dim light (measured on the MuJoCo stereo frames): camera read noise is
additive in RGB, so the H-S scatter of one colour grows like 1 / V -- on the
block's shaded faces in dim light (V = 40-60) the S spread is ~12 against ~4 on
lit faces (V = 130-160), around the same centre. The circle learned from 100
samples (mostly lit-face pixels) has r ~ 18, and ~5 % of the dim-face pixels
scatter outside it: per-pixel *isolated* misses (recall 0.93). A circle wide
enough for that scatter (r ~ 30) also takes in the scene's magenta box
(H-S distance ~ 27 from the block colour), so the fix is spatial, not a wider
circle: the class masks are morphologically closed (``close_px`` = 1, a 3x3
disc) before the connected-component step; the noise is independent per pixel
and the object is contiguous, so the holes fill and nothing new is added
(dim recall >= 0.998, precision 1.0). ``draw_samples(value_bins=...)`` can draw
the samples with equal quotas over brightness bands instead (V only picks
*which* labelled pixels to learn from); it raises dim recall by widening the
circle, at the cost of per-pixel precision against nearby colours.

Mixture (``max_circles`` > 1): when one colour shows up as separate H-S
clusters (e.g. a face with a clipped channel, or two illuminants), its samples
are split by k-means in the (wrapped) H-S plane into k <= ``max_circles``
circles, each with its own centre and quantile radius; a split into more circles
is kept only when it cuts the total circle area (sum of r^2) at least
``1 / MIXTURE_AREA_GAIN``-fold, so one cluster -- even an elongated one -- stays one
circle.
A pixel belongs to the class when it is inside any of its circles (still the
Euclidean H-S distance).

Classification: a pixel belongs to a class when its H-S distance to the centre
is <= the radius; with ``exclusive=True`` a pixel inside several circles goes
to the one with the smallest distance/radius. One practical addition, off by
setting ``min_value=0``: pixels darker than ``min_value`` (V) or greyer than
``min_saturation`` have no meaningful hue and are never classified (V is
a validity gate only, never part of the distance). A second addition, off with
``clip_value=256``: over-exposed pixels (V >= ``clip_value``) get a relaxed metric,
because clipping a channel changes H and S (measured in the MuJoCo world at 1.3x
light: the top face of the block went from S = 135 to S = 90 and from H = 166 to 151).

Classification is a look-up table over all 180 x 256 (H, S) pairs, so a
320 x 240 frame costs one colour conversion plus one gather.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from drivers.types import BoxTarget, Frame
from servo_app.perception.components import largest_components

H_PERIOD = 180.0  # OpenCV 8-bit hue period
#: a k-circle mixture replaces fewer circles only if it covers <= 1/3 of their H-S area
MIXTURE_AREA_GAIN = 3.0


class MonoImageError(ValueError):
    """The HS classifier needs a colour (H x W x 3 RGB) image."""


@dataclass(frozen=True)
class ColourClass:
    """One H-S circle: centre (H in [0, 180), S in [0, 255]) and radius of colour class ``name``.

    Several circles with the same ``name`` form one class (a mixture).
    """

    name: str
    h: float
    s: float
    radius: float
    n_samples: int = 0


def rgb_to_hs(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """H, S, V uint8 arrays (OpenCV ranges) of an RGB uint8 image or Nx3 samples."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        raise ValueError(f"colour must be uint8 RGB, got {a.dtype}")
    if a.ndim == 2 and a.shape[1] == 3:
        hsv = cv2.cvtColor(a.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        return hsv[:, 0], hsv[:, 1], hsv[:, 2]
    if a.ndim != 3 or a.shape[2] != 3:
        raise MonoImageError(f"HS classification needs an H x W x 3 RGB image, got shape {a.shape}")
    hsv = cv2.cvtColor(a, cv2.COLOR_RGB2HSV)
    return hsv[..., 0], hsv[..., 1], hsv[..., 2]


def hue_diff(h: np.ndarray | float, h0: float) -> np.ndarray:
    """Signed hue difference wrapped to [-90, 90) (OpenCV hue units)."""
    return (np.asarray(h, dtype=np.float64) - h0 + H_PERIOD / 2) % H_PERIOD - H_PERIOD / 2


def hs_distance(h: np.ndarray, s: np.ndarray, cls: ColourClass) -> np.ndarray:
    """Euclidean distance in the (H, S) plane with wrapped hue (OpenCV units)."""
    return np.hypot(hue_diff(h, cls.h), np.asarray(s, dtype=np.float64) - cls.s)


def circular_mean_hue(h: np.ndarray) -> float:
    """Mean of hues (OpenCV units) on the circle, in [0, 180)."""
    ang = np.asarray(h, dtype=np.float64) * (2 * np.pi / H_PERIOD)
    m = np.arctan2(np.sin(ang).mean(), np.cos(ang).mean())
    return float((m * H_PERIOD / (2 * np.pi)) % H_PERIOD)


def draw_samples(
    pixels: np.ndarray, n: int = 100, seed: int = 0, value_bins: int = 0, min_value: int = 0
) -> np.ndarray:
    """``n`` random rows of the Nx3 uint8 RGB ``pixels`` (all of them when there are fewer).

    ``value_bins`` = 0: uniform draw. ``value_bins`` = B > 0: stratified over
    brightness -- V in [``min_value``, 256) is cut into B equal bands and every
    non-empty band gets an equal share of ``n`` (a band with too few pixels gives
    all it has and the rest is shared by the others), so rare dark or bright
    pixels, whose H-S scatter differs, are represented (see the module doc).
    Pixels with V < ``min_value`` (no meaningful hue) are never drawn when B > 0.
    """
    a = np.asarray(pixels).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    if value_bins <= 0:
        if len(a) <= n:
            return a.copy()
        return a[rng.choice(len(a), size=n, replace=False)]
    _, _, v = rgb_to_hs(a.astype(np.uint8, copy=False))
    edges = np.linspace(float(min_value), 256.0, int(value_bins) + 1)
    band = np.digitize(v.astype(np.float64), edges) - 1  # -1: below min_value
    groups = [np.flatnonzero(band == b) for b in range(int(value_bins))]
    groups = [g for g in groups if len(g)]
    if not groups or n <= 0:
        return np.zeros((0, 3), dtype=a.dtype)
    quota = np.zeros(len(groups), dtype=int)
    left = min(n, sum(len(g) for g in groups))
    while left > 0:  # water-filling: equal shares, capped by each band's size
        open_ = [i for i, g in enumerate(groups) if quota[i] < len(g)]
        share = max(left // len(open_), 1)
        for i in open_:
            take = min(share, len(groups[i]) - quota[i], left)
            quota[i] += take
            left -= take
            if left == 0:
                break
    pick = np.concatenate(
        [rng.choice(g, size=q, replace=False) for g, q in zip(groups, quota, strict=True) if q > 0]
    )
    return a[np.sort(pick)]


def sample_pixels(
    rgb: np.ndarray, mask: np.ndarray, n: int = 100, seed: int = 0, value_bins: int = 0
) -> np.ndarray:
    """``n`` random RGB samples (Nx3 uint8) from the pixels of ``mask`` (fewer if it is smaller).

    ``value_bins`` > 0 stratifies the draw over brightness (``draw_samples``).
    """
    pix = np.asarray(rgb).reshape(-1, 3)[np.asarray(mask).reshape(-1) != 0]
    if len(pix) == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    return draw_samples(pix, n, seed, value_bins)


def _kmeans_hs(dh: np.ndarray, s: np.ndarray, k: int, iters: int = 30) -> np.ndarray:
    """Deterministic k-means labels of points (dh, s) in the H-S plane (farthest-point start)."""
    X = np.column_stack([dh, s]).astype(np.float64)
    centres = [X[np.argmin(np.hypot(*(X - X.mean(0)).T))]]
    for _ in range(1, k):
        d = np.min([np.hypot(*(X - c).T) for c in centres], axis=0)
        centres.append(X[int(np.argmax(d))])
    C = np.array(centres)
    lab = np.zeros(len(X), dtype=int)
    for _ in range(iters):
        lab = np.argmin(np.linalg.norm(X[:, None, :] - C[None], axis=2), axis=1)
        new = np.array([X[lab == j].mean(0) if np.any(lab == j) else C[j] for j in range(k)])
        if np.allclose(new, C):
            break
        C = new
    return lab


class HSClassifier:
    """Per-class centre(s) + radius in the H-S plane, learned from labelled samples.

    ``circles[name]`` lists a class's circles; ``classes[name]`` is its first (the
    only one unless ``max_circles`` > 1).

    Args:
        coverage: fraction of training samples the radius must cover (0, 1].
        radius_margin: multiplier on that radius (>= 1 widens the circle).
        min_radius: lower bound on a radius (H-S units) so tiny clusters still generalise.
        min_value: pixels with V < this are never classified (0 disables; dark pixels have no hue).
        min_saturation: pixels with S < this are never classified (0 disables).
        exclusive: a pixel inside several circles goes to the nearest (distance / radius).
        clip_value: pixels with V >= this are over-exposed (a channel clipped at 255),
            which lowers S and drags H towards the unclipped channels; for them the H
            difference and a *negative* S difference are scaled by ``clip_hs_scale``
            (an ellipse stretched towards the clipping direction). 256 disables.
        max_circles: most H-S circles per class (k-means mixture, see the module doc); 1 = paper.
        min_circle_samples: a mixture circle needs at least this many training samples.
        close_px: the class masks of ``predict_mask(s)`` are morphologically closed with a
            disc of this radius (px) before any connected-component step; 0 disables.
            Fills the isolated pixels that sensor noise throws out of the circle on dim
            faces (see the module doc). ``predict_labels`` stays per pixel.
    """

    def __init__(
        self,
        coverage: float = 0.97,
        radius_margin: float = 1.75,
        min_radius: float = 6.0,
        min_value: int = 25,
        min_saturation: int = 0,
        exclusive: bool = True,
        clip_value: int = 240,
        clip_hs_scale: tuple[float, float] = (0.5, 0.3),
        max_circles: int = 1,
        min_circle_samples: int = 10,
        close_px: int = 1,
    ) -> None:
        if not 0.0 < coverage <= 1.0:
            raise ValueError(f"coverage must be in (0, 1], got {coverage}")
        if radius_margin <= 0 or min_radius < 0:
            raise ValueError("radius_margin must be > 0 and min_radius >= 0")
        if max_circles < 1 or min_circle_samples < 1:
            raise ValueError("max_circles and min_circle_samples must be >= 1")
        if close_px < 0:
            raise ValueError(f"close_px must be >= 0, got {close_px}")
        self.coverage = float(coverage)
        self.radius_margin = float(radius_margin)
        self.min_radius = float(min_radius)
        self.min_value = int(min_value)
        self.min_saturation = int(min_saturation)
        self.exclusive = bool(exclusive)
        self.clip_value = int(clip_value)
        self.clip_hs_scale = (float(clip_hs_scale[0]), float(clip_hs_scale[1]))
        self.max_circles = int(max_circles)
        self.min_circle_samples = int(min_circle_samples)
        self.close_px = int(close_px)
        self._close_kernel = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * self.close_px + 1, 2 * self.close_px + 1)
        )
        self.classes: dict[str, ColourClass] = {}  # first circle of each class (one-circle API)
        self.circles: dict[str, list[ColourClass]] = {}  # all circles of each class
        self._lut: np.ndarray | None = None  # 180 x 256 int16 label, -1 = none
        self._lut_clipped: np.ndarray | None = None  # the same for clipped (V >= clip_value) pixels

    # -- training -----------------------------------------------------------------
    def _circle(self, name: str, h: np.ndarray, s: np.ndarray) -> ColourClass:
        """Paper circle of samples (h, s): mean centre, ``coverage``-quantile radius x margin."""
        hc = circular_mean_hue(h)
        sc = float(np.mean(s))
        d = hs_distance(h, s, ColourClass(name, hc, sc, 0.0))
        r = max(float(np.quantile(d, self.coverage)) * self.radius_margin, self.min_radius)
        return ColourClass(name, hc, sc, r, len(h))

    def _fit_class(self, name: str, h: np.ndarray, s: np.ndarray) -> list[ColourClass]:
        """1..``max_circles`` circles: more only when they cut sum(r^2) ``MIXTURE_AREA_GAIN``-fold."""
        best = [self._circle(name, h, s)]
        if self.max_circles == 1 or len(h) < 2 * self.min_circle_samples:
            return best
        dh = hue_diff(h, best[0].h)  # local chart around the class mean: no wrap inside it
        for k in range(2, self.max_circles + 1):
            lab = _kmeans_hs(dh, s, k)
            counts = np.bincount(lab, minlength=k)
            if counts.min() < self.min_circle_samples:
                break
            cand = [self._circle(name, h[lab == j], s[lab == j]) for j in np.argsort(-counts)]
            if MIXTURE_AREA_GAIN * sum(c.radius**2 for c in cand) <= sum(c.radius**2 for c in best):
                best = cand
        return best

    def fit(self, samples_by_class: Mapping[str, np.ndarray]) -> HSClassifier:
        """Learn each class's circle(s) from Nx3 uint8 RGB samples (paper: n = 100 per class)."""
        if not samples_by_class:
            raise ValueError("need at least one colour class")
        circles: list[ColourClass] = []
        for name, samples in samples_by_class.items():
            a = np.asarray(samples)
            if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
                raise ValueError(f"class {name!r}: samples must be a non-empty Nx3 uint8 RGB array")
            h, s, _ = rgb_to_hs(a.astype(np.uint8))
            circles.extend(self._fit_class(name, h.astype(np.float64), s.astype(np.float64)))
        self.set_classes(circles)
        return self

    def set_classes(self, classes: object) -> None:
        """Use given ``ColourClass`` circles (e.g. loaded from a config) and rebuild the table.

        Several circles with the same ``name`` form one class (a mixture).
        """
        self.circles = {}
        for c in classes:  # type: ignore[attr-defined]
            self.circles.setdefault(c.name, []).append(c)
        self.classes = {name: cs[0] for name, cs in self.circles.items()}
        self._build_lut()

    def _build_lut(self) -> None:
        self._lut = self._table(clipped=False)
        self._lut_clipped = self._table(clipped=True)

    def _table(self, clipped: bool) -> np.ndarray:
        """Class index per (H, S); ``clipped``: the relaxed metric of over-exposed pixels."""
        hh, ss = np.meshgrid(np.arange(180), np.arange(256), indexing="ij")
        best = np.full(hh.shape, np.inf)
        lut = np.full(hh.shape, -1, dtype=np.int16)
        for k, circles in enumerate(self.circles.values()):
            for cls in circles:
                dh = hue_diff(hh, cls.h)
                ds = ss - cls.s
                if clipped:  # a saturated channel lowers S and drags H: shrink those differences
                    dh = dh * self.clip_hs_scale[0]
                    ds = np.where(ds < 0, ds * self.clip_hs_scale[1], ds)
                rel = np.hypot(dh, ds) / max(cls.radius, 1e-9)
                inside = rel <= 1.0
                take = inside & (rel < best) if self.exclusive else inside & ((lut < 0) | (lut == k))
                lut[take] = k
                best[take] = np.minimum(best[take], rel[take])
        if self.min_saturation > 0:
            lut[:, : self.min_saturation] = -1
        return lut

    # -- inference ----------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return list(self.circles)

    def predict_labels(self, rgb: np.ndarray) -> np.ndarray:
        """``H x W`` int16 class index (order of ``names``), -1 for unclassified pixels.

        Raises ``MonoImageError`` for a mono image and ``RuntimeError`` before ``fit``.
        """
        if self._lut is None:
            raise RuntimeError("HSClassifier.fit() (or set_classes) must be called first")
        h, s, v = rgb_to_hs(rgb)
        labels = self._lut[h, s]
        if self.clip_value <= 255 and self._lut_clipped is not None:
            clipped = v >= self.clip_value
            if clipped.any():
                labels = np.where(clipped, self._lut_clipped[h, s], labels)
        if self.min_value > 0:
            labels = np.where(v >= self.min_value, labels, -1).astype(np.int16)
        return labels

    def _close(self, mask: np.ndarray) -> np.ndarray:
        if self.close_px <= 0:
            return mask
        m = np.ascontiguousarray(mask).view(np.uint8)
        return cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._close_kernel) > 0

    def predict_masks(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """One boolean ``H x W`` mask per class name (``predict_labels``, then closed)."""
        labels = self.predict_labels(rgb)
        return {name: self._close(labels == k) for k, name in enumerate(self.circles)}

    def predict_mask(self, rgb: np.ndarray, name: str) -> np.ndarray:
        """Boolean mask of one class (closed with ``close_px``)."""
        if name not in self.circles:
            raise KeyError(f"unknown colour class {name!r}; known: {self.names}")
        return self._close(self.predict_labels(rgb) == self.names.index(name))

    # -- persistence --------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain-data form (H in OpenCV units [0, 180), S and radius in [0, 255] units).

        ``classes`` lists every circle; circles sharing a ``name`` are one class.
        """
        return {
            "min_value": self.min_value,
            "min_saturation": self.min_saturation,
            "exclusive": self.exclusive,
            "clip_value": self.clip_value,
            "clip_hs_scale": list(self.clip_hs_scale),
            "close_px": self.close_px,
            "classes": [
                {"name": c.name, "h": c.h, "s": c.s, "radius": c.radius, "n_samples": c.n_samples}
                for cs in self.circles.values()
                for c in cs
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> HSClassifier:
        out = cls(
            min_value=int(data.get("min_value", 25)),
            min_saturation=int(data.get("min_saturation", 0)),
            exclusive=bool(data.get("exclusive", True)),
            clip_value=int(data.get("clip_value", 240)),
            clip_hs_scale=tuple(data.get("clip_hs_scale", (0.5, 0.3))),
            close_px=int(data.get("close_px", 1)),
        )
        out.set_classes(ColourClass(**c) for c in data["classes"])
        return out


class ClassifierFileError(ValueError):
    """An H-S classifier file that cannot be used; ``problems`` lists every reason as ``key: what``."""

    def __init__(self, path: str | Path, problems: Sequence[str]) -> None:
        self.path = str(path)
        self.problems = tuple(problems)
        super().__init__(f"{path}: " + "; ".join(self.problems))


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_classifier_file(path: str | Path) -> HSClassifier:
    """Read and check an H-S classifier JSON (``HSClassifier.to_dict()``, as ``rgbd-servo hsv-train`` writes).

    Raises:
        ClassifierFileError: naming the file and the bad key -- not readable, not JSON, no
            ``classes`` list, a circle without a name, with a centre outside the H-S plane or
            a radius <= 0, or data ``HSClassifier.from_dict`` rejects.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ClassifierFileError(path, ["file not found (write one with 'rgbd-servo hsv-train')"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ClassifierFileError(path, [f"cannot read it: {exc}"]) from None
    except json.JSONDecodeError as exc:
        raise ClassifierFileError(
            path, [f"not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"]
        ) from None
    if not isinstance(data, Mapping):
        raise ClassifierFileError(path, [f"got {type(data).__name__}; expected a mapping with 'classes'"])
    classes = data.get("classes")
    if not isinstance(classes, list) or not classes:
        raise ClassifierFileError(
            path,
            [f"classes: got {classes!r:.60}; expected a non-empty list of {{name, h, s, radius}} circles"],
        )
    problems = []
    for i, c in enumerate(classes):
        ok = isinstance(c, Mapping) and isinstance(c.get("name"), str) and c["name"] != ""
        ok = ok and all(_finite(c.get(k)) for k in ("h", "s", "radius"))
        if not ok or not (0 <= c["h"] <= 180 and 0 <= c["s"] <= 255 and c["radius"] > 0):
            problems.append(
                f"classes[{i}]: got {c!r:.60}; expected {{name: str, h: [0, 180], s: [0, 255], radius: > 0}} "
                "(OpenCV H-S units)"
            )
    if problems:
        raise ClassifierFileError(path, problems)
    try:
        return HSClassifier.from_dict(data)
    except Exception as exc:  # any rejection of the data is one clear error naming the file
        raise ClassifierFileError(
            path, [f"not a valid H-S classifier ({type(exc).__name__}: {exc})"]
        ) from None


def target_threshold_classifier(
    target: BoxTarget, radius: float = 28.0, min_value: int = 25, name: str = "target"
) -> HSClassifier:
    """A one-class "simple colour threshold": a circle of ``radius`` around the target's nominal HS."""
    h, s, _ = rgb_to_hs(np.array([target.color_rgb], dtype=np.uint8))
    clf = HSClassifier(min_value=min_value)
    clf.set_classes([ColourClass(name, float(h[0]), float(s[0]), float(radius))])
    return clf


SegmentMethod = Literal["auto", "hsv", "threshold"]


def segment_target_with_reason(
    frame: Frame,
    target: BoxTarget | None = None,
    *,
    method: SegmentMethod = "auto",
    classifier: HSClassifier | None = None,
    class_name: str | None = None,
    min_area: int = 15,
    threshold_radius: float = 28.0,
) -> tuple[np.ndarray, str]:
    """Target mask (largest component >= ``min_area`` px of the closed class mask) and ``""`` or a reason.

    ``method="hsv"`` uses ``classifier`` (class ``class_name``, default its first
    class); ``"threshold"`` a circle around ``target.color_rgb`` in H-S;
    ``"auto"`` picks ``"hsv"`` when a classifier is given. Never raises on bad
    frames: reasons are ``"mono_frame"``, ``"empty_mask"``, ``"bad_frame"``.
    """
    masks, why = segment_candidates_with_reason(
        frame,
        target,
        method=method,
        classifier=classifier,
        class_name=class_name,
        min_area=min_area,
        threshold_radius=threshold_radius,
        n=1,
    )
    return (masks[0] if masks else np.zeros(np.shape(frame.color)[:2], dtype=bool)), why


def segment_candidates_with_reason(
    frame: Frame,
    target: BoxTarget | None = None,
    *,
    method: SegmentMethod = "auto",
    classifier: HSClassifier | None = None,
    class_name: str | None = None,
    min_area: int = 15,
    threshold_radius: float = 28.0,
    n: int = 3,
) -> tuple[list[np.ndarray], str]:
    """The ``n`` largest components of the class mask, largest first, and ``""`` or a reason.

    As :func:`segment_target_with_reason` (same methods and reasons), for a pose stage
    that can tell the block from other objects of its colour by their size.
    """
    from drivers.types import DEFAULT_TARGET

    if frame.is_mono:
        return [], "mono_frame: colour segmentation needs an RGB frame (pass a mask instead)"
    try:
        if method == "hsv" or (method == "auto" and classifier is not None):
            if classifier is None:
                return [], "bad_config: method='hsv' needs a fitted HSClassifier"
            name = class_name or classifier.names[0]
            raw = classifier.predict_mask(frame.color, name)
        elif method in ("threshold", "auto"):
            raw = target_threshold_classifier(target or DEFAULT_TARGET, threshold_radius).predict_mask(
                frame.color, "target"
            )
        else:
            return [], f"bad_config: unknown segmentation method {method!r}"
    except (ValueError, KeyError, RuntimeError) as exc:
        return [], f"bad_frame: {exc}"
    masks = largest_components(raw, min_area, n)
    if not masks:
        return [], f"empty_mask: no target-coloured blob of >= {min_area} px"
    return masks, ""


def segment_target(frame: Frame, target: BoxTarget | None = None, **options: Any) -> np.ndarray:
    """Boolean target mask (all False when nothing was found); ``options`` and the rules as
    :func:`segment_target_with_reason`."""
    return segment_target_with_reason(frame, target, **options)[0]
