"""Declarative, seeded fault injection for cameras, arms and AGVs.

A backend embeds the matching params model as its ``faults:`` config key and
builds the matching injector from it; tests add faults at run time through
the injector's methods (``camera.faults.timeout_at(5)``)::

    faults:                       # camera
      seed: 1
      timeout_frames: [3]         # read() of frame 3 raises FrameTimeout once
      drop_frames: [10, 11]       # frames 10 and 11 are never delivered
      drop_prob: 0.05             # ... plus each other frame with p = 0.05
      zero_depth_frames: [20]     # raw depth 0 (the sensor's "no data") -> NaN in Frame
      nan_depth_frames: [21]      # NaN written into the metric depth directly
      disconnect_after: 100       # the 101st read raises DeviceDisconnected

    faults:                       # robot
      errors: [{name: communication_constraints_violation, at_command: 500}]

    faults:                       # AGV (times in the AGV's clock, s)
      link_loss: [{start: 2.0, end: 3.5}]
      status_faults: [{name: motor_overtemp, start: 5.0}]

Determinism: every random decision is drawn from
``numpy.random.default_rng([seed, fault_code, key])`` where ``key`` is the
frame index, so it depends only on (seed, fault, frame) -- not on call order.
Every fault that fires is appended to the injector's ``events`` log.

Depth faults and the Frame contract: a real depth sensor reports "no data"
as raw value 0, which a backend must turn into NaN. ``zero`` depth faults are
therefore applied to the *raw* depth (``apply_raw_depth``, before the
backend's raw -> metres conversion), ``nan`` faults to the metric depth
(``apply_metric_depth``, after it). Consumers see NaN in both cases; a
backend whose conversion forgets 0 -> NaN is caught by the ``zero`` fault.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

import numpy as np
from pydantic import Field, model_validator

from drivers.device import BackendParams
from drivers.errors import DeviceDisconnected

DepthFault = Literal["nan", "zero"]

# Stable codes that separate the random streams of the different faults.
_CODE = {"timeout": 1, "drop": 2, "nan_depth": 3, "zero_depth": 4, "depth_mask": 5}

FrameIndices = tuple[int, ...]
Probability = float


# -- params ------------------------------------------------------------------
class FaultParams(BackendParams):
    """Base of every ``faults:`` block: the seed of its random decisions."""

    seed: int = Field(0, description="Seed of all random fault decisions (same seed -> same faults).")


class CameraFaultParams(FaultParams):
    """Camera faults, keyed by device frame index (0 = first frame after open)."""

    timeout_frames: FrameIndices = Field(
        (), description="Frame indices whose read raises FrameTimeout (once each)."
    )
    timeout_prob: Probability = Field(0.0, ge=0.0, le=1.0, description="Probability that a frame times out.")
    drop_frames: FrameIndices = Field((), description="Frame indices never delivered (index gaps).")
    drop_prob: Probability = Field(0.0, ge=0.0, le=1.0, description="Probability that a frame is dropped.")
    nan_depth_frames: FrameIndices = Field((), description="Frames whose metric depth is set to NaN.")
    nan_depth_prob: Probability = Field(0.0, ge=0.0, le=1.0, description="Probability of a NaN-depth frame.")
    zero_depth_frames: FrameIndices = Field(
        (), description="Frames whose raw depth is set to 0 (sensor 'no data'; delivered as NaN)."
    )
    zero_depth_prob: Probability = Field(
        0.0, ge=0.0, le=1.0, description="Probability of a zero-depth frame."
    )
    depth_fault_fraction: float = Field(
        1.0,
        gt=0.0,
        le=1.0,
        description="Fraction of pixels a depth fault hits (1 = whole frame, else random).",
    )
    disconnect_after: int | None = Field(
        None, ge=0, description="Frames delivered before every read raises DeviceDisconnected (None = never)."
    )


class RobotErrorEvent(BackendParams):
    """One injected arm error: at the ``at_command``-th command (0-based) or at clock time ``at_time``."""

    name: str = Field(
        "communication_constraints_violation", min_length=1, description="libfranka error name."
    )
    at_command: int | None = Field(
        None, ge=0, description="0-based index (among executed commands) of the command that fails."
    )
    at_time: float | None = Field(
        None, ge=0.0, description="Robot clock time (s) from which the arm is in error."
    )

    @model_validator(mode="after")
    def _one_trigger(self) -> RobotErrorEvent:
        if (self.at_command is None) == (self.at_time is None):
            raise ValueError("a robot error event needs exactly one of 'at_command' or 'at_time'")
        return self


class RobotFaultParams(FaultParams):
    """Arm faults: error states entered at a command count or a time."""

    errors: tuple[RobotErrorEvent, ...] = Field((), description="Errors to inject (each fires once).")


class TimeWindow(BackendParams):
    """Interval ``[start, end)`` in the device clock (s); ``end`` None = forever."""

    start: float = Field(..., ge=0.0, description="Start time (s).")
    end: float | None = Field(None, description="End time (s), > start; None = never ends.")

    @model_validator(mode="after")
    def _ordered(self) -> TimeWindow:
        if self.end is not None and not self.end > self.start:
            raise ValueError(f"window end {self.end} s must be > start {self.start} s")
        return self

    def contains(self, t: float) -> bool:
        return self.start <= t and (self.end is None or t < self.end)


class NamedWindow(TimeWindow):
    """A named fault active during ``[start, end)``."""

    name: str = Field(..., min_length=1, description="Fault name reported in AGVStatus.faults.")


class AGVFaultParams(FaultParams):
    """AGV faults over time windows of the AGV clock."""

    link_loss: tuple[TimeWindow, ...] = Field(
        (), description="Windows during which the radio/serial link is down."
    )
    status_faults: tuple[NamedWindow, ...] = Field((), description="Named faults reported by status().")


# -- injectors ---------------------------------------------------------------
@dataclass(frozen=True)
class FaultEvent:
    """One fault that fired: its kind, where (frame index, command index or time) and details."""

    kind: str
    at: float
    detail: str = ""


_P = TypeVar("_P", bound=FaultParams)


class _Injector(Generic[_P]):
    """Base of the injectors: the params it was built from, their seed, and the ``events`` log."""

    def __init__(self, params: _P) -> None:
        self._p = params
        self.seed = int(params.seed)
        self.events: list[FaultEvent] = []

    def _draw(self, kind: str, key: int) -> float:
        """Uniform [0, 1) depending only on (seed, kind, key)."""
        return float(np.random.default_rng([self.seed, _CODE[kind], int(key)]).random())

    def _log(self, kind: str, at: float, detail: str = "") -> None:
        self.events.append(FaultEvent(kind, at, detail))

    def fired(self, kind: str) -> list[FaultEvent]:
        """Events of one kind, in firing order."""
        return [e for e in self.events if e.kind == kind]


class CameraFaultInjector(_Injector[CameraFaultParams]):
    """Decides per frame index whether it times out, is dropped or gets a depth fault.

    Backend protocol (per frame ``i`` about to be delivered, ``n`` = frames
    delivered so far): ``check_connected(n)`` -> ``is_dropped(i)`` ->
    ``take_timeout(i)`` -> ``depth_faults(i)`` + ``apply_raw_depth`` /
    ``apply_metric_depth``.
    """

    def __init__(self, params: CameraFaultParams | None = None) -> None:
        super().__init__(params if params is not None else CameraFaultParams())
        p = self._p
        self._timeouts = set(p.timeout_frames)
        self._drops = set(p.drop_frames)
        self._depth: dict[DepthFault, set[int]] = {
            "nan": set(p.nan_depth_frames),
            "zero": set(p.zero_depth_frames),
        }
        self._timed_out: set[int] = set()
        self._dropped: set[int] = set()
        self.disconnect_after: int | None = p.disconnect_after
        self._disconnected = False

    # run-time injection (tests)
    def timeout_at(self, *indices: int) -> None:
        """Make the reads of these frames raise FrameTimeout (once each)."""
        self._timeouts.update(int(i) for i in indices)

    def drop_at(self, *indices: int) -> None:
        """Never deliver these frames."""
        self._drops.update(int(i) for i in indices)

    def depth_fault_at(self, kind: DepthFault, *indices: int) -> None:
        """Give these frames a ``"nan"`` or ``"zero"`` depth fault."""
        if kind not in self._depth:
            raise ValueError(f"depth fault kind must be 'nan' or 'zero', got {kind!r}")
        self._depth[kind].update(int(i) for i in indices)

    def disconnect(self) -> None:
        """Disconnect now: every read raises DeviceDisconnected until ``reconnect()``."""
        self._disconnected = True

    def reconnect(self) -> None:
        """Undo ``disconnect()`` and any ``disconnect_after`` limit."""
        self._disconnected = False
        self.disconnect_after = None

    # backend queries
    def check_connected(self, delivered: int) -> None:
        """Raise DeviceDisconnected if the device is (or has just become) disconnected."""
        if (
            not self._disconnected
            and self.disconnect_after is not None
            and delivered >= self.disconnect_after
        ):
            self._disconnected = True
            self._log("disconnect", delivered, f"after {delivered} frames")
        if self._disconnected:
            raise DeviceDisconnected(
                f"mock camera disconnected (fault injection, {delivered} frames delivered)"
            )

    def is_dropped(self, index: int) -> bool:
        """True if frame ``index`` is never delivered (logged once per index)."""
        hit = index in self._drops or (
            self._p.drop_prob > 0 and self._draw("drop", index) < self._p.drop_prob
        )
        if hit and index not in self._dropped:
            self._dropped.add(index)
            self._log("drop", index)
        return hit

    def take_timeout(self, index: int) -> bool:
        """True the first time a timing-out frame is asked for; False afterwards."""
        if index in self._timed_out:
            return False
        hit = index in self._timeouts or (
            self._p.timeout_prob > 0 and self._draw("timeout", index) < self._p.timeout_prob
        )
        if hit:
            self._timed_out.add(index)
            self._log("timeout", index)
        return hit

    def depth_faults(self, index: int) -> frozenset[DepthFault]:
        """Depth faults of frame ``index`` (subset of {"nan", "zero"})."""
        out: set[DepthFault] = set()
        probs: dict[DepthFault, float] = {"nan": self._p.nan_depth_prob, "zero": self._p.zero_depth_prob}
        for kind in ("nan", "zero"):
            if index in self._depth[kind] or (
                probs[kind] > 0 and self._draw(f"{kind}_depth", index) < probs[kind]
            ):
                out.add(kind)
                self._log(f"{kind}_depth", index)
        return frozenset(out)

    def depth_mask(self, index: int, shape: tuple[int, int]) -> np.ndarray | slice:
        """Pixels a depth fault of frame ``index`` hits: everything, or a seeded random subset."""
        frac = self._p.depth_fault_fraction
        if frac >= 1.0:
            return slice(None)
        rng = np.random.default_rng([self.seed, _CODE["depth_mask"], int(index)])
        return rng.random(shape) < frac

    def apply_raw_depth(self, raw: np.ndarray, index: int, faults: frozenset[DepthFault]) -> np.ndarray:
        """Write raw 0 ("no data") where a ``zero`` fault hits (in place; returns ``raw``)."""
        if "zero" in faults:
            raw[self.depth_mask(index, raw.shape)] = 0
        return raw

    def apply_metric_depth(self, depth: np.ndarray, index: int, faults: frozenset[DepthFault]) -> np.ndarray:
        """Write NaN where a ``nan`` fault hits (in place; returns ``depth``)."""
        if "nan" in faults:
            depth[self.depth_mask(index, depth.shape)] = np.nan
        return depth


class RobotFaultInjector(_Injector[RobotFaultParams]):
    """Puts an arm into an error state at a command index or a clock time (each event once)."""

    def __init__(self, params: RobotFaultParams | None = None) -> None:
        super().__init__(params if params is not None else RobotFaultParams())
        self._pending: list[RobotErrorEvent] = list(self._p.errors)

    def inject_error(
        self,
        name: str = "communication_constraints_violation",
        *,
        at_command: int | None = None,
        at_time: float | None = None,
    ) -> None:
        """Schedule an error; with neither trigger it fires on the next check (command or state)."""
        if at_command is None and at_time is None:
            at_time = 0.0
        self._pending.append(RobotErrorEvent(name=name, at_command=at_command, at_time=at_time))

    def due_error(self, command_index: int | None, t: float) -> str | None:
        """Name of an error that fires now, or None.

        ``command_index`` is the 0-based index of the command being executed
        (None when only the state is polled); ``t`` the robot clock time (s).
        """
        for ev in self._pending:
            hit = (ev.at_time is not None and t >= ev.at_time) or (
                ev.at_command is not None and command_index is not None and command_index >= ev.at_command
            )
            if hit:
                self._pending.remove(ev)
                self._log("robot_error", t if command_index is None else command_index, ev.name)
                return ev.name
        return None


class AGVFaultInjector(_Injector[AGVFaultParams]):
    """Link loss and named status faults of an AGV over time windows."""

    def __init__(self, params: AGVFaultParams | None = None) -> None:
        super().__init__(params if params is not None else AGVFaultParams())
        self._link_loss: list[TimeWindow] = list(self._p.link_loss)
        self._status: list[NamedWindow] = list(self._p.status_faults)
        self._was_ok = True

    def lose_link(self, start: float, end: float | None = None) -> None:
        """Link down during ``[start, end)`` (AGV clock, s)."""
        self._link_loss.append(TimeWindow(start=start, end=end))

    def restore_link(self, t: float) -> None:
        """End every link-loss window that is open at time ``t`` (future windows stay)."""
        kept: list[TimeWindow] = []
        for w in self._link_loss:
            if not w.contains(t):
                kept.append(w)
            elif t > w.start:
                kept.append(TimeWindow(start=w.start, end=t))
        self._link_loss = kept

    def add_status_fault(self, name: str, start: float, end: float | None = None) -> None:
        """Report ``name`` in status faults during ``[start, end)``."""
        self._status.append(NamedWindow(name=name, start=start, end=end))

    def link_up(self, t: float) -> bool:
        """Whether the link is up at time ``t`` (pure query, nothing logged)."""
        return not any(w.contains(t) for w in self._link_loss)

    def link_ok(self, t: float) -> bool:
        """Like ``link_up``, and logs each up/down transition it observes."""
        ok = self.link_up(t)
        if ok != self._was_ok:
            self._log("link_restored" if ok else "link_lost", t)
            self._was_ok = ok
        return ok

    def active_faults(self, t: float) -> tuple[str, ...]:
        """Named faults active at ``t`` (sorted, without ``link_lost``)."""
        return tuple(sorted({w.name for w in self._status if w.contains(t)}))
