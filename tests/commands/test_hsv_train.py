"""``rgbd-servo hsv-train``: H-S classifier from labelled images -> JSON -> perceive / the servo loop.

Training images are exact ray-cast renders (``drivers.mock.render``, no MuJoCo) of
the pink block next to a violet distractor box on a table, with colour noise.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from drivers.intrinsics_file import save_intrinsics
from drivers.mock.render import BoxRenderer, Scene, SceneBox, ScenePlane
from drivers.types import DEFAULT_TARGET
from servo_app.bench.perception import symmetric_error
from servo_app.cli import main
from servo_app.commands import perceive
from servo_app.perception.hsv import HSClassifier, hs_distance, rgb_to_hs
from tests.fakes.perception_synth import TABLE_RGB, K, box_pose, distractor_beside, table_under

VIOLET = (150, 80, 205)
T_TEST = box_pose(0.42, (0.01, -0.01), 0.6, (0.25, -0.15))


def _render(T: np.ndarray, seed: int):
    """(noisy RGB, depth m, block mask, distractor mask) of the block + a violet box on a table."""
    dist = distractor_beside(T, (0.06, 0.06, 0.05), VIOLET, (0.1, 0.02))
    plane = ScenePlane(table_under(T, DEFAULT_TARGET.size), TABLE_RGB)
    out = BoxRenderer(K).render(
        Scene(boxes=(SceneBox(DEFAULT_TARGET.size, DEFAULT_TARGET.color_rgb, T), dist), plane=plane)
    )
    rng = np.random.default_rng(seed)
    rgb = np.clip(out.color + rng.normal(0.0, 2.0, out.color.shape), 0, 255).astype(np.uint8)
    return rgb, out.depth, out.mask(0), out.mask(1)


def _png(path, img) -> str:
    cv2.imwrite(str(path), img)
    return str(path)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("hsv")
    specs = []
    for i, (z, yaw) in enumerate([(0.4, 0.3), (0.5, -0.6)]):
        rgb, _, block, dist = _render(box_pose(z, (0.0, 0.01), yaw), seed=i)
        img = _png(d / f"img{i}.png", rgb[:, :, ::-1])  # OpenCV writes BGR
        specs += [
            f"block={img}:{_png(d / f'block{i}.png', block.astype(np.uint8) * 255)}",
            f"distractor={img}:{_png(d / f'dist{i}.png', dist.astype(np.uint8) * 255)}",
        ]
    rgb, depth, _, _ = _render(T_TEST, seed=7)
    _png(d / "test.png", rgb[:, :, ::-1])
    np.save(d / "test_depth.npy", depth)
    save_intrinsics(d / "cam.yaml", K)
    return d, specs


def _train(capsys, *argv: str) -> tuple[int, dict | None, str]:
    code = main(["hsv-train", *argv])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if code == 0 else None), cap.err


@pytest.fixture(scope="module")
def model(data, tmp_path_factory):
    _, specs = data
    out = tmp_path_factory.mktemp("model") / "model.json"
    buf = io.StringIO()
    ns = argparse.Namespace(
        cls=specs,
        out=out,
        samples=None,
        seed=0,
        coverage=None,
        max_circles=1,
        close_px=1,
        value_bins=0,
        config=None,
    )
    from servo_app.commands.hsv_train import run_hsv_train

    assert run_hsv_train(ns, out=buf) == 0
    return out, json.loads(buf.getvalue())


def test_trains_one_circle_per_class_near_the_rendered_colours(model):
    path, report = model
    assert report["samples_per_class"] == 100 and report["coverage"] == 0.97  # HsvConfig defaults
    for name, rgb in (("block", DEFAULT_TARGET.color_rgb), ("distractor", VIOLET)):
        c = report["classes"][name]
        (circle,) = c["circles"]
        assert circle["n_samples"] == 100 == c["samples"] and c["labelled_px"] > 5000
        h, s, _ = rgb_to_hs(np.array([rgb], np.uint8))  # shading scales RGB: H and S stay put
        assert abs(circle["h"] - float(h[0])) < 3 and abs(circle["s"] - float(s[0])) < 6
        assert 0 < circle["radius"] < 25
        assert c["precision"] > 0.99 and c["recall"] > 0.99
        assert c["true_positive_px"] + c["false_negative_px"] == c["labelled_px"]
    # the JSON is HSClassifier.to_dict() (+ a training record) and separates the two colours
    doc = json.loads(path.read_text())
    clf = HSClassifier.from_dict(doc)
    assert clf.names == ["block", "distractor"] and doc["training"]["seed"] == 0
    b, v = clf.classes["block"], clf.classes["distractor"]
    assert hs_distance(np.array([v.h]), np.array([v.s]), b)[0] > b.radius + v.radius
    assert len(doc["training"]["classes"]["block"]) == 2


def test_same_seed_same_model_other_seed_other_samples(data, tmp_path, capsys):
    _, specs = data
    argv = [a for s in specs[:2] for a in ("--class", s)]
    runs = []
    for seed, name in ((3, "a"), (3, "b"), (4, "c")):
        code, rep, err = _train(capsys, *argv, "--seed", str(seed), "--out", str(tmp_path / f"{name}.json"))
        assert code == 0, err
        runs.append(rep["classes"]["block"]["circles"][0])
    assert runs[0] == runs[1] and runs[0] != runs[2]


def test_config_gives_the_sample_and_coverage_defaults_and_options_override_them(data, tmp_path, capsys):
    from tests.fakes.configs import mock_config_data

    _, specs = data
    cfg = mock_config_data()
    cfg["perception"] = {"hsv": {"samples_per_class": 30, "coverage": 0.5}}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    argv = ["--class", specs[0], "--config", str(tmp_path / "run.yaml")]
    code, rep, err = _train(capsys, *argv, "--out", str(tmp_path / "c.json"))
    assert code == 0, err
    circle = rep["classes"]["block"]["circles"][0]
    assert rep["samples_per_class"] == 30 and circle["n_samples"] == 30 and rep["coverage"] == 0.5
    code, rep2, err = _train(
        capsys, *argv, "--coverage", "0.97", "--samples", "40", "--out", str(tmp_path / "d.json")
    )
    assert code == 0, err
    wide = rep2["classes"]["block"]["circles"][0]
    assert wide["n_samples"] == 40 and wide["radius"] > circle["radius"]  # covers more of the samples


def test_classes_keep_the_command_line_order(data, tmp_path, capsys):
    d, specs = data
    other = f"other={d / 'img0.png'}:{d / 'dist0.png'}"  # img0 again, after a class on img1
    code, rep, err = _train(
        capsys, "--class", specs[0], "--class", specs[3], "--class", other, "--out", str(tmp_path / "o.json")
    )
    assert code == 0, err
    assert list(rep["classes"]) == ["block", "distractor", "other"]
    assert HSClassifier.from_dict(json.loads((tmp_path / "o.json").read_text())).names == list(rep["classes"])


def test_mixture_and_close_px_options_reach_the_model(data, tmp_path, capsys):
    _, specs = data
    out = tmp_path / "m.json"
    code, rep, err = _train(
        capsys, "--class", specs[0], "--max-circles", "3", "--close-px", "0", "--out", str(out)
    )
    assert code == 0, err
    assert json.loads(out.read_text())["close_px"] == 0
    assert 1 <= len(rep["classes"]["block"]["circles"]) <= 3


def _perceive(argv, capsys):
    ap = argparse.ArgumentParser()
    perceive.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *argv])
    code = args.func(args)
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("depth, tol_mm, tol_deg", [(True, 2.0, 1.0), (False, 3.0, 1.5)])
def test_model_round_trip_through_perceive(data, model, capsys, depth, tol_mm, tol_deg):
    d, _ = data
    argv = ["--color", str(d / "test.png"), "--intrinsics", str(d / "cam.yaml"), "--estimator", "hsv"]
    argv += ["--hsv-model", str(model[0])]
    if depth:
        argv += ["--depth", str(d / "test_depth.npy")]
    code, doc = _perceive(argv, capsys)
    assert code == 0 and doc["found"], doc["reason"]
    et, er = symmetric_error(np.array(doc["T_camera_object"]), T_TEST, DEFAULT_TARGET.size)
    assert et < tol_mm * 1e-3 and er < math.radians(tol_deg)


def _bad_inputs(d, specs):
    img = d / "img0.png"
    block = d / "block0.png"
    _png(d / "small.png", np.full((10, 10), 255, np.uint8))
    _png(d / "blank.png", np.zeros((K.height, K.width), np.uint8))
    _png(d / "grey.png", np.full((K.height, K.width), 128, np.uint8))
    return [
        (["--class", f"block={d / 'nope.png'}:{block}"], "nope.png", "not found"),
        (["--class", f"block={img}:{d / 'nomask.png'}"], "nomask.png", "not found"),
        (["--class", f"block={img}:{d / 'small.png'}"], "small.png", "10x10 px but image"),
        (["--class", f"block={img}:{d / 'blank.png'}"], "blank.png", "empty"),
        (["--class", f"block={d / 'grey.png'}:{block}"], "grey.png", "grey image"),
        (["--class", f"{img}:{block}"], "NAME=IMAGE:MASK", "expected"),
        (["--class", f"block={img}"], "NAME=IMAGE:MASK", "expected"),
        (["--class", f"={img}:{block}"], "NAME=IMAGE:MASK", "expected"),
        (["--class", specs[0], "--samples", "0"], "--samples", ">= 1"),
        (["--class", specs[0], "--config", str(d / "nocfg.yaml")], "nocfg.yaml", "not found"),
    ]


def test_bad_inputs_are_one_line_exit_2(data, tmp_path, capsys):
    d, specs = data
    for argv, name, what in _bad_inputs(d, specs):
        code, _, err = _train(capsys, *argv, "--out", str(tmp_path / "x.json"))
        assert code == 2, argv
        lines = err.strip().splitlines()
        assert len(lines) == 1 and name in lines[0] and what in lines[0], (argv, err)
    assert not (tmp_path / "x.json").exists()


def _run_servo(config: Path) -> tuple[int, str, str]:
    from servo_app.commands import run as run_cmd

    p = argparse.ArgumentParser()
    run_cmd.register(p.add_subparsers())
    argv = ["--config", str(config), "--no-log", "--json", "--quiet", "--max-time", "3"]
    args = p.parse_args(["run", *argv, "--offset", "0.03 -0.02 -0.04 3 -4 8"])
    out, err = io.StringIO(), io.StringIO()
    return run_cmd.execute(args, out=out, err=err), out.getvalue(), err.getvalue()


def _hsv_run_config(tmp_path: Path, model_file: str) -> Path:
    from tests.fakes.configs import mock_config_data, with_updates

    cfg = with_updates(
        mock_config_data(),
        {
            "servo": {"pbvs": {"gain": 6.0}, "mapping": {"v_max": 0.5, "omega_max": 1.0}},
            "perception.estimator": "hsv",
            "perception.hsv": {"model_file": model_file, "class_name": "block"},
        },
    )
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path / "run.yaml"


def test_servo_run_with_a_trained_model_converges_in_the_mock(model, tmp_path):
    """config perception.estimator: hsv + model_file (relative) -> rgbd-servo run converges."""
    shutil.copy(model[0], tmp_path / "lab_colours.json")
    code, out, err = _run_servo(_hsv_run_config(tmp_path, "lab_colours.json"))
    assert code == 0, err
    s = json.loads(out)
    assert s["estimator"] == "hsv"
    assert s["converged"] and s["fused"] >= 0.9 * s["iterations"]
    assert s["final_true_error"]["t_mm"] < 3.0 and s["final_true_error"]["r_deg"] < 0.5


def test_servo_run_with_a_missing_or_broken_model_stops_before_the_devices_open(tmp_path):
    code, out, err = _run_servo(_hsv_run_config(tmp_path, "missing.json"))
    assert code == 2 and out == ""
    assert "perception.hsv.model_file" in err and "missing.json" in err and "file not found" in err
    (tmp_path / "broken.json").write_text('{"classes": [{"name": "block", "h": 160}]}')
    code, _, err = _run_servo(_hsv_run_config(tmp_path, "broken.json"))
    assert code == 2 and "broken.json" in err and "classes[0]" in err
