"""Ordering checks of the AGV protocol: sequence numbers (with the 16-bit wrap) and the AGV clock."""

from __future__ import annotations

from drivers.agv_protocol import SEQ_MODULO
from drivers.agv_sequence import SEQ_WINDOW, AckCheck, ClockCheck, SeqCheck, seq_ahead


def _kind(err):
    return None if err is None else err.kind


def test_seq_check_accepts_forward_steps_and_gaps_across_the_wrap():
    c = SeqCheck("ODO")
    for seq in (65533, 65534, 65535, 0, 1, 5):  # wraps, then a gap of lost sentences
        assert c.check(seq) is None
    assert c.last == 5


def test_seq_check_rejects_repeats_and_steps_back_without_moving():
    c = SeqCheck("ODO")
    assert c.check(10) is None
    assert _kind(c.check(10)) == "seq_repeated"
    assert _kind(c.check(9)) == "seq_out_of_order"
    assert _kind(c.check((10 + SEQ_WINDOW) % SEQ_MODULO)) == "seq_out_of_order"  # half the space away
    assert c.last == 10, "a rejected number never moves the check"
    assert c.check(11) is None
    err = c.check(3)
    assert err is not None and "ODO seq 3" in str(err) and "11" in str(err)


def test_seq_check_reset_sets_the_baseline():
    c = SeqCheck("host")
    c.check(100)
    c.reset(5)  # a new session starting at HEL seq 5
    assert _kind(c.check(5)) == "seq_repeated"
    assert c.check(6) is None
    c.reset()
    assert c.check(2) is None  # no baseline: anything goes first


def test_ack_check_in_order_with_skips_and_nothing_unsent():
    a = AckCheck()
    assert _kind(a.check(1)) == "ack_unsolicited"  # nothing sent yet
    for seq in (1, 2, 3, 4):
        a.sent(seq)
    assert a.outstanding() == 4
    assert a.check(2) is None  # 1 was lost or rejected: skipping is fine
    assert a.skipped(1, 2) and not a.skipped(3, 2)
    assert _kind(a.check(2)) == "seq_repeated"
    assert _kind(a.check(1)) == "seq_out_of_order"
    assert _kind(a.check(9)) == "ack_unsolicited"  # never sent
    assert a.check(4) is None and a.outstanding() == 0


def test_ack_check_across_the_wrap():
    a = AckCheck()
    for seq in (65534, 65535, 0):
        a.sent(seq)
    assert a.check(65535) is None and a.check(0) is None
    assert _kind(a.check(65535)) == "seq_out_of_order"
    assert seq_ahead(0, 65535) == 1


def test_clock_check_rejects_time_going_backwards():
    c = ClockCheck()
    assert c.check(1.0, "ODO") is None
    assert c.check(1.0, "ACK") is None  # equal is fine (ACK and ODO of the same instant)
    err = c.check(0.98, "ODO")
    assert _kind(err) == "time_backwards" and "0.980" in str(err)
    assert c.last == 1.0
    c.reset(0.0)  # a rebooted AGV's clock, after its new handshake
    assert c.check(0.02, "ODO") is None
