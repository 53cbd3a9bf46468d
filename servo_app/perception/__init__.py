"""Perception: segmentation and pose estimation of the target block."""

from servo_app.perception.types import ObjectPose, PoseQuality

__all__ = ["ObjectPose", "PoseQuality"]
