"""The AGV's health during a run: its ``status()`` read at a fixed rate, link loss and faults -> holds.

The AGV carries the target. When its link is lost the host no longer knows
(or controls) how the block moves, and an AGV fault (e-stop, motor, watchdog
stop) means the target may do anything; either way the arm must not keep
servoing on a prediction. :class:`AgvWatch` reads ``AGV.status()`` (the only
AGV call it makes) every ``period_s`` of the run clock, outside the 1 kHz
thread (the lockstep driver, or the real-time runner's supervision loop), and
posts to the control core:

* ``Hold.AGV_LINK`` while ``status.link_ok`` is false, or ``status()`` raises;
* ``Hold.AGV_FAULT`` while ``status.faults`` holds a fault that is not in
  :data:`ADVISORY_FAULTS` (nor a link fault, which the link hold covers);
* advisory faults (a low battery...) become one note each, no hold.

A hold is the core's usual jerk-limited stop; when the cause clears the hold
is released and the arm resumes under the core's resume rule (no other hold
left, no terminal stop). Every hold and release is a run-log event;
:meth:`AgvWatch.summary` goes into the run summary (``agv_status``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.agv import AGV
from drivers.types import AGVStatus
from servo_app.loop.control_thread import ControlCore
from servo_app.loop.status import EventKind, Hold

#: Faults that are reported but do not stop the arm: they do not change how the target moves.
ADVISORY_FAULTS: frozenset[str] = frozenset({"battery_low", "low_battery", "command_clamped", "rx_errors"})

#: Faults that only restate a lost link (``link_ok`` is false with them): the link hold covers them.
LINK_FAULTS: frozenset[str] = frozenset({"link_lost", "link_timeout", "disconnected"})

#: Default period of the status reads (s): faster than the serial AGV's heartbeat (0.1 s).
DEFAULT_PERIOD_S = 0.05


@dataclass(frozen=True)
class AgvVerdict:
    """What one status read means for the arm.

    Attributes:
        link_ok: the link is up and the status could be read.
        link_detail: why not (faults, age of the last message, or the exception), else "".
        faults: faults that hold the arm (sorted).
        advisory: faults that are only reported (sorted).
    """

    link_ok: bool
    link_detail: str
    faults: tuple[str, ...]
    advisory: tuple[str, ...]


def judge(status: AGVStatus) -> AgvVerdict:
    """Split one ``AGVStatus`` into the link state, holding faults and advisory faults."""
    names = set(status.faults)
    holding = tuple(sorted(names - ADVISORY_FAULTS - LINK_FAULTS))
    advisory = tuple(sorted(names & ADVISORY_FAULTS))
    detail = ""
    if not status.link_ok:
        age = "" if status.last_rx_age is None else f", last message {status.last_rx_age:.2f} s ago"
        detail = f"AGV link lost (faults {', '.join(sorted(names)) or 'none'}{age})"
    return AgvVerdict(bool(status.link_ok), detail, holding, advisory)


class AgvWatch:
    """Reads the AGV's status every ``period_s`` (run clock, s) and posts holds to the core.

    Args:
        agv: the open AGV (only its public ``status()`` is used).
        core: the control core the holds are posted to (thread-safe posts).
        period_s: time between status reads (s).
    """

    def __init__(self, agv: AGV, core: ControlCore, period_s: float = DEFAULT_PERIOD_S) -> None:
        if not period_s > 0:
            raise ValueError(f"AGV status period must be > 0 s, got {period_s}")
        self.agv = agv
        self.core = core
        self.period_s = float(period_s)
        self.reads = 0
        self.link_losses = 0
        self.fault_holds = 0
        self.faults_seen: set[str] = set()
        self.last: AgvVerdict | None = None
        self._next_t: float | None = None
        self._link_held = False
        self._fault_held: tuple[str, ...] = ()
        self._advisory_noted: set[str] = set()

    def poll(self, t: float) -> None:
        """Read the status if ``period_s`` has passed since the last read (``t`` on the run clock, s)."""
        if self._next_t is not None and t < self._next_t - 1e-9:
            return
        self._next_t = t + self.period_s
        self.reads += 1
        verdict = self._read()
        self.last = verdict
        self._link(verdict)
        self._faults(verdict)
        self._advisory(verdict)

    def _read(self) -> AgvVerdict:
        try:
            return judge(self.agv.status())
        except Exception as exc:  # a status that cannot be read is a lost link
            return AgvVerdict(False, f"AGV status unreadable: {type(exc).__name__}: {exc}", (), ())

    def _link(self, v: AgvVerdict) -> None:
        if not v.link_ok and not self._link_held:
            self._link_held = True
            self.link_losses += 1
            self.core.post_hold(Hold.AGV_LINK, v.link_detail)
        elif v.link_ok and self._link_held:
            self._link_held = False
            self.core.post_event(EventKind.NOTE, "AGV link back")
            self.core.post_clear(Hold.AGV_LINK)

    def _faults(self, v: AgvVerdict) -> None:
        self.faults_seen.update(v.faults)
        if not v.link_ok:
            return  # a lost link reports stale faults; the link hold is in effect
        if v.faults and not self._fault_held:
            self.fault_holds += 1
            self.core.post_hold(Hold.AGV_FAULT, f"AGV fault: {', '.join(v.faults)}")
        elif v.faults and v.faults != self._fault_held:
            self.core.post_event(EventKind.NOTE, f"AGV faults now: {', '.join(v.faults)}")
        elif not v.faults and self._fault_held:
            self.core.post_event(EventKind.NOTE, f"AGV fault cleared: {', '.join(self._fault_held)}")
            self.core.post_clear(Hold.AGV_FAULT)
        self._fault_held = v.faults

    def _advisory(self, v: AgvVerdict) -> None:
        for name in v.advisory:
            if name not in self._advisory_noted:
                self._advisory_noted.add(name)
                self.core.post_event(EventKind.NOTE, f"AGV reports {name} (advisory: the arm keeps servoing)")

    def summary(self) -> dict[str, Any]:
        """For the run summary: reads, link losses, fault holds, the holding faults seen, the last verdict."""
        last = self.last
        return {
            "period_s": self.period_s,
            "reads": self.reads,
            "link_losses": self.link_losses,
            "fault_holds": self.fault_holds,
            "faults_seen": sorted(self.faults_seen),
            "last": None
            if last is None
            else {"link_ok": last.link_ok, "faults": list(last.faults), "advisory": list(last.advisory)},
        }
