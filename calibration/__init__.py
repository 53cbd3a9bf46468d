"""Calibration for rgbd-servo: hand-eye (AX = XB; eye-in-hand and eye-to-hand), camera intrinsics, stereo.

Modules:

* :mod:`calibration.target` -- boards (ChArUco, ArUco grid, chessboard, circle grids), detection,
  ``T_camera_target`` by solvePnP; :mod:`calibration.board_grids` (the marker-free boards),
  :mod:`calibration.board_file` (the board YAML file), :mod:`calibration.board_views` (boards in image files);
* :mod:`calibration.intrinsics_calib` -- camera intrinsics with coverage/tilt checks and 1-sigma;
* :mod:`calibration.stereo_calib`, :mod:`calibration.stereo_file` -- fixed stereo head and its file
  (``load_projection_matrices`` for the stereo triangulation);
* :mod:`calibration.eye_to_hand` -- fixed camera, board on the flange: ``T_base_camera`` and pose proposals;
* :mod:`calibration.sample_file` -- reading one recorded sample without trusting it;
* :mod:`calibration.handeye` -- the solve: OpenCV solvers, method choice, outliers, verdict, result;
* :mod:`calibration.handeye_inputs` -- samples, thresholds and errors of the solve (no OpenCV import);
* :mod:`calibration.handeye_checks` -- input checks (units, degenerate motion, AX = XB invariants) and the
  consistency metric;
* :mod:`calibration.handeye_reprojection` -- reprojection error and the refinement on it;
* :mod:`calibration.storage` -- the hand-eye YAML file (``check_hand_eye_file`` for the servo
  pre-flight) and crash-safe session folders;
* :mod:`calibration.poses`, :mod:`calibration.motion` -- pose proposals (IK) and rate-limited moves;
* :mod:`calibration.wizard` -- ``rgbd-servo calibrate`` and re-solving saved sessions;
* :mod:`calibration.synthetic` -- rendered board views and a synthetic board camera (tests, demos).

The result is ``T_flange_camera``: the pose of the camera optical frame in the flange frame
(``panda_link8``), 4x4, metres.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["check_hand_eye_file", "load_hand_eye", "solve_hand_eye"]

_LAZY = {
    "check_hand_eye_file": "calibration.storage",
    "load_hand_eye": "calibration.storage",
    "solve_hand_eye": "calibration.handeye",
}


def __getattr__(name: str) -> Any:  # lazy: ``import calibration`` stays cheap (no OpenCV import)
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'calibration' has no attribute {name!r}")
