"""Ordering checks of AGV protocol v2, shared by both ends: sequence numbers and the AGV clock.

No check raises. ``problem(value)`` returns None for an acceptable value, or a
``FrameError`` whose ``kind`` names the reason (``seq_repeated``,
``seq_out_of_order``, ``ack_unsolicited``, ``time_backwards``) for the caller to
count and discard, without changing the check's state; ``accept(value)`` then
moves the state, and ``check`` does both. A sentence checked by two checks is
accepted by both only when neither has a problem with it.

Sequence numbers are 16-bit and wrap: ``b`` is *after* ``a`` when
``(b - a) mod 2**16`` is in ``1 .. SEQ_WINDOW - 1``; gaps (lost sentences) are fine.
"""

from __future__ import annotations

from drivers.agv_protocol import SEQ_MODULO, FrameError

#: Half the sequence space: a number up to this far ahead is "later", anything else "earlier".
SEQ_WINDOW = SEQ_MODULO // 2


def seq_ahead(seq: int, ref: int) -> int:
    """How far ``seq`` is ahead of ``ref`` (0 .. 2**16 - 1, modulo the wrap)."""
    return (seq - ref) % SEQ_MODULO


class SeqCheck:
    """Accepts sequence numbers that move forward; a repeat or a step back is rejected.

    The first number after construction or ``reset()`` (without a value) is
    accepted as the baseline.
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self.last: int | None = None

    def reset(self, seq: int | None = None) -> None:
        """Restart at ``seq`` (the next accepted number must be after it), or with no baseline."""
        self.last = seq

    def problem(self, seq: int) -> FrameError | None:
        """Why ``seq`` is rejected, or None (the state does not change)."""
        if self.last is not None:
            d = seq_ahead(seq, self.last)
            if d == 0:
                return FrameError("seq_repeated", f"{self.what} seq {seq} repeated")
            if d >= SEQ_WINDOW:
                return FrameError(
                    "seq_out_of_order", f"{self.what} seq {seq} is older than the last accepted {self.last}"
                )
        return None

    def accept(self, seq: int) -> None:
        """Take ``seq`` as the latest (after ``problem`` returned None)."""
        self.last = seq

    def check(self, seq: int) -> FrameError | None:
        """``problem``, then ``accept`` if there is none."""
        err = self.problem(seq)
        if err is None:
            self.accept(seq)
        return err


class AckCheck:
    """The host's own sequence numbers: which one the AGV may acknowledge next.

    ``sent(seq)`` records each number the host puts on the wire (increasing).
    ``check(seq)`` accepts an acknowledgement of a number sent and not yet
    passed by an earlier acknowledgement (the AGV acknowledges in order, and may
    skip numbers it rejected or never received).
    """

    def __init__(self) -> None:
        self.last_sent: int | None = None
        self.last_acked: int | None = None  # the baseline: first sent - 1 until the first ack

    def sent(self, seq: int) -> None:
        if self.last_sent is None:
            self.last_acked = (seq - 1) % SEQ_MODULO
        self.last_sent = seq

    def outstanding(self) -> int:
        """How many numbers were sent after the last acknowledged one."""
        if self.last_sent is None or self.last_acked is None:
            return 0
        return seq_ahead(self.last_sent, self.last_acked)

    @staticmethod
    def skipped(seq: int, ack: int) -> bool:
        """Whether an accepted acknowledgement ``ack`` passed ``seq`` without acknowledging it."""
        return 0 < seq_ahead(ack, seq) < SEQ_WINDOW

    def problem(self, seq: int, what: str = "ACK") -> FrameError | None:
        """Why an acknowledgement of ``seq`` is rejected, or None (the state does not change)."""
        if self.last_sent is None or self.last_acked is None:
            return FrameError("ack_unsolicited", f"{what} {seq} before the host sent anything")
        d = seq_ahead(seq, self.last_acked)
        if d == 0:
            return FrameError("seq_repeated", f"{what} {seq} repeated")
        if d > self.outstanding():
            if d >= SEQ_WINDOW:
                return FrameError(
                    "seq_out_of_order", f"{what} {seq} is older than the last acknowledged {self.last_acked}"
                )
            return FrameError("ack_unsolicited", f"{what} {seq} acknowledges a seq the host never sent")
        return None

    def accept(self, seq: int) -> None:
        self.last_acked = seq

    def check(self, seq: int, what: str = "ACK") -> FrameError | None:
        """``problem``, then ``accept`` if there is none."""
        err = self.problem(seq, what)
        if err is None:
            self.accept(seq)
        return err


class ClockCheck:
    """The AGV clock (s) must never go backwards across the AGV's sentences (equal is fine)."""

    def __init__(self) -> None:
        self.last: float | None = None

    def reset(self, t: float | None = None) -> None:
        self.last = t

    def problem(self, t: float, what: str) -> FrameError | None:
        """Why AGV time ``t`` (s) is rejected, or None (the state does not change)."""
        if self.last is not None and t < self.last:
            return FrameError("time_backwards", f"{what} AGV time {t:.3f} s < last {self.last:.3f} s")
        return None

    def accept(self, t: float) -> None:
        self.last = t

    def check(self, t: float, what: str) -> FrameError | None:
        """``problem``, then ``accept`` if there is none."""
        err = self.problem(t, what)
        if err is None:
            self.accept(t)
        return err
