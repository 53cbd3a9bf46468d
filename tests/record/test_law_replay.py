"""``LawReplay``: the servo law rerun on two streams of estimates, and the twist difference it reports."""

from __future__ import annotations

import numpy as np
import yaml

from drivers.transforms import make_T
from servo_app.config import load_config
from servo_app.loop.wiring import build_law
from servo_app.record.rerun import LawReplay
from tests.fakes.configs import mock_config_data


def _cfg(tmp_path):
    path = tmp_path / "mock.yaml"
    path.write_text(yaml.safe_dump(mock_config_data()))
    return load_config(path)


def _poses(offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A block 0.3 m ahead, and the same block moved ``offset_m`` along the camera x axis."""
    T = make_T(np.eye(3), np.array([0.01, -0.02, 0.3]))
    T2 = T.copy()
    T2[0, 3] += offset_m
    return T, T2


def test_the_same_estimates_give_no_twist_difference(tmp_path) -> None:
    cfg = _cfg(tmp_path)
    laws = LawReplay(lambda: build_law(cfg))
    T, _ = _poses(0.0)
    for k in range(5):
        assert laws.difference(0.5 + k / 30, T, T) == (0.0, 0.0)


def test_a_moved_estimate_changes_the_twist_in_proportion(tmp_path) -> None:
    cfg = _cfg(tmp_path)
    diffs = {}
    for offset in (0.001, 0.002):
        laws = LawReplay(lambda: build_law(cfg))
        T, T2 = _poses(offset)
        out = [laws.difference(1.0 + k / 30, T2, T) for k in range(5)]
        assert all(d is not None for d in out)
        diffs[offset] = out[-1]
    dv1, dw1 = diffs[0.001]  # type: ignore[misc]
    dv2, _ = diffs[0.002]  # type: ignore[misc]
    assert dv1 > 0.0 and dw1 >= 0.0
    assert 1.6 < dv2 / dv1 < 2.4  # the law is about linear near the goal


def test_a_lost_frame_or_a_time_going_backwards_gives_no_difference(tmp_path) -> None:
    cfg = _cfg(tmp_path)
    laws = LawReplay(lambda: build_law(cfg))
    T, _ = _poses(0.0)
    assert laws.difference(1.0, None, T) is None
    assert laws.difference(1.1, T, None) is None
    # both fed again: a difference (the two laws started at different frames: smooth start)
    assert laws.difference(1.2, T, T) is not None
    assert laws.difference(0.5, T, T) is None  # the law refuses a time that goes backwards
