"""``rgbd-servo run --config config/stereo-sim.yaml --object NAME``: bad input refused before motion."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

from servo_app.commands import run

CONFIG = str(Path(__file__).resolve().parents[2] / "config" / "stereo-sim.yaml")


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    run.add_arguments(p)
    return p.parse_args(list(argv))


def test_a_wrong_object_name_is_one_error_line_before_any_device_opens(monkeypatch) -> None:
    opened = []
    monkeypatch.setattr(run, "open_devices", lambda cfg: opened.append(cfg))
    out, err = io.StringIO(), io.StringIO()
    code = run.execute(_args("--config", CONFIG, "--object", "purple", "--no-log"), out, err)
    assert code == 2
    assert not opened
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and "'purple' is not one of the objects" in lines[0]


def test_object_is_refused_for_a_config_without_the_end_point_estimator(monkeypatch) -> None:
    monkeypatch.setattr(run, "open_devices", lambda cfg: (_ for _ in ()).throw(AssertionError("opened")))
    err = io.StringIO()
    code = run.execute(_args("--config", "sim", "--object", "green", "--no-log"), io.StringIO(), err)
    assert code == 2 and "--object: only for the stereo end-point task" in err.getvalue()
