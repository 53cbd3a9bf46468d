"""The layout of an ``rgbd-servo`` MCAP recording: topics, schemas, units, encodings.

One recording is one MCAP file (https://mcap.dev) that Foxglove and ROS 2 tools
open as it is. Images, calibration and poses use the published Foxglove
schemas in protobuf encoding (``foxglove-schemas-protobuf``); the project's own
records (frame timing, joint states, events) are JSON with a JSON schema.

Topics (every message of one camera frame has the same ``log_time`` and its
MCAP ``sequence`` is the frame index, modulo 2**32):

* ``/camera/color``, ``foxglove.CompressedImage``: colour, ``format`` ``jpeg``
  or ``png`` (RGB, or one grey channel for a mono camera);
* ``/camera/depth``, ``foxglove.RawImage`` ``16UC1`` (the default, compressed
  by the chunk's zstd) or ``foxglove.CompressedImage`` ``png`` (16-bit grey):
  depth aligned to colour in whole millimetres (:data:`DEPTH_UNIT_M`), 0 = invalid;
* ``/camera/calibration``, ``foxglove.CameraCalibration``: intrinsics of colour
  (= depth, aligned), px, OpenCV's distortion order (k1 k2 p1 p2 k3);
* ``/camera/frame_info``, JSON ``rgbd_servo.FrameInfo``: ``index``, ``t_host``
  and ``t_device`` (s), ``mono``, ``has_depth``, the distortion model; written
  last, so a frame is complete when it is there;
* ``/robot/joint_states``, JSON ``rgbd_servo.JointStates``: ``t`` (s),
  ``name``, ``position`` (rad), ``velocity`` (rad/s; empty when unknown), ``error``;
* ``/pose/<name>``, ``foxglove.FrameTransform``: a pose ``T_parent_child``
  (translation m, unit quaternion);
* ``/perception/estimate``, JSON ``rgbd_servo.Estimate``: per frame ``index``,
  ``estimator``, ``found``, ``reason`` and the fit's quality (the pose is on
  ``/pose/estimate/T_camera_object``);
* ``/robot/joint_commands``, JSON ``rgbd_servo.JointCommands``: the joint
  velocities as sent to the arm (``rgbd-servo run --record``), batches of the
  1 kHz stream: ``t`` (s) and ``dq`` (rad/s) per sample;
* ``/events``, JSON ``rgbd_servo.Event``: ``t`` (s), ``kind`` and the event's fields.

Pose topics written: ``/pose/true/T_base_camera`` and ``/pose/true/T_base_object``
(simulation ground truth, base frame of the arm; ``rgbd-servo record``),
``/pose/true/T_camera_object`` (the truth in the camera optical frame at the
frame's capture; ``rgbd-servo run --record``), ``/pose/estimate/T_camera_object``
(the estimate of the block in the camera optical frame, only when found).
A per-frame pose has the frame's ``log_time`` and the frame index as ``sequence``.

``log_time`` (ns) is the wall clock at the start of the recording plus the
run clock's elapsed time (simulated time in lockstep, ``time.monotonic()``
otherwise), so Foxglove's timeline runs at the rate the data was captured.

The resolved configuration is an attachment ``config.yaml``; the metadata
record ``rgbd_servo.recording`` holds :data:`FORMAT_VERSION`, the depth unit and
the recording options.
"""

from __future__ import annotations

from typing import Any

#: Version of this layout (metadata ``format_version``).
FORMAT_VERSION = "1"
#: Name of the metadata record describing the recording.
METADATA_NAME = "rgbd_servo.recording"
#: Name of the attachment holding the resolved configuration (YAML).
CONFIG_ATTACHMENT = "config.yaml"

TOPIC_COLOR = "/camera/color"
TOPIC_DEPTH = "/camera/depth"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_FRAME_INFO = "/camera/frame_info"
TOPIC_JOINT_STATES = "/robot/joint_states"
TOPIC_EVENTS = "/events"
TOPIC_ESTIMATE = "/perception/estimate"
TOPIC_JOINT_COMMANDS = "/robot/joint_commands"
#: Prefix of pose topics (``/pose/<name>``).
POSE_PREFIX = "/pose/"
#: Pose names (``/pose/<name>``): ground truth of the simulation, and the estimate.
POSE_TRUE_CAMERA = "true/T_base_camera"
POSE_TRUE_OBJECT = "true/T_base_object"
POSE_ESTIMATE = "estimate/T_camera_object"
#: The true pose of the block in the camera optical frame at a frame's capture (``rgbd-servo run``).
POSE_TRUE_CAMERA_OBJECT = "true/T_camera_object"

#: Optical frame id of the camera (OpenCV axes: x right, y down, z forward).
CAMERA_FRAME_ID = "camera_color_optical_frame"
#: Metres per depth count in the 16-bit depth images (1 mm).
DEPTH_UNIT_M = 0.001

FRAME_INFO_SCHEMA: dict[str, Any] = {
    "title": "rgbd_servo.FrameInfo",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "device frame counter"},
        "t_host": {"type": "number", "description": "host arrival time, s (run clock)"},
        "t_device": {"type": "number", "description": "device timestamp, s (its own clock)"},
        "mono": {"type": "boolean", "description": "colour is one grey channel"},
        "has_depth": {"type": "boolean"},
        "distortion_model": {"type": "string", "description": "drivers.types.Intrinsics.model"},
    },
    "required": ["index", "t_host", "t_device"],
}

JOINT_STATES_SCHEMA: dict[str, Any] = {
    "title": "rgbd_servo.JointStates",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "s (run clock)"},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}, "description": "rad"},
        "velocity": {"type": "array", "items": {"type": "number"}, "description": "rad/s (empty: unknown)"},
        "error": {"type": ["string", "null"]},
    },
    "required": ["t", "name", "position", "velocity"],
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": "rgbd_servo.Event",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "s (run clock)"},
        "kind": {"type": "string"},
    },
    "required": ["t", "kind"],
    "additionalProperties": True,
}

ESTIMATE_SCHEMA: dict[str, Any] = {
    "title": "rgbd_servo.Estimate",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "the frame's t_host, s (run clock)"},
        "index": {"type": "integer", "description": "the frame's index"},
        "estimator": {"type": "string", "description": "perception.estimator that ran"},
        "found": {"type": "boolean"},
        "reason": {"type": "string", "description": "why not found (empty when found)"},
        "fitness": {"type": "number", "description": "inlier fraction of the fit, 0..1"},
        "rmse_m": {"type": ["number", "null"], "description": "fit residual, m"},
        "inliers": {"type": "integer"},
        "mask_area_px": {"type": "integer"},
    },
    "required": ["t", "index", "found"],
    "additionalProperties": True,
}

JOINT_COMMANDS_SCHEMA: dict[str, Any] = {
    "title": "rgbd_servo.JointCommands",
    "type": "object",
    "properties": {
        "t": {"type": "array", "items": {"type": "number"}, "description": "s (run clock), one per sample"},
        "dq": {
            "type": "array",
            "items": {"type": "array", "items": {"type": "number"}},
            "description": "joint velocities sent, rad/s, one row per sample",
        },
    },
    "required": ["t", "dq"],
}
