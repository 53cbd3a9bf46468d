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

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from drivers.types import BoxTarget, Frame
from servo_app.perception.components import largest_component

H_PERIOD = 180.0  # OpenCV 8-bit hue period


class MonoImageError(ValueError):
    """The HS classifier needs a colour (H x W x 3 RGB) image."""


@dataclass(frozen=True)
class ColourClass:
    """One colour cluster: centre (H in [0, 180), S in [0, 255]) and radius in the H-S plane."""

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


def sample_pixels(rgb: np.ndarray, mask: np.ndarray, n: int = 100, seed: int = 0) -> np.ndarray:
    """``n`` random RGB samples (Nx3 uint8) from the pixels of ``mask`` (fewer if it is smaller)."""
    idx = np.flatnonzero(np.asarray(mask).reshape(-1) != 0)
    if len(idx) == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    pick = np.random.default_rng(seed).choice(idx, size=min(n, len(idx)), replace=False)
    return np.asarray(rgb).reshape(-1, 3)[pick]


class HSClassifier:
    """Per-class centre + radius in the H-S plane, learned from labelled samples.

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
    ) -> None:
        if not 0.0 < coverage <= 1.0:
            raise ValueError(f"coverage must be in (0, 1], got {coverage}")
        if radius_margin <= 0 or min_radius < 0:
            raise ValueError("radius_margin must be > 0 and min_radius >= 0")
        self.coverage = float(coverage)
        self.radius_margin = float(radius_margin)
        self.min_radius = float(min_radius)
        self.min_value = int(min_value)
        self.min_saturation = int(min_saturation)
        self.exclusive = bool(exclusive)
        self.clip_value = int(clip_value)
        self.clip_hs_scale = (float(clip_hs_scale[0]), float(clip_hs_scale[1]))
        self.classes: dict[str, ColourClass] = {}
        self._lut: np.ndarray | None = None  # 180 x 256 int16 label, -1 = none
        self._lut_clipped: np.ndarray | None = None  # the same for clipped (V >= clip_value) pixels

    # -- training -----------------------------------------------------------------
    def fit(self, samples_by_class: Mapping[str, np.ndarray]) -> HSClassifier:
        """Learn one circle per class from Nx3 uint8 RGB samples (paper: n = 100 per class)."""
        if not samples_by_class:
            raise ValueError("need at least one colour class")
        classes = {}
        for name, samples in samples_by_class.items():
            a = np.asarray(samples)
            if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
                raise ValueError(f"class {name!r}: samples must be a non-empty Nx3 uint8 RGB array")
            h, s, _ = rgb_to_hs(a.astype(np.uint8))
            hc = circular_mean_hue(h)
            sc = float(np.mean(s))
            cls = ColourClass(name, hc, sc, 0.0, len(a))
            d = hs_distance(h, s, cls)
            r = max(float(np.quantile(d, self.coverage)) * self.radius_margin, self.min_radius)
            classes[name] = ColourClass(name, hc, sc, r, len(a))
        self.set_classes(classes.values())
        return self

    def set_classes(self, classes: object) -> None:
        """Use given ``ColourClass`` circles (e.g. loaded from a config) and rebuild the table."""
        self.classes = {c.name: c for c in classes}  # type: ignore[attr-defined]
        self._build_lut()

    def _build_lut(self) -> None:
        self._lut = self._table(clipped=False)
        self._lut_clipped = self._table(clipped=True)

    def _table(self, clipped: bool) -> np.ndarray:
        """Class index per (H, S); ``clipped``: the relaxed metric of over-exposed pixels."""
        hh, ss = np.meshgrid(np.arange(180), np.arange(256), indexing="ij")
        best = np.full(hh.shape, np.inf)
        lut = np.full(hh.shape, -1, dtype=np.int16)
        for k, cls in enumerate(self.classes.values()):
            dh = hue_diff(hh, cls.h)
            ds = ss - cls.s
            if clipped:  # a saturated channel lowers S and drags H: shrink those differences
                dh = dh * self.clip_hs_scale[0]
                ds = np.where(ds < 0, ds * self.clip_hs_scale[1], ds)
            rel = np.hypot(dh, ds) / max(cls.radius, 1e-9)
            inside = rel <= 1.0
            take = inside & (rel < best) if self.exclusive else inside & (lut < 0)
            lut[take] = k
            best[take] = rel[take]
        if self.min_saturation > 0:
            lut[:, : self.min_saturation] = -1
        return lut

    # -- inference ----------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return list(self.classes)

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

    def predict_masks(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """One boolean ``H x W`` mask per class name (see ``predict_labels``)."""
        labels = self.predict_labels(rgb)
        return {name: labels == k for k, name in enumerate(self.classes)}

    def predict_mask(self, rgb: np.ndarray, name: str) -> np.ndarray:
        """Boolean mask of one class."""
        if name not in self.classes:
            raise KeyError(f"unknown colour class {name!r}; known: {self.names}")
        return self.predict_labels(rgb) == self.names.index(name)

    # -- persistence --------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain-data form (H in OpenCV units [0, 180), S and radius in [0, 255] units)."""
        return {
            "min_value": self.min_value,
            "min_saturation": self.min_saturation,
            "exclusive": self.exclusive,
            "clip_value": self.clip_value,
            "clip_hs_scale": list(self.clip_hs_scale),
            "classes": [
                {"name": c.name, "h": c.h, "s": c.s, "radius": c.radius, "n_samples": c.n_samples}
                for c in self.classes.values()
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
        )
        out.set_classes(ColourClass(**c) for c in data["classes"])
        return out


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
    """Target mask (largest component >= ``min_area`` px) and ``""`` or a failure reason.

    ``method="hsv"`` uses ``classifier`` (class ``class_name``, default its first
    class); ``"threshold"`` a circle around ``target.color_rgb`` in H-S;
    ``"auto"`` picks ``"hsv"`` when a classifier is given. Never raises on bad
    frames: reasons are ``"mono_frame"``, ``"empty_mask"``, ``"bad_frame"``.
    """
    from drivers.types import DEFAULT_TARGET

    shape = np.shape(frame.color)[:2]
    empty = np.zeros(shape, dtype=bool)
    if frame.is_mono:
        return empty, "mono_frame: colour segmentation needs an RGB frame (pass a mask instead)"
    try:
        if method == "hsv" or (method == "auto" and classifier is not None):
            if classifier is None:
                return empty, "bad_config: method='hsv' needs a fitted HSClassifier"
            name = class_name or classifier.names[0]
            raw = classifier.predict_mask(frame.color, name)
        elif method in ("threshold", "auto"):
            raw = target_threshold_classifier(target or DEFAULT_TARGET, threshold_radius).predict_mask(
                frame.color, "target"
            )
        else:
            return empty, f"bad_config: unknown segmentation method {method!r}"
    except (ValueError, KeyError, RuntimeError) as exc:
        return empty, f"bad_frame: {exc}"
    mask = largest_component(raw, min_area)
    if not mask.any():
        return mask, f"empty_mask: no target-coloured blob of >= {min_area} px"
    return mask, ""


def segment_target(
    frame: Frame,
    target: BoxTarget | None = None,
    *,
    method: SegmentMethod = "auto",
    classifier: HSClassifier | None = None,
    class_name: str | None = None,
    min_area: int = 15,
    threshold_radius: float = 28.0,
) -> np.ndarray:
    """Boolean target mask (all False when nothing was found); see ``segment_target_with_reason``."""
    return segment_target_with_reason(
        frame,
        target,
        method=method,
        classifier=classifier,
        class_name=class_name,
        min_area=min_area,
        threshold_radius=threshold_radius,
    )[0]
