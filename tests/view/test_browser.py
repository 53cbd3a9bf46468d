"""The web view in a real browser: a lockstep sim run logged to ``serve_web``, opened by headless Chromium.

The page (``ViewSink.web_url``) is opened after the run: the web server buffers what was logged,
so a late page gets the whole run. The test keeps the server up for the browser and ends it
itself. Screenshots are taken until the layout shows the camera image and the plots, at most
``MAX_SHOTS`` of them (software WebGL on a loaded machine takes tens of seconds to draw); the last
one is saved next to the test's temporary files.

Needs the Debian package ``chromium``; skipped without the ``chromium`` binary.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import cv2
import pytest

from tests.view.browser import BrowserError, HeadlessChromium, judge_layout
from tests.view.helpers import run_with_view

CHROMIUM = shutil.which("chromium")

#: Screenshots taken, 2 s apart, until the page shows the image panel and a plot: software WebGL
#: on a loaded machine takes tens of seconds per frame while the viewer loads. A count, not a time
#: bound: a page that draws sooner ends the wait at once, and pytest-timeout ends a browser that
#: hangs.
MAX_SHOTS = 60


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None,
    reason="no chromium binary on PATH (install the Debian package 'chromium'): "
    "the web view is not opened in a browser",
)
def test_the_web_view_draws_the_camera_image_and_the_plots_in_chromium(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from servo_app.view import sinks
    from servo_app.view.live import LiveView

    served: list[sinks.ViewSink] = []

    def web_view() -> LiveView:
        sink = sinks.serve_web()
        sink.stop_process = False  # keep serving after the run: the browser opens the page then
        served.append(sink)
        return LiveView(sink)

    try:
        stats, summary = run_with_view(web_view, sim=True)
        assert stats.error is None and stats.frames > 5 and stats.dropped == 0, stats
        assert stats.web_url is not None and stats.web_url.startswith("http://127.0.0.1:")
        assert summary["iterations"] > 0
        assert CHROMIUM is not None
        shot = tmp_path / "web_view.png"
        image, verdict, late = None, None, ""
        with HeadlessChromium(CHROMIUM, tmp_path / "profile", tmp_path / "chromium.log") as browser:
            browser.open(stats.web_url)
            for _ in range(MAX_SHOTS):
                try:
                    image = browser.screenshot()
                except BrowserError as exc:  # no answer to a screenshot: judge the last one
                    late = f"; then {exc}"
                    break
                verdict = judge_layout(image)
                if verdict.ok:
                    break
                time.sleep(2.0)
        assert image is not None and verdict is not None, f"no screenshot{late}"
        cv2.imwrite(str(shot), image[:, :, ::-1])
        assert image.shape[:2] == (800, 1280)
        assert verdict.ok, f"{verdict.text()} (screenshot {shot}){late}"
    finally:
        for sink in served:
            sink.close()  # idempotent (the view closed it already)
            proc = sink.process  # the web server this test kept
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)


def test_the_layout_check_tells_an_empty_page_from_a_drawn_one() -> None:
    """The screenshot check on synthetic pages: blank, image only, plots only, both."""
    import numpy as np

    page = np.full((800, 1280, 3), 250, np.uint8)
    assert not judge_layout(page).ok
    img = page.copy()
    img[70:300, 30:360] = (40, 40, 40)
    img[150:220, 100:200] = (210, 90, 150)
    v = judge_layout(img)
    assert v.image_drawn and not v.plot_drawn
    plot = page.copy()
    xs = np.arange(800, 1270)
    for k, colour in enumerate([(230, 40, 40), (40, 170, 40), (50, 90, 240)]):
        plot[(80 + 10 * k + 5 * np.sin(xs / 40.0)).astype(int), xs] = colour
    v = judge_layout(plot)
    assert v.plot_drawn and not v.image_drawn
    both = img.copy()
    both[:, 780:] = plot[:, 780:]
    assert judge_layout(both).ok
