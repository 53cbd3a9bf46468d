"""Board views from image files: the detected points of each image, the images that fail skipped.

Used by the camera (``calibrate intrinsics``) and stereo (``calibrate stereo``)
calibrations. Every image that cannot be read, has another size than the
first, or does not show the board is skipped with one line (file name and
reason) to a ``warn`` callable; nothing raises for a bad file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calibration.target import CalibrationTarget

__all__ = ["IMAGE_SUFFIXES", "BoardView", "detect_view", "expand_images", "read_image"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass(frozen=True)
class BoardView:
    """The board's points in one image: Nx2 image points (px, as seen) and their Nx3 target points (m)."""

    label: str
    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    size: tuple[int, int]  # image (width, height), px


def expand_images(items: Iterable[str | Path]) -> list[Path]:
    """Image files named by ``items``: files as given, folders expanded to their images (name order)."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        else:
            out.append(p)
    return out


def read_image(path: Path) -> np.ndarray:
    """The image as uint8 grey (HxW); ``ValueError`` (one line) when it cannot be read."""
    if not path.is_file():
        raise ValueError(f"{path}: missing")
    try:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise ValueError(f"{path}: cannot decode the image")
    return img


def detect_view(
    target: CalibrationTarget,
    path: Path,
    size: tuple[int, int] | None,
    min_points: int,
    warn: Callable[[str], None],
) -> BoardView | None:
    """The board in the image at ``path`` (None, with one ``warn`` line, when it is unusable).

    ``size``: the (width, height) px every image must have (None: any).
    """
    try:
        gray = read_image(path)
    except ValueError as exc:
        warn(f"skipped {exc}")
        return None
    h, w = gray.shape
    if size is not None and (w, h) != tuple(size):
        warn(f"skipped {path}: {w}x{h} px but the other images are {size[0]}x{size[1]}")
        return None
    try:
        det = target.find_points(gray)
    except cv2.error as exc:
        warn(f"skipped {path}: OpenCV failed on it ({str(exc).strip().splitlines()[-1]})")
        return None
    if det.message:
        warn(f"skipped {path}: {det.message}")
        return None
    if det.n_points < min_points:
        warn(f"skipped {path}: only {det.n_points} board points (< {min_points})")
        return None
    return BoardView(path.name, det.image_points, det.object_points, det.ids, (w, h))


def views_from_images(
    target: CalibrationTarget,
    paths: Sequence[Path],
    min_points: int,
    warn: Callable[[str], None],
) -> list[BoardView]:
    """:func:`detect_view` over ``paths``; every image must have the size of the first readable one."""
    views: list[BoardView] = []
    size: tuple[int, int] | None = None
    for p in paths:
        v = detect_view(target, p, size, min_points, warn)
        if v is not None:
            views.append(v)
            size = v.size
    return views
