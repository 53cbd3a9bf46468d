"""Calibration targets (ChArUco, ArUco grid, chessboard, circle grids) and their detection.

Target frame (OpenCV's board convention, checked on OpenCV 5.1): origin at the
board's top-left outer corner as printed, +x along the rows (to the right of
the printed image), +y down the printed image, +z into the board (away from a
viewer facing the print). Units are metres. :meth:`CalibrationTarget.image`
maps board point (x, y) to texture pixel ``(x * s - 0.5, y * s - 0.5)`` for
``s`` pixels per metre (pixel centres at integers).

Kinds (:class:`TargetSpec`; a board is described in one YAML file,
:mod:`calibration.board_file`):

* ``charuco``: ChArUco (``cv2.aruco.CharucoDetector``), points = inner chessboard corners;
* ``aruco_grid``: ArUco grid board (``cv2.aruco.GridBoard``), points = marker corners;
* ``chessboard``: plain chessboard (``cv2.findChessboardCornersSB`` + ``cornerSubPix``);
* ``circles`` / ``acircles``: symmetric / asymmetric circle grids (``cv2.findCirclesGrid``).

The marker-free kinds are found whole or not at all; their point order is
fixed as described in :mod:`calibration.board_grids`.

:meth:`CalibrationTarget.detect` finds the board in an image and estimates
``T_camera_target`` (pose of the target frame in the camera optical frame, m)
with ``cv2.solvePnPGeneric(IPPE)`` + ``cv2.solvePnPRefineLM``. The detected
image points (as seen, i.e. distorted pixels) and their target-frame object
points are kept for the hand-eye reprojection refinement.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from calibration.board_grids import detect_grid, draw_grid, grid_points, grid_shape
from drivers.transforms import make_T
from drivers.types import Intrinsics

__all__ = ["BOARD_KINDS", "CalibrationTarget", "Detection", "TargetSpec", "validation_text"]

#: Fewest points a pose is estimated from (ChArUco corners or marker corners).
MIN_POINTS = 6
BoardKind = Literal["charuco", "aruco_grid", "chessboard", "circles", "acircles"]
BOARD_KINDS: tuple[str, ...] = ("charuco", "aruco_grid", "chessboard", "circles", "acircles")
_ARUCO_KINDS = ("charuco", "aruco_grid")
_GRID_KINDS = ("chessboard", "circles", "acircles")


def validation_text(exc: ValidationError) -> str:
    """A pydantic error as one line: ``key: message; key: message``."""
    parts = []
    for e in exc.errors(include_url=False):
        key = ".".join(str(x) for x in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        if e["type"] == "missing":
            parts.append(f"missing key {key!r}")
        elif e["type"] == "extra_forbidden":
            parts.append(f"unknown key {key!r}")
        else:
            parts.append(f"{key}: {msg}" if key else msg)
    return "; ".join(parts)


class TargetSpec(BaseModel):
    """Geometry of a printed calibration target (metres).

    * ``charuco``: a ``squares_x`` x ``squares_y`` chessboard of ``square_m``
      squares with ``marker_m`` ArUco markers in the white squares; the points
      are the inner chessboard corners.
    * ``aruco_grid``: ``squares_x`` x ``squares_y`` markers of ``marker_m``
      separated by ``separation_m``; the points are the marker corners.
    * ``chessboard``: ``squares_x`` x ``squares_y`` squares of ``square_m``
      (top-left black); the points are the inner corners. Make
      ``squares_x + squares_y`` odd (e.g. 9 x 6): the view then fixes the
      board's orientation.
    * ``circles``: ``squares_x`` x ``squares_y`` black circles of diameter
      ``marker_m``, centres ``square_m`` apart.
    * ``acircles``: OpenCV's asymmetric grid: ``squares_x`` circles per row
      (``2 square_m`` apart), ``squares_y`` rows ``square_m`` apart, odd rows
      shifted by ``square_m``; circles of diameter ``marker_m``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: BoardKind = Field("charuco", description="board type")
    squares_x: int = Field(
        7, ge=2, le=50, description="squares (charuco, chessboard), markers or circles along x"
    )
    squares_y: int = Field(5, ge=2, le=50, description="squares, markers or circles along y")
    square_m: float = Field(
        0.04, gt=0, le=0.5, description="square edge (charuco, chessboard) or circle pitch (circle grids), m"
    )
    marker_m: float = Field(0.03, gt=0, le=0.5, description="ArUco marker edge or circle diameter (m)")
    separation_m: float = Field(0.01, gt=0, le=0.5, description="gap between markers (m; aruco_grid only)")
    dictionary: str = Field("DICT_5X5_100", description="cv2.aruco predefined dictionary name")
    legacy_pattern: bool = Field(False, description="charuco boards printed by OpenCV < 4.6 with even rows")

    @field_validator("dictionary")
    @classmethod
    def _known_dictionary(cls, name: str) -> str:
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
            raise ValueError(f"unknown ArUco dictionary {name!r}; expected one of {', '.join(known)}")
        return name

    @model_validator(mode="after")
    def _fits(self) -> TargetSpec:
        if self.kind == "charuco" and self.marker_m >= self.square_m:
            raise ValueError(
                f"marker_m ({self.marker_m} m) must be smaller than square_m ({self.square_m} m)"
            )
        if self.kind == "chessboard" and min(self.squares_x, self.squares_y) < 3:
            raise ValueError(
                f"a chessboard needs at least 3 x 3 squares (2 x 2 inner corners), got "
                f"{self.squares_x} x {self.squares_y}"
            )
        if self.kind == "chessboard" and self.squares_x == self.squares_y:
            raise ValueError("a chessboard with as many squares along x as along y has no orientation")
        if self.kind in ("circles", "acircles") and self.marker_m >= self.square_m:
            raise ValueError(
                f"the circle diameter marker_m ({self.marker_m} m) must be smaller than the pitch "
                f"square_m ({self.square_m} m)"
            )
        if self.kind == "circles" and self.squares_x == self.squares_y:
            raise ValueError("a circle grid with as many circles along x as along y has no orientation")
        if self.kind in _ARUCO_KINDS:
            n_markers = self.n_markers
            size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
            if n_markers > size:
                raise ValueError(f"the board needs {n_markers} markers but {self.dictionary} has only {size}")
        return self

    @property
    def n_markers(self) -> int:
        if self.kind == "charuco":
            return (self.squares_x * self.squares_y) // 2
        if self.kind == "aruco_grid":
            return self.squares_x * self.squares_y
        return 0

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(cols, rows) of the points of a marker-free board (OpenCV's ``patternSize``)."""
        return grid_shape(self.kind, self.squares_x, self.squares_y)

    @property
    def size_m(self) -> tuple[float, float]:
        """Printed size (width along x, height along y) of the pattern (m)."""
        if self.kind in ("charuco", "chessboard"):
            return self.squares_x * self.square_m, self.squares_y * self.square_m
        if self.kind == "circles":
            return (self.squares_x + 1) * self.square_m, (self.squares_y + 1) * self.square_m
        if self.kind == "acircles":
            return (2 * self.squares_x + 1) * self.square_m, (self.squares_y + 1) * self.square_m
        pitch = self.marker_m + self.separation_m
        return (
            self.squares_x * pitch - self.separation_m,
            self.squares_y * pitch - self.separation_m,
        )

    def describe(self) -> str:
        w, h = self.size_m
        mm = f"({w * 1e3:.0f} x {h * 1e3:.0f} mm)"
        sq, mk = self.square_m * 1e3, self.marker_m * 1e3
        if self.kind == "charuco":
            what = (
                f"ChArUco {self.squares_x}x{self.squares_y}, square {sq:g} mm, marker {mk:g} mm, "
                f"{self.dictionary}"
            )
        elif self.kind == "aruco_grid":
            what = (
                f"ArUco grid {self.squares_x}x{self.squares_y}, gap {self.separation_m * 1e3:g} mm, "
                f"marker {mk:g} mm, {self.dictionary}"
            )
        elif self.kind == "chessboard":
            cols, rows = self.grid_shape
            what = (
                f"chessboard {self.squares_x}x{self.squares_y} squares ({cols}x{rows} inner corners), "
                f"square {sq:g} mm"
            )
        else:
            sym = "symmetric" if self.kind == "circles" else "asymmetric"
            what = f"{sym} circle grid {self.squares_x}x{self.squares_y}, pitch {sq:g} mm, diameter {mk:g} mm"
        return f"{what} {mm}"


@dataclass(frozen=True)
class Detection:
    """The board as seen in one image.

    Attributes:
        image_points: Nx2 detected points (px, as seen: distorted).
        object_points: Nx3 the same points in the target frame (m).
        ids: N point ids (ChArUco corner ids, or marker id * 4 + corner for a grid).
        T_camera_target: pose of the target in the camera frame (m), None when not estimated.
        reprojection_rms_px: RMS reprojection error of the pose (px); NaN without a pose.
        n_markers: markers found.
        message: why there is no pose (empty when there is one).
    """

    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    T_camera_target: np.ndarray | None
    reprojection_rms_px: float
    n_markers: int
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.T_camera_target is not None

    @property
    def n_points(self) -> int:
        return len(self.image_points)

    def coverage(self, intrinsics: Intrinsics) -> float:
        """Fraction of the image covered by the convex hull of the detected points."""
        if self.n_points < 3:
            return 0.0
        hull = cv2.convexHull(self.image_points.astype(np.float32))
        return float(cv2.contourArea(hull)) / (intrinsics.width * intrinsics.height)

    def distance_m(self) -> float:
        """Distance from the camera to the target origin (m); NaN without a pose."""
        return (
            float("nan")
            if self.T_camera_target is None
            else float(np.linalg.norm(self.T_camera_target[:3, 3]))
        )

    def tilt_deg(self) -> float:
        """Angle between the optical axis and the target's normal (deg); NaN without a pose."""
        if self.T_camera_target is None:
            return float("nan")
        cos = abs(float(self.T_camera_target[2, 2]))
        return float(np.degrees(np.arccos(min(cos, 1.0))))


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        return img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img.astype(np.uint8, copy=False), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an HxW or HxWx3 uint8 image, got shape {img.shape}")


class CalibrationTarget:
    """A :class:`TargetSpec` made concrete with OpenCV's board objects and detectors."""

    def __init__(self, spec: TargetSpec | None = None) -> None:
        self.spec = spec if spec is not None else TargetSpec()
        s = self.spec
        self.board: cv2.aruco.Board | None = None
        if s.kind in _GRID_KINDS:
            self.points = grid_points(s.kind, s.squares_x, s.squares_y, s.square_m)
            return
        self.dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, s.dictionary))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        if s.kind == "charuco":
            self.board = cv2.aruco.CharucoBoard(
                (s.squares_x, s.squares_y), s.square_m, s.marker_m, self.dictionary
            )
            self.board.setLegacyPattern(s.legacy_pattern)
            self._charuco = cv2.aruco.CharucoDetector(self.board, cv2.aruco.CharucoParameters(), params)
            self.points = np.asarray(self.board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        else:
            self.board = cv2.aruco.GridBoard(
                (s.squares_x, s.squares_y), s.marker_m, s.separation_m, self.dictionary
            )
            self._aruco = cv2.aruco.ArucoDetector(self.dictionary, params)
            obj = np.asarray(self.board.getObjPoints(), dtype=np.float64)
            self.points = obj.reshape(-1, 3)

    # -- geometry -----------------------------------------------------------
    @property
    def size_m(self) -> tuple[float, float]:
        return self.spec.size_m

    @property
    def center(self) -> np.ndarray:
        """Centre of the pattern in the target frame (m)."""
        w, h = self.size_m
        return np.array([w / 2, h / 2, 0.0])

    def outline(self) -> np.ndarray:
        """4x3 corners of the pattern's outer rectangle in the target frame (m)."""
        w, h = self.size_m
        return np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])

    def image(self, px_per_m: float, margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The printable pattern: (uint8 HxW image, 3x3 matrix from target (x, y, 1) m to texture px).

        A white margin of ``margin_m`` surrounds the pattern. Pixel centres are at
        integer coordinates, so target point (x, y) lands at ``(x + margin) * s - 0.5``.
        """
        if px_per_m <= 0 or margin_m < 0:
            raise ValueError(f"px_per_m must be > 0 and margin_m >= 0, got {px_per_m}, {margin_m}")
        w, h = self.size_m
        size = (round(w * px_per_m), round(h * px_per_m))
        s = self.spec
        if self.board is None:
            img = draw_grid(s.kind, s.squares_x, s.squares_y, s.square_m, s.marker_m, (w, h), px_per_m)
        else:
            img = _generate_image(self.board, size)
        m = round(margin_m * px_per_m)
        img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
        sx, sy = size[0] / w, size[1] / h
        A = np.array([[sx, 0.0, m - 0.5], [0.0, sy, m - 0.5], [0.0, 0.0, 1.0]])
        return img, A

    # -- detection ----------------------------------------------------------
    def detect(self, image: np.ndarray, intrinsics: Intrinsics) -> Detection:
        """Detect the board in an RGB or mono image and estimate ``T_camera_target`` (m)."""
        gray = _gray(image)
        if gray.shape != (intrinsics.height, intrinsics.width):
            raise ValueError(
                f"image is {gray.shape[1]}x{gray.shape[0]} "
                f"but intrinsics are {intrinsics.width}x{intrinsics.height}"
            )
        det = self.find_points(gray)
        if det.message:
            return det
        T, rms = estimate_pose(det.object_points, det.image_points, intrinsics)
        if T is None:
            return replace(det, message="solvePnP failed")
        return replace(det, T_camera_target=T, reprojection_rms_px=rms)

    def find_points(self, image: np.ndarray) -> Detection:
        """The board's points in an RGB or mono image, without a pose (no intrinsics needed).

        ``message`` says why the points are unusable ("" when there are at least
        :data:`MIN_POINTS` of them and they are not collinear).
        """
        gray = _gray(image)
        if self.spec.kind in _GRID_KINDS:
            s = self.spec
            img, obj, why = detect_grid(s.kind, gray, s.squares_x, s.squares_y, s.square_m)
            if img is None:
                return self._empty(0, why)
            return Detection(img, obj, np.arange(len(obj), dtype=np.int64), None, float("nan"), 0)
        if self.spec.kind == "charuco":
            corners, ids, marker_corners, marker_ids = self._charuco.detectBoard(gray)
            n_markers = 0 if marker_ids is None else len(marker_ids)
            if ids is None or len(ids) == 0:
                return self._empty(
                    n_markers, f"no ChArUco corners found ({n_markers} {self.spec.dictionary} markers seen)"
                )
            assert isinstance(self.board, cv2.aruco.CharucoBoard)
            obj, img = self.board.matchImagePoints(corners, ids)
            ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            collinear = len(ids) >= 3 and bool(self.board.checkCharucoCornersCollinear(ids.reshape(-1, 1)))
        else:
            marker_corners, marker_ids, _ = self._aruco.detectMarkers(gray)
            n_markers = 0 if marker_ids is None else len(marker_ids)
            if n_markers == 0:
                return self._empty(0, f"no ArUco markers of {self.spec.dictionary} found")
            assert self.board is not None
            obj, img = self.board.matchImagePoints(marker_corners, marker_ids)
            mids = np.asarray(marker_ids, dtype=np.int64).reshape(-1)
            ids = (mids[:, None] * 4 + np.arange(4)[None, :]).reshape(-1)
            collinear = False
        obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
        img = np.asarray(img, dtype=np.float64).reshape(-1, 2)
        if len(obj) != len(ids):  # grid: markers not on the board are dropped by matchImagePoints
            ids = np.arange(len(obj))
        message = ""
        if len(obj) < MIN_POINTS:
            message = f"only {len(obj)} points (< {MIN_POINTS})"
        elif collinear:
            message = "detected corners are collinear"
        return Detection(img, obj, ids, None, float("nan"), n_markers, message)

    @staticmethod
    def _empty(n_markers: int, message: str) -> Detection:
        return Detection(
            np.zeros((0, 2)),
            np.zeros((0, 3)),
            np.zeros(0, dtype=np.int64),
            None,
            float("nan"),
            n_markers,
            message,
        )


def _generate_image(board: cv2.aruco.Board, size: tuple[int, int]) -> np.ndarray:
    """``board.generateImage`` at ``size`` (px). OpenCV 5.1's GridBoard asserts on some sizes; then a
    size a few pixels larger is drawn and resampled to ``size`` (a scale error under 0.5 %)."""
    for dw, dh in ((0, 0), (1, 0), (0, 1), (1, 1), (2, 0), (0, 2), (2, 2), (3, 3), (4, 4)):
        try:
            img = board.generateImage((size[0] + dw, size[1] + dh), marginSize=0, borderBits=1)
        except cv2.error:
            continue
        return img if (dw, dh) == (0, 0) else cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    raise ValueError(f"OpenCV cannot draw this board at {size[0]}x{size[1]} px: try another --dpi")


def estimate_pose(
    object_points: np.ndarray, image_points: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray | None, float]:
    """``T_camera_target`` (m) of a planar target and its RMS reprojection error (px).

    IPPE gives both planar solutions; the one with the lower error (and the
    target in front of the camera) is refined with Levenberg-Marquardt.
    """
    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_points, dtype=np.float64).reshape(-1, 1, 2)
    K, dist = intrinsics.K, intrinsics.dist
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None, float("nan")
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for i in range(int(n)):
        r, t = np.asarray(rvecs[i], dtype=np.float64), np.asarray(tvecs[i], dtype=np.float64)
        R = cv2.Rodrigues(r)[0]
        z = (obj.reshape(-1, 3) @ R.T + t.reshape(3))[:, 2]
        if np.any(z <= 0):
            continue
        e = float(np.ravel(errs)[i]) if errs is not None else 0.0
        if best is None or e < best[0]:
            best = (e, r, t)
    if best is None:
        return None, float("nan")
    _, r, t = best
    r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r.copy(), t.copy())
    proj = cv2.projectPoints(obj, r, t, K, dist)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img.reshape(-1, 2)) ** 2, axis=1))))
    T = make_T(cv2.Rodrigues(r)[0], t.reshape(3))
    if not np.all(np.isfinite(T)):
        return None, float("nan")
    return T, rms
