"""AGV serial protocol v2: CRC, encoding, parsing and the never-crash stream decoder."""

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
times = st.floats(min_value=0.0, max_value=1e5)


def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit (the reference the table-driven one must match)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _body(sentence: bytes) -> bytes:
    return sentence[1 : sentence.rindex(b"*")]


def test_crc_is_crc16_ccitt_false():
    assert proto.crc16(b"123456789") == 0x29B1  # the published check value of CRC-16/CCITT-FALSE
    assert proto.crc16(b"") == 0xFFFF
    for body in (b"CMD,5,0.0500,0.0000", b"ODO,1,2.000,0.1,0.2,0.3,0.4,0.5", bytes(range(32, 127))):
        assert proto.crc16(body) == _crc16_bitwise(body)


def test_xor_checksum_still_matches_published_nmea_examples():
    # Kept to recognise a v1 peer; sentences quoted with their checksums in NMEA 0183 references.
    assert proto.xor_checksum(b"GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,") == 0x76
    assert proto.xor_checksum(b"GPGLL,5300.97914,N,00259.98174,E,125926,A") == 0x28


def test_same_bit_double_flip_is_rejected_now():
    """v1's XOR accepted '$CMD,5,0.0500,...' with '0'->'1' and '5'->'4' as v = 0.1400 m/s."""
    good = encode(proto.Command(5, 0.05, 0.0))
    assert good.startswith(b"$CMD,5,0.0500,0.0000*")
    bad = good.replace(b"0.0500", b"0.1400")
    assert proto.xor_checksum(_body(bad)) == proto.xor_checksum(_body(good))  # the flips cancel in XOR
    with pytest.raises(FrameError) as info:
        decode_sentence(bad)
    assert info.value.kind == "checksum"
    dec = SentenceDecoder(accept=proto.HOST_TO_AGV)
    assert [type(i) for i in dec.feed(bad + good)] == [FrameError, proto.Command]
    assert dec.stats.errors["checksum"] == 1


def test_same_bit_double_flip_in_odometry_is_rejected_now():
    good = encode(proto.Odometry(1.0, 0.05, 0.0, 0.0, 0.2, 0.0, seq=3))
    bad = good.replace(b"0.0500", b"0.1400")
    assert bad != good and proto.xor_checksum(_body(bad)) == proto.xor_checksum(_body(good))
    with pytest.raises(FrameError, match="checksum"):
        decode_sentence(bad)


def test_encode_layout():
    ping = encode(proto.Ping(7))
    assert ping == b"$PNG,7*" + f"{proto.crc16(b'PNG,7'):04X}".encode() + b"\r\n"
    line = encode(proto.Command(12, 0.25, -1.5))
    assert line.startswith(b"$CMD,12,0.2500,-1.5000*") and line.endswith(b"\r\n")
    assert encode(proto.Hello(2, 1)).startswith(b"$HEL,2,1*")
    assert encode(proto.Version(2, 1, 0.5, "agv-pi")).startswith(b"$VER,2,1,0.500,agv-pi*")
    assert encode(proto.Ack(9, 1.25)).startswith(b"$ACK,9,1.250*")
    assert encode(proto.Status(2.0, 24.5, 0.5, 0x0003)).startswith(b"$STA,2.000,24.50,0.500,0003*")
    assert encode(proto.Status(2.0, None, None, 0)).startswith(b"$STA,2.000,,,0000*")  # battery not measured
    assert encode(proto.Odometry(1.0, 0.1, 0.2, 0.3, 0.4, 0.5, seq=77)).startswith(
        b"$ODO,77,1.000,0.1000,0.2000,0.30000,0.4000,0.5000*"
    )
    assert b"-0.0000" not in encode(proto.Command(1, -0.00001, 0.0))


@given(seq=seqs, v=finite, w=finite)
def test_command_round_trip(seq, v, w):
    msg = decode_sentence(encode(proto.Command(seq, v, w)))
    assert isinstance(msg, proto.Command)
    assert msg.seq == seq
    assert msg.v == pytest.approx(v, abs=5e-5) and msg.omega == pytest.approx(w, abs=5e-5)


@given(seq=seqs, t=times, x=finite, y=finite, th=st.floats(-math.pi, math.pi), v=finite, w=finite)
def test_odometry_round_trip(seq, t, x, y, th, v, w):
    msg = decode_sentence(encode(proto.Odometry(t, x, y, th, v, w, seq)))
    assert isinstance(msg, proto.Odometry)
    assert msg.seq == seq
    assert (msg.t, msg.x, msg.y, msg.theta, msg.v, msg.omega) == pytest.approx((t, x, y, th, v, w), abs=6e-4)


def test_other_round_trips_and_fault_names():
    assert decode_sentence(encode(proto.Stop(65535))) == proto.Stop(65535)
    assert decode_sentence(encode(proto.Hello(2, 40))) == proto.Hello(2, 40)
    assert decode_sentence(encode(proto.Ack(3, 1.5))) == proto.Ack(3, 1.5)
    assert decode_sentence(encode(proto.Version(2, 3, 0.0, "sim, v*2"))) == proto.Version(
        2, 3, 0.0, "sim_ v_2"
    )
    sta = decode_sentence(encode(proto.Status(1.0, 23.1, 0.42, proto.fault_mask("watchdog", "low_battery"))))
    assert isinstance(sta, proto.Status)
    assert sta.fault_names == ("watchdog", "low_battery")
    assert decode_sentence(encode(proto.Status(1.0, None, None, 0))) == proto.Status(1.0, None, None, 0)
    assert proto.fault_names(0x8000) == ("bit15",)
    err = decode_sentence(encode(proto.AgvError(1, "bad, checksum*$ here")))
    assert err == proto.AgvError(1, "bad_ checksum__ here")  # separators are escaped, never break framing


def test_encode_refuses_non_finite_bad_seq_and_negative_time():
    with pytest.raises(ValueError, match="non-finite"):
        encode(proto.Command(1, float("nan"), 0.0))
    with pytest.raises(ValueError, match="non-finite"):
        encode(proto.Odometry(0.0, float("inf"), 0, 0, 0, 0, 1))
    with pytest.raises(ValueError, match="seq"):
        encode(proto.Ping(70000))
    with pytest.raises(ValueError, match="AGV time"):
        encode(proto.Ack(1, -0.5))


def _v1(body: str) -> bytes:
    b = body.encode()
    return b"$" + b + b"*" + f"{proto.xor_checksum(b):02X}".encode() + b"\r\n"


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (frame("CMD,1,0.1,0.0", bad_checksum=True), "checksum"),
        (b"$CMD,1,0.1,0.0\r\n", "truncated"),
        (b"$CMD,1,0.1*4A3\r\n", "truncated"),
        (b"$CMD,1,0.1,0.0*ZZZZ\r\n", "malformed"),
        (b"$CMD,1,0.1,0.0*2fd5\r\n", "malformed"),  # the right CRC (0x2FD5) in lower case
        (frame(b"CMD,1,0.1,\xe9"), "non_ascii"),
        (frame("CMD,1,nan,0.0"), "bad_value"),
        (frame("CMD,1,inf,0.0"), "bad_value"),
        (frame("CMD,1,1e3,0.0"), "bad_value"),
        (frame("CMD,1,1_0,0.0"), "bad_value"),
        (frame("CMD,-1,0.1,0.0"), "bad_value"),
        (frame("CMD,70000,0.1,0.0"), "bad_value"),
        (frame("CMD,1,0.1"), "malformed"),
        (frame("ACK,1,-0.5"), "bad_value"),
        (frame("ODO,1,1.0,0,0,0,0"), "malformed"),  # v1 layout: no seq
        (frame("STA,1.0,24.0,1.5,0000"), "bad_value"),
        (frame("STA,1.0,24.0,0.5,XYZ"), "bad_value"),
        (frame("STA,1.0,24.0,0.5,00ff"), "bad_value"),
        (frame("XYZ,1"), "unknown_sentence"),
        (_v1("CMD,1,0.1,0.0"), "version"),
        (b"$" + b"1" * 120 + b"\n", "overlong"),
    ],
)
def test_decode_rejects(line, kind):
    assert proto.crc16(b"CMD,1,0.1,0.0") == 0x2FD5
    with pytest.raises(FrameError) as info:
        decode_sentence(line)
    assert info.value.kind == kind
    assert isinstance(info.value, proto.ProtocolError)


def test_v1_sentence_names_both_versions():
    with pytest.raises(FrameError, match=r"v1.*v2"):
        decode_sentence(_v1("ODO,1.000,0.0,0.0,0.0,0.0,0.0"))


def _stream(*msgs):
    return b"".join(encode(m) for m in msgs)


def test_decoder_counts_every_error_kind_and_resyncs():
    good = [
        proto.Odometry(1.0, 0.1, 0.2, 0.3, 0.4, 0.5, 1),
        proto.Ack(9, 1.0),
        proto.Status(1.0, 24.0, 0.8, 0),
    ]
    data = (
        b"\x00\xffnoise"  # noise before the first sentence
        + encode(good[0])
        + b"$ODO,1,1.0,2"  # truncated by the next '$'
        + encode(good[1])
        + frame("ACK,1,1.0", bad_checksum=True)
        + b"$"
        + b"A" * 200
        + b"\n"  # overlong
        + frame(b"STA,1.0,\x80,1,0000")  # non-ASCII
        + frame("ODO,2,1.0,nan,0,0,0,0")  # NaN with a valid CRC
        + frame("FOO,1")  # unknown
        + encode(proto.Command(1, 0.1, 0.0))  # valid but wrong direction for a host
        + _v1("ACK,3")  # a v1 peer
        + encode(good[2])
    )
    dec = SentenceDecoder(accept=proto.AGV_TO_HOST)
    items = dec.feed(data)
    msgs = [i for i in items if not isinstance(i, FrameError)]
    assert msgs == good
    e = dec.stats.errors
    assert (e["noise"], e["truncated"], e["checksum"], e["overlong"]) == (1, 1, 1, 1)
    assert (e["non_ascii"], e["bad_value"], e["unknown_sentence"], e["version"]) == (1, 1, 2, 1)
    assert dec.stats.noise_bytes == 7
    assert dec.stats.valid == 3
    assert dec.stats.total_errors == sum(isinstance(i, FrameError) for i in items)
    assert dec.stats.last_error.startswith("version")


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=500), max_size=12))
def test_decoder_is_independent_of_read_boundaries(cuts):
    msgs = [proto.Odometry(i * 0.02, 0.01 * i, -0.02 * i, 0.001 * i, 0.2, -0.1, i) for i in range(6)]
    data = _stream(*msgs)
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    dec = SentenceDecoder()
    got = []
    for a, b in itertools.pairwise(bounds):
        got += dec.feed(data[a:b])
    assert got == msgs
    assert dec.stats.total_errors == 0


def test_flush_reports_partial_sentence():
    dec = SentenceDecoder()
    assert dec.feed(b"$ODO,1,2") == []
    (err,) = dec.flush()
    assert err.kind == "truncated"


def test_every_rejection_reason_has_an_err_code():
    assert {proto.err_code(k) for k in proto.ERROR_KINDS} <= set(proto.ERR_CODES)
    assert proto.err_code("checksum") == 1 and proto.err_code("version") == 6
    assert proto.err_code("seq_repeated") == proto.err_code("seq_out_of_order") == 8
