"""Estimators from the config: ``hsv`` (paper 2's H-S mask, then RGB-D pose or PnP) and ``traditional``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_app.config import parse_config
from servo_app.loop.wiring import build_estimator
from servo_app.perception.hsv_estimator import HsvEstimator
from tests.fakes.configs import mock_config_data, with_updates


def cfg_with(**updates):
    return parse_config(with_updates(mock_config_data(), updates), "<test>")


def _frame(depth: bool = True, seed: int = 5):
    """A rendered 640x480 RGB-D (or colour-only) frame of the block on a table and its true pose."""
    from drivers.types import Frame
    from tests.fakes.perception_synth import box_pose, render_frame

    T = box_pose(0.42, (0.01, -0.01), 0.6, (0.25, -0.15))
    f, _ = render_frame(T, seed=seed)
    return (f if depth else Frame(f.color, None, f.intrinsics, f.index, f.t_host)), T


def _assert_close(pose, T, mm: float, deg: float) -> None:
    from servo_app.bench.perception import symmetric_error

    assert pose.found, pose.quality.reason
    et, er = symmetric_error(pose.T_camera_object, T, (0.08, 0.05, 0.04))
    assert et < mm * 1e-3 and er < math.radians(deg)


def _model_file(path) -> None:
    """An HS classifier JSON with classes "table" (first) and "block", fitted on a rendered frame."""
    import json

    from servo_app.perception.hsv import HSClassifier, sample_pixels
    from tests.fakes.perception_synth import box_pose, render_frame

    f, mask = render_frame(box_pose(0.5, (0.0, 0.0), -0.4), seed=1)
    clf = HSClassifier().fit(
        {"table": sample_pixels(f.color, ~mask, 100, seed=1), "block": sample_pixels(f.color, mask, 100)}
    )
    path.write_text(json.dumps(clf.to_dict()))


def test_hsv_without_a_model_segments_the_target_colour_then_registers_depth_or_runs_pnp():
    cfg = cfg_with(**{"perception.estimator": "hsv", "perception.hsv.min_area_px": 60})
    est = build_estimator(cfg)
    assert isinstance(est, HsvEstimator)
    assert est.classifier is None and est.method == "threshold" and est.min_area == 60
    assert est.rgbd.params is cfg.perception.rgbd  # the pose stage runs with perception.rgbd as configured
    np.testing.assert_array_equal(est.rgbd.T_cdes_object, cfg.servo.T_cdes_object)
    frame, T = _frame(depth=True)
    pose = est.estimate(frame)
    _assert_close(pose, T, 2.0, 1.0)
    assert pose.t_frame == frame.t_host and pose.quality.mask_area > 1000
    assert {"hsv_segment", "total"} <= set(pose.quality.timings_ms) and "pnp" not in pose.quality.timings_ms
    assert est.rgbd.tracking  # the depth stage keeps its tracking state
    colour_only, _ = _frame(depth=False)
    pose = est.estimate(colour_only)
    _assert_close(pose, T, 4.0, 2.0)
    assert "pnp" in pose.quality.timings_ms and not est.rgbd.tracking
    est.reset()
    assert est._prev is None


def test_hsv_rejects_a_larger_object_of_the_block_colour_and_takes_the_block():
    """A bigger box of the block's exact colour is the largest blob; the pose stage rejects its size."""
    from drivers.types import DEFAULT_TARGET
    from tests.fakes.perception_synth import box_pose, distractor_beside, render_frame

    T = box_pose(0.45, (-0.05, 0.0), 0.3, (0.2, 0.0))
    big = distractor_beside(T, (0.13, 0.08, 0.05), DEFAULT_TARGET.color_rgb, (0.14, 0.0))
    frame, _ = render_frame(T, distractors=(big,), seed=14)
    one = build_estimator(cfg_with(**{"perception.estimator": "hsv", "perception.hsv.candidates": 1}))
    pose = one.estimate(frame)  # paper 2's largest blob only: the big box, rejected -- never reported
    rejected_as = ("size_mismatch", "inconsistent_scale", "poor_fit")
    assert not pose.found and pose.quality.reason.split(":")[0] in rejected_as
    est = build_estimator(cfg_with(**{"perception.estimator": "hsv"}))
    assert est.candidates == 3
    _assert_close(est.estimate(frame), T, 2.0, 1.0)


def test_hsv_min_area_px_reaches_the_segmentation():
    frame, _ = _frame()
    est = build_estimator(cfg_with(**{"perception.estimator": "hsv", "perception.hsv.min_area_px": 10**6}))
    pose = est.estimate(frame)
    assert (
        not pose.found
        and pose.quality.reason.startswith("empty_mask")
        and "1000000 px" in pose.quality.reason
    )


def test_hsv_never_raises_on_bad_frames():
    from drivers.types import Frame

    frame, _ = _frame()
    est = build_estimator(cfg_with(**{"perception.estimator": "hsv"}))
    grey = Frame(frame.color[..., 0].copy(), None, frame.intrinsics, 1, 2.0)
    nan = Frame(frame.color, np.full_like(frame.depth, np.nan), frame.intrinsics, 2, 3.0)
    blank = Frame(np.full_like(frame.color, 90), None, frame.intrinsics, 3, 4.0)
    rgba = Frame(np.dstack([frame.color, frame.color[..., :1]]), None, frame.intrinsics, 4, 5.0)
    for bad, reason in (
        (grey, "mono_frame"),
        (nan, ""),  # the depth stage's own reason
        (blank, "empty_mask"),
        (rgba, "bad_frame"),
        (None, "internal_error"),
    ):
        assert est.estimate(frame).found and est.rgbd.tracking
        pose = est.estimate(bad)
        assert not pose.found and pose.quality.reason.startswith(reason) and pose.quality.reason
        assert est._prev is None and not est.rgbd.tracking  # a miss: the next frame is a cold start


def test_hsv_model_file_is_resolved_loaded_and_its_class_used(tmp_path):
    _model_file(tmp_path / "colours.json")
    data = with_updates(
        mock_config_data(),
        {
            "perception.estimator": "hsv",
            "perception.hsv": {"model_file": "colours.json", "class_name": "block"},
        },
    )
    cfg = parse_config(data, "<test>", base_dir=tmp_path)
    assert cfg.perception.hsv.model_file == (tmp_path / "colours.json").resolve()
    est = build_estimator(cfg)
    assert est.method == "hsv" and est.classifier.names == ["table", "block"] and est.class_name == "block"
    frame, T = _frame()
    _assert_close(est.estimate(frame), T, 2.0, 1.0)
    # the class named decides what is the target: the table is no block
    data["perception"]["hsv"]["class_name"] = "table"
    pose = build_estimator(parse_config(data, "<test>", base_dir=tmp_path)).estimate(frame)
    assert not pose.found and pose.quality.reason.startswith("target_leaving_image")


@pytest.mark.parametrize(
    "content, hsv, path, msg",
    [
        (None, {}, "perception.hsv.model_file", "file not found"),
        ("{not json", {}, "perception.hsv.model_file", "not valid JSON"),
        ('{"classes": []}', {}, "perception.hsv.model_file", "non-empty list"),
        (
            '{"classes": [{"name": "b", "h": 10, "s": 9, "radius": -1}]}',
            {},
            "perception.hsv.model_file",
            "classes[0]",
        ),
        (
            '{"classes": [{"name": "b", "h": 10, "s": 9, "radius": 5}], "clip_hs_scale": 3}',
            {},
            "model_file",
            "not a valid",
        ),
        (
            '{"classes": [{"name": "block", "h": 10, "s": 9, "radius": 5}]}',
            {"class_name": "blok"},
            "perception.hsv.class_name",
            "expected one of the classes",
        ),
    ],
)
def test_a_missing_or_invalid_model_file_is_a_config_error(tmp_path, content, hsv, path, msg):
    from servo_app.config import ConfigError, load_config

    if content is not None:
        (tmp_path / "m.json").write_text(content)
    data = with_updates(mock_config_data(), {"perception.hsv": {"model_file": "m.json", **hsv}})
    (tmp_path / "run.yaml").write_text(__import__("yaml").safe_dump(data))
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "run.yaml")
    text = str(exc.value)
    assert str(tmp_path / "run.yaml") in text and path in text and msg in text
    assert len(exc.value.problems) == 1 and exc.value.problems[0].line is not None


def test_hsv_class_name_needs_a_model_file():
    from servo_app.config import ConfigError

    with pytest.raises(ConfigError, match=r"perception\.hsv\.class_name.*without model_file"):
        cfg_with(**{"perception.hsv.class_name": "block"})


def test_traditional_pipeline_from_the_config():
    from servo_app.perception.traditional import TraditionalPipeline

    def baseline(seed: int) -> TraditionalPipeline:
        return build_estimator(
            cfg_with(
                **{
                    "perception.estimator": "traditional",
                    "perception.traditional.depth_max_m": 0.9,
                    "perception.traditional.huber_k_m": 0.003,
                    "run.seed": seed,
                }
            )
        )

    est = baseline(2)
    assert isinstance(est, TraditionalPipeline)
    p = est.params
    assert (p.depth_min_m, p.depth_max_m, p.huber_k_m, est.seed) == (0.1, 0.9, 0.003, 2)
    frame, T = _frame()
    pose = est.estimate(frame)
    assert pose.found and np.linalg.norm(pose.T_camera_object[:3, 3] - T[:3, 3]) < 0.005
    # RANSAC on a box's faces is seed-sensitive: with this seed every run swaps the block's
    # axes; the block check rejects that fit -- the baseline never reports it as a pose
    wrong = baseline(4).estimate(frame)
    assert not wrong.found and wrong.quality.reason.split(":")[0] in ("partial_mask", "poor_fit")
    pose = est.estimate(_frame(depth=False)[0])
    assert not pose.found and pose.quality.reason.startswith("no_depth")
    near = build_estimator(
        cfg_with(**{"perception.estimator": "traditional", "perception.traditional.depth_max_m": 0.2})
    )
    pose = near.estimate(frame)  # the block is 0.4 m away: outside the configured depth range
    assert not pose.found and pose.quality.reason.startswith("no_valid_depth")


def test_hsv_servo_run_in_the_mock_converges():
    """perception.estimator: hsv (target-colour circle, depth) closes the loop on the mock devices."""
    from servo_app.devices import open_devices
    from servo_app.loop.lockstep import run_lockstep
    from servo_app.loop.session import RunOptions, ServoSession

    updates = {
        "servo.pbvs.gain": 6.0,
        "servo.mapping.v_max": 0.5,
        "servo.mapping.omega_max": 1.0,
        "perception.estimator": "hsv",
    }
    cfg = cfg_with(**updates)
    opts = RunOptions(write_log=False, offset=(0.03, -0.02, -0.04, 3.0, -4.0, 8.0), max_time_s=3.0)
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, opts)
        assert isinstance(session.estimator, HsvEstimator)
        s = run_lockstep(session)
    assert s["converged"], (s["terminal"], s["stops"])
    assert s["fused"] >= 0.9 * s["iterations"] and s["stream"]["limit_violations"] == 0
    assert s["final_true_error"]["t_mm"] < 3.0 and s["final_true_error"]["r_deg"] < 0.5
