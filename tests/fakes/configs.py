"""Small, fast run configurations for the loop tests; a fixed-pose estimator."""

from __future__ import annotations

import copy
from typing import Any

from servo_app.config import AppConfig, parse_config

#: The camera's optical frame 5 cm ahead of the flange, axes aligned (as config/mock.yaml).
MOCK_HAND_EYE = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.05], [0.0, 0.0, 0.0, 1.0]]


def mock_config_data(width: int = 80, height: int = 60, **servo: Any) -> dict[str, Any]:
    """A config document for the mock backends with a tiny (cheap to render) camera."""
    s = width / 640.0
    return {
        "description": "loop tests: mock devices",
        "camera": {
            "backend": "mock",
            "params": {
                "width": width,
                "height": height,
                "fx": 617.0 * s,
                "fy": 617.0 * s,
                "cx": (319.5 + 0.5) * s - 0.5,
                "cy": (239.5 + 0.5) * s - 0.5,
                "fps": 30.0,
                "T_camera_box": {"xyz": [0.0, 0.0, 0.3], "rpy": [3.14159265, 0.0, 0.0]},
            },
        },
        "robot": {"backend": "mock", "params": {}},
        "hand_eye": {"T_flange_camera": MOCK_HAND_EYE},
        "servo": {"pbvs": {"gain": 3.0}, **servo},
        "run": {"max_duration_s": 5.0},
    }


def mock_config(**kw: Any) -> AppConfig:
    return parse_config(mock_config_data(**kw), "<loop-test mock>")


def set_key(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data["a"]["b"]["c"] = value`` for ``dotted = "a.b.c"`` (missing sections are added)."""
    *parents, last = dotted.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[last] = value


def delete_key(data: dict[str, Any], dotted: str) -> None:
    """``del data["a"]["b"]["c"]`` for ``dotted = "a.b.c"``."""
    *parents, last = dotted.split(".")
    node = data
    for key in parents:
        node = node[key]
    del node[last]


def with_updates(data: dict[str, Any], updates: dict[str, Any]) -> dict[str, Any]:
    """Deep copy of ``data`` with dotted keys set (``{"servo.mapping.v_max": 0.1}``)."""
    out = copy.deepcopy(data)
    for dotted, value in updates.items():
        set_key(out, dotted, value)
    return out


def sim_config_data(width: int | None = None, height: int | None = None, **servo: Any) -> dict[str, Any]:
    """A config document for the MuJoCo backends (lockstep, SR300-like camera, AGV)."""
    cam: dict[str, Any] = {"camera": "sr300"}
    if width is not None and height is not None:
        cam.update({"width": width, "height": height})
    return {
        "description": "loop tests: MuJoCo sim",
        "camera": {"backend": "mujoco", "params": cam},
        "robot": {"backend": "mujoco", "params": {}},
        "agv": {"backend": "mujoco", "params": {}},
        "sim": {"clock": "lockstep"},
        "servo": {"pbvs": {"gain": 3.0}, **servo},
        "run": {"clock": "lockstep", "max_duration_s": 5.0},
    }


def sim_config(**kw: Any) -> AppConfig:
    return parse_config(sim_config_data(**kw), "<loop-test sim>")


class FixedPoseEstimator:
    """Always the same ``T_camera_object`` (picklable; used to test the perception process)."""

    def __init__(self, T_camera_object, delay_s: float = 0.0) -> None:
        import numpy as np

        self.T = np.asarray(T_camera_object, dtype=float)
        self.delay_s = delay_s
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def estimate(self, frame):
        import time

        from servo_app.perception.types import ObjectPose, PoseQuality

        if self.delay_s:
            time.sleep(self.delay_s)
        return ObjectPose(self.T.copy(), PoseQuality(found=True, inliers=getattr(frame, "index", 0)), 0.0)
