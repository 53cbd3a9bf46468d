"""Robot-clocked joint-velocity stream follower for 1 kHz arm backends (no I/O).

The servo stack calls ``Robot.command_velocity`` about every millisecond with
samples that are already jerk-limited. The arm's control loop runs on the
robot's clock (libfranka: exactly 1 kHz). The two clocks are independent, so a
backend needs a small buffer between them and a policy for every way the
stream can misbehave. ``VelocityFollower`` is that policy, shared by the Panda
and FR3 backends:

* ``push(dq)`` (caller thread, O(1), never blocks on I/O) appends a sample to a
  bounded FIFO. When more than ``max_queue`` samples pile up, the oldest are
  dropped (counted) so latency stays <= ``max_queue`` ms.
* ``tick(n)`` (control thread, once per robot cycle; ``n`` = cycles elapsed)
  returns the velocity to send:

  - **track**: a queued sample whose step from the previous output respects the
    acceleration and jerk limits is sent unchanged (the normal case: the stream
    reaching the robot is exactly what was commanded);
  - **hold**: no new sample this cycle -> a ruckig velocity-interface step
    towards the last commanded velocity (acceleration ramps to zero within the
    jerk limit instead of a jump);
  - **timeout**: no sample for ``timeout_s`` -> ruckig deceleration to zero;
  - **resync**: a sample that cannot be reached within the limits (first
    sample after a timeout, dropped samples, a bad producer) -> ruckig towards
    it until the output is back on the stream, then track again;
  - **stop**: ``request_stop()`` -> ruckig deceleration to zero; ``finished``
    becomes True once at rest, and the backend then ends the motion.

Every output sample therefore satisfies |dq| <= dq_max, |ddq| <= ddq_max and
|dddq| <= dddq_max as finite differences over the cycle (ruckig targets are
clipped to dq_max, since ruckig's velocity interface does not enforce it).
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass
from typing import Literal

import numpy as np
import ruckig

from drivers.ruckig_velocity import velocity_input
from drivers.types import RobotLimits

Mode = Literal["track", "hold", "timeout", "resync", "stop"]


@dataclass(frozen=True)
class StreamStats:
    """Counters of a ``VelocityFollower`` (robot cycles unless stated)."""

    cycles: int
    pushed: int
    tracked: int
    held: int
    dropped: int
    resyncs: int
    timeouts: int
    queue: int
    mode: str


class VelocityFollower:
    """Turns an irregular stream of velocity samples into a limit-respecting 1 kHz stream.

    Args:
        limits: joint limits to respect (velocity, acceleration, jerk).
        dt: robot cycle (s), 1 ms for Franka.
        timeout_s: decelerate to zero when no sample arrived for this long.
        max_queue: largest number of buffered samples (latency bound, in cycles).
        tolerance: relative slack on the acceleration/jerk checks for tracking,
            absorbing floating-point noise of producers that sit exactly at a limit.
    """

    def __init__(
        self,
        limits: RobotLimits,
        dt: float = 1e-3,
        timeout_s: float = 0.05,
        max_queue: int = 4,
        tolerance: float = 1e-6,
    ) -> None:
        self.limits = limits
        self.dt = float(dt)
        self.timeout_cycles = max(1, round(timeout_s / dt))
        self.max_queue = int(max_queue)
        self._tol = 1.0 + tolerance
        n = limits.n
        self._dq_max = np.asarray(limits.dq_max, dtype=float)
        self._ddq_max = np.asarray(limits.ddq_max, dtype=float)
        self._dddq_max = np.asarray(limits.dddq_max, dtype=float)
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self._qlock = threading.Lock()
        self._otg = ruckig.Ruckig(n, self.dt)
        self._inp = velocity_input(self._dq_max, self._ddq_max, self._dddq_max)
        self._out = ruckig.OutputParameter(n)
        self.reset()

    # -- caller side ----------------------------------------------------------------------------
    def push(self, dq: np.ndarray) -> None:
        """Queue one sample (rad/s). Thread-safe, O(1)."""
        sample = np.array(dq, dtype=float)
        with self._qlock:
            self._queue.append(sample)
            self._pushed += 1
            while len(self._queue) > self.max_queue:
                self._queue.popleft()
                self._dropped += 1

    def request_stop(self) -> None:
        """Decelerate to rest (jerk-limited); ``finished`` turns True when at rest."""
        self._stop = True

    # -- control side ---------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def velocity(self) -> np.ndarray:
        """Last output velocity (rad/s)."""
        return self._v.copy()

    @property
    def acceleration(self) -> np.ndarray:
        """Finite-difference acceleration of the last output step (rad/s^2)."""
        return self._a.copy()

    def reset(self, dq0: np.ndarray | None = None) -> None:
        """Start a new motion from velocity ``dq0`` (default rest), clearing the queue."""
        n = self.limits.n
        with self._qlock:
            self._queue.clear()
            self._pushed = self._dropped = 0
        self._v = np.zeros(n) if dq0 is None else np.array(dq0, dtype=float)
        self._a = np.zeros(n)  # finite-difference acceleration of the last step
        self._a_inst = np.zeros(n)  # instantaneous acceleration at the end of the last step
        self._last_sample = self._v.copy()
        self._since_sample = 0
        self._stop = False
        self._finished = False
        self._mode: Mode = "track"
        self._cycles = self._tracked = self._held = self._resyncs = self._timeouts = 0

    def tick(self, n_cycles: int = 1) -> np.ndarray:
        """Advance ``n_cycles`` robot cycles (0 repeats the last output) and return dq (rad/s)."""
        for _ in range(max(0, int(n_cycles))):
            self._step()
        return self._v.copy()

    def stats(self) -> StreamStats:
        with self._qlock:
            q, pushed, dropped = len(self._queue), self._pushed, self._dropped
        return StreamStats(
            self._cycles,
            pushed,
            self._tracked,
            self._held,
            dropped,
            self._resyncs,
            self._timeouts,
            q,
            self._mode,
        )

    # -- internals ------------------------------------------------------------------------------
    def _pop(self) -> np.ndarray | None:
        with self._qlock:
            return self._queue.popleft() if self._queue else None

    def _reachable(self, sample: np.ndarray) -> bool:
        a = (sample - self._v) / self.dt
        j = (a - self._a) / self.dt
        return bool(
            np.all(np.abs(sample) <= self._dq_max * self._tol)
            and np.all(np.abs(a) <= self._ddq_max * self._tol)
            and np.all(np.abs(j) <= self._dddq_max * self._tol)
        )

    def _step(self) -> None:
        self._cycles += 1
        sample = self._pop()
        if self._stop:
            self._mode = "stop"
            self._ruckig_towards(np.zeros_like(self._v), np.zeros_like(self._v))
            if np.all(np.abs(self._v) < 1e-9) and np.all(np.abs(self._a_inst) < 1e-6):
                self._v[:] = 0.0
                self._finished = True
            return
        if sample is not None:
            prev_sample = self._last_sample
            self._last_sample = sample
            self._since_sample = 0
            if self._reachable(sample):
                if self._mode != "track":
                    self._mode = "track"
                self._tracked += 1
                self._a = (sample - self._v) / self.dt
                self._a_inst = self._a.copy()
                self._v = sample.copy()
                return
            if self._mode != "resync":
                self._resyncs += 1
            self._mode = "resync"
            self._ruckig_towards(sample, (sample - prev_sample) / self.dt)
            return
        self._since_sample += 1
        if self._since_sample >= self.timeout_cycles:
            if self._mode != "timeout":
                self._timeouts += 1
            self._mode = "timeout"
            self._ruckig_towards(np.zeros_like(self._v), np.zeros_like(self._v))
            self._last_sample = self._v.copy()
            return
        self._held += 1
        if self._mode == "track":
            self._mode = "hold"
        self._ruckig_towards(self._last_sample, np.zeros_like(self._v))

    def _ruckig_towards(self, v_target: np.ndarray, a_target: np.ndarray) -> None:
        inp, out = self._inp, self._out
        inp.current_velocity = list(self._v)
        inp.current_acceleration = list(np.clip(self._a_inst, -self._ddq_max, self._ddq_max))
        inp.target_velocity = list(np.clip(v_target, -self._dq_max, self._dq_max))
        inp.target_acceleration = list(np.clip(a_target, -self._ddq_max, self._ddq_max))
        result = self._otg.update(inp, out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            # Infeasible target acceleration: retry aiming at zero acceleration (always feasible).
            inp.target_acceleration = [0.0] * len(self._v)
            result = self._otg.update(inp, out)
            if result not in (ruckig.Result.Working, ruckig.Result.Finished):
                raise RuntimeError(f"ruckig failed ({result}) from v={self._v}, a={self._a}")
        v_new = np.clip(np.asarray(out.new_velocity, dtype=float), -self._dq_max, self._dq_max)
        self._a = (v_new - self._v) / self.dt
        self._a_inst = np.clip(np.asarray(out.new_acceleration, dtype=float), -self._ddq_max, self._ddq_max)
        self._v = v_new
