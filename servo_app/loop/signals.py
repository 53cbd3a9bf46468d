"""Ctrl-C / SIGTERM -> a jerk-limited stop, not a crash.

``StopFlag`` is polled by the runners every control tick; a request makes the
control core decelerate along the smoother's jerk-limited profile, after which
the run ends normally (log rows are flushed as they are written, the summary
and plots are still produced). :func:`handle_signals` installs the handlers
for the duration of a run (main thread only) and restores the previous ones;
a second Ctrl-C while stopping raises ``KeyboardInterrupt`` (the runner's
``finally`` still closes the devices, whose own ``stop()`` brings the arm to rest).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from servo_app.loop.status import EndReason


class StopFlag:
    """A thread-safe, first-request-wins stop request (an operator's signal: ``EndReason.SIGNAL``)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = EndReason.SIGNAL
        self.detail = ""
        self.count = 0

    def request(self, detail: str, reason: EndReason = EndReason.SIGNAL) -> None:
        """Ask for a terminal stop; ``detail`` says what asked (``"SIGINT"``)."""
        self.count += 1
        if not self._event.is_set():
            self.reason, self.detail = reason, detail
            self._event.set()

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)


@contextlib.contextmanager
def handle_signals(
    flag: StopFlag, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)
) -> Iterator[StopFlag]:
    """Route ``signals`` to ``flag`` while the block runs (no-op outside the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {}

    def handler(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if flag.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt(f"second {name} while stopping")
        flag.request(name)

    for s in signals:
        previous[s] = signal.signal(s, handler)
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
