"""Fixtures that bring up device runtimes without hardware, shared by the backend tests.

* ``fake_libfranka``: the fake ``panda_py`` (``tests/fakes/libfranka.py``) in ``sys.modules``;
* ``franky_sim``: franky-sim, a MuJoCo FR3 speaking the libfranka protocol (module scope);
* ``sr300_scene``: a ``.bag`` recorded through a librealsense ``software_device`` (module scope);
* ``basler_rgb_dir``: PNGs for pylon's camera emulator to serve (module scope);
* ``agv_firmware``: the reference AGV firmware on a real pseudo-terminal;
* ``ssc32_board``: the SSC-32 emulator on a real pseudo-terminal.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from drivers.agv_firmware_sim import AGVFirmwareSim, FdLink, FirmwareConfig, open_pty_pair
from drivers.realsense_synth import SynthDevice, write_bag
from tests.fakes.agv_link import FIRMWARE_WATCHDOG_S, FirmwareOnPty, RecordingLink
from tests.fakes.basler_images import rgb_images, write_rgb_pngs
from tests.fakes.libfranka import FakeLibfranka
from tests.fakes.realsense_scene import FPS, INTR, sr300_scene_frames
from tests.fakes.recordings import write_mock_recording
from tests.fakes.ssc32_link import EmulatorOnPty, start_emulator


@pytest.fixture
def fake_libfranka(monkeypatch) -> FakeLibfranka:
    """A fresh fake libfranka 0.9 installed as ``panda_py`` / ``panda_py.libfranka`` for one test."""
    f = FakeLibfranka()
    pkg, lf = f.module()
    monkeypatch.setitem(sys.modules, "panda_py", pkg)
    monkeypatch.setitem(sys.modules, "panda_py.libfranka", lf)
    return f


@pytest.fixture(scope="module")
def franky_sim():
    """Start franky-sim (MuJoCo FR3 on a free 127.x.y.z address); yields its address."""
    try:
        import franky_sim  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"franky-sim not installed: {exc}")
    proc = subprocess.Popen(
        [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    host, lines = None, []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 20.0
    while host is None and time.monotonic() < deadline and proc.poll() is None:
        for line in list(lines):
            m = re.search(r"using '([^']+)' as the robot IP", line)
            if m:
                host = m.group(1)
        time.sleep(0.05)
    if host is None:
        proc.kill()
        pytest.skip(f"franky-sim did not start within 20 s: {''.join(lines)[-500:]}")
    yield host
    proc.terminate()
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def sr300_scene(tmp_path_factory) -> tuple[Path, list[np.ndarray], list[np.ndarray]]:
    """(bag path, depth frames m, colour frames) of ``tests.fakes.realsense_scene``, recorded once."""
    depth, color = sr300_scene_frames()
    path = write_bag(tmp_path_factory.mktemp("rs") / "scene.bag", depth, color, SynthDevice(INTR, fps=FPS))
    return path, depth, color


@pytest.fixture(scope="module")
def replay_recordings(tmp_path_factory) -> dict[str, Path]:
    """``{"rgbd": path, "mono": path}``: four-frame MCAP recordings of the mock camera (RGB-D, H x W luma)."""
    folder = tmp_path_factory.mktemp("mcap")
    write_mock_recording(folder / "rgbd.mcap", 4)
    write_mock_recording(folder / "mono.mcap", 4, camera={"mono": True, "depth": False})
    return {"rgbd": folder / "rgbd.mcap", "mono": folder / "mono.mcap"}


@pytest.fixture(scope="module")
def basler_rgb_dir(tmp_path_factory) -> tuple[Path, list[np.ndarray]]:
    """(folder, images): three 64x48 RGB PNGs for the emulator's ``image_dir``."""
    folder = tmp_path_factory.mktemp("rgb")
    imgs = rgb_images(3)
    write_rgb_pngs(folder, imgs)
    return folder, imgs


@pytest.fixture
def agv_firmware() -> Iterator[FirmwareOnPty]:
    """The AGV firmware simulator running on a pty master (watchdog ``FIRMWARE_WATCHDOG_S``)."""
    pty = open_pty_pair()
    link = RecordingLink(FdLink(pty.master_fd))
    sim = AGVFirmwareSim(link, FirmwareConfig(watchdog_s=FIRMWARE_WATCHDOG_S))
    sim.start()
    yield FirmwareOnPty(sim, pty, link)
    sim.close()
    pty.close_slave()


@pytest.fixture
def ssc32_board() -> Iterator[EmulatorOnPty]:
    """The SSC-32 emulator running on a pty master (a board just powered up: no pulses)."""
    board = start_emulator()
    yield board
    board.close()
