"""``rgbd-servo hsv-train``: learn paper 2's H-S colour classifier from labelled lab images.

    rgbd-servo hsv-train --class block=img1.png:mask1.png --class block=img2.png:mask2.png \\
                         --class distractor=img1.png:mask3.png --out model.json \\
                         [--samples 100] [--seed 0] [--coverage 0.97] [--max-circles 1] \\
                         [--close-px 1] [--value-bins 0] [--config lab.yaml]

Each ``--class NAME=IMAGE:MASK`` labels the nonzero pixels of ``MASK`` (a PNG of
the image's size, any bit depth, nonzero = the class) in the 8-bit colour
``IMAGE`` as colour class ``NAME``; repeat it to pool several images into one
class (the mask path must not contain ``:``). Per class, ``--samples`` random
labelled pixels are drawn from the pool (paper 2: n = 100; ``--value-bins`` B > 0
stratifies the draw over brightness, see ``servo_app.perception.hsv``) and the
class circle (centre = mean H-S, radius = ``--coverage`` quantile of the sample
distances x the classifier's margin; ``--max-circles`` > 1 allows a k-means
mixture) is fitted. ``--close-px`` is the closing radius of the class masks at
inference. Classes keep the order of their first ``--class``; the first is the
target when none is named (``perceive --hsv-model``, ``perception.hsv`` without
``class_name``). ``--samples`` and ``--coverage`` default to ``perception.hsv.samples_per_class``
and ``perception.hsv.coverage`` of ``--config`` (else 100 and 0.97).

``--out`` gets ``HSClassifier.to_dict()`` as JSON plus a ``training`` record; use
it as ``perception.hsv.model_file`` or ``rgbd-servo perceive --estimator hsv --hsv-model``.
stdout gets JSON: per class its circles (``h`` in OpenCV units [0, 180), ``s`` and
``radius`` in [0, 255]) and the precision / recall of its (closed) class mask on
the training pixels. The negatives of a class are the pixels outside its masks on
the images it is labelled in, and the pixels of the other classes' masks on the
other images; unlabelled pixels of an image without a mask of the class are not
counted.

Exit status: 0 written; 2 bad input (one line on stderr naming the file or option):
a missing or unreadable file, a grey image, an image/mask size mismatch, an empty
mask, a bad ``--class`` spec.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np


class TrainInputError(ValueError):
    """A command-line input of ``hsv-train`` is unusable (the message names the file or option)."""


@dataclass(frozen=True)
class ClassSpec:
    """One ``--class NAME=IMAGE:MASK``: colour class ``name`` is where ``mask`` is nonzero in ``image``."""

    name: str
    image: Path
    mask: Path


def parse_class_spec(text: str) -> ClassSpec:
    """``"block=img.png:mask.png"`` -> ``ClassSpec("block", img.png, mask.png)``.

    Raises:
        TrainInputError: not ``NAME=IMAGE:MASK`` with three non-empty parts.
    """
    name, eq, rest = text.partition("=")
    image, colon, mask = rest.rpartition(":")
    name = name.strip()
    if not eq or not colon or not name or not image or not mask:
        raise TrainInputError(
            f"--class {text!r}: expected NAME=IMAGE:MASK, e.g. block=frame.png:block_mask.png"
        )
    return ClassSpec(name, Path(image), Path(mask))


def _check_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise TrainInputError(f"{path}: {what} file not found")


def load_rgb(path: Path) -> np.ndarray:
    """H x W x 3 uint8 RGB of an 8-bit colour image file (alpha dropped; OpenCV reads BGR)."""
    from servo_app.commands.perceive import InputError, load_color

    _check_file(path, "image")
    try:
        img = load_color(str(path))
    except InputError as exc:
        raise TrainInputError(f"{path}: {exc}") from None
    if img.ndim != 3:
        raise TrainInputError(f"{path}: a grey image has no hue; expected an 8-bit colour (RGB) image")
    return img


def load_mask(path: Path, shape: tuple[int, int], image: Path) -> np.ndarray:
    """H x W bool (nonzero in any channel) of a mask image that must match ``shape`` and be non-empty."""
    import cv2

    _check_file(path, "mask")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise TrainInputError(f"{path}: cannot read the mask image")
    mask = raw != 0 if raw.ndim == 2 else np.any(raw != 0, axis=2)
    if mask.shape != shape:
        raise TrainInputError(
            f"{path}: mask is {mask.shape[1]}x{mask.shape[0]} px but image {image} is "
            f"{shape[1]}x{shape[0]} px"
        )
    if not mask.any():
        raise TrainInputError(f"{path}: the mask is empty (no nonzero pixel); expected the class's pixels")
    return mask


@dataclass
class TrainingSet:
    """Labelled pixels: per image (RGB) the boolean mask of each class labelled in it.

    ``names``: the classes in the order of their first ``--class`` (the model's order;
    its first class is the default target).
    """

    images: dict[Path, np.ndarray]
    masks: dict[Path, dict[str, np.ndarray]]
    names: list[str]

    def pixels(self, name: str) -> np.ndarray:
        """Nx3 uint8 RGB of every pixel labelled ``name``, in image order."""
        return np.concatenate([self.images[p][m[name]] for p, m in self.masks.items() if name in m], axis=0)


def load_training_set(specs: list[ClassSpec]) -> TrainingSet:
    """Images and masks of ``specs`` (an image used by several specs is read once; masks of a class OR-ed)."""
    images: dict[Path, np.ndarray] = {}
    masks: dict[Path, dict[str, np.ndarray]] = {}
    for spec in specs:
        key = spec.image.resolve()
        if key not in images:
            images[key] = load_rgb(spec.image)
        m = load_mask(spec.mask, images[key].shape[:2], spec.image)
        per = masks.setdefault(key, {})
        per[spec.name] = per[spec.name] | m if spec.name in per else m
    return TrainingSet(images, masks, list(dict.fromkeys(s.name for s in specs)))


def training_metrics(clf: Any, data: TrainingSet) -> dict[str, dict[str, float | int]]:
    """Per class: TP / FP / FN pixels, precision and recall of ``clf.predict_mask`` on the labelled pixels.

    Negatives (see the module doc): outside the class's masks where it is labelled,
    inside the other classes' masks elsewhere.
    """
    out: dict[str, dict[str, float | int]] = {}
    for name in clf.names:
        tp = fp = fn = 0
        for key, per in data.masks.items():
            pred = clf.predict_mask(data.images[key], name)
            if name in per:
                truth = per[name]
                negative = ~truth
            else:
                truth = np.zeros(pred.shape, bool)
                negative = np.logical_or.reduce(list(per.values()))
            tp += int(np.count_nonzero(pred & truth))
            fn += int(np.count_nonzero(~pred & truth))
            fp += int(np.count_nonzero(pred & negative))
        out[name] = {
            "true_positive_px": tp,
            "false_positive_px": fp,
            "false_negative_px": fn,
            "precision": round(tp / (tp + fp), 4) if tp + fp else 0.0,
            "recall": round(tp / (tp + fn), 4) if tp + fn else 0.0,
        }
    return out


def train(
    data: TrainingSet,
    samples: int,
    seed: int,
    coverage: float,
    max_circles: int = 1,
    close_px: int = 1,
    value_bins: int = 0,
):
    """(fitted ``HSClassifier``, samples drawn per class) from ``samples`` random labelled px per class."""
    from servo_app.perception.hsv import HSClassifier, draw_samples

    drawn = {
        name: draw_samples(data.pixels(name), samples, seed, value_bins, min_value=25) for name in data.names
    }
    empty = [n for n, s in drawn.items() if len(s) == 0]
    if empty:  # only with value_bins > 0: every labelled pixel darker than the hue gate
        raise TrainInputError(f"--class {empty[0]}: no labelled pixel bright enough (V >= 25) to sample")
    clf = HSClassifier(coverage=coverage, max_circles=max_circles, close_px=close_px).fit(drawn)
    return clf, {n: len(s) for n, s in drawn.items()}


def _defaults_from_config(arg: str | None) -> tuple[int, float]:
    """(samples_per_class, coverage) of ``perception.hsv`` in config ``arg`` (built-in defaults if None)."""
    from servo_app.config import config_path_or_name, load_config
    from servo_app.perception.hsv_estimator import HsvParams

    hsv = HsvParams() if arg is None else load_config(config_path_or_name(arg)).perception.hsv
    return hsv.samples_per_class, hsv.coverage


def run_hsv_train(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    from servo_app.config import ConfigError

    try:
        samples, coverage = _defaults_from_config(args.config)
        samples = samples if args.samples is None else args.samples
        coverage = coverage if args.coverage is None else args.coverage
        if samples < 1:
            raise TrainInputError(f"--samples {samples}: expected >= 1 sample per class")
        if not 0.0 < coverage <= 1.0:
            raise TrainInputError(f"--coverage {coverage}: expected a fraction in (0, 1]")
        if args.max_circles < 1 or args.close_px < 0 or args.value_bins < 0:
            raise TrainInputError("--max-circles must be >= 1, --close-px and --value-bins >= 0")
        specs = [parse_class_spec(s) for s in args.cls]
        data = load_training_set(specs)
        clf, drawn = train(
            data, samples, args.seed, coverage, args.max_circles, args.close_px, args.value_bins
        )
    except (TrainInputError, ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}".replace("\n", " "), file=err)
        return 2
    metrics = training_metrics(clf, data)
    model = clf.to_dict()
    model["training"] = {
        "tool": "rgbd-servo hsv-train",
        "samples_per_class": samples,
        "seed": args.seed,
        "coverage": coverage,
        "max_circles": args.max_circles,
        "value_bins": args.value_bins,
        "classes": {s.name: [] for s in specs},
    }
    for s in specs:
        model["training"]["classes"][s.name].append({"image": str(s.image), "mask": str(s.mask)})
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(model, indent=2) + "\n")
    except OSError as exc:
        print(f"error: {args.out}: cannot write the model: {exc}", file=err)
        return 2
    report = {
        "out": str(args.out),
        "samples_per_class": samples,
        "seed": args.seed,
        "coverage": coverage,
        "classes": {
            name: {
                "circles": [
                    {
                        "h": round(c.h, 3),
                        "s": round(c.s, 3),
                        "radius": round(c.radius, 3),
                        "n_samples": c.n_samples,
                    }
                    for c in clf.circles[name]
                ],
                "labelled_px": len(data.pixels(name)),
                "samples": drawn[name],
                **metrics[name],
            }
            for name in clf.names
        },
    }
    print(json.dumps(report, indent=2), file=out)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "hsv-train",
        help="learn the H-S colour classifier (paper 2) from labelled images (JSON model)",
        description="Learn per colour class an H-S circle (paper 2) from images and masks.",
    )
    p.add_argument(
        "--class",
        dest="cls",
        action="append",
        required=True,
        metavar="NAME=IMAGE:MASK",
        help="class NAME = nonzero pixels of MASK (PNG) in colour IMAGE; repeat for more images or classes",
    )
    p.add_argument("--out", type=Path, required=True, help="model JSON to write (HSClassifier.to_dict)")
    p.add_argument(
        "--samples",
        type=int,
        help="random labelled samples per class (default perception.hsv.samples_per_class, else 100)",
    )
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument(
        "--coverage",
        type=float,
        help="fraction of the samples each circle covers (default perception.hsv.coverage, else 0.97)",
    )
    p.add_argument(
        "--max-circles", type=int, default=1, help="most H-S circles per class (default 1 = paper)"
    )
    p.add_argument(
        "--close-px", type=int, default=1, help="closing radius of the class masks, px (default 1)"
    )
    p.add_argument(
        "--value-bins",
        type=int,
        default=0,
        help="stratify the samples over this many brightness bands (0 = off)",
    )
    p.add_argument(
        "--config", help="run config (file or shipped name) whose perception.hsv gives the defaults"
    )
    p.set_defaults(func=run_hsv_train)
