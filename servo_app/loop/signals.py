"""Ctrl-C / SIGTERM -> a jerk-limited stop, not a crash; Ctrl-C during start-up -> one line.

``StopFlag`` is polled by the runners every control tick; a request makes the
control core decelerate along the smoother's jerk-limited profile, after which
the run ends normally (log rows are on disk as they are written, the summary
and plots are still produced). :func:`handle_signals` installs the handlers
for the duration of a run (main thread only) and restores the previous ones.
A second signal while stopping does *not* cut the deceleration short: it only
prints "stopping, please wait" (the stop itself is bounded: the runners end at
most a few seconds after a terminal request).

Before the run (loading, opening devices, importing the perception libraries)
nothing moves, so Ctrl-C keeps its default meaning and aborts start-up;
:func:`startup_signals` makes SIGTERM do the same, and :func:`was_interrupted`
recognises an interrupt also when a library turned it into another exception
(a C extension whose initialisation is interrupted raises ``ImportError:
initialization failed`` *from* the ``KeyboardInterrupt``), so the command can
print one line instead of a traceback.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

from servo_app.loop.status import EndReason

#: What a second signal prints while the arm decelerates (written straight to fd 2: signal-safe).
PLEASE_WAIT = b"stopping, please wait: the arm is decelerating to rest (jerk-limited)\n"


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


def _say_please_wait() -> None:
    """Tell the operator the stop is under way (unbuffered: safe inside a signal handler)."""
    with contextlib.suppress(OSError):
        os.write(2, PLEASE_WAIT)


@contextlib.contextmanager
def handle_signals(
    flag: StopFlag, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)
) -> Iterator[StopFlag]:
    """Route ``signals`` to ``flag`` while the block runs (no-op outside the main thread).

    The first signal requests the stop; every later one only prints :data:`PLEASE_WAIT`.
    """
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {}

    def handler(signum: int, _frame: object) -> None:
        if flag.requested:
            flag.count += 1
            _say_please_wait()
            return
        flag.request(signal.Signals(signum).name)

    for s in signals:
        previous[s] = signal.signal(s, handler)
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def startup_signals() -> Iterator[None]:
    """While the block runs, SIGTERM interrupts like Ctrl-C (``KeyboardInterrupt``), so the
    ``with`` blocks of start-up (open devices) still close; no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def was_interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is, or was caused by, a ``KeyboardInterrupt`` (its cause/context chain)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
