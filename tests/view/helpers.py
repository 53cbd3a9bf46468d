"""Shared helpers of the live-view tests: runs with a view on a file sink, and reading the file back."""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from servo_app.config import parse_config
from servo_app.devices import open_devices
from servo_app.loop.lockstep import run_lockstep
from servo_app.loop.session import RunOptions, ServoSession
from tests.fakes.configs import mock_config_data, sim_config, with_updates

FAST = {"servo.pbvs.gain": 6.0, "servo.mapping.v_max": 0.5, "servo.mapping.omega_max": 1.0}


@contextlib.contextmanager
def grpc_proxy() -> Iterator[tuple[int, subprocess.Popen]]:
    """A headless rerun gRPC proxy on 127.0.0.1 (a stand-in for a running viewer): (port, process),
    ended on exit. Waits until it listens or exits -- no wall-clock bound: a loaded machine may take
    long, and pytest-timeout ends a proxy that never listens."""
    from servo_app.view.address import free_port, probe
    from servo_app.view.sinks import viewer_binary

    port = free_port()
    proc = subprocess.Popen(
        [viewer_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        while probe("127.0.0.1", port, 0.2) is not None:
            assert proc.poll() is None, "rerun --serve-grpc exited before it listened"
            time.sleep(0.05)
        yield port, proc
    finally:
        proc.terminate()
        proc.wait(5)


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
