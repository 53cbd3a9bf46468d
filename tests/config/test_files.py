"""Config files (servo_app.config): line numbers, YAML errors, duplicates, hand-eye and model files."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_app.config import ConfigError, dump_config, load_config, parse_config
from tests.fakes.config_stubs import MINIMAL, MINIMAL_DATA, load_error, write_yaml

# -----------------------------------------------------------------------------
# Files: line numbers, YAML errors, duplicates, hand-eye files
# -----------------------------------------------------------------------------


@pytest.mark.usefixtures("stubs")
def test_file_error_names_file_and_line(tmp_path: Path) -> None:
    f = write_yaml(tmp_path / "c.yaml", MINIMAL + "servo:\n  pbvs:\n    gain:\n      lambda_0: -2.0\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    text = str(info.value)
    assert str(f) in text
    assert "servo.pbvs.gain.lambda_0 (line 8): got -2.0; expected greater than 0" in text
    assert "1/s" in text  # the field's unit from its description


def test_yaml_syntax_error_has_line(tmp_path: Path) -> None:
    f = write_yaml(tmp_path / "bad.yaml", "camera:\n  backend: mock\nrobot: [mock\nrun:\n  seed: 1\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    err = info.value
    assert "not valid YAML at line" in str(err) and str(f) in str(err)
    assert err.problems[0].line is not None and 3 <= err.problems[0].line <= 5


def test_yaml_tab_indent_error_line(tmp_path: Path) -> None:
    f = write_yaml(tmp_path / "tab.yaml", "camera:\n  backend: mock\n\tparams: {}\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert info.value.problems[0].line == 3


def test_duplicate_key_detected(tmp_path: Path) -> None:
    f = write_yaml(tmp_path / "dup.yaml", MINIMAL + "run:\n  seed: 1\n  clock: lockstep\n  seed: 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    err = info.value
    assert err.paths == ["run.seed"]
    assert "duplicate key 'seed' (first defined at line 6)" in str(err)
    assert err.problems[0].line == 8


def _alias_bomb(levels: int = 6, fan: int = 10) -> str:
    """YAML whose aliases expand to fan**levels nodes (a few hundred bytes of text)."""
    names = "abcdefghij"[: levels + 1]
    text = f"a: &a [{', '.join(['x'] * fan)}]\n"
    for prev, name in itertools.pairwise(names):
        text += f"{name}: &{name} [{', '.join([f'*{prev}'] * fan)}]\n"
    return text


@pytest.mark.parametrize(
    ("text", "path", "fragment"),
    [
        (
            "camera: &x\n  backend: mock\n  params: *x\nrobot: {backend: mock}\n",
            "camera.params",
            "recursive alias",
        ),
        ("camera: &x [*x]\n", "camera[0]", "recursive alias"),
        (_alias_bomb(), "", "more than 100000 nodes"),
    ],
    ids=["recursive-mapping", "recursive-list", "alias-bomb"],
)
def test_hostile_yaml(tmp_path: Path, text: str, path: str, fragment: str) -> None:
    err = load_error(write_yaml(tmp_path / "h.yaml", text))
    assert err.paths == [path] and fragment in str(err)


@settings(max_examples=100, deadline=None)
@given(text=st.text(alphabet=st.sampled_from(list("ab:-[]{},&*!#'\"\n 1.")), max_size=40))
def test_fuzzed_yaml_text_gives_config_error_or_config(text: str) -> None:
    from servo_app.config.yaml_source import parse_yaml_text

    try:
        data, _ = parse_yaml_text(text, "t.yaml")
        parse_config(data, "t.yaml")
    except ConfigError as exc:
        assert exc.problems


def test_missing_file() -> None:
    err = load_error("/nonexistent/x.yaml")
    assert "file not found: /nonexistent/x.yaml" in str(err)


def _hand_eye_text(T: np.ndarray) -> str:
    return yaml.safe_dump({"T_flange_camera": np.asarray(T).tolist(), "method": "park", "rms_mm": 0.4})


@pytest.mark.usefixtures("stubs")
def test_hand_eye_file_relative_to_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    T = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [0.03, -0.02, 0.06]
    write_yaml(tmp_path / "cal" / "he.yaml", _hand_eye_text(T))
    f = write_yaml(tmp_path / "conf" / "c.yaml", MINIMAL + "hand_eye:\n  file: ../cal/he.yaml\n")
    monkeypatch.chdir("/")  # resolution must not depend on the working directory
    cfg = load_config(f)
    assert cfg.hand_eye is not None
    assert cfg.hand_eye.file == (tmp_path / "cal" / "he.yaml").resolve()
    np.testing.assert_allclose(cfg.hand_eye.T, T)
    assert cfg.hand_eye.metadata == {"method": "park", "rms_mm": 0.4}
    # the dump holds an absolute path, so it reloads from anywhere
    again = parse_config(dump_config(cfg), "dump")
    np.testing.assert_allclose(again.hand_eye.T, T)


@pytest.mark.usefixtures("stubs")
def test_device_param_paths_relative_to_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    text = "camera:\n  backend: basler\n  params:\n    intrinsics_file: cal/k.yaml\nrobot:\n  backend: mock\n"
    f = write_yaml(tmp_path / "conf" / "c.yaml", text + "perception:\n  estimator: planar\n")
    monkeypatch.chdir("/")
    cfg = load_config(f)
    assert cfg.camera.validated.intrinsics_file == str(tmp_path / "conf" / "cal" / "k.yaml")
    absolute = parse_config(
        {
            "camera": {"backend": "mock", "params": {"intrinsics_file": "/x/k.yaml"}},
            "robot": {"backend": "mock"},
        }
    )
    assert absolute.camera.validated.intrinsics_file == "/x/k.yaml"


@pytest.mark.usefixtures("stubs")
def test_hand_eye_file_missing(tmp_path: Path) -> None:
    f = write_yaml(tmp_path / "c.yaml", MINIMAL + "hand_eye:\n  file: calib/none.yaml\n")
    err = load_error(f)
    assert err.paths == ["hand_eye.file"]
    assert f"file not found: {tmp_path / 'calib' / 'none.yaml'}" in str(err)
    assert "(line 6)" in str(err)


@pytest.mark.usefixtures("stubs")
@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (_hand_eye_text(np.diag([1.0, -1.0, 1.0, 1.0])), "a reflection"),
        ("method: park\n", "required key T_flange_camera is missing"),
        ("T_flange_camera: [[1, 0], [0, 1]]\n", "4x4"),
        ("T_flange_camera: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_hand_eye_file_bad_content(tmp_path: Path, content: str, fragment: str) -> None:
    he = write_yaml(tmp_path / "he.yaml", content)
    f = write_yaml(tmp_path / "c.yaml", MINIMAL + "hand_eye:\n  file: he.yaml\n")
    err = load_error(f)
    assert err.paths == ["hand_eye.file"]
    assert str(he) in str(err) and fragment in str(err)


_HS_MODEL = '{"classes": [{"name": "block", "h": 166.0, "s": 135.0, "radius": 12.0, "n_samples": 100}]}'


@pytest.mark.usefixtures("stubs")
def test_hsv_model_file_relative_to_config_dir_and_reloads_from_a_dump(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from servo_app.config import apply_overrides

    write_yaml(tmp_path / "models" / "hs.json", _HS_MODEL)
    f = write_yaml(
        tmp_path / "conf" / "c.yaml",
        MINIMAL + "perception:\n  hsv:\n    model_file: ../models/hs.json\n    class_name: block\n",
    )
    monkeypatch.chdir("/")
    cfg = load_config(f)
    hsv = cfg.perception.hsv
    assert hsv.model_file == (tmp_path / "models" / "hs.json").resolve()
    data = hsv.classifier.to_dict()
    assert [c["name"] for c in data["classes"]] == ["block"] and data["classes"][0]["radius"] == 12.0
    assert data["min_value"] == 25  # normalised: HSClassifier.from_dict(...).to_dict()
    again = parse_config(dump_config(cfg), "dump")  # absolute path: reloads from anywhere
    assert again.perception.hsv.classifier.to_dict() == data
    with pytest.raises(ConfigError, match=r"perception\.hsv\.class_name"):
        apply_overrides(cfg, {"perception.hsv.class_name": "ball"})
    assert parse_config(MINIMAL_DATA, "m").perception.hsv.classifier is None
