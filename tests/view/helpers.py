"""Shared helpers of the live-view tests: runs with a view on a file sink, and reading the file back."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from servo_app.config import parse_config
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession
from tests.fakes.configs import mock_config_data, sim_config, with_updates

FAST = {"servo.pbvs.gain": 6.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}


def run_with_view(view_factory: Any, *, sim: bool = False, **options: Any) -> tuple[Any, dict[str, Any]]:
    """A short lockstep run (mock backends, or the MuJoCo sim with the config's estimator) with the
    ``LiveView`` that ``view_factory()`` returns attached; returns (view stats, run summary)."""
    if sim:
        cfg = sim_config(width=320, height=240)
        opts: dict[str, Any] = {"write_log": False, "max_time_s": 0.6, **options}
    else:
        cfg = parse_config(with_updates(mock_config_data(width=160, height=120), FAST), "<test>")
        opts = {"estimator": "truth", "write_log": False, "max_time_s": 1.0, **options}
    with open_devices(cfg) as dev:
        session = ServoSession(cfg, dev, RunOptions(**opts))
        view = view_factory()
        view.attach(session)
        session.viewer = view
        try:
            summary = run_lockstep(session)
        finally:
            stats = view.close()
    return stats, summary


def read_entities(path: Path) -> dict[str, dict[str, int]]:
    """entity path -> {component column name -> rows} of a ``.rrd`` file."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:  # "Archetype:component"; index and control columns have none
                out[chunk.entity_path][name] += chunk.num_rows
    return out
