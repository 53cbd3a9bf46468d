"""Suite-wide safety net for tests that go through vendor runtimes.

pytest-timeout (300 s, ``pyproject.toml``) ends a stuck test from a Python
thread, which cannot run while a C extension holds the GIL (pyrealsense2's
``pipeline.stop()`` does, and librealsense can deadlock in it). This watchdog
uses ``faulthandler``'s C-level timer instead: after ``RGBD_TEST_WATCHDOG_S``
seconds (default 360) in one test it prints every thread's stack to the
terminal and exits the run with status 1, so a hang fails fast and says where.

While a test runs its node id is in ``.pytest-hung`` (removed when it ends), so
after a run that died the file names the test that hung; ``make test`` then
runs the suite once more (a hang, unlike a failure, is given one retry).
"""

from __future__ import annotations

import faulthandler
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest

from servo_app.threads import pin_numeric_threads

pin_numeric_threads()  # before any test module imports numpy: BLAS threads oversubscribe 2 cores

WATCHDOG_S = float(os.environ.get("RGBD_TEST_WATCHDOG_S", "360"))
HUNG_MARKER = Path(__file__).resolve().parent.parent / ".pytest-hung"
_stream: IO[str] | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _stream
    # fd 2 is the real terminal here (output capture is suspended during configure)
    _stream = os.fdopen(os.dup(2), "w")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    armed = _stream is not None and WATCHDOG_S > 0
    HUNG_MARKER.write_text(item.nodeid + "\n")
    if armed:
        faulthandler.dump_traceback_later(WATCHDOG_S, exit=True, file=_stream)
    try:
        yield
    finally:
        if armed:
            faulthandler.cancel_dump_traceback_later()
        HUNG_MARKER.unlink(missing_ok=True)
