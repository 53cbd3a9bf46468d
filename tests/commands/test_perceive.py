"""``rgbd-servo perceive`` on saved frames: the config's estimator, overrides, JSON, exit codes, imports."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from drivers.intrinsics_file import save_intrinsics
from drivers.transforms import R_from_euler_paper
from servo_app.bench.perception import symmetric_error
from servo_app.cli import main
from servo_app.commands import perceive
from servo_app.perception.hsv import ColourClass, HSClassifier, rgb_to_hs
from tests.fakes.configs import mock_config_data
from tests.fakes.perception_synth import K, box_pose, render_frame

T_TRUE = box_pose(0.42, (0.01, -0.01), 0.6, (0.25, -0.15))
SIZE = (0.08, 0.05, 0.04)
REPO = Path(__file__).resolve().parents[2]

#: The saved frame's files (names in the ``files`` folder) per option; tests change or add some.
FRAME_FILES = {"--color": "color.png", "--depth": "depth.npy", "--intrinsics": "cam.yaml"}


def _file_args(files: Path, opts: dict[str, str | None]) -> list[str]:
    """``[option, files / name, ...]`` for each option of ``opts`` whose name is not None."""
    return [x for k, v in opts.items() if v is not None for x in (k, str(files / v))]


def _run(argv: list[str], capsys) -> tuple[int, dict]:
    """Parse and run ``perceive ARGV``: (exit status, JSON printed on stdout)."""
    ap = argparse.ArgumentParser()
    perceive.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *argv])
    code = args.func(args)
    return code, json.loads(capsys.readouterr().out)


def _write_config(path: Path, perception: dict) -> Path:
    """A mock-device config with the given ``perception`` section."""
    data = mock_config_data()
    data["perception"] = perception
    path.write_text(yaml.safe_dump(data))
    return path


def _assert_pose(doc: dict, tol_mm: float, tol_deg: float) -> None:
    et, er = symmetric_error(np.array(doc["T_camera_object"]), T_TRUE, SIZE)
    assert et < tol_mm * 1e-3 and er < math.radians(tol_deg), (et, math.degrees(er))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("frame")
    frame, truth = render_frame(T_TRUE, seed=21)
    cv2.imwrite(str(d / "color.png"), frame.color[:, :, ::-1])
    counts = np.nan_to_num(frame.depth / 0.0001, nan=0.0).round().astype(np.uint16)  # 0.1 mm per count
    cv2.imwrite(str(d / "depth.png"), counts)
    np.save(d / "depth.npy", frame.depth)
    save_intrinsics(d / "cam.yaml", K)
    (d / "block.yaml").write_text(yaml.safe_dump({"size_m": list(SIZE), "color_rgb": [235, 110, 170]}))
    cv2.imwrite(str(d / "empty.png"), np.full_like(frame.color, 110))
    # H-S model: the block's pixels, plus a green class that matches nothing in the frame
    green_h, green_s, _ = rgb_to_hs(np.array([[40, 200, 60]], np.uint8))
    clf = HSClassifier().fit({"block": frame.color[truth][:200]})
    clf.set_classes([*clf.circles["block"], ColourClass("green", float(green_h[0]), float(green_s[0]), 10.0)])
    (d / "model.json").write_text(json.dumps(clf.to_dict()))
    return d


def test_rgbd_is_the_sim_configs_estimator_and_writes_debug_images(files, capsys) -> None:
    opts = {**FRAME_FILES, "--depth": "depth.png", "--target": "block.yaml", "--debug-dir": "dbg"}
    code, doc = _run([*_file_args(files, opts), "--depth-scale", "0.0001"], capsys)
    assert code == 0 and doc["found"]
    # no --config, no --estimator: config/sim.yaml and its perception.estimator (rgbd)
    assert doc["estimator"] == "rgbd" and Path(doc["config"]).name == "sim.yaml"
    assert doc["overrides"] == {"target.size_m": list(SIZE), "target.color_rgb": [235, 110, 170]}
    T = np.array(doc["T_camera_object"])
    et, er = symmetric_error(T, T_TRUE, SIZE)
    assert et < 0.002 and er < math.radians(1.0)
    np.testing.assert_allclose(doc["translation_m"], T[:3, 3], atol=1e-6)
    # Euler angles per eqs. 16-17 reproduce R, and follow the eq. 17 formulas
    e = doc["euler_deg"]
    a, b, g = (math.radians(e[k]) for k in ("alpha", "beta", "gamma"))
    np.testing.assert_allclose(R_from_euler_paper(a, b, g), T[:3, :3], atol=1e-4)
    R = T[:3, :3]
    assert a == pytest.approx(math.atan2(R[2, 1], R[2, 2]), abs=1e-4)
    assert b == pytest.approx(math.asin(-R[2, 0]), abs=1e-4)
    assert g == pytest.approx(math.atan2(R[1, 0], R[0, 0]), abs=1e-4)
    assert np.linalg.norm(doc["thetau_rad"]) == pytest.approx(
        math.radians(doc["rotation_angle_deg"]), abs=1e-4
    )
    assert len(doc["quaternion_xyzw"]) == 4 and doc["quality"]["mask_area_px"] > 1000
    assert "total" in doc["timings_ms"] and "alternatives" not in doc
    for name in ("mask.png", "boundary.png", "overlay.png", "equalized.png"):
        img = cv2.imread(str(files / "dbg" / name), cv2.IMREAD_UNCHANGED)
        assert img is not None and img.shape[:2] == (480, 640) and img.max() > 0


def test_a_set_override_reaches_the_estimator(files, capsys) -> None:
    argv = _file_args(files, FRAME_FILES)
    code, doc = _run([*argv, "--set", "perception.rgbd.depth_max_m=0.3"], capsys)  # the block is ~0.4 m away
    assert code == 1 and doc["estimator"] == "rgbd" and not doc["found"]
    assert doc["reason"].startswith("no_valid_depth") and doc["overrides"] == {
        "perception.rgbd.depth_max_m": 0.3
    }
    # the same option selects the estimator, and the target colour reaches it
    code, doc = _run([*argv, "--set", "perception.estimator=traditional"], capsys)
    assert code == 0 and doc["estimator"] == "traditional"
    code, doc = _run([*argv, "--set", "target.color_rgb=[40, 200, 60]"], capsys)
    assert code == 1 and doc["reason"].startswith("empty_mask")


def test_planar_on_a_colour_frame_follows_the_configs_method(files, tmp_path, capsys) -> None:
    cfg = _write_config(tmp_path / "planar.yaml", {"estimator": "planar", "planar": {"method": "pnp"}})
    argv = [*_file_args(files, {**FRAME_FILES, "--depth": None}), "--config", str(cfg)]
    code, doc = _run([*argv, "--debug-dir", str(tmp_path / "dbg")], capsys)
    assert code == 0 and doc["estimator"] == "planar" and doc["config"] == str(cfg)
    _assert_pose(doc, 5.0, 3.0)
    assert "anneal" not in doc["timings_ms"]  # PnP ran
    # the other method, with the same config except perception.planar.method, says so
    alt = doc["alternatives"]["mhd_annealing"]
    assert alt["overrides"] == {"perception.planar.method": "mhd_annealing"} and alt["found"]
    assert "anneal" in alt["timings_ms"]
    assert cv2.imread(str(tmp_path / "dbg" / "mask.png"), cv2.IMREAD_GRAYSCALE).max() == 255
    code, doc = _run([*argv, "--set", "perception.planar.method=mhd_annealing"], capsys)
    assert code == 0 and "anneal" in doc["timings_ms"] and "pnp" in doc["alternatives"]
    _assert_pose(doc, 5.0, 3.0)


@pytest.mark.parametrize("depth", [True, False])
def test_hsv_with_the_model_file_of_the_config(files, tmp_path, capsys, depth) -> None:
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "m.json").write_text((files / "model.json").read_text())
    # model_file is relative to the config file's directory
    cfg = _write_config(tmp_path / "hsv.yaml", {"estimator": "hsv", "hsv": {"model_file": "models/m.json"}})
    argv = [
        *_file_args(files, {**FRAME_FILES, "--depth": "depth.npy" if depth else None}),
        "--config",
        str(cfg),
    ]
    code, doc = _run(argv, capsys)
    assert code == 0 and doc["estimator"] == "hsv" and doc["found"], doc["reason"]
    _assert_pose(doc, 3.0 if depth else 5.0, 2.0 if depth else 3.0)
    assert "hsv_segment" in doc["timings_ms"]
    # the model's other class matches nothing: the model (not the target-colour circle) segments
    code, doc = _run([*argv, "--set", "perception.hsv.class_name=green"], capsys)
    assert code == 1 and doc["reason"].startswith("empty_mask")


def test_hsv_model_option_is_the_model_file_key(files, capsys) -> None:
    argv = [*_file_args(files, FRAME_FILES), "--estimator", "hsv", "--hsv-model", str(files / "model.json")]
    code, doc = _run([*argv, "--set", "perception.hsv.class_name=block"], capsys)
    assert code == 0 and doc["found"]
    assert doc["overrides"]["perception.hsv.model_file"] == str(files / "model.json")


def test_traditional_on_a_depth_frame(files, capsys) -> None:
    code, doc = _run([*_file_args(files, FRAME_FILES), "--estimator", "traditional"], capsys)
    assert code == 0 and doc["estimator"] == "traditional"
    # the baseline: found near the block (its orientation is not reliable on this frame)
    assert np.linalg.norm(np.array(doc["translation_m"]) - T_TRUE[:3, 3]) < 0.02


def test_pipeline_is_a_deprecated_alias_of_estimator(files, capsys) -> None:
    ap = argparse.ArgumentParser()
    perceive.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["perceive", *_file_args(files, FRAME_FILES), "--pipeline", "planar"])
    assert args.estimator == "planar"
    assert "--pipeline is deprecated; use --estimator" in capsys.readouterr().err


def test_not_found_exits_1_with_a_reason(files, capsys) -> None:
    code, doc = _run(_file_args(files, {**FRAME_FILES, "--color": "empty.png"}), capsys)
    assert code == 1 and doc["found"] is False and doc["reason"].startswith("empty_mask")
    assert "T_camera_object" not in doc


@pytest.mark.parametrize(
    "change, extra, names",
    [
        ({"--color": "missing.png"}, [], "missing.png"),
        ({"--depth": "missing.npy"}, [], "missing.npy"),
        ({"--intrinsics": "small.yaml"}, [], "intrinsics"),
        ({"--depth": None}, [], "needs --depth"),  # rgbd without depth
        ({"--target": "bad_target.yaml"}, [], "bad_target.yaml"),
        ({"--target": "neg_target.yaml"}, [], "target.size_m"),
        ({}, ["--config", "bad.yaml"], "camera.backend"),
        ({}, ["--config", "nosuch"], "no config named 'nosuch'"),
        ({}, ["--config", "missing.yaml"], "missing.yaml"),
        ({}, ["--set", "perception.rgbd.depth_min_m=-1"], "perception.rgbd.depth_min_m"),
        ({}, ["--set", "perception.nosuch=1"], "perception.nosuch"),
        ({}, ["--hsv-model", "missing.json"], "perception.hsv.model_file"),
    ],
)
def test_unusable_input_or_config_exits_2_with_one_line(files, capsys, change, extra, names) -> None:
    (files / "bad_target.yaml").write_text("size_m: [0.08, 0.05, 0.04]\ncolour: red\n")
    (files / "neg_target.yaml").write_text("size_m: [-0.08, 0.05, 0.04]\n")
    (files / "bad.yaml").write_text("camera: {backend: nosuch}\nrobot: {backend: mock}\n")
    save_intrinsics(files / "small.yaml", K.scaled(320, 240))
    extra = [str(files / x) if x.endswith((".yaml", ".json")) else x for x in extra]
    code, doc = _run([*_file_args(files, {**FRAME_FILES, **change}), *extra], capsys)
    assert code == 2 and doc["found"] is False and doc["reason"].startswith("bad_input")
    assert names in doc["reason"] and "\n" not in doc["reason"]


def test_bad_options_are_argparse_errors(files, capsys) -> None:
    for bad in (["--set", "no_equals_sign"], ["--estimator", "nosuch"], ["--pipeline", "nosuch"]):
        with pytest.raises(SystemExit) as exc:
            main(["perceive", *_file_args(files, FRAME_FILES), *bad])
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "KEY=VALUE" in err and "invalid choice: 'nosuch'" in err


def test_depth_loader_units(tmp_path) -> None:
    counts = np.array([[0, 1000], [2000, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), counts)
    z = perceive.load_depth(str(tmp_path / "d.png"), 0.001)
    assert np.isnan(z[0, 0]) and z[0, 1] == pytest.approx(1.0) and z[1, 0] == pytest.approx(2.0)
    np.save(tmp_path / "i.npy", counts)
    np.testing.assert_allclose(perceive.load_depth(str(tmp_path / "i.npy"), 0.0005)[0, 1], 0.5)
    np.save(tmp_path / "f.npy", np.array([[0.4, -1.0]], np.float64))
    zf = perceive.load_depth(str(tmp_path / "f.npy"), 0.001)  # float = metres, scale ignored
    assert zf[0, 0] == pytest.approx(0.4) and np.isnan(zf[0, 1])
    with pytest.raises(perceive.InputError):
        perceive.load_depth(str(tmp_path / "d.png"), 0.0)


#: Modules whose import makes a command start slowly (open3d alone takes seconds); none of them may
#: load before ``perceive`` runs. A presence check, not a timing threshold (see the benchmarks).
HEAVY_MODULES = (
    "open3d",
    "mujoco",
    "matplotlib",
    "scipy.optimize",
    "pinocchio",
    "cv2",
    "servo_app.config",
    "servo_app.loop",
)


def _imported_modules(code: str) -> set[str]:
    """Modules a fresh ``python -X importtime -c CODE`` imported.

    The union of the importtime log and ``sys.modules`` at the end: importtime does not log a
    module that ``importlib.import_module`` loads itself (the CLI loads its commands that way).
    """
    dump = "\nimport json as _json, sys as _sys\nprint(_json.dumps(sorted(_sys.modules)))"
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code + dump],
        capture_output=True,
        text=True,
        cwd=REPO,
        check=True,
    )
    logged = {
        line.rsplit("|", 1)[1].strip()
        for line in proc.stderr.splitlines()
        if line.startswith("import time:") and line.count("|") == 2
    }
    return logged | set(json.loads(proc.stdout.splitlines()[-1]))


@pytest.mark.parametrize(
    "code",
    [
        "import servo_app.commands.perceive",
        "import contextlib, io\nfrom servo_app.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['perceive', '--help'])",
    ],
    ids=["import", "help"],
)
def test_import_and_help_stay_light(code) -> None:
    mods = _imported_modules(code)
    assert "servo_app.commands.perceive" in mods  # the parse worked
    heavy = sorted(m for m in mods if any(m == h or m.startswith(h + ".") for h in HEAVY_MODULES))
    assert not heavy, f"imported at start-up: {heavy}"
    assert "servo_app.commands.run" not in mods  # the CLI imports only the command it runs
