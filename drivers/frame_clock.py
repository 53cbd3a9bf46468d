"""Time sources and a frame schedule for synthetic / emulated devices.

Two clocks share one small interface (all times in seconds):

* ``SimClock``: deterministic simulated time starting at 0. Nothing moves it
  but the devices themselves: a mock robot ``sleep``s one control period per
  velocity command, a mock camera ``sleep_until``s the capture time of the
  frame it delivers, a mock AGV ``step(dt)`` sleeps ``dt``. Sleeping returns
  at once; it only moves the clock forward.
* ``WallClock``: ``time.monotonic()`` relative to its creation; sleeping
  really sleeps.

``shared_clock(kind, context)`` hands the same clock to every mock backend
built with one ``BackendContext``, so a camera, an arm and an AGV of one run
live on one time line (e.g. 33 robot commands at 1 kHz pass 33 ms of camera
time).

``FrameSchedule`` is the rate model of a free-running camera: frame ``i`` is
captured at clock time ``t_start + i / fps`` and stamped ``t_device = i / fps``.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Literal, Protocol

from pydantic import Field

from drivers.device import BackendContext

ClockKind = Literal["sim", "wall"]
#: The ``clock`` config key of the mock backends (which clock ``shared_clock`` hands them).
ClockParam = Annotated[
    ClockKind, Field(description="'sim': deterministic shared mock clock; 'wall': real time.")
]

# Tolerance (s) for "is this frame due yet": absorbs float round-off in i / fps.
_DUE_EPS = 1e-9


class Clock(Protocol):
    """A time source in seconds."""

    simulated: bool

    def now(self) -> float: ...

    def sleep(self, dt: float) -> None: ...

    def sleep_until(self, t: float) -> None: ...


class SimClock:
    """Deterministic simulated time (s), starting at ``t0``; sleeping only advances it.

    Time is kept in integer nanoseconds, so a million 1 ms steps add up to
    exactly 1000 s (no float drift between devices sharing the clock).
    """

    simulated = True

    def __init__(self, t0: float = 0.0) -> None:
        self._ns = round(float(t0) * 1e9)

    def now(self) -> float:
        return self._ns * 1e-9

    def sleep(self, dt: float) -> None:
        if not dt >= 0.0:
            raise ValueError(f"cannot sleep a negative or NaN duration ({dt} s)")
        self._ns += round(dt * 1e9)

    def sleep_until(self, t: float) -> None:
        """Advance to ``t`` (rounded up to the next ns, so the instant ``t`` has passed)."""
        self._ns = max(self._ns, math.ceil(float(t) * 1e9 - 1e-6))

    def __repr__(self) -> str:
        return f"SimClock(t={self.now():.9f})"


class WallClock:
    """Host ``time.monotonic()`` in seconds since this clock was created."""

    simulated = False

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, dt: float) -> None:
        if not dt >= 0.0:
            raise ValueError(f"cannot sleep a negative or NaN duration ({dt} s)")
        time.sleep(dt)

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)


def shared_clock(kind: ClockKind, context: BackendContext) -> Clock:
    """The clock of ``kind`` shared by all mock devices of ``context``."""
    if kind == "sim":
        return context.shared("mock.clock.sim", SimClock)
    if kind == "wall":
        return context.shared("mock.clock.wall", WallClock)
    raise ValueError(f"unknown clock kind '{kind}'; expected 'sim' or 'wall'")


class FrameSchedule:
    """Capture times of a free-running camera at ``fps`` frames/s from ``t_start``.

    Frame ``i`` is captured at ``t_start + i / fps`` (clock time) and carries
    the device timestamp ``i / fps``.
    """

    def __init__(self, fps: float, t_start: float = 0.0) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a finite number > 0, got {fps}")
        self.fps = float(fps)
        self.t_start = float(t_start)

    @property
    def period(self) -> float:
        return 1.0 / self.fps

    def capture_time(self, index: int) -> float:
        """Clock time (s) at which frame ``index`` is captured."""
        return self.t_start + index / self.fps

    def t_device(self, index: int) -> float:
        """Device timestamp (s) of frame ``index``."""
        return index / self.fps

    def newest_captured(self, now: float) -> int:
        """Index of the newest frame captured at clock time ``now`` (-1 before the first)."""
        return max(-1, math.floor((now - self.t_start) * self.fps + _DUE_EPS * self.fps))
