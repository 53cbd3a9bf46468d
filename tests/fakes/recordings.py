"""Small MCAP recordings of the mock camera (no simulator, no rendering): ``write_mock_recording``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from drivers.mock.camera import MockCamera
from drivers.types import Frame
from servo_app.record.writer import RecordingWriter, RecordOptions

#: A small mock view (px): the block fills a good part of it, so a frame encodes in about a millisecond.
SMALL_VIEW: dict[str, Any] = {"width": 160, "height": 120, "fx": 154.25, "fy": 154.25, "cx": 79.5, "cy": 59.5}


def write_mock_recording(
    path: str | Path,
    frames: int = 4,
    *,
    options: RecordOptions | None = None,
    camera: dict[str, Any] | None = None,
    config_yaml: str | None = None,
) -> list[Frame]:
    """Record ``frames`` frames of a ``MockCamera`` (``SMALL_VIEW`` updated with ``camera``) to ``path``.

    Returns the frames as the camera delivered them (before encoding). The file is closed properly.
    """
    cam = MockCamera(MockCamera.Params(**(SMALL_VIEW | (camera or {}))))
    out: list[Frame] = []
    with cam, RecordingWriter(path, options, config_yaml=config_yaml) as writer:
        for _ in range(frames):
            frame = cam.read(timeout=1.0)
            writer.write_frame(frame)
            out.append(frame)
    return out
