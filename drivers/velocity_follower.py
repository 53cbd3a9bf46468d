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
    velocity, acceleration and jerk limits *as it will be sent* (after the
    zero substitution below) is sent unchanged (the normal case: the stream
    reaching the robot is exactly what was commanded);
  - **hold**: no new sample this cycle -> a ruckig velocity-interface step
    towards the last commanded velocity (acceleration ramps to zero within the
    jerk limit instead of a jump);
  - **timeout**: no sample for ``timeout_s`` -> ruckig deceleration to zero;
  - **resync**: a sample that cannot be reached within the limits (first
    sample after a timeout, dropped samples, a bad producer) -> ruckig towards
    it until the output is back on the stream, then track again;
  - **stop**: ``request_stop()`` -> the jerk-limited stop of
    ``drivers.ruckig_velocity.Deceleration``; ``finished`` becomes True at
    rest, and the backend then ends the motion.

Zero substitution. Some robots misbehave on an exact zero velocity, so a
backend may ask for ``zero_substitute``: every exactly-zero joint velocity of a
running motion is sent as that value instead (the final sample of a finished
motion stays exactly zero). The substitution is the last transformation
before the wire, and it changes what the robot sees: a joint leaving rest at
full jerk goes ``z, z, v1, v2`` instead of ``0, 0, v1, v2``, and its second
difference grows by ``z / dt**2`` (1 rad/s^3 for ``z`` = 1e-6 rad/s at 1 kHz).
Two rules keep the wire inside the limits anyway:

* tracking is decided on the substituted sample against the samples
  actually sent (:class:`WireCheck`), so a forwarded sample is within the
  limits exactly as the robot receives it;
* ruckig plans within limits that leave room for every later change of the
  sample: ``ddq_max - (|z| + 2 REST_VELOCITY) / dt`` and
  ``dddq_max - (2 |z| + 4 REST_VELOCITY) / dt**2``. Substituting changes a
  velocity only where it is exactly zero, so it moves a first difference by at
  most ``|z|`` and a second difference by at most ``2 |z|``; setting a joint
  that reached rest to exact zero (``drivers.ruckig_velocity.VelocityStep``)
  moves its samples by less than ``REST_VELOCITY`` each. The velocity limit
  needs no room (``|z|`` is far below it).

(Choosing the sign of ``z`` per joint would not be enough on its own: whichever
sign is chosen, some profile — leaving rest or arriving at it at full jerk —
has its second difference pushed outwards.)

Every sample sent therefore satisfies |dq| <= dq_max, |ddq| <= ddq_max and
|dddq| <= dddq_max as finite differences over the cycle (ruckig targets are
clipped to dq_max, since ruckig's velocity interface does not enforce it).
Backends still verify what they send with their own :class:`WireCheck`.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from drivers.ruckig_velocity import REST_VELOCITY, Deceleration, VelocityStep
from drivers.types import RobotLimits

Mode = Literal["track", "hold", "timeout", "resync", "stop"]

#: The three quantities a :class:`WireCheck` checks, in the order of its ratios.
WIRE_QUANTITIES = ("velocity", "acceleration", "jerk")
_UNITS = ("rad/s", "rad/s^2", "rad/s^3")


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


@dataclass(frozen=True)
class WireStats:
    """What a :class:`WireCheck` saw since its last reset (one motion).

    The ratios are the largest ``|value| / limit`` over every sample and joint,
    for the velocity (rad/s), the finite-difference acceleration (rad/s^2) and
    jerk (rad/s^3); a ratio above ``1 + tolerance`` is a violation.
    """

    samples: int
    max_velocity_ratio: float
    max_acceleration_ratio: float
    max_jerk_ratio: float
    violations: int
    first_violation: str | None


class WireCheck:
    """Velocity, acceleration and jerk of the samples actually sent, against the limits.

    Feed it every sample exactly as it goes to the robot (:meth:`send`); it
    keeps the last two and checks the finite differences over the cycle, the
    way libfranka checks a joint-velocity stream. A motion starts at rest
    (:meth:`reset`: the previous sample and its acceleration are zero).

    When the robot reports that cycles were missed (``cycles`` > 1: the sample
    follows the previous one after ``cycles * dt``), the differences are taken
    over the time that really passed: the acceleration over ``cycles * dt``,
    the jerk over the time between the middles of the two intervals.

    Args:
        limits: the limits to hold (rad/s, rad/s^2, rad/s^3).
        dt: robot cycle (s).
        tolerance: relative slack for floating-point noise (a ratio up to
            ``1 + tolerance`` passes).
        joint_names: names used in violation messages (default ``joint 1`` ...).
    """

    def __init__(
        self,
        limits: RobotLimits,
        dt: float = 1e-3,
        tolerance: float = 1e-6,
        joint_names: Sequence[str] | None = None,
    ) -> None:
        self.dt = float(dt)
        self.tolerance = float(tolerance)
        # Plain floats: for 7 joints this is several times faster than numpy, and it runs every cycle.
        #: velocity, acceleration and jerk limits per joint (rad/s, rad/s^2, rad/s^3).
        self._limits = tuple(
            tuple(float(x) for x in lim) for lim in (limits.dq_max, limits.ddq_max, limits.dddq_max)
        )
        self._names = tuple(joint_names) if joint_names else tuple(f"joint {i + 1}" for i in range(limits.n))
        self.reset()

    def reset(self) -> None:
        """Start of a motion: the robot is at rest (previous sample and acceleration zero)."""
        n = len(self._names)
        self._prev = [0.0] * n
        self._prev_a = [0.0] * n
        self._prev_cycles = 1
        self._samples = self._violations = 0
        self._max = [0.0, 0.0, 0.0]
        self._first: str | None = None
        self._candidate: tuple[int, list[float], list[float], list[float]] | None = None

    @property
    def last(self) -> np.ndarray:
        """The last sample sent (rad/s)."""
        return np.array(self._prev)

    def _derive(self, dq: Iterable[float], cycles: int) -> tuple[list[float], list[float], list[float]]:
        """Velocity, acceleration, jerk of ``dq`` sent ``cycles`` cycles after the previous sample."""
        v = [float(x) for x in dq]
        c = self._candidate
        if c is not None and c[0] == cycles and c[1] == v:  # just derived by fits()/ratios()
            return c[1], c[2], c[3]
        if cycles == 1 and self._prev_cycles == 1:  # the regular case, exactly as libfranka computes it
            dt_a = dt_j = self.dt
        else:
            dt_a, dt_j = cycles * self.dt, 0.5 * (cycles + self._prev_cycles) * self.dt
        a = [(x - p) / dt_a for x, p in zip(v, self._prev, strict=True)]
        j = [(x - p) / dt_j for x, p in zip(a, self._prev_a, strict=True)]
        self._candidate = (cycles, v, a, j)
        return v, a, j

    def ratios(self, dq: Iterable[float], cycles: int = 1) -> np.ndarray:
        """Largest ``|value| / limit`` of velocity, acceleration, jerk if ``dq`` (rad/s) were sent next.

        ``cycles``: robot cycles since the previous sample (values below 1 count as 1).
        """
        values = self._derive(dq, max(1, int(cycles)))
        return np.array(
            [
                max(abs(x) / lim for x, lim in zip(xs, lims, strict=True))
                for xs, lims in zip(values, self._limits, strict=True)
            ]
        )

    def fits(self, dq: Iterable[float], cycles: int = 1) -> bool:
        """True if sending ``dq`` (rad/s) next keeps every joint within the limits (with the tolerance)."""
        slack = 1.0 + self.tolerance
        values = self._derive(dq, max(1, int(cycles)))
        return all(
            abs(x) <= lim * slack
            for xs, lims in zip(values, self._limits, strict=True)
            for x, lim in zip(xs, lims, strict=True)
        )

    def record(self, dq: Iterable[float], cycles: int = 1) -> None:
        """Record ``dq`` (rad/s) as sent without checking it (keeps a prediction in step with the wire)."""
        cycles = max(1, int(cycles))
        v, a, _ = self._derive(dq, cycles)
        self._prev, self._prev_a, self._prev_cycles = v, a, cycles
        self._candidate = None
        self._samples += 1

    def send(self, dq: Iterable[float], cycles: int = 1) -> str | None:
        """Record ``dq`` (rad/s) as sent ``cycles`` robot cycles after the previous sample.

        Returns a message naming the joint, quantity, value and limit of the worst
        violation, or ``None`` when every joint is within the limits.
        """
        cycles = max(1, int(cycles))
        values = self._derive(dq, cycles)
        problem = None
        for k, (xs, lims) in enumerate(zip(values, self._limits, strict=True)):
            ratio = [abs(x) / lim for x, lim in zip(xs, lims, strict=True)]
            worst = max(ratio)
            if worst > self._max[k]:
                self._max[k] = worst
            if problem is None and worst > 1.0 + self.tolerance:
                j = ratio.index(worst)
                problem = (
                    f"{self._names[j]} {WIRE_QUANTITIES[k]} {xs[j]:+.6g} {_UNITS[k]} exceeds its limit "
                    f"{lims[j]:.6g} {_UNITS[k]} (x{worst:.6f}) at sample {self._samples}"
                )
        if problem is not None:
            self._violations += 1
            if self._first is None:
                self._first = problem
        self._prev, self._prev_a, self._prev_cycles = values[0], values[1], cycles
        self._candidate = None
        self._samples += 1
        return problem

    def stats(self) -> WireStats:
        return WireStats(
            self._samples,
            self._max[0],
            self._max[1],
            self._max[2],
            self._violations,
            self._first,
        )


class VelocityFollower:
    """Turns an irregular stream of velocity samples into a limit-respecting 1 kHz stream.

    Args:
        limits: joint limits to respect on the wire (rad/s, rad/s^2, rad/s^3).
        dt: robot cycle (s), 1 ms for Franka.
        timeout_s: decelerate to zero when no sample arrived for this long (s).
        max_queue: largest number of buffered samples (latency bound, in cycles).
        tolerance: relative slack on the tracking checks, absorbing floating-point
            noise of producers that sit exactly at a limit.
        zero_substitute: velocity (rad/s) sent instead of an exact zero while the
            motion runs (0: send zeros); see the module doc.

    Raises:
        ValueError: the room the substitution needs is more than 10 % of an
            acceleration or jerk limit (limits this small cannot be followed).
    """

    def __init__(
        self,
        limits: RobotLimits,
        dt: float = 1e-3,
        timeout_s: float = 0.05,
        max_queue: int = 4,
        tolerance: float = 1e-6,
        zero_substitute: float = 0.0,
    ) -> None:
        self.limits = limits
        self.dt = float(dt)
        self.timeout_cycles = max(1, round(timeout_s / dt))
        self.max_queue = int(max_queue)
        self.zero_substitute = float(zero_substitute)
        n = limits.n
        self._dq_max = np.asarray(limits.dq_max, dtype=float)
        z = abs(self.zero_substitute)
        room_a = (z + 2.0 * REST_VELOCITY) / self.dt
        room_j = (2.0 * z + 4.0 * REST_VELOCITY) / self.dt**2
        ddq_max, dddq_max = np.asarray(limits.ddq_max, dtype=float), np.asarray(limits.dddq_max, dtype=float)
        too_small = (room_a > 0.1 * ddq_max) | (room_j > 0.1 * dddq_max) | (z > 0.1 * self._dq_max)
        if np.any(too_small):
            raise ValueError(
                f"zero_substitute {self.zero_substitute} rad/s needs {room_a:.3g} rad/s^2 and "
                f"{room_j:.3g} rad/s^3 of room, more than 10 % of the limits of joint "
                f"{int(np.argmax(too_small)) + 1}"
            )
        #: Limits ruckig plans within (rad/s, rad/s^2, rad/s^3): the substitution's room is kept free.
        self.planning_limits = (self._dq_max.copy(), ddq_max - room_a, dddq_max - room_j)
        # This follower's own output as the robot receives it: decides what may be forwarded unchanged.
        self._wire = WireCheck(limits, self.dt, tolerance)
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self._qlock = threading.Lock()
        self._planner = VelocityStep(*self.planning_limits, self.dt)
        self._zero = np.zeros(n)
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
        """Last planned velocity (rad/s), before the zero substitution."""
        return self._v.copy()

    @property
    def acceleration(self) -> np.ndarray:
        """Finite-difference acceleration of the last planned step (rad/s^2)."""
        return self._a.copy()

    def reset(self, dq0: np.ndarray | None = None) -> None:
        """Start a new motion from velocity ``dq0`` (rad/s, default rest), clearing the queue."""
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
        self._decel: Deceleration | None = None
        self._finished = False
        self._mode: Mode = "track"
        self._cycles = self._tracked = self._held = self._resyncs = self._timeouts = 0
        self._out = self._substituted(self._v)  # the velocity sent (rad/s)
        self._wire.reset()

    def tick(self, n_cycles: int = 1) -> np.ndarray:
        """Advance ``n_cycles`` robot cycles and return the velocity to send (rad/s).

        The result is final: exact zeros are already replaced by ``zero_substitute``
        (and a finished motion returns exact zeros). ``n_cycles = 0`` (libfranka's
        first callback of a motion) sends the current velocity again; it counts
        as one sample on the wire.
        """
        steps = max(0, int(n_cycles))
        for _ in range(steps):
            self._step()
        if steps == 0:
            self._wire.record(self._out)
        return self._out.copy()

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

    def _substituted(self, dq: np.ndarray) -> np.ndarray:
        """``dq`` as sent while the motion runs: exact zeros replaced by ``zero_substitute``."""
        if self.zero_substitute == 0.0:
            return dq.copy()
        return np.where(dq == 0.0, self.zero_substitute, dq)

    def _step(self) -> None:
        self._cycles += 1
        self._advance()
        self._out = self._zero.copy() if self._finished else self._substituted(self._v)
        self._wire.record(self._out)

    def _advance(self) -> None:
        sample = self._pop()
        if self._stop:
            self._mode = "stop"
            if self._finished:
                return
            if self._decel is None:
                self._decel = Deceleration(self._planner, self._v, self._a_inst)
            if not self._decel.done:  # (a motion already exactly at rest is done at once)
                v = self._decel.next()
                self._a = (v - self._v) / self.dt
                self._a_inst = self._a.copy()
                self._v = v
            self._finished = self._decel.done
            return
        if sample is not None:
            prev_sample = self._last_sample
            self._last_sample = sample
            self._since_sample = 0
            if self._wire.fits(self._substituted(sample)):
                self._mode = "track"
                self._tracked += 1
                self._a = (sample - self._v) / self.dt
                self._a_inst = self._a.copy()
                self._v = sample.copy()
                return
            if self._mode != "resync":
                self._resyncs += 1
            self._mode = "resync"
            self._plan_towards(sample, (sample - prev_sample) / self.dt)
            return
        self._since_sample += 1
        if self._since_sample >= self.timeout_cycles:
            if self._mode != "timeout":
                self._timeouts += 1
            self._mode = "timeout"
            self._plan_towards(self._zero, self._zero)
            self._last_sample = self._v.copy()
            return
        self._held += 1
        if self._mode == "track":
            self._mode = "hold"
        self._plan_towards(self._last_sample, self._zero)

    def _plan_towards(self, v_target: np.ndarray, a_target: np.ndarray) -> None:
        v_new, self._a_inst = self._planner.step(self._v, self._a_inst, v_target, a_target)
        self._a = (v_new - self._v) / self.dt
        self._v = v_new
