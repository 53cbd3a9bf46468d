"""The board YAML file: one file describes one printed calibration board.

Keys are those of :class:`calibration.target.TargetSpec` (metres)::

    # rgbd-servo calibration board
    format: rgbd-servo/board   # optional
    kind: chessboard           # charuco | aruco_grid | chessboard | circles | acircles
    squares_x: 9               # squares (charuco, chessboard), markers (aruco_grid) or circles along x
    squares_y: 6
    square_m: 0.025            # square edge (charuco, chessboard) or circle pitch (circle grids), m
    marker_m: 0.018            # marker edge (charuco, aruco_grid) or circle diameter (circle grids), m
    separation_m: 0.005        # gap between markers (aruco_grid), m
    dictionary: DICT_5X5_100   # ArUco dictionary (charuco, aruco_grid)

Keys a kind does not use may be left out. A file whose board sits under a
``target:`` key (a session's ``session.yaml``, a hand-eye result) is read too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from calibration.sample_file import SampleFileError, read_yaml_mapping
from calibration.target import TargetSpec, validation_text

__all__ = ["BOARD_FORMAT", "BoardFileError", "board_document", "load_board", "save_board"]

BOARD_FORMAT = "rgbd-servo/board"
#: Keys each kind uses (the others are written only when they differ from the defaults).
_USED = {
    "charuco": ("squares_x", "squares_y", "square_m", "marker_m", "dictionary", "legacy_pattern"),
    "aruco_grid": ("squares_x", "squares_y", "marker_m", "separation_m", "dictionary"),
    "chessboard": ("squares_x", "squares_y", "square_m"),
    "circles": ("squares_x", "squares_y", "square_m", "marker_m"),
    "acircles": ("squares_x", "squares_y", "square_m", "marker_m"),
}


class BoardFileError(ValueError):
    """A board file that cannot be used (one line naming the file and the problem)."""


def load_board(path: str | Path) -> TargetSpec:
    """The board described by ``path``; raises :class:`BoardFileError` (one line)."""
    p = Path(path)
    try:
        doc = read_yaml_mapping(p, "a board mapping (kind, squares_x, ...)")
    except SampleFileError as exc:
        raise BoardFileError(f"board file {p.parent / str(exc)}") from None
    if isinstance(doc.get("target"), dict) and "kind" not in doc:
        doc = doc["target"]
    doc = {k: v for k, v in doc.items() if k != "format"}
    if "kind" not in doc:
        raise BoardFileError(
            f"board file {p}: missing key 'kind' (one of charuco, aruco_grid, chessboard, ...)"
        )
    try:
        return TargetSpec.model_validate(doc)
    except ValidationError as exc:
        raise BoardFileError(f"board file {p}: {validation_text(exc)}") from None


def board_document(spec: TargetSpec) -> dict[str, Any]:
    """``spec`` as the plain mapping of a board file (only the keys its kind uses)."""
    data = spec.model_dump()
    return {"format": BOARD_FORMAT, "kind": spec.kind, **{k: data[k] for k in _USED[spec.kind]}}


def save_board(path: str | Path, spec: TargetSpec) -> Path:
    """Write ``spec`` as a board file (see the module doc)."""
    p = Path(path)
    text = "# rgbd-servo calibration board: " + spec.describe() + "\n"
    p.write_text(text + yaml.safe_dump(board_document(spec), sort_keys=False), encoding="utf-8")
    return p
