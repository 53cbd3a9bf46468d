"""Fuzzing both ends of the AGV serial protocol: >= 10**4 generated inputs per side.

Host side: ``HostLink.receive`` (decoder + session and ordering checks), the
parser of everything the AGV sends. AGV side: ``FirmwareProtocol.receive``,
the parser of everything the host sends (shared by the AGV program and the
simulator). Per side:

* arbitrary bytes (raw, protocol-alphabet text, shuffled protocol tokens):
  never raise, never accepted, never a command or an odometry update;
* valid sentences corrupted in ways CRC-16/CCITT always detects (1-3 flipped
  bits or a burst of up to 16 bits in the body, a changed CRC field, a
  truncation), between two valid sentences: the corrupted one is rejected and
  counted, the valid ones get through and act exactly as without it;
* streams of valid sentences cut at random read boundaries: they round-trip
  exactly (values on the wire's decimal grid) and are all accepted.

Every test counts the examples it ran and checks the count, so the totals
below are what actually ran. ``derandomize`` makes the inputs the same on
every run: a pass is reproducible, and the suite cannot flake on a lucky draw.
"""

from __future__ import annotations

import itertools

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import agv_protocol as proto
from drivers.agv_firmware import FirmwareLimits, FirmwareProtocol
from drivers.agv_host_link import HostLink

GARBAGE_EXAMPLES = 4500
CORRUPTION_EXAMPLES = 4000
ROUND_TRIP_EXAMPLES = 1500
PER_SIDE = GARBAGE_EXAMPLES + CORRUPTION_EXAMPLES + ROUND_TRIP_EXAMPLES
assert PER_SIDE >= 10_000


def fuzz(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# -- values on the wire's decimal grid (so a round trip is exact) ---------------------------------


def grid(decimals: int, bound: float) -> st.SearchStrategy[float]:
    scale = 10**decimals
    return st.integers(-int(bound * scale), int(bound * scale)).map(lambda n: n / scale)


def times() -> st.SearchStrategy[float]:
    return st.integers(0, 10**8).map(lambda n: n / 1000)


seqs = st.integers(0, proto.SEQ_MODULO - 1)
names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789-_.", min_size=0, max_size=20)
texts = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789 -_.:=()", min_size=0, max_size=40)
speeds = grid(4, 999.0)
pose = st.tuples(grid(4, 999.0), grid(4, 999.0), grid(5, 3.2), grid(4, 99.0), grid(4, 99.0))

host_msgs = st.one_of(
    st.builds(proto.Hello, st.integers(0, 999), seqs),
    st.builds(proto.Command, seqs, speeds, speeds),
    st.builds(proto.Stop, seqs),
    st.builds(proto.Ping, seqs),
)
agv_msgs = st.one_of(
    st.builds(proto.Version, st.integers(0, 999), seqs, times(), names),
    st.builds(proto.Ack, seqs, times()),
    st.builds(lambda t, p, s: proto.Odometry(t, *p, s), times(), pose, seqs),
    st.builds(
        proto.Status,
        times(),
        st.one_of(st.none(), grid(2, 99.0)),
        st.one_of(st.none(), st.integers(0, 1000).map(lambda n: n / 1000)),
        st.integers(0, 0xFFFF),
    ),
    st.builds(proto.AgvError, st.integers(0, 999), texts),
)

# -- arbitrary input ----------------------------------------------------------------------------

_TOKENS = [
    b"$", b"*", b",", b"\r\n", b"\n", b".", b"-", b"0", b"1", b"9", b"0.5", b"65535", b"FFFF", b"00",
    b"HEL", b"CMD", b"STP", b"PNG", b"VER", b"ACK", b"ODO", b"STA", b"ERR", b"\x00", b"\xff", b" ",
]  # fmt: skip
garbage = st.one_of(
    st.binary(max_size=200),
    st.text(alphabet="$*,.-+0123456789ABCDEFHLOPNGVRMSTKQ\r\n ", max_size=200).map(str.encode),
    st.lists(st.sampled_from(_TOKENS), max_size=60).map(b"".join),
)

# -- corruptions that CRC-16/CCITT always detects ----------------------------------------------


def _differing(new: bytes, old: bytes) -> bytes:
    """``new``, with its first bit flipped if it equals ``old`` (so it always differs)."""
    return new if new != old else bytes([new[0] ^ 1]) + new[1:]


@st.composite
def corrupted(draw: st.DrawFn, sentence: bytes) -> bytes:
    """``sentence`` with one corruption that no CRC-16/CCITT sentence can survive."""
    star = sentence.rindex(b"*")
    body = range(1, star)
    mode = draw(st.sampled_from(["flips", "burst", "crc", "truncate"]))
    out = bytearray(sentence)
    if mode == "flips":  # 1, 2 or 3 bit errors: all detected (odd weights and any two errors)
        bits = draw(st.lists(st.integers(0, 8 * len(body) - 1), min_size=1, max_size=3, unique=True))
        for bit in bits:
            out[1 + bit // 8] ^= 1 << (bit % 8)
    elif mode == "burst":  # error bits within 16 consecutive bits: all detected
        start = draw(st.sampled_from(body))
        n = draw(st.integers(1, min(2, star - start)))
        out[start : start + n] = _differing(
            draw(st.binary(min_size=n, max_size=n)), sentence[start : start + n]
        )
    elif mode == "crc":  # the body is intact, its CRC field is not
        field = sentence[star + 1 : star + 5]
        out[star + 1 : star + 5] = _differing(draw(st.binary(min_size=4, max_size=4)), field)
    else:  # cut before the end of the line
        out = out[: draw(st.integers(1, len(sentence) - 1))]
    assert bytes(out) != sentence
    return bytes(out)


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


# -- the two ends, ready to receive -------------------------------------------------------------


def _host_in_session() -> HostLink:
    host = HostLink(link_timeout_s=0.5)
    hello = host.hello()
    assert host.receive(proto.encode(proto.Version(proto.PROTOCOL_VERSION, hello.seq, 0.0, "fuzz")), 0.0)
    assert host.session
    return host


def _agv_in_session(seq: int = 100) -> FirmwareProtocol:
    fw = FirmwareProtocol("fuzz", FirmwareLimits(v_max=1000.0, omega_max=1000.0, watchdog_s=0.5))
    fw.receive(proto.encode(proto.Hello(proto.PROTOCOL_VERSION, seq)), 0.0)
    assert fw.session
    return fw


# -- host side ----------------------------------------------------------------------------------


def test_host_parser_survives_arbitrary_bytes():
    runs = []

    @fuzz(GARBAGE_EXAMPLES)
    @given(data=garbage)
    def check(data: bytes) -> None:
        host = _host_in_session()
        valid = host.stats.valid
        assert host.receive(data, 0.1) == []
        assert host.stats.valid == valid and host.odometry is None and host.status is None
        assert host.acks == 0 and host.session and host.link_losses == 0
        assert host.setpoint == (0.0, 0.0)
        assert not any(isinstance(m, proto.Command) for m in host.outgoing(0.1, heartbeat=True))
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= GARBAGE_EXAMPLES


def test_host_parser_rejects_corrupted_sentences():
    runs = []

    @fuzz(CORRUPTION_EXAMPLES)
    @given(msg=agv_msgs, data=st.data())
    def check(msg: proto.Message, data: st.DataObject) -> None:
        host = _host_in_session()
        before = proto.Odometry(1.0, 0.1, 0.2, 0.3, 0.4, 0.5, 10)
        after = proto.Odometry(2.0, 0.6, 0.7, 0.8, 0.9, 1.0, 12)
        bad = data.draw(corrupted(proto.encode(msg)))
        errors = host.stats.total_errors
        got = host.receive(proto.encode(before) + bad + proto.encode(after), 0.1)
        assert got == [before, after]
        assert host.odometry == after and host.status is None and host.acks == 0
        assert host.stats.total_errors > errors, "the corrupted sentence is counted"
        assert host.session and host.version_error is None
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= CORRUPTION_EXAMPLES


def test_host_valid_sentences_round_trip():
    runs = []

    @fuzz(ROUND_TRIP_EXAMPLES)
    @given(
        msgs=st.lists(agv_msgs, min_size=1, max_size=4),
        odo=st.lists(st.tuples(pose, st.integers(1, 50), st.integers(0, 2000)), min_size=1, max_size=4),
        cuts=st.lists(st.integers(0, 2000), max_size=5),
    )
    def check(msgs: list, odo: list, cuts: list[int]) -> None:
        # the parser: every field back exactly, whatever the read boundaries
        dec = proto.SentenceDecoder(accept=proto.AGV_TO_HOST)
        items = [i for chunk in _split(b"".join(map(proto.encode, msgs)), cuts) for i in dec.feed(chunk)]
        assert items == msgs
        # the host: an ordered $ODO stream is accepted whole
        host = _host_in_session()
        seq, t, stream = 0, 0.0, []
        for p, dseq, dt_ms in odo:
            seq, t = (seq + dseq) % proto.SEQ_MODULO, t + dt_ms / 1000
            stream.append(proto.Odometry(round(t, 3), *p, seq))
        got = [
            m for chunk in _split(b"".join(map(proto.encode, stream)), cuts) for m in host.receive(chunk, 0.1)
        ]
        assert got == stream and host.odometry == stream[-1] and host.stats.total_errors == 0
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= ROUND_TRIP_EXAMPLES


# -- AGV side -----------------------------------------------------------------------------------


def test_agv_parser_survives_arbitrary_bytes():
    runs = []

    @fuzz(GARBAGE_EXAMPLES)
    @given(data=garbage)
    def check(data: bytes) -> None:
        fw = _agv_in_session()
        replies = fw.receive(data, 0.1)
        assert all(isinstance(r, proto.AgvError) for r in replies), replies
        assert fw.setpoint == (0.0, 0.0) and fw.commands == 0 and fw.acks == 0
        assert fw.session
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= GARBAGE_EXAMPLES


def test_agv_parser_rejects_corrupted_sentences():
    runs = []

    @fuzz(CORRUPTION_EXAMPLES)
    @given(msg=host_msgs, data=st.data())
    def check(msg: proto.Message, data: st.DataObject) -> None:
        fw = _agv_in_session(seq=100)
        bad = data.draw(corrupted(proto.encode(msg)))
        v, w = 0.25, -0.125
        stream = proto.encode(proto.Command(101, 0.5, -0.5)) + bad + proto.encode(proto.Command(103, v, w))
        errors = fw.stats.total_errors
        replies = fw.receive(stream, 0.1)
        acks = [r for r in replies if isinstance(r, proto.Ack)]
        assert acks == [proto.Ack(101, 0.1), proto.Ack(103, 0.1)]
        assert all(isinstance(r, (proto.Ack, proto.AgvError)) for r in replies)
        assert fw.commands == 2 and fw.setpoint == (v, w), "only the valid commands acted"
        assert fw.stats.total_errors > errors, "the corrupted sentence is counted"
        assert fw.session
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= CORRUPTION_EXAMPLES


@st.composite
def host_streams(draw: st.DrawFn) -> list[proto.Message]:
    """A session's host sentences: HEL, then CMD/STP/PNG with increasing seqs (gaps allowed)."""
    seq = draw(seqs)
    out: list[proto.Message] = [proto.Hello(proto.PROTOCOL_VERSION, seq)]
    for _ in range(draw(st.integers(1, 5))):
        seq = (seq + draw(st.integers(1, 30))) % proto.SEQ_MODULO
        kind = draw(st.sampled_from([proto.Command, proto.Stop, proto.Ping]))
        out.append(
            proto.Command(seq, draw(grid(4, 9.0)), draw(grid(4, 9.0))) if kind is proto.Command else kind(seq)
        )
    return out


def test_agv_valid_sentences_round_trip():
    runs = []

    @fuzz(ROUND_TRIP_EXAMPLES)
    @given(
        msgs=st.lists(host_msgs, min_size=1, max_size=4),
        session=host_streams(),
        cuts=st.lists(st.integers(0, 2000), max_size=5),
    )
    def check(msgs: list, session: list, cuts: list[int]) -> None:
        dec = proto.SentenceDecoder(accept=proto.HOST_TO_AGV)
        items = [i for chunk in _split(b"".join(map(proto.encode, msgs)), cuts) for i in dec.feed(chunk)]
        assert items == msgs
        fw = FirmwareProtocol("fuzz", FirmwareLimits(v_max=1000.0, omega_max=1000.0))
        replies = [
            r for chunk in _split(b"".join(map(proto.encode, session)), cuts) for r in fw.receive(chunk, 1.0)
        ]
        assert replies[0] == proto.Version(proto.PROTOCOL_VERSION, session[0].seq, 1.0, "fuzz")
        assert replies[1:] == [proto.Ack(m.seq, 1.0) for m in session[1:]]
        setpoint = (0.0, 0.0)
        for m in session[1:]:
            if isinstance(m, proto.Command):
                setpoint = (m.v, m.omega)
            elif isinstance(m, proto.Stop):
                setpoint = (0.0, 0.0)
        assert fw.setpoint == setpoint and fw.stats.total_errors == 0
        runs.append(1)  # a completed example (hypothesis also discards some it generated)

    check()
    assert len(runs) >= ROUND_TRIP_EXAMPLES
