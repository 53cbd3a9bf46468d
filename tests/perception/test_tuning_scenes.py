"""Tuning-split scenes of the randomized bench that once failed, rendered by MuJoCo (slow).

Each case names what the RGB-D estimator must handle there; the poses are judged by the
scene's ground truth (<= 2 mm and <= 1 deg, the bench's success). Only tuning seeds (0-99)
appear here: the held-out seeds are never looked at one by one.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_app.bench.perception import symmetric_error
from servo_app.bench.random_scenes import RandomSceneGenerator, RandomSceneParams
from servo_app.config import load_config
from servo_app.loop.wiring import build_estimator

pytestmark = pytest.mark.slow

CONFIG = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"


@pytest.fixture(scope="module")
def scenes():
    cfg = load_config(CONFIG)
    with RandomSceneGenerator(cfg.target.box(), RandomSceneParams(no_block_fraction=0.1)) as gen:
        yield cfg, gen


@pytest.mark.parametrize(
    ("seed", "frames", "what"),
    [
        (92, 1, "a same-coloured larger box almost touching the block: one coarse candidate, two pieces"),
        (40, 1, "a taller same-coloured cylinder touching the block: its side crosses the top-face height"),
        (99, 4, "an occluder and a side face in deep shadow: the mask stops short of the silhouette"),
    ],
)
def test_the_block_is_found_to_within_2_mm_and_1_deg(scenes, seed: int, frames: int, what: str) -> None:
    cfg, gen = scenes
    est = build_estimator(cfg, "rgbd")
    seq = gen.sequence(seed, frames, sequence=seed)  # the bench's plan: sequence index = seed here
    est.reset()
    for rf in seq:
        pose = est.estimate(rf.frame)
        assert pose.found, f"{what}: frame {rf.step}: {pose.quality.reason}"
        t, r = symmetric_error(pose.T_camera_object, rf.T_camera_object, cfg.target.box().size)
        assert t * 1e3 <= 2.0 and r * 57.29578 <= 1.0, f"{what}: frame {rf.step}: {t * 1e3:.2f} mm"
