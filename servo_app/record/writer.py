"""``RecordingWriter``: frames, intrinsics, joint states, poses and events into one MCAP file.

Layout and units: :mod:`servo_app.record.format`. Robustness:

* the file is written through to the operating system record by record (no
  Python-side buffer), so whatever reached a finished chunk survives a crash of
  the process; at most the chunk being filled (``chunk_size`` bytes, or
  ``flush_interval_s`` of data) is lost;
* :meth:`RecordingWriter.close` (also on an exception, ``with`` block) writes the
  last chunk and the summary, so a Ctrl-C that reaches it leaves a complete file;
* a file cut anywhere still reads up to the damage
  (:func:`servo_app.record.reader.read_recording`, one warning).

``mcap``, ``mcap-protobuf-support`` and ``foxglove-schemas-protobuf`` are
imported when a writer is created, not when this module is imported.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers.types import Frame, Intrinsics, RobotState
from servo_app.record import format as fmt

ColorFormat = Literal["jpeg", "png"]
DepthEncoding = Literal["png", "raw"]
ChunkCompression = Literal["zstd", "lz4", "none"]


@dataclass(frozen=True)
class RecordOptions:
    """How a recording is encoded and bounded in size.

    Attributes:
        decimate: keep every ``decimate``-th camera frame offered (1 = all).
        color_format: ``jpeg`` (lossy, small) or ``png`` (lossless).
        jpeg_quality: 1..100.
        depth_encoding: ``raw`` (``foxglove.RawImage`` ``16UC1``, mm; compressed by the chunk
            compression) or ``png`` (16-bit PNG, mm, as ``foxglove.CompressedImage``). Raw is the
            default: on the simulated SR300's noisy 640x480 depth, zstd makes it smaller than PNG
            level 1 (about 150 kB against 180 kB a frame) and costs a quarter of the time.
        png_level: PNG compression level 0..9 (colour and depth).
        chunk_size: bytes of messages per MCAP chunk; a chunk is written when it fills.
        chunk_compression: compression of each chunk.
        flush_interval_s: a partly filled chunk is written after this many seconds
            of recorded time (s, run clock), bounding what a crash loses; 0 = only when full.
    """

    decimate: int = 1
    color_format: ColorFormat = "jpeg"
    jpeg_quality: int = 90
    depth_encoding: DepthEncoding = "raw"
    png_level: int = 1
    chunk_size: int = 2 * 1024 * 1024
    chunk_compression: ChunkCompression = "zstd"
    flush_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if self.decimate < 1:
            raise ValueError(f"decimate must be >= 1, got {self.decimate}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        if not 0 <= self.png_level <= 9:
            raise ValueError(f"png_level must be in 0..9, got {self.png_level}")
        if self.chunk_size < 1024:
            raise ValueError(f"chunk_size must be >= 1024 bytes, got {self.chunk_size}")
        if self.flush_interval_s < 0:
            raise ValueError(f"flush_interval_s must be >= 0 s, got {self.flush_interval_s}")


class _WriteThrough:
    """A binary file whose every ``write`` goes straight to the OS (``os.write``, no user-space buffer)."""

    def __init__(self, path: Path, overwrite: bool) -> None:
        if not overwrite and path.exists():
            raise FileExistsError(f"{path} exists: a recording is never replaced unless asked (--force)")
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd = os.open(path, flags, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here (``fsync`` is :meth:`sync`)."""

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres (NaN invalid) -> uint16 millimetres (0 invalid, rounded, clipped at 65.535 m)."""
    mm = np.rint(np.nan_to_num(depth_m, nan=0.0, posinf=0.0, neginf=0.0) / fmt.DEPTH_UNIT_M)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def T_to_translation_quaternion(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 4x4 pose -> translation (m) and unit quaternion (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


class RecordingWriter:
    """Writes one recording (see module doc); use as a context manager.

    Args:
        path: the ``.mcap`` file to create; an existing file is an error (``FileExistsError``)
            unless ``overwrite``.
        options: encoding, decimation and chunking.
        config_yaml: the resolved configuration (YAML text), stored as an attachment.
        metadata: more ``str -> str`` entries for the ``rgbd_servo.recording`` metadata record.
    """

    def __init__(
        self,
        path: str | Path,
        options: RecordOptions | None = None,
        *,
        config_yaml: str | None = None,
        metadata: dict[str, str] | None = None,
        overwrite: bool = False,
    ) -> None:
        from mcap.writer import CompressionType
        from mcap.writer import Writer as McapWriter

        self.path = Path(path)
        self.options = options or RecordOptions()
        compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[self.options.chunk_compression]
        self._file = _WriteThrough(self.path, overwrite)
        self._mcap = McapWriter(
            self._file,  # type: ignore[arg-type]  # a write/tell/flush object is all it needs
            chunk_size=self.options.chunk_size,
            compression=compression,
            enable_data_crcs=True,  # the data section's CRC too: readers can check the whole file
        )
        self._mcap.start(profile="", library="rgbd-servo")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._t0: float | None = None
        self._wall0_ns = time.time_ns()
        self._last_flush_t: float | None = None
        self._t_copy0: int | None = None
        self._offered = 0
        self.frames_written = 0
        self.messages_written = 0
        self._closed = False
        meta = {
            "format_version": fmt.FORMAT_VERSION,
            "depth_unit_m": repr(fmt.DEPTH_UNIT_M),
            "decimate": str(self.options.decimate),
            "color_format": self.options.color_format,
            "depth_encoding": self.options.depth_encoding,
            "camera_frame_id": fmt.CAMERA_FRAME_ID,
        }
        meta.update(metadata or {})
        self._mcap.add_metadata(fmt.METADATA_NAME, meta)
        if config_yaml is not None:
            self._mcap.add_attachment(
                log_time=self._wall0_ns,
                create_time=self._wall0_ns,
                name=fmt.CONFIG_ATTACHMENT,
                media_type="application/yaml",
                data=config_yaml.encode(),
            )

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write the last chunk and the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
        finally:
            self._file.close()

    # -- time ------------------------------------------------------------------------------
    def log_time_ns(self, t: float) -> int:
        """MCAP ``log_time`` (ns) of run-clock time ``t`` (s): wall clock at start + elapsed."""
        if self._t0 is None:
            self._t0 = t
        return self._wall0_ns + max(0, round((t - self._t0) * 1e9))

    # -- channels --------------------------------------------------------------------------
    def _proto_channel(self, topic: str, cls: Any) -> int:
        if topic not in self._channels:
            from mcap_protobuf.schema import register_schema

            name = cls.DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = register_schema(self._mcap, cls)
            self._channels[topic] = self._mcap.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=self._schemas[name]
            )
        return self._channels[topic]

    def _json_channel(self, topic: str, schema: dict[str, Any]) -> int:
        if topic not in self._channels:
            name = str(schema["title"])
            if name not in self._schemas:
                self._schemas[name] = self._mcap.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            self._channels[topic] = self._mcap.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[name]
            )
        return self._channels[topic]

    def _add(self, channel: int, data: bytes, log_ns: int, sequence: int = 0) -> None:
        if self._closed:
            raise ValueError(f"recording {self.path} is closed")
        self._mcap.add_message(
            channel_id=channel,
            log_time=log_ns,
            data=data,
            publish_time=log_ns,
            sequence=sequence % (2**32),
        )
        self.messages_written += 1

    def _maybe_flush(self, t: float) -> None:
        """Write the chunk being filled once ``flush_interval_s`` of run-clock time has passed."""
        interval = self.options.flush_interval_s
        if self._last_flush_t is None:
            self._last_flush_t = t
        elif interval > 0 and t - self._last_flush_t >= interval:
            self._mcap.flush()
            self._last_flush_t = t

    @staticmethod
    def _stamp(msg: Any, log_ns: int) -> None:
        msg.timestamp.seconds, msg.timestamp.nanos = divmod(log_ns, 1_000_000_000)

    # -- records ---------------------------------------------------------------------------
    def write_frame(self, frame: Frame, *, t_log: float | None = None) -> bool:
        """Record ``frame`` unless decimation drops it; returns whether it was written.

        Colour (JPEG/PNG), depth (uint16 mm), calibration and frame info, all at the
        ``log_time`` of run-clock ``t_log`` (s; default ``frame.t_host``: a run logs the
        capture time on its own clock, which a mock camera's ``t_host`` is not).
        """
        keep = self._offered % self.options.decimate == 0
        self._offered += 1
        if not keep:
            return False
        import cv2
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        opts = self.options
        t = frame.t_host if t_log is None else t_log
        log_ns = self.log_time_ns(t)
        color = frame.color if frame.is_mono else cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR)
        if opts.color_format == "jpeg":
            ok, buf = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, opts.jpeg_quality])
        else:
            ok, buf = cv2.imencode(".png", color, [cv2.IMWRITE_PNG_COMPRESSION, opts.png_level])
        if not ok:
            raise ValueError(f"could not encode frame {frame.index} as {opts.color_format}")
        img = CompressedImage(frame_id=fmt.CAMERA_FRAME_ID, format=opts.color_format, data=buf.tobytes())
        self._stamp(img, log_ns)
        channel = self._proto_channel(fmt.TOPIC_COLOR, CompressedImage)
        self._add(channel, img.SerializeToString(), log_ns, frame.index)
        if frame.depth is not None:
            self._write_depth(frame, log_ns)
        self._write_calibration(frame.intrinsics, log_ns, frame.index)
        info = {
            "index": int(frame.index),
            "t_host": float(frame.t_host),
            "t_device": float(frame.t_device),
            "mono": bool(frame.is_mono),
            "has_depth": frame.depth is not None,
            "distortion_model": frame.intrinsics.model,
        }
        channel = self._json_channel(fmt.TOPIC_FRAME_INFO, fmt.FRAME_INFO_SCHEMA)
        self._add(channel, json.dumps(info).encode(), log_ns, frame.index)
        self.frames_written += 1
        self._maybe_flush(t)
        return True

    def _write_depth(self, frame: Frame, log_ns: int) -> None:
        assert frame.depth is not None
        mm = depth_to_mm(frame.depth)
        if self.options.depth_encoding == "png":
            import cv2
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

            ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, self.options.png_level])
            if not ok:
                raise ValueError(f"could not encode the depth of frame {frame.index} as PNG")
            msg: Any = CompressedImage(frame_id=fmt.CAMERA_FRAME_ID, format="png", data=buf.tobytes())
            cls: Any = CompressedImage
        else:
            from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

            h, w = mm.shape
            msg = RawImage(
                frame_id=fmt.CAMERA_FRAME_ID,
                width=w,
                height=h,
                encoding="16UC1",
                step=2 * w,
                data=mm.astype("<u2").tobytes(),
            )
            cls = RawImage
        self._stamp(msg, log_ns)
        self._add(self._proto_channel(fmt.TOPIC_DEPTH, cls), msg.SerializeToString(), log_ns, frame.index)

    def _write_calibration(self, k: Intrinsics, log_ns: int, index: int) -> None:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

        msg = CameraCalibration(
            frame_id=fmt.CAMERA_FRAME_ID,
            width=k.width,
            height=k.height,
            distortion_model="plumb_bob",  # OpenCV order k1 k2 p1 p2 k3
            D=list(k.coeffs),
            K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        )
        self._stamp(msg, log_ns)
        channel = self._proto_channel(fmt.TOPIC_CALIBRATION, CameraCalibration)
        self._add(channel, msg.SerializeToString(), log_ns, index)

    def write_joint_state(
        self, state: RobotState, names: Sequence[str], *, t_log: float | None = None
    ) -> None:
        """Joint positions (rad) and velocities (rad/s) at ``state.t`` (s, the robot's clock).

        ``t_log`` (s) is the run-clock time for ``log_time`` (default ``state.t``; ``record``
        passes the frame's ``t_host``, so a frame and the joints read with it share it).
        """
        t = state.t if t_log is None else t_log
        body = {
            "t": float(state.t),
            "name": list(names),
            "position": [float(v) for v in np.asarray(state.q).ravel()],
            "velocity": [float(v) for v in np.asarray(state.dq).ravel()],
            "error": state.error,
        }
        channel = self._json_channel(fmt.TOPIC_JOINT_STATES, fmt.JOINT_STATES_SCHEMA)
        self._add(channel, json.dumps(body).encode(), self.log_time_ns(t))
        self._maybe_flush(t)

    def write_pose(
        self,
        name: str,
        T_parent_child: np.ndarray,
        t: float,
        parent: str,
        child: str,
        sequence: int = 0,
        *,
        log_ns: int | None = None,
    ) -> None:
        """A pose (4x4, m) on ``/pose/<name>`` as ``foxglove.FrameTransform`` at run-clock ``t`` (s).

        Use the names of :mod:`~servo_app.record.format` (``true/T_base_camera``,
        ``estimate/T_camera_object``); a per-frame pose takes the frame's ``t_host`` and its
        index as ``sequence``. ``log_ns`` overrides the ``log_time`` (ns) derived from ``t``.
        """
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        p, q = T_to_translation_quaternion(T_parent_child)
        log_ns = self.log_time_ns(t) if log_ns is None else log_ns
        msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in p)
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = (float(v) for v in q)
        self._stamp(msg, log_ns)
        channel = self._proto_channel(fmt.POSE_PREFIX + name.strip("/"), FrameTransform)
        self._add(channel, msg.SerializeToString(), log_ns, sequence)

    def write_estimate(self, frame: Frame, estimator: str, pose: Any, *, log_ns: int | None = None) -> None:
        """An estimator's result on ``frame`` (an ``ObjectPose``), at the frame's ``t_host``.

        ``/perception/estimate`` (found, reason, quality) and, when found,
        ``/pose/estimate/T_camera_object`` (camera optical frame, m). ``log_ns`` overrides the
        ``log_time`` (ns; a replay writes the recorded frame's).
        """
        q = pose.quality
        self.write_estimate_fields(
            frame,
            estimator,
            found=bool(pose.found),
            reason=str(q.reason or ""),
            quality=q,
            T_camera_object=pose.T_camera_object if pose.found else None,
            log_ns=log_ns,
        )

    def write_estimate_fields(
        self,
        frame: Frame,
        estimator: str,
        *,
        found: bool,
        reason: str,
        quality: Any,
        T_camera_object: np.ndarray | None,
        extra: dict[str, Any] | None = None,
        log_ns: int | None = None,
    ) -> None:
        """An estimate on ``frame`` from its parts (see :meth:`write_estimate`).

        ``quality`` is a ``PoseQuality`` or None; ``T_camera_object`` (4x4, m) is written only
        when ``found``; ``extra`` adds JSON fields (the loop's frame ``status``).
        """
        rmse = float(getattr(quality, "rmse", float("nan")))
        body: dict[str, Any] = {
            "t": float(frame.t_host),
            "index": int(frame.index),
            "estimator": estimator,
            "found": bool(found),
            "reason": reason,
            "fitness": float(getattr(quality, "fitness", 0.0)),
            "rmse_m": rmse if np.isfinite(rmse) else None,
            "inliers": int(getattr(quality, "inliers", 0)),
            "mask_area_px": int(getattr(quality, "mask_area", 0)),
            **(extra or {}),
        }
        log_ns = self.log_time_ns(frame.t_host) if log_ns is None else log_ns
        channel = self._json_channel(fmt.TOPIC_ESTIMATE, fmt.ESTIMATE_SCHEMA)
        self._add(channel, json.dumps(body).encode(), log_ns, frame.index)
        if found and T_camera_object is not None:
            self.write_pose(
                fmt.POSE_ESTIMATE,
                T_camera_object,
                frame.t_host,
                fmt.CAMERA_FRAME_ID,
                "object",
                frame.index,
                log_ns=log_ns,
            )

    def write_joint_positions(self, t: float, names: Sequence[str], q: np.ndarray) -> None:
        """Joint positions (rad) at run-clock ``t`` (s) on ``/robot/joint_states``; velocity left empty."""
        body = {
            "t": float(t),
            "name": list(names),
            "position": [float(v) for v in np.asarray(q).ravel()],
            "velocity": [],
            "error": None,
        }
        channel = self._json_channel(fmt.TOPIC_JOINT_STATES, fmt.JOINT_STATES_SCHEMA)
        self._add(channel, json.dumps(body).encode(), self.log_time_ns(t))
        self._maybe_flush(float(t))

    def write_joint_commands(self, t: np.ndarray, dq: np.ndarray) -> None:
        """A batch of the joint velocities sent to the arm: ``t`` (N, s, run clock), ``dq`` (N x n, rad/s).

        Logged at the batch's first sample.
        """
        t = np.asarray(t, dtype=np.float64).ravel()
        if t.size == 0:
            return
        dq = np.asarray(dq, dtype=np.float64).reshape(t.size, -1)
        body = {"t": [round(float(v), 6) for v in t], "dq": np.round(dq, 9).tolist()}
        log_ns = self.log_time_ns(float(t[0]))
        channel = self._json_channel(fmt.TOPIC_JOINT_COMMANDS, fmt.JOINT_COMMANDS_SCHEMA)
        self._add(channel, json.dumps(body).encode(), log_ns)
        self._maybe_flush(float(t[-1]))

    def write_event(self, t: float, kind: str, *, log_ns: int | None = None, **fields: Any) -> None:
        """An event (``kind`` and JSON-serialisable fields) at run-clock ``t`` (s).

        ``log_ns`` overrides the ``log_time`` (ns) derived from ``t``.
        """
        log_ns = self.log_time_ns(t) if log_ns is None else log_ns
        body = {"t": float(t), "kind": kind, **fields}
        channel = self._json_channel(fmt.TOPIC_EVENTS, fmt.EVENT_SCHEMA)
        self._add(channel, json.dumps(body, default=str).encode(), log_ns)

    def copy_message(self, m: Any) -> None:
        """Write a message read from another recording (:class:`servo_app.record.reader.Message`) verbatim.

        Same topic, schema, bytes, ``log_time`` and ``sequence``: images are not re-encoded.
        """
        key = f"{m.topic}\0{m.schema}"
        if key not in self._channels:
            if m.schema and m.schema not in self._schemas:
                self._schemas[m.schema] = self._mcap.register_schema(
                    name=m.schema, encoding=m.schema_encoding, data=m.schema_data
                )
            self._channels[key] = self._mcap.register_channel(
                topic=m.topic, message_encoding=m.encoding, schema_id=self._schemas.get(m.schema, 0)
            )
        self._add(self._channels[key], m.data, m.log_time, m.sequence)
        if self._t_copy0 is None:
            self._t_copy0 = m.log_time
        if self.options.flush_interval_s > 0 and m.topic == fmt.TOPIC_FRAME_INFO:
            self._maybe_flush((m.log_time - self._t_copy0) * 1e-9)
