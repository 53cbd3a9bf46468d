"""Read an ``rgbd-servo`` MCAP recording back, also a truncated or damaged one.

The file is read sequentially (``mcap.stream_reader.StreamReader`` with CRC
checks), so a file without its summary -- the process was killed -- still
reads. At the first damaged or missing record (cut bytes, a bad chunk CRC, the
end of a file that has no footer) the reader stops, warns once with
:class:`RecordingDamaged` (the byte offset and the messages read) and ends the
iteration normally: everything before the damage is delivered. A file that is
not MCAP at all raises :class:`NotARecording` naming it.

Frames come back as :class:`drivers.types.Frame`: colour RGB uint8 (or mono),
depth float32 metres (16-bit mm counts x 0.001, 0 -> NaN), the recorded
intrinsics (px), index, ``t_host`` and ``t_device`` (s).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.types import DistortionModel, Frame, Intrinsics
from servo_app.record import format as fmt

#: The 8 bytes every MCAP file starts (and ends) with.
MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingDamaged(UserWarning):
    """The recording ends in a damaged or truncated record; what came before was read."""


class NotARecording(ValueError):
    """The file is not an MCAP file (or is empty); the message names it."""


@dataclass(frozen=True)
class Message:
    """One message: where it was, when, and its body decoded; the raw record to copy it verbatim.

    Attributes:
        topic: the channel's topic.
        schema: the schema name (``foxglove.CompressedImage``, ``rgbd_servo.Event``...).
        log_time: MCAP ``log_time`` (ns).
        sequence: MCAP ``sequence`` (the frame index for per-frame messages).
        body: a protobuf message (Foxglove schemas), a ``dict`` (JSON) or the raw bytes (other).
        data: the message's bytes as stored.
        encoding: the channel's message encoding (``protobuf``, ``json``).
        schema_encoding: the schema's encoding (``protobuf``, ``jsonschema``; empty without schema).
        schema_data: the schema's bytes (empty without schema).
    """

    topic: str
    schema: str
    log_time: int
    sequence: int
    body: Any
    data: bytes = b""
    encoding: str = ""
    schema_encoding: str = ""
    schema_data: bytes = b""


@dataclass
class ReadState:
    """What one pass over the file found besides messages (filled while iterating).

    Attributes:
        metadata: metadata records by name.
        attachments: attachment bytes by name.
        damaged: the damage description (also the warning's text), or None.
        complete: the file reached its footer (it was closed properly).
        messages: messages read so far.
    """

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    damaged: str | None = None
    complete: bool = False
    messages: int = 0


def _proto_classes() -> dict[str, Any]:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    classes: tuple[Any, ...] = (CameraCalibration, CompressedImage, FrameTransform, RawImage)
    return {c.DESCRIPTOR.full_name: c for c in classes}


def check_recording(path: str | Path) -> Path:
    """``path`` as a ``Path`` once it is known to be an MCAP file.

    Raises:
        FileNotFoundError: there is no file at ``path``.
        NotARecording: the file is empty or does not start with the MCAP magic.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no recording at {p}")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        what = "empty" if not head else "not an MCAP file (it does not start with the MCAP magic)"
        raise NotARecording(f"{p}: {what}; expected a recording from rgbd-servo record")
    return p


def iter_messages(
    path: str | Path, state: ReadState | None = None, *, warn: bool = True
) -> Generator[Message, None, None]:
    """Every message of the recording at ``path`` in file order, up to any damage.

    Args:
        path: the ``.mcap`` file.
        state: filled with the metadata, attachments, whether the file was complete
            (it reached the footer) and the damage description, if any.
        warn: warn once (:class:`RecordingDamaged`) when the file is damaged or cut.

    Raises:
        FileNotFoundError, NotARecording: see :func:`check_recording` (before the first message).
    """
    from mcap.records import Attachment, Channel, Footer, Metadata, Schema
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader

    p = check_recording(path)
    st = state if state is not None else ReadState()
    classes = _proto_classes()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(p, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # any damage: cut bytes, bad CRC, garbage lengths
                why = str(exc) or ("end of file" if type(exc).__name__ == "EndOfFile" else "")
                st.damaged = (
                    f"{p}: damaged or truncated near byte {f.tell()} after {st.messages} messages "
                    f"({type(exc).__name__}{': ' + why if why else ''}); read up to there"
                )
                if warn:
                    warnings.warn(st.damaged, RecordingDamaged, stacklevel=2)
                return
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                st.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                st.attachments[record.name] = bytes(record.data)
            elif isinstance(record, Footer):
                st.complete = True
            elif isinstance(record, McapMessage):
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                schema = schemas.get(channel.schema_id)
                name = schema.name if schema is not None else ""
                data = bytes(record.data)
                body: Any
                if channel.message_encoding == "json":
                    body = json.loads(data)
                elif name in classes:
                    body = classes[name].FromString(data)
                else:
                    body = data
                st.messages += 1
                yield Message(
                    channel.topic,
                    name,
                    record.log_time,
                    record.sequence,
                    body,
                    data=data,
                    encoding=channel.message_encoding,
                    schema_encoding=schema.encoding if schema is not None else "",
                    schema_data=bytes(schema.data) if schema is not None else b"",
                )


def read_head(path: str | Path) -> ReadState:
    """The metadata and attachments written before the first message (no damage warning).

    ``rgbd-servo record`` writes its metadata and the configuration there, so this is
    cheap however long the file is.

    Raises:
        FileNotFoundError, NotARecording: see :func:`check_recording`.
    """
    state = ReadState()
    messages = iter_messages(path, state, warn=False)
    try:
        next(messages, None)
    finally:
        messages.close()
    return state


def decode_color(msg: Any) -> np.ndarray:
    """A ``foxglove.CompressedImage`` of colour -> RGB (or grey) uint8."""
    import cv2

    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"undecodable {msg.format} colour image")
    return np.ascontiguousarray(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def decode_depth(msg: Any) -> np.ndarray:
    """Depth in mm (16-bit PNG ``CompressedImage`` or ``16UC1`` ``RawImage``) -> float32 m, NaN invalid."""
    mm: np.ndarray
    if hasattr(msg, "encoding"):  # RawImage
        if msg.encoding != "16UC1":
            raise ValueError(f"depth encoding {msg.encoding!r} is not 16UC1")
        mm = np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.step // 2)[:, : msg.width]
    else:
        import cv2

        decoded = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if decoded is None or decoded.dtype != np.uint16 or decoded.ndim != 2:
            raise ValueError("depth PNG is not 16-bit single-channel")
        mm = decoded
    depth = mm.astype(np.float32) * np.float32(fmt.DEPTH_UNIT_M)
    depth[mm == 0] = np.nan
    return depth


_MODELS: tuple[DistortionModel, ...] = ("none", "brown_conrady", "inverse_brown_conrady", "plumb_bob")


def intrinsics_of(msg: Any, model: str = "none") -> Intrinsics:
    """A ``foxglove.CameraCalibration`` -> :class:`Intrinsics` (px).

    ``model`` is the distortion model recorded in the frame info (the calibration
    message always says ``plumb_bob``: OpenCV's k1 k2 p1 p2 k3 order).
    """
    if model not in _MODELS:
        raise ValueError(f"unknown distortion model {model!r} (expected one of {', '.join(_MODELS)})")
    K = list(msg.K)
    coeffs = tuple(float(v) for v in msg.D) or (0.0,) * 5
    return Intrinsics(
        fx=K[0],
        fy=K[4],
        cx=K[2],
        cy=K[5],
        width=int(msg.width),
        height=int(msg.height),
        model=next(m for m in _MODELS if m == model),
        coeffs=coeffs,
    )


class FrameAssembler:
    """Builds :class:`Frame` objects from a message stream.

    A frame is complete when its ``/camera/frame_info`` arrives (written last, with
    the colour's ``log_time``), so a frame cut by damage is dropped.
    """

    def __init__(self) -> None:
        self._color: Message | None = None
        self._depth: Message | None = None
        self._calib: Message | None = None

    def feed(self, m: Message) -> Frame | None:
        """Take one message; returns the frame it completes, if any."""
        if m.topic == fmt.TOPIC_COLOR:
            self._color, self._depth = m, None
        elif m.topic == fmt.TOPIC_DEPTH:
            self._depth = m
        elif m.topic == fmt.TOPIC_CALIBRATION:
            self._calib = m
        elif m.topic == fmt.TOPIC_FRAME_INFO:
            color, depth, calib, info = self._color, self._depth, self._calib, m.body
            self._color = self._depth = None
            if color is None or color.log_time != m.log_time or calib is None:
                return None
            d = depth if depth is not None and depth.log_time == m.log_time else None
            return Frame(
                color=decode_color(color.body),
                depth=decode_depth(d.body) if d is not None else None,
                intrinsics=intrinsics_of(calib.body, str(info.get("distortion_model", "none"))),
                index=int(info["index"]),
                t_host=float(info["t_host"]),
                t_device=float(info["t_device"]),
            )
        return None


def iter_frames(
    path: str | Path, state: ReadState | None = None, *, warn: bool = True
) -> Generator[Frame, None, None]:
    """The camera frames of the recording, in order, up to any damage (see :func:`iter_messages`)."""
    assembler = FrameAssembler()
    for m in iter_messages(path, state, warn=warn):
        frame = assembler.feed(m)
        if frame is not None:
            yield frame


@dataclass
class FrameBundle:
    """One camera frame and the messages recorded with it.

    Attributes:
        frame: the frame, or None for the messages before the first frame (and a frame cut by damage).
        log_time: ``log_time`` (ns) of the frame's messages (of the first message without a frame).
        messages: every message from the frame's colour image up to the next frame's, in file order
            (the frame's own images, its joint state, poses and estimates, events in between).
    """

    frame: Frame | None
    log_time: int
    messages: list[Message]

    def at_frame(self, topic: str) -> Message | None:
        """The last message on ``topic`` with the frame's ``log_time`` (None: not recorded for it)."""
        found = None
        for m in self.messages:
            if m.topic == topic and m.log_time == self.log_time:
                found = m
        return found


def iter_bundles(
    path: str | Path, state: ReadState | None = None, *, warn: bool = True
) -> Generator[FrameBundle, None, None]:
    """The recording as :class:`FrameBundle` objects, in file order, up to any damage.

    Every message of the file is in exactly one bundle (copying them in order copies the file's data).
    """
    assembler = FrameAssembler()
    pending: list[Message] = []
    frame: Frame | None = None
    frame_log = 0
    for m in iter_messages(path, state, warn=warn):
        if m.topic == fmt.TOPIC_COLOR and pending:
            yield FrameBundle(frame, frame_log if frame is not None else pending[0].log_time, pending)
            pending, frame = [], None
        pending.append(m)
        done = assembler.feed(m)
        if done is not None:
            frame, frame_log = done, m.log_time
    if pending:
        yield FrameBundle(frame, frame_log if frame is not None else pending[0].log_time, pending)


def T_of(msg: Any) -> np.ndarray:
    """A ``foxglove.FrameTransform`` -> 4x4 ``T_parent_child`` (m)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    r, p = msg.rotation, msg.translation
    T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
    T[:3, 3] = (p.x, p.y, p.z)
    return T


@dataclass
class Recording:
    """Everything in a recording, read into memory (for tests, tools and short files).

    Attributes:
        frames: the camera frames (see :func:`iter_frames`).
        joint_states: the ``/robot/joint_states`` bodies (dicts: t s, position rad, velocity rad/s).
        poses: ``name -> [(sequence, T_parent_child 4x4 m)]`` (``sequence``: the frame index for
            per-frame poses).
        estimates: the ``/perception/estimate`` bodies (``index``, ``found``, ``reason``...).
        joint_commands: the ``/robot/joint_commands`` bodies (batches of the 1 kHz stream).
        events: the ``/events`` bodies.
        config_yaml: the resolved configuration, if recorded.
        metadata: metadata records by name.
        complete: the file was closed properly (summary and footer present).
        damaged: the damage warning's text, or None.
    """

    frames: list[Frame]
    joint_states: list[dict[str, Any]]
    poses: dict[str, list[tuple[int, np.ndarray]]]
    estimates: list[dict[str, Any]]
    joint_commands: list[dict[str, Any]]
    events: list[dict[str, Any]]
    config_yaml: str | None
    metadata: dict[str, dict[str, str]]
    complete: bool
    damaged: str | None


def read_recording(path: str | Path) -> Recording:
    """Read the whole recording at ``path`` (up to any damage, with one :class:`RecordingDamaged` warning).

    Raises:
        FileNotFoundError, NotARecording: see :func:`check_recording`.
    """
    state = ReadState()
    frames: list[Frame] = []
    joints: list[dict[str, Any]] = []
    poses: dict[str, list[tuple[int, np.ndarray]]] = {}
    estimates: list[dict[str, Any]] = []
    commands: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    assembler = FrameAssembler()
    for m in iter_messages(path, state, warn=True):
        if m.topic == fmt.TOPIC_JOINT_STATES:
            joints.append(m.body)
        elif m.topic == fmt.TOPIC_EVENTS:
            events.append(m.body)
        elif m.topic == fmt.TOPIC_ESTIMATE:
            estimates.append(m.body)
        elif m.topic == fmt.TOPIC_JOINT_COMMANDS:
            commands.append(m.body)
        elif m.topic.startswith(fmt.POSE_PREFIX):
            poses.setdefault(m.topic[len(fmt.POSE_PREFIX) :], []).append((m.sequence, T_of(m.body)))
        elif (frame := assembler.feed(m)) is not None:
            frames.append(frame)
    config = state.attachments.get(fmt.CONFIG_ATTACHMENT)
    return Recording(
        frames=frames,
        joint_states=joints,
        poses=poses,
        estimates=estimates,
        joint_commands=commands,
        events=events,
        config_yaml=config.decode() if config is not None else None,
        metadata=state.metadata,
        complete=state.complete,
        damaged=state.damaged,
    )
