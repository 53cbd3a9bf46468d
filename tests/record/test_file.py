"""The MCAP file itself: round trip of frames, the mcap library's own view of it, damage and crashes.

Recordings here come from the mock camera (``tests.fakes.recordings``): no simulator, a few ms each.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.types import Frame
from servo_app.record import format as fmt
from servo_app.record.reader import (
    NotARecording,
    Recording,
    RecordingDamaged,
    iter_bundles,
    read_head,
    read_recording,
)
from servo_app.record.writer import RecordingWriter, RecordOptions, depth_to_mm
from tests.fakes.recordings import write_mock_recording


def read_counting_warnings(path: Path) -> tuple[Recording, list[warnings.WarningMessage]]:
    """``read_recording(path)`` and every ``RecordingDamaged`` warning it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingDamaged)
        rec = read_recording(path)
    return rec, [w for w in caught if issubclass(w.category, RecordingDamaged)]


def assert_same_frame(a: Frame, b: Frame, *, exact_color: bool) -> None:
    """``b`` is ``a`` after a round trip: depth within 0.5 mm (NaN where it was), same metadata."""
    assert (a.index, a.t_host, a.t_device) == (b.index, b.t_host, b.t_device)
    assert a.intrinsics == b.intrinsics
    assert a.color.shape == b.color.shape and b.color.dtype == np.uint8
    if exact_color:
        assert np.array_equal(a.color, b.color)
    if a.depth is None:
        assert b.depth is None
        return
    assert b.depth is not None and b.depth.dtype == np.float32
    assert np.array_equal(np.isnan(a.depth), np.isnan(b.depth))
    valid = ~np.isnan(a.depth)
    assert np.max(np.abs(a.depth[valid].astype(np.float64) - b.depth[valid])) <= 0.0005 + 1e-7


@pytest.mark.parametrize("depth_encoding", ["raw", "png"])
def test_frames_round_trip_lossless_colour_and_depth_to_half_a_millimetre(tmp_path, depth_encoding):
    path = tmp_path / "r.mcap"
    options = RecordOptions(color_format="png", depth_encoding=depth_encoding)
    originals = write_mock_recording(path, 4, options=options, config_yaml="camera: {backend: mock}\n")
    rec, damage = read_counting_warnings(path)
    assert not damage and rec.complete and rec.damaged is None
    assert len(rec.frames) == 4
    for a, b in zip(originals, rec.frames, strict=True):
        assert_same_frame(a, b, exact_color=True)
    assert rec.config_yaml == "camera: {backend: mock}\n"
    meta = rec.metadata[fmt.METADATA_NAME]
    assert meta["depth_encoding"] == depth_encoding and meta["format_version"] == fmt.FORMAT_VERSION


def test_jpeg_colour_is_close_and_mono_frames_stay_mono(tmp_path):
    originals = write_mock_recording(tmp_path / "c.mcap", 2)  # defaults: jpeg colour
    rec = read_recording(tmp_path / "c.mcap")
    for a, b in zip(originals, rec.frames, strict=True):
        assert_same_frame(a, b, exact_color=False)
        assert np.mean(np.abs(a.color.astype(int) - b.color.astype(int))) < 3.0
    mono = write_mock_recording(tmp_path / "m.mcap", 2, camera={"mono": True, "depth": False})
    back = read_recording(tmp_path / "m.mcap").frames
    assert [f.color.ndim for f in back] == [2, 2] and all(f.depth is None for f in back)
    assert [f.index for f in back] == [f.index for f in mono]


def test_depth_is_stored_in_whole_millimetres_with_zero_for_invalid():
    depth = np.array([[0.4004, 0.40049, np.nan], [np.inf, 0.0, 70.0]], dtype=np.float32)
    assert depth_to_mm(depth).tolist() == [[400, 400, 0], [0, 0, 65535]]


def test_decimation_keeps_every_nth_frame(tmp_path):
    originals = write_mock_recording(tmp_path / "d.mcap", 7, options=RecordOptions(decimate=3))
    kept = read_recording(tmp_path / "d.mcap").frames
    assert [f.index for f in kept] == [originals[i].index for i in (0, 3, 6)]


def test_the_mcap_library_reads_the_file_and_its_summary_is_consistent(tmp_path):
    from mcap.decoder import DecoderFactory as JsonDecoders
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    class JsonDecoderFactory(JsonDecoders):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    path = tmp_path / "v.mcap"
    with RecordingWriter(path, config_yaml="a: 1\n", metadata={"note": "test"}) as w:
        from drivers.mock.camera import MockCamera
        from tests.fakes.recordings import SMALL_VIEW

        with MockCamera(MockCamera.Params(**SMALL_VIEW)) as cam:
            for _ in range(3):
                f = cam.read(1.0)
                w.write_frame(f)
                w.write_pose(fmt.POSE_TRUE_OBJECT, np.eye(4), f.t_host, "base", "object", f.index)
        w.write_event(f.t_host, "done", frames=3)
    _validate_with_the_mcap_library(path)
    with open(path, "rb") as fh:
        decoders = [DecoderFactory(), JsonDecoderFactory()]
        reader = make_reader(fh, validate_crcs=True, decoder_factories=decoders)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        assert stats.schema_count == len(summary.schemas) and stats.channel_count == len(summary.channels)
        assert all(c.schema_id in summary.schemas for c in summary.channels.values())
        names = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert {"foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration"} <= names
        assert "foxglove.FrameTransform" in names
        counts: dict[int, int] = {}
        topics: dict[str, int] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.id] = counts.get(channel.id, 0) + 1
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == fmt.TOPIC_COLOR:
                assert decoded.format == "jpeg" and decoded.frame_id == fmt.CAMERA_FRAME_ID
                assert message.log_time == decoded.timestamp.seconds * 10**9 + decoded.timestamp.nanos
            if channel.topic == fmt.TOPIC_FRAME_INFO:
                assert decoded["index"] == message.sequence and decoded["has_depth"] is True
        assert counts == dict(stats.channel_message_counts)
        assert sum(counts.values()) == stats.message_count
        assert topics[fmt.TOPIC_COLOR] == topics[fmt.TOPIC_DEPTH] == topics[fmt.TOPIC_FRAME_INFO] == 3
        assert topics[fmt.TOPIC_EVENTS] == 1 and stats.attachment_count == 1 and stats.metadata_count == 1
        attachments = list(reader.iter_attachments())
        assert [a.name for a in attachments] == [fmt.CONFIG_ATTACHMENT] and attachments[0].data == b"a: 1\n"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta[fmt.METADATA_NAME]["note"] == "test"
        # the JSON channels carry JSON schemas that describe their bodies
        js = [s for s in summary.schemas.values() if s.encoding == "jsonschema"]
        assert {s.name for s in js} >= {"rgbd_servo.FrameInfo", "rgbd_servo.Event"}
        assert all(json.loads(s.data)["type"] == "object" for s in js)


def _validate_with_the_mcap_library(path: Path) -> None:
    """The mcap library's own checks: every record in order, chunk and data-section CRCs validated."""
    from mcap.records import Chunk, DataEnd, Footer, Header
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as fh:
        records = list(StreamReader(fh, validate_crcs=True).records)  # raises on a bad CRC
    assert isinstance(records[0], Header) and isinstance(records[-1], Footer)
    with open(path, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)  # CRCs are written, so checked
    ends = [r for r in records if isinstance(r, DataEnd)]
    assert len(ends) == 1 and ends[0].data_section_crc != 0


def test_the_mcap_library_rejects_a_flipped_byte_in_a_chunk(tmp_path):
    """The validation above can fail: one byte changed inside a chunk's records is a CRC error."""
    from mcap.stream_reader import CRCValidationError

    path = tmp_path / "f.mcap"
    write_mock_recording(path, 2, options=RecordOptions(chunk_compression="none"))
    data = bytearray(path.read_bytes())
    at = data.index(b"rgbd_servo.FrameInfo")  # a schema name inside the first chunk
    data[at] ^= 0x20
    path.write_bytes(bytes(data))
    with pytest.raises(CRCValidationError):
        _validate_with_the_mcap_library(path)


@pytest.fixture(scope="module")
def eight_frames(tmp_path_factory) -> tuple[Path, list[Frame]]:
    """A closed recording of 8 frames in chunks of about two frames, and the frames as recorded."""
    path = tmp_path_factory.mktemp("cut") / "full.mcap"
    write_mock_recording(path, 8, options=RecordOptions(chunk_size=40_000))
    return path, read_recording(path).frames


@pytest.mark.parametrize("fraction", [0.0, 0.13, 0.31, 0.5, 0.74, 0.97])
def test_a_cut_file_reads_up_to_the_cut_with_exactly_one_warning(tmp_path, eight_frames, fraction):
    full, frames = eight_frames
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: 8 + int(fraction * (len(data) - 8))])  # always the magic at least
    rec, damage = read_counting_warnings(cut)
    assert len(damage) == 1, [str(w.message) for w in damage]
    text = str(damage[0].message)
    assert str(cut) in text and "truncated" in text and rec.damaged == text and not rec.complete
    assert len(rec.frames) < len(frames) or fraction > 0.9
    for a, b in zip(frames, rec.frames, strict=False):  # a prefix of the whole file's frames
        assert_same_frame(a, b, exact_color=True)
    if fraction == 0.5:
        assert 0 < len(rec.frames) < len(frames)


def test_a_flipped_byte_inside_a_chunk_is_damage_too(tmp_path, eight_frames):
    full, frames = eight_frames
    data = bytearray(full.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    rec, damage = read_counting_warnings(bad)
    assert len(damage) == 1 and len(rec.frames) < len(frames)
    for a, b in zip(frames, rec.frames, strict=False):
        assert_same_frame(a, b, exact_color=True)


def test_a_killed_writer_leaves_every_finished_chunk_readable(tmp_path):
    """The writing process dies (SIGKILL: no close, no summary): the chunks already written read back."""
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import os, signal
        from servo_app.record.writer import RecordingWriter, RecordOptions
        from drivers.mock.camera import MockCamera
        from tests.fakes.recordings import SMALL_VIEW
        w = RecordingWriter({str(path)!r}, RecordOptions(chunk_size=20_000, flush_interval_s=0))
        with MockCamera(MockCamera.Params(**SMALL_VIEW)) as cam:
            for _ in range(9):
                w.write_frame(cam.read(1.0))
        print(w.frames_written, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=Path(__file__).parents[2]
    )
    assert proc.returncode == -9, proc.stderr
    assert proc.stdout.strip() == "9"
    rec, damage = read_counting_warnings(path)
    assert len(damage) == 1 and not rec.complete
    assert 3 <= len(rec.frames) < 9  # chunks of about two frames: all but the one being filled
    assert [f.index for f in rec.frames] == list(range(len(rec.frames)))


def test_not_an_mcap_file_and_a_missing_file_are_clear_errors(tmp_path):
    notes = tmp_path / "notes.mcap"
    notes.write_text("hello\n")
    with pytest.raises(NotARecording, match=r"notes\.mcap: not an MCAP file"):
        read_recording(notes)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(NotARecording, match=r"empty\.mcap: empty"):
        read_recording(empty)
    with pytest.raises(FileNotFoundError, match=r"none\.mcap"):
        read_recording(tmp_path / "none.mcap")


def test_copying_messages_keeps_the_bytes_and_bundles_hold_every_message(tmp_path):
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    write_mock_recording(src, 3, config_yaml=yaml.safe_dump({"x": 1}))
    head = read_head(src)
    assert head.attachments[fmt.CONFIG_ATTACHMENT] == b"x: 1\n" and fmt.METADATA_NAME in head.metadata
    bundles = list(iter_bundles(src))
    assert [b.frame.index for b in bundles if b.frame is not None] == [0, 1, 2]
    with RecordingWriter(dst) as w:
        for b in bundles:
            for m in b.messages:
                w.copy_message(m)
    copied = [m for b in iter_bundles(dst) for m in b.messages]
    original = [m for b in bundles for m in b.messages]
    assert [(m.topic, m.log_time, m.sequence, m.data) for m in copied] == [
        (m.topic, m.log_time, m.sequence, m.data) for m in original
    ]
