"""Scheduling of the 1 kHz control thread: hybrid sleep/spin wait, SCHED_FIFO, CPU pinning, GC pauses.

What delays a Python 1 kHz loop on a loaded Linux machine, and what this module does
about it (``rgbd-servo bench servo`` measures each, see its ``jitter`` section):

* the **wake-up** of ``time.sleep``: kernel latency plus the thread's timer slack
  (50 us by default for normal threads) -> :func:`wait_until` sleeps until
  ``spin_s`` before the deadline and busy-waits on ``perf_counter`` for the rest,
  and :func:`configure_current_thread` lowers the thread's timer slack
  (``prctl(PR_SET_TIMERSLACK)``);
* **other runnable tasks** on the same CPU (the perception process, other users)
  -> ``SCHED_FIFO`` for the control thread (opt-in: ``run.realtime_priority``), which
  preempts every normal task on wake-up; optionally pinned to its own CPU
  (``run.control_cpu``) with the perception process kept off it. Both are best effort:
  without the privilege (root, ``CAP_SYS_NICE``, or an ``rtprio`` rlimit) a warning
  is logged once and the loop runs with normal scheduling;
* **garbage collection**: a full collection over the ~130k objects of a loaded
  session (MuJoCo, Open3D, pinocchio...) holds the GIL ~30 ms -> :class:`GcWatch`
  moves the objects that exist at the start of a run out of the collector's reach
  (``gc.freeze``; the young generations still run, and cost microseconds) and times
  every collection during the run.

None of this is used by the lockstep (simulated clock) runner.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

#: prctl(2) options (linux/prctl.h): set / get the calling thread's timer slack (ns).
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

_warned: set[str] = set()


def warn_once(message: str) -> None:
    """Log ``message`` as a warning the first time it occurs in this process."""
    if message not in _warned:
        _warned.add(message)
        log.warning("%s", message)


@dataclass(frozen=True)
class LoopTuning:
    """How the control thread waits for its deadlines and how it is scheduled.

    Attributes:
        spin_s: sleep until this long before each deadline, then busy-wait the rest (s);
            0 = sleep only. The busy-wait holds the GIL and one CPU for at most ``spin_s``
            per period.
        realtime_priority: SCHED_FIFO priority 1..99 requested for the control thread;
            None = normal scheduling (the default: opt-in, best effort).
        cpus: pin the control thread to these CPU ids; None = no pinning (best effort).
        timer_slack_ns: timer slack of the control thread (ns); None = keep the kernel's.
        freeze_gc: move the objects alive at the start of the run out of the garbage
            collector's reach for its duration (``gc.freeze``).
    """

    spin_s: float = 2.5e-4
    realtime_priority: int | None = None
    cpus: tuple[int, ...] | None = None
    timer_slack_ns: int | None = 1000
    freeze_gc: bool = True

    def __post_init__(self) -> None:
        if not (0.0 <= self.spin_s <= 0.1):
            raise ValueError(f"spin_s must be in [0, 0.1] s, got {self.spin_s}")
        if self.realtime_priority is not None and not (1 <= self.realtime_priority <= 99):
            raise ValueError(f"realtime_priority must be 1..99 or None, got {self.realtime_priority}")
        if self.cpus is not None and (not self.cpus or any(c < 0 for c in self.cpus)):
            raise ValueError(f"cpus must be a non-empty set of CPU ids >= 0, got {self.cpus}")
        if self.timer_slack_ns is not None and self.timer_slack_ns < 1:
            raise ValueError(f"timer_slack_ns must be >= 1 or None, got {self.timer_slack_ns}")

    @classmethod
    def plain(cls) -> LoopTuning:
        """Sleep-only wait, normal scheduling, kernel timer slack, no GC freeze (the untuned loop)."""
        return cls(spin_s=0.0, realtime_priority=None, cpus=None, timer_slack_ns=None, freeze_gc=False)

    def as_dict(self) -> dict[str, Any]:
        return {
            "spin_s": self.spin_s,
            "realtime_priority": self.realtime_priority,
            "cpus": None if self.cpus is None else list(self.cpus),
            "timer_slack_ns": self.timer_slack_ns,
            "freeze_gc": self.freeze_gc,
        }


def wait_until(deadline: float, spin_s: float) -> None:
    """Return at the first ``perf_counter()`` reading >= ``deadline`` (s, perf_counter clock).

    Sleeps until ``spin_s`` before the deadline, then busy-waits; ``spin_s = 0``
    sleeps the whole way (and returns when the kernel wakes the thread, i.e. late by
    its wake-up latency and timer slack). Returns at once for a past deadline.
    """
    perf = time.perf_counter
    remaining = deadline - perf()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while perf() < deadline:
        pass


# -- thread scheduling --------------------------------------------------------------------------
@dataclass
class ThreadScheduling:
    """What the control thread actually got (reported in the run summary / bench JSON)."""

    policy: str
    priority: int
    cpus: list[int] | None
    timer_slack_ns: int | None
    requested: dict[str, Any]
    warnings: list[str] = field(default_factory=list)

    @property
    def realtime(self) -> bool:
        """True when SCHED_FIFO (or SCHED_RR) is in effect for the thread."""
        return self.policy in ("SCHED_FIFO", "SCHED_RR")

    def as_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "priority": self.priority,
            "realtime": self.realtime,
            "cpus": self.cpus,
            "timer_slack_ns": self.timer_slack_ns,
            "requested": self.requested,
            "warnings": list(self.warnings),
        }


def _libc() -> Any:
    return ctypes.CDLL(None, use_errno=True)


def set_timer_slack(ns: int) -> None:
    """Set the calling thread's timer slack (Linux ``prctl(PR_SET_TIMERSLACK)``); OSError on failure."""
    if not sys.platform.startswith("linux"):
        raise OSError("timer slack is a Linux feature")
    libc = _libc()
    if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(ns)), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def get_timer_slack() -> int | None:
    """The calling thread's timer slack (ns), None when unknown (not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    value = _libc().prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if value < 0 else int(value)


_POLICY_NAMES = {
    getattr(os, name): name
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    if hasattr(os, name)
}


def current_scheduling(requested: dict[str, Any] | None = None) -> ThreadScheduling:
    """Policy, priority, CPU set and timer slack of the calling thread."""
    policy, priority, cpus = "unknown", 0, None
    if hasattr(os, "sched_getscheduler"):
        raw = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        policy = _POLICY_NAMES.get(raw, str(raw))
        priority = os.sched_getparam(0).sched_priority
    if hasattr(os, "sched_getaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
    return ThreadScheduling(policy, priority, cpus, get_timer_slack(), dict(requested or {}))


def configure_current_thread(tuning: LoopTuning) -> ThreadScheduling:
    """Apply ``tuning``'s timer slack, CPU pinning and SCHED_FIFO priority to the calling thread.

    On Linux ``pid = 0`` in ``sched_setscheduler``/``sched_setaffinity`` means the calling
    *thread*, so this must run inside the control thread. Best effort: each failure
    (no privilege, unknown CPU, other OS) is logged once as a warning, listed in the
    result, and the thread carries on with what it has. ``SCHED_RESET_ON_FORK`` keeps
    threads or processes started from the control thread at normal priority.
    """
    warnings: list[str] = []
    if tuning.timer_slack_ns is not None:
        try:
            set_timer_slack(tuning.timer_slack_ns)
        except OSError as exc:
            warnings.append(f"control thread: timer slack {tuning.timer_slack_ns} ns not set ({exc})")
    if tuning.cpus is not None:
        try:
            os.sched_setaffinity(0, tuning.cpus)
        except (AttributeError, OSError, ValueError) as exc:
            warnings.append(f"control thread: pinning to CPUs {list(tuning.cpus)} failed ({exc}); not pinned")
    if tuning.realtime_priority is not None:
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(tuning.realtime_priority))
        except PermissionError as exc:
            warnings.append(
                f"control thread: SCHED_FIFO priority {tuning.realtime_priority} not permitted ({exc}); "
                "running with normal scheduling (needs root, CAP_SYS_NICE or an rtprio limit in "
                "/etc/security/limits.conf)"
            )
        except (AttributeError, OSError) as exc:
            warnings.append(
                f"control thread: SCHED_FIFO priority {tuning.realtime_priority} failed ({exc}); "
                "running with normal scheduling"
            )
    for w in warnings:
        warn_once(w)
    state = current_scheduling(tuning.as_dict())
    state.warnings = warnings
    return state


# -- garbage collection ---------------------------------------------------------------------------
class GcWatch:
    """Context manager: optionally ``gc.freeze()`` for the run, and time every collection in it.

    ``freeze=True`` collects once, then moves every tracked object to the permanent
    generation (``gc.freeze``) so that the run's collections only look at objects
    allocated during the run; ``gc.unfreeze()`` on exit. The collector stays enabled
    (cycles made during the run are still freed). :meth:`summary` gives the number of
    collections per generation and the longest pause (ms) -- a pause holds the GIL,
    i.e. it stops the control thread too.
    """

    def __init__(self, freeze: bool = True) -> None:
        self.freeze = freeze
        self.pauses: list[tuple[int, float]] = []  # (generation, seconds)
        self._t0: float | None = None
        self.frozen_objects = 0

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        elif self._t0 is not None:
            self.pauses.append((int(info.get("generation", -1)), time.perf_counter() - self._t0))
            self._t0 = None

    def __enter__(self) -> GcWatch:
        if self.freeze:
            gc.collect()
            gc.freeze()
            self.frozen_objects = gc.get_freeze_count()
        gc.callbacks.append(self._callback)
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(self._callback)
        if self.freeze:
            gc.unfreeze()

    def summary(self) -> dict[str, Any]:
        by_gen = [0, 0, 0]
        worst = [0.0, 0.0, 0.0]
        for g, d in self.pauses:
            if 0 <= g <= 2:
                by_gen[g] += 1
                worst[g] = max(worst[g], d)
        return {
            "freeze": self.freeze,
            "frozen_objects": self.frozen_objects,
            "collections": by_gen,
            "pause_ms_max": [round(1e3 * w, 3) for w in worst],
        }
