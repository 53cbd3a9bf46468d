"""Headless Chromium for the web-view test: a small DevTools-protocol client and screenshot checks.

Chromium's own ``--screenshot`` (with ``--virtual-time-budget``) captures the rerun web viewer's
"Loading Application Bundle" page: the viewer is a WebAssembly application that compiles,
connects to its gRPC proxy and draws only afterwards, outside what virtual time waits for. So the
browser is driven over the DevTools protocol instead, on ``--remote-debugging-pipe`` (JSON
messages ended by NUL bytes on file descriptors 3 and 4: no websocket, no port), and screenshots
are taken until the page shows what it should.

Rendering is software WebGL (SwiftShader): ``--disable-gpu --use-gl=swiftshader
--enable-unsafe-swiftshader``; the viewer shows "Software rasterizer" in its top bar.

:func:`judge_layout` checks a screenshot of the live view's default layout
(``servo_app.view.live.blueprint``): the camera image panel (top left) holds a large,
non-uniform picture, and the time-series column (right) holds coloured lines across its width.
The checks use fractions of the page and colour statistics, never exact pixels.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

#: Flags of every launch (software WebGL; no first-run UI, extensions or background traffic).
CHROMIUM_FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-dev-shm-usage",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--mute-audio",
    "--hide-scrollbars",
)


#: Puts the two pipe ends on descriptors 3 and 4 (where Chromium looks for them), then becomes
#: Chromium: ``python -c _TRAMPOLINE READ_FD WRITE_FD CHROMIUM ARGS...``.
_TRAMPOLINE = """
import fcntl, os, sys
r, w = (fcntl.fcntl(int(fd), fcntl.F_DUPFD, 10) for fd in sys.argv[1:3])
os.dup2(r, 3)
os.dup2(w, 4)
os.execv(sys.argv[3], sys.argv[3:])
"""


class BrowserError(RuntimeError):
    """Chromium exited, answered with an error, or did not answer in time."""


class HeadlessChromium:
    """One headless Chromium driven over ``--remote-debugging-pipe`` (use as a context manager).

    Args:
        binary: the ``chromium`` executable.
        profile_dir: a fresh user-data directory (the browser's profile).
        log_path: where the browser's stderr goes.
        width, height: the page's viewport (CSS px, device scale 1).
        timeout_s: longest wait for one answer (s, wall clock).
    """

    def __init__(
        self,
        binary: str,
        profile_dir: Path,
        log_path: Path,
        *,
        width: int = 1280,
        height: int = 800,
        timeout_s: float = 60.0,
    ) -> None:
        self.width, self.height, self.timeout_s = width, height, timeout_s
        self.log_path = log_path
        cmd_r, self._cmd_w = os.pipe()  # we write commands; the browser reads them on fd 3
        self._res_r, res_w = os.pipe()  # the browser writes answers and events on fd 4
        argv = [
            binary,
            *CHROMIUM_FLAGS,
            "--remote-debugging-pipe",
            f"--user-data-dir={profile_dir}",
            f"--window-size={width},{height}",
            "about:blank",
        ]
        with open(log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _TRAMPOLINE, str(cmd_r), str(res_w), *argv],
                pass_fds=(cmd_r, res_w),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its helper processes share the group: ended together
            )
        os.close(cmd_r)
        os.close(res_w)
        self._buf = b""
        self._next_id = 0
        self._session: str | None = None
        self._events: list[dict[str, Any]] = []

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- protocol -----------------------------------------------------------------------------------
    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        *,
        page: bool = True,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Send one command (to the page's session when ``page``) and return its ``result``.

        Raises:
            BrowserError: an error answer, the browser exited, or no answer within ``timeout_s``
                (s; default: the browser's).
        """
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if page and self._session is not None:
            msg["sessionId"] = self._session
        try:
            os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        except OSError as exc:
            raise BrowserError(f"chromium does not take commands ({exc}); see {self.log_path}") from None
        answer = self._wait_for(self._next_id, timeout_s=timeout_s)
        if "error" in answer:
            raise BrowserError(f"{method}: {answer['error']}")
        result: dict[str, Any] = answer.get("result", {})
        return result

    def _wait_for(
        self, msg_id: int | None = None, event: str | None = None, timeout_s: float | None = None
    ) -> dict[str, Any]:
        """The answer to command ``msg_id``, or the first (kept or new) ``event`` of the page."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while True:
            if event is not None:
                for k, ev in enumerate(self._events):
                    if ev.get("method") == event:
                        return self._events.pop(k)
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                msg = json.loads(raw)
                if msg_id is not None and msg.get("id") == msg_id:
                    return dict(msg)
                if "method" in msg and msg.get("sessionId") == self._session:
                    if event is not None and msg["method"] == event:
                        return dict(msg)
                    if msg["method"].startswith("Page."):
                        self._events.append(msg)
            left = deadline - time.monotonic()
            if left <= 0:
                what = f"command {msg_id}" if msg_id is not None else f"event {event}"
                raise BrowserError(f"chromium did not send {what} within {timeout_s:.0f} s")
            ready, _, _ = select.select([self._res_r], [], [], min(left, 1.0))
            if ready:
                chunk = os.read(self._res_r, 1 << 20)
                if not chunk:
                    raise BrowserError(f"chromium exited (status {self.proc.poll()}); see {self.log_path}")
                self._buf += chunk

    # -- what the test does ---------------------------------------------------------------------------
    def open(self, url: str) -> None:
        """Open ``url`` in a new page of the viewport's size, with a light colour scheme."""
        target = self.call("Target.createTarget", {"url": "about:blank"}, page=False)["targetId"]
        self._session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True}, page=False)[
            "sessionId"
        ]
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": self.width, "height": self.height, "deviceScaleFactor": 1, "mobile": False},
        )
        self.call(
            "Emulation.setEmulatedMedia", {"features": [{"name": "prefers-color-scheme", "value": "light"}]}
        )
        self.call("Page.enable")
        self.call("Page.navigate", {"url": url})
        self._wait_for(event="Page.loadEventFired")  # the page's own document; the viewer then starts

    def screenshot(self, timeout_s: float | None = None) -> np.ndarray:
        """The page as an RGB image (H x W x 3 uint8); ``timeout_s`` (s) bounds the wait for it."""
        answer = self.call("Page.captureScreenshot", {"format": "png"}, timeout_s=timeout_s)
        data = base64.b64decode(answer["data"])
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise BrowserError("the screenshot does not decode as PNG")
        return np.ascontiguousarray(bgr[:, :, ::-1])

    def close(self) -> None:
        """Ask the browser to quit, then end its process group if it is still there (idempotent)."""
        if self.proc.poll() is None:
            with contextlib.suppress(BrowserError, OSError):
                self.call("Browser.close", page=False, timeout_s=10.0)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(10)
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)  # the group this browser started
            self.proc.wait(10)
        for fd in (self._cmd_w, self._res_r):
            with contextlib.suppress(OSError):
                os.close(fd)


# ---------------------------------------------------------------------------------------------------
# Screenshot checks
# ---------------------------------------------------------------------------------------------------
#: Regions of the live view's default layout as fractions of the page (x0, x1, y0, y1): inside the
#: camera panel (top left of the 3:2 split, left of the depth panel, under the viewer's top bar),
#: and the right column's five time-series panels (right of their legends, above the events).
CAMERA_REGION = (0.02, 0.28, 0.10, 0.38)
PLOTS_REGION = (0.72, 0.97, 0.06, 0.66)

#: A pixel differs from the page background by more than this (any channel, 0-255).
BACKGROUND_TOLERANCE = 40
#: A pixel is "coloured" (a plot line) when its channels spread by more than this (0-255).
LINE_CHROMA = 80


@dataclass(frozen=True)
class LayoutVerdict:
    """What :func:`judge_layout` saw.

    Attributes:
        background: the page's commonest colour (RGB).
        image_fill: share of the camera region that differs from the background.
        image_std: largest per-channel standard deviation of those pixels (0-255): a picture, not a
            uniform rectangle.
        plot_columns: share of the plot region's columns that hold a coloured (line) pixel.
    """

    background: tuple[int, int, int]
    image_fill: float
    image_std: float
    plot_columns: float

    @property
    def image_drawn(self) -> bool:
        return self.image_fill >= 0.3 and self.image_std >= 10.0

    @property
    def plot_drawn(self) -> bool:
        return self.plot_columns >= 0.6

    @property
    def ok(self) -> bool:
        return self.image_drawn and self.plot_drawn

    def text(self) -> str:
        return (
            f"camera panel: {self.image_fill:.0%} non-background, colour std {self.image_std:.1f} "
            f"({'drawn' if self.image_drawn else 'NOT drawn'}); plots: lines in {self.plot_columns:.0%} "
            f"of the columns ({'drawn' if self.plot_drawn else 'NOT drawn'}); background {self.background}"
        )


def _region(image: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    h, w = image.shape[:2]
    x0, x1, y0, y1 = box
    return image[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)]


def judge_layout(image: np.ndarray) -> LayoutVerdict:
    """Check an RGB screenshot of the live view's layout (module docstring)."""
    px = image.astype(np.int16)
    packed = (image[..., 0].astype(np.int32) << 16) | (image[..., 1].astype(np.int32) << 8) | image[..., 2]
    mode = int(np.argmax(np.bincount(packed.reshape(-1), minlength=1 << 24)))
    bg = np.array([mode >> 16, (mode >> 8) & 255, mode & 255], dtype=np.int16)
    cam = _region(px, CAMERA_REGION)
    far = np.abs(cam - bg).max(axis=2) > BACKGROUND_TOLERANCE
    inside = cam[far]
    plots = _region(px, PLOTS_REGION)
    coloured = (plots.max(axis=2) - plots.min(axis=2)) > LINE_CHROMA
    return LayoutVerdict(
        background=(int(bg[0]), int(bg[1]), int(bg[2])),
        image_fill=float(far.mean()),
        image_std=float(inside.std(axis=0).max()) if len(inside) else 0.0,
        plot_columns=float(coloured.any(axis=0).mean()),
    )
