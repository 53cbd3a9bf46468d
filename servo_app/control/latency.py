"""Vision latency: how old a pose may get before the arm holds, and how much gain the loop may use.

A pose of the target arrives ``age`` seconds after its frame was captured
(perception time plus transport), and the next one a frame interval later. On a
loaded machine both grow: at 15 Hz and 60 ms of processing a pose is ~130 ms
old just before the next one arrives, so a fixed stale limit of 100 ms holds
the arm between every pair of frames (stop, resume, stop...) and the servo
barely moves. What the servo can safely do depends on the latency actually
measured, so :class:`LatencyGovernor` tracks it and derives

* the **stale limit**: ``max(stale_frame_s, stale_margin x (age + interval))``
  with the 90th percentiles of the recent ages at arrival and intervals between
  arrivals, never above ``max_stale_s`` (older than that always holds);
* the **gain factor**: 1 up to ``nominal_latency_s`` of latency (age at arrival,
  90th percentile), ``nominal_latency_s / latency`` beyond: a loop whose
  information is late must act more slowly (the classic delay margin: the
  phase lost to a delay ``L`` at gain ``λ`` is ``λ L`` rad).

Times in seconds on the run clock. Stateful, pure Python: the 1 kHz core calls
``observe`` once per arriving pose and reads the two properties every tick.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from servo_app.params import Bool, Float, Int, StageParams


class LatencyParams(StageParams):
    """``servo.latency``: adapting the stale limit and the gain to the measured vision latency."""

    adapt: Bool = Field(True, description="adapt the stale limit and the gain to the measured latency")
    nominal_latency_s: Float = Field(
        0.1, gt=0, le=2, description="latencies (pose age at arrival) up to this run at full gain, s"
    )
    max_stale_s: Float = Field(
        1.0, gt=0, le=5, description="a pose older than this always holds the arm, whatever the latency, s"
    )
    stale_margin: Float = Field(
        1.5, ge=1, le=10, description="stale limit = this x (latency + frame interval), 90th percentiles"
    )
    window: Int = Field(30, ge=3, le=10000, description="poses the percentiles are taken over")
    min_gain_factor: Float = Field(
        0.2, gt=0, le=1, description="the gain is never reduced below this fraction"
    )


@dataclass(frozen=True)
class LatencyReport:
    """The governor's state: 90th-percentile latency and interval (s), the limit (s) and the factor."""

    latency_s: float
    interval_s: float
    stale_limit_s: float
    gain_factor: float

    def describe(self) -> str:
        return (
            f"vision latency {1e3 * self.latency_s:.0f} ms, a pose every {1e3 * self.interval_s:.0f} ms: "
            f"gain reduced to {self.gain_factor:.2f}x, stale limit {1e3 * self.stale_limit_s:.0f} ms"
        )


class LatencyGovernor:
    """Measured vision latency -> stale limit and gain factor (see module docstring).

    Args:
        params: ``servo.latency``.
        stale_frame_s: ``servo.safety.stale_frame_s``, the limit at nominal latency (s).
    """

    def __init__(self, params: LatencyParams, stale_frame_s: float) -> None:
        self.params = params
        self.stale_frame_s = float(stale_frame_s)
        self._ages: collections.deque[float] = collections.deque(maxlen=params.window)
        self._intervals: collections.deque[float] = collections.deque(maxlen=params.window)
        self._t_last: float | None = None
        self.stale_limit_s = self.stale_frame_s
        self.gain_factor = 1.0
        self.reduced_once = False  # the first time the gain was reduced (to say so once)

    def observe(self, t_arrival: float, t_frame: float) -> bool:
        """A pose of the frame captured at ``t_frame`` arrived at ``t_arrival`` (s).

        Returns True the first time the gain is reduced (the caller says so once).
        """
        p = self.params
        if self._t_last is not None and t_arrival > self._t_last:
            self._intervals.append(t_arrival - self._t_last)
        self._t_last = t_arrival
        self._ages.append(max(0.0, t_arrival - t_frame))
        if not p.adapt or len(self._ages) < 3:
            return False
        latency = float(np.percentile(self._ages, 90))
        interval = float(np.percentile(self._intervals, 90)) if self._intervals else 0.0
        self.stale_limit_s = min(
            p.max_stale_s, max(self.stale_frame_s, p.stale_margin * (latency + interval))
        )
        self.gain_factor = max(p.min_gain_factor, min(1.0, p.nominal_latency_s / max(latency, 1e-9)))
        if self.gain_factor < 1.0 and not self.reduced_once:
            self.reduced_once = True
            return True
        return False

    def report(self) -> LatencyReport:
        """The current state (percentiles over the recent window; 0 before any pose)."""
        ages, intervals = list(self._ages), list(self._intervals)
        return LatencyReport(
            latency_s=float(np.percentile(ages, 90)) if ages else 0.0,
            interval_s=float(np.percentile(intervals, 90)) if intervals else 0.0,
            stale_limit_s=self.stale_limit_s,
            gain_factor=self.gain_factor,
        )
