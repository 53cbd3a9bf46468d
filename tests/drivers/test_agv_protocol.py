"""AGV serial protocol v1: encoding, parsing and the never-crash stream decoder."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import agv_protocol as proto
from drivers.agv_protocol import FrameError, SentenceDecoder, decode_sentence, encode, frame

finite = st.floats(min_value=-999.0, max_value=999.0, allow_nan=False, allow_infinity=False)
seqs = st.integers(min_value=0, max_value=proto.SEQ_MODULO - 1)


def test_checksum_matches_published_nmea_examples():
    # Sentences quoted with their checksums in NMEA 0183 references.
    assert proto.checksum(b"GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,") == 0x76
    assert proto.checksum(b"GPGLL,5300.97914,N,00259.98174,E,125926,A") == 0x28


def test_encode_layout():
    assert encode(proto.Ping(7)) == b"$PNG,7*" + f"{proto.checksum(b'PNG,7'):02X}".encode() + b"\r\n"
    line = encode(proto.Command(12, 0.25, -1.5))
    assert line.startswith(b"$CMD,12,0.2500,-1.5000*") and line.endswith(b"\r\n")
    assert encode(proto.Status(24.5, 0.5, 0x0003)).startswith(b"$STA,24.50,0.500,0003*")
    assert b"-0.0000" not in encode(proto.Command(1, -0.00001, 0.0))


@given(seq=seqs, v=finite, w=finite)
def test_command_round_trip(seq, v, w):
    msg = decode_sentence(encode(proto.Command(seq, v, w)))
    assert isinstance(msg, proto.Command)
    assert msg.seq == seq
    assert msg.v == pytest.approx(v, abs=5e-5) and msg.omega == pytest.approx(w, abs=5e-5)


@given(t=st.floats(0, 1e5), x=finite, y=finite, th=st.floats(-math.pi, math.pi), v=finite, w=finite)
def test_odometry_round_trip(t, x, y, th, v, w):
    msg = decode_sentence(encode(proto.Odometry(t, x, y, th, v, w)))
    assert isinstance(msg, proto.Odometry)
    assert (msg.t, msg.x, msg.y, msg.theta, msg.v, msg.omega) == pytest.approx((t, x, y, th, v, w), abs=6e-4)


def test_other_round_trips_and_fault_names():
    assert decode_sentence(encode(proto.Stop(65535))) == proto.Stop(65535)
    assert decode_sentence(encode(proto.Ack(3))) == proto.Ack(3)
    sta = decode_sentence(encode(proto.Status(23.1, 0.42, proto.fault_mask("watchdog", "low_battery"))))
    assert isinstance(sta, proto.Status)
    assert sta.fault_names == ("watchdog", "low_battery")
    assert proto.fault_names(0x8000) == ("bit15",)
    err = decode_sentence(encode(proto.AgvError(1, "bad, checksum*$ here")))
    assert err == proto.AgvError(1, "bad_ checksum__ here")  # separators are escaped, never break framing


def test_encode_refuses_non_finite_and_bad_seq():
    with pytest.raises(ValueError, match="non-finite"):
        encode(proto.Command(1, float("nan"), 0.0))
    with pytest.raises(ValueError, match="non-finite"):
        encode(proto.Odometry(0.0, float("inf"), 0, 0, 0, 0))
    with pytest.raises(ValueError, match="seq"):
        encode(proto.Ping(70000))


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (frame("CMD,1,0.1,0.0", bad_checksum=True), "checksum"),
        (b"$CMD,1,0.1,0.0\r\n", "truncated"),
        (b"$CMD,1,0.1*4\r\n", "truncated"),
        (b"$CMD,1,0.1,0.0*ZZ\r\n", "malformed"),
        (frame(b"CMD,1,0.1,\xe9"), "non_ascii"),
        (frame("CMD,1,nan,0.0"), "bad_value"),
        (frame("CMD,1,inf,0.0"), "bad_value"),
        (frame("CMD,1,1e3,0.0"), "bad_value"),
        (frame("CMD,1,1_0,0.0"), "bad_value"),
        (frame("CMD,-1,0.1,0.0"), "bad_value"),
        (frame("CMD,70000,0.1,0.0"), "bad_value"),
        (frame("CMD,1,0.1"), "malformed"),
        (frame("STA,24.0,1.5,0000"), "bad_value"),
        (frame("STA,24.0,0.5,XYZ"), "bad_value"),
        (frame("XYZ,1"), "unknown_sentence"),
        (b"$" + b"1" * 120 + b"\n", "overlong"),
    ],
)
def test_decode_rejects(line, kind):
    with pytest.raises(FrameError) as info:
        decode_sentence(line)
    assert info.value.kind == kind
    assert isinstance(info.value, proto.ProtocolError)


def _stream(*msgs):
    return b"".join(encode(m) for m in msgs)


def test_decoder_counts_every_error_kind_and_resyncs():
    good = [proto.Odometry(1.0, 0.1, 0.2, 0.3, 0.4, 0.5), proto.Ack(9), proto.Status(24.0, 0.8, 0)]
    data = (
        b"\x00\xffnoise"  # noise before the first sentence
        + encode(good[0])
        + b"$ODO,1.0,2"  # truncated by the next '$'
        + encode(good[1])
        + frame("ACK,1", bad_checksum=True)
        + b"$"
        + b"A" * 200
        + b"\n"  # overlong
        + frame(b"STA,\x80,1,0")  # non-ASCII
        + frame("ODO,1.0,nan,0,0,0,0")  # NaN with a valid checksum
        + frame("FOO,1")  # unknown
        + encode(proto.Command(1, 0.1, 0.0))  # valid but wrong direction for a host
        + encode(good[2])
    )
    dec = SentenceDecoder(accept=proto.AGV_TO_HOST)
    items = dec.feed(data)
    msgs = [i for i in items if not isinstance(i, FrameError)]
    assert msgs == good
    e = dec.stats.errors
    assert (e["noise"], e["truncated"], e["checksum"], e["overlong"]) == (1, 1, 1, 1)
    assert (e["non_ascii"], e["bad_value"], e["unknown_sentence"]) == (1, 1, 2)
    assert dec.stats.noise_bytes == 7
    assert dec.stats.valid == 3
    assert dec.stats.total_errors == sum(isinstance(i, FrameError) for i in items)
    assert dec.stats.last_error.startswith("unknown_sentence")


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=400), max_size=12))
def test_decoder_is_independent_of_read_boundaries(cuts):
    msgs = [proto.Odometry(i * 0.02, 0.01 * i, -0.02 * i, 0.001 * i, 0.2, -0.1) for i in range(6)]
    data = _stream(*msgs)
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    dec = SentenceDecoder()
    got = []
    for a, b in itertools.pairwise(bounds):
        got += dec.feed(data[a:b])
    assert got == msgs
    assert dec.stats.total_errors == 0


@settings(max_examples=150, deadline=None)
@given(garbage=st.binary(max_size=300), tail=st.binary(max_size=50))
def test_garbage_never_raises_and_a_following_sentence_survives(garbage, tail):
    dec = SentenceDecoder(accept=proto.AGV_TO_HOST)
    ack = proto.Ack(4242)
    items = dec.feed(garbage + b"\n" + encode(ack) + tail)
    items += dec.flush()
    assert ack in items
    for item in items:
        assert isinstance(item, (FrameError, *proto.AGV_TO_HOST))
        if isinstance(item, proto.Odometry):  # anything decoded is finite
            assert all(math.isfinite(getattr(item, f)) for f in ("t", "x", "y", "theta", "v", "omega"))


def test_flush_reports_partial_sentence():
    dec = SentenceDecoder()
    assert dec.feed(b"$ODO,1,2") == []
    (err,) = dec.flush()
    assert err.kind == "truncated"
