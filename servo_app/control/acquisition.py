"""Image-based acquisition: bring the block fully into view at a safe range, then hand over to the law.

A start where the block is cut by the image border, nearer than the depth camera's
range, or seen only by its colour gives no full pose, so PBVS cannot act. This stage
acts on a *partial* observation instead -- the block's colour blob
(:class:`~servo_app.perception.types.BlobObservation`: centroid, area, border contact,
median depth) -- and hands over to the pose law once the full pose is there.

**The image-phase law.** Each observation gives the block centre as a point in the base
frame: the blob centroid ``(u, v)`` back-projected at the range ``Z``,
``p_base = T_base_camera(q_frame) · Z·K⁻¹[u, v, 1]``, where ``Z`` is the blob's median
depth plus half the block's smallest edge, or, without depth, the range at which the
block's largest face would cover the blob's area, ``Z = sqrt(fx·fy·S / area)`` -- an upper
bound while the border cuts the blob, so the phase then never approaches the block along
its optical axis (it centres it, or backs away), however far it seems. At each
servo update the point is expressed in the camera frame *now* (``p = T_base_camera(q)⁻¹
p_base``: no staircase, no latency) and driven to ``p* = (0, 0, Z*)``, the block centre
of the desired view::

    v = λ · (p − p*)                              translation: centre the block and set its range
    ω = λ_ω · (e_z × p / ‖p‖) + λ_a · (e_z × a)    rotation: turn the optical axis towards the block,
                                                   and towards the desired view's axis

where ``a = R_base_cameraᵀ a_base`` is ``view_axis`` (the optical axis of the desired view in the
base frame: straight down for a block resting level with its top face towards the desired camera)
in the current camera frame. With only the first rotation term the phase settles wherever the
optical axis happens to point at the block -- up to the start's tilt (45 deg) from the desired
view, an oblique view of the block's side faces that the pose estimator may not fit. With the
second the camera circles the block (the translation keeps it centred at ``Z*``) until it looks
along ``view_axis``: the equilibrium of both terms is the desired view up to a turn about the
optical axis. The second term fades in (over ``view_ramp_s``) only once the blob is clear of the
image border at a range of at least ``min_range_m``: from a start next to the block the camera
first backs away and brings it into view, then circles it. The twist is multiplied by the
smooth start factor ``1 − exp(−t/τ)`` and capped at ``v_max`` / ``omega_max`` (direction
kept), and goes through the same joint mapping, workspace guard, joint margins and
jerk-limited smoother as the pose law's.

The block does not jump: a blob whose viewing ray passes farther than ``blob_gate_m`` from the
block's point (base frame, when that point's range was measured) is another object of the
block's colour that came into view -- a pink cube on the table -- and is ignored, for at most
``blob_gate_frames`` frames in a row (then it is taken: the block was moved).

The hand-over waits until the image phase has done its job: a checked full pose on
``handover_frames`` consecutive frames with the blob clear of the border, its centroid
within ``centre_fraction`` of the image centre and the range within ``range_tol_m`` of
``Z*`` (never nearer than ``min_range_m``) -- the view the pose estimator is best at, so
a wrong fit from an oblique, close view is not handed to the law.

**Phases** (:class:`AcquisitionPhase`)::

    WAITING --blob--> IMAGE --checked pose, in view, safe range for handover_frames--> HANDOVER
       |                ^                                                                   |
       |                +-- blob but no pose for reacquire_frames (0 = never) --+           | blend_s
       +--whole block in view at a safe range on the first frame----------> LAW <-----------+

During ``HANDOVER`` the commanded twist is ``(1 − s)·v_image + s·v_law`` with
``s = smoothstep((t − t_h)/blend_s)``: both twists are continuous, so is the blend, and
there is no velocity step. Every change of phase is returned by :meth:`observe` as one
line for the run log ("acquiring", "acquired", "handover", "law").

Frames: ``T_a_b`` is the pose of frame b in frame a (4x4, m); camera = optical frame
(x right, y down, z forward); twists ``[v (m/s); ω (rad/s)]`` in the current camera frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from pydantic import Field, field_validator

from drivers.transforms import invert
from drivers.types import Intrinsics
from servo_app.params import Bool, Float, Int, StageParams
from servo_app.perception.types import BlobObservation


class AcquisitionParams(StageParams):
    """``servo.acquisition``: the image-based phase before the pose law (SI units, px)."""

    enabled: Bool = Field(
        True,
        description="acquire from a partial view (colour blob) before the pose law; false = a start "
        "must show the whole block",
    )
    gain: Float = Field(1.5, gt=0, le=20, description="λ of the translation towards the desired view, 1/s")
    rotation_gain: Float = Field(
        1.0, ge=0, le=20, description="λ_ω turning the optical axis towards the block, 1/s (0 = none)"
    )
    v_max: Float = Field(0.15, gt=0, le=1.0, description="cap of the image phase's linear speed, m/s")
    omega_max: Float = Field(0.5, gt=0, le=2.0, description="cap of the image phase's angular speed, rad/s")
    view_axis: tuple[Float, Float, Float] | None = Field(
        (0.0, 0.0, -1.0),
        description="optical axis of the desired view in the robot base frame (unitless, normalised "
        "here): the image phase turns the camera towards it at view_gain while keeping the block "
        "centred, so it hands over from the view the pose estimator is best at; the default, straight "
        "down, is the default servo.T_cdes_object's view of a block resting on a level table; null = "
        "only turn towards the block",
    )
    view_gain: Float = Field(
        1.0, ge=0, le=20, description="λ_a turning the optical axis towards view_axis, 1/s (0 = none)"
    )
    view_ramp_s: Float = Field(
        0.5,
        gt=0,
        le=10,
        description="the view_axis term fades in over this once the blob is clear of the image border "
        "at a range of at least min_range_m (first the block comes into view and the camera away from "
        "it, then it circles the block), and out again over this when it is not, s",
    )
    smooth_start_s: Float = Field(
        0.1, ge=0, le=10, description="start ramp τ of the image phase: twist × (1 − exp(−t/τ)), s"
    )
    min_range_m: Float = Field(
        0.22, gt=0, le=2, description="never hand over with the block centre nearer than this, m"
    )
    range_tol_m: Float = Field(
        0.06,
        gt=0,
        le=1,
        description="hand over only with the block's range within this of the desired one, m",
    )
    centre_fraction: Float = Field(
        0.4,
        gt=0,
        le=1,
        description="hand over only with the blob centroid within this share of the image half-size of "
        "the principal point",
    )
    handover_frames: Int = Field(
        2,
        ge=1,
        le=100,
        description="consecutive frames with a checked full pose, the blob clear of the border and the "
        "range safe before the hand-over",
    )
    blend_s: Float = Field(
        0.4,
        ge=0,
        le=5,
        description="hand-over: the twist blends from the image phase to the law over this, s",
    )
    reacquire_frames: Int = Field(
        0,
        ge=0,
        le=1000,
        description="after the hand-over, this many consecutive frames with a blob but no pose go back "
        "to the image phase (after the lost-target hold); 0 = never: a lost pose holds as without "
        "acquisition",
    )
    confirm_px: Float = Field(
        0.0,
        ge=0,
        le=500,
        description="after the hand-over, a frame with a blob but no pose still confirms the target "
        "estimate when the blob centroid is within this of the estimate's projected centre, px (the law "
        "goes on instead of holding); 0 = never (default: a lost pose holds, as without acquisition)",
    )
    confirm_frames: Int = Field(
        90, ge=1, le=100000, description="at most this many consecutive confirming frames without a pose"
    )
    blob_gate_m: Float = Field(
        0.1,
        ge=0,
        le=2,
        description="a colour blob whose viewing ray passes farther than this from the block's point "
        "(base frame; kept while that point's range is measured, not an area's upper bound) is another "
        "object of its colour and is ignored, m; 0 = off",
    )
    blob_gate_frames: Int = Field(
        15,
        ge=0,
        le=1000,
        description="after this many consecutive ignored blobs the next one is taken (the block was "
        "moved, or the point was wrong)",
    )
    other_object_frames: Int = Field(
        5,
        ge=0,
        le=1000,
        description="a colour blob clear of the image border that the pose estimator judged another "
        "object (size_mismatch, inconsistent_scale, below_table) on this many consecutive frames is "
        "excluded, and the image phase looks for the block among the other blobs; 0 = never",
    )
    exclude_radius_m: Float = Field(
        0.04,
        gt=0,
        le=1,
        description="an excluded blob also excludes every blob within this of it (base frame: the "
        "points' distance with depth, else the viewing rays' closest approach), m",
    )
    recall_frames: Int = Field(
        90,
        ge=0,
        le=100000,
        description="after an exclusion left no blob in view, the image phase heads for the newest other "
        "blob it had seen for at most this many frames without a blob (then the target is lost); 0 = never",
    )
    max_chroma_distance: Float = Field(
        0.04, gt=0, le=0.3, description="colour blob: rg-chromaticity distance from the target colour"
    )
    min_area_px: Int = Field(40, ge=1, le=100000, description="colour blob: smallest blob, px")
    border_px: Int = Field(
        6, ge=0, le=100, description="a blob within this of the image edge is cut by the border, px"
    )

    @field_validator("view_axis")
    @classmethod
    def _unit_axis(cls, axis: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if axis is None:
            return None
        n = math.sqrt(sum(x * x for x in axis))
        if n < 1e-6:
            raise ValueError(f"got view_axis {list(axis)}; expected a non-zero direction (or null)")
        return (axis[0] / n, axis[1] / n, axis[2] / n)


class AcquisitionPhase(str, Enum):
    """Which twist drives the camera (see module docstring)."""

    WAITING = "waiting"
    IMAGE = "image"
    HANDOVER = "handover"
    LAW = "law"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics of the observing camera (px)."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_intrinsics(cls, intrinsics: Intrinsics) -> CameraModel:
        """The pinhole part of a stream's :class:`~drivers.types.Intrinsics`."""
        i = intrinsics
        return cls(float(i.fx), float(i.fy), float(i.cx), float(i.cy))


def smoothstep(x: float) -> float:
    """``3x² − 2x³`` on [0, 1] (0 below, 1 above): C¹, zero slope at both ends."""
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


class ImageAcquisition:
    """The acquisition stage with explicit state (see module docstring).

    Args:
        params: ``servo.acquisition``.
        box_size: the block's edge lengths (m).
        target_depth_m: ``Z*``, the range of the block centre in the desired view (m; the z of
            ``T_cdes_object``).
    """

    def __init__(self, params: AcquisitionParams, box_size: tuple[float, ...], target_depth_m: float) -> None:
        if target_depth_m <= 0:
            raise ValueError(
                f"the desired view must have the block in front of the camera, got {target_depth_m}"
            )
        self.params = params
        size = np.sort(np.asarray(box_size, dtype=np.float64))
        self.half_depth_m = 0.5 * float(size[0])  # centre behind the seen face (the thinnest half-edge)
        self.face_area_m2 = float(size[2] * size[1])  # the largest face
        self.target_depth_m = float(target_depth_m)
        self.reset()

    # -- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to ``WAITING``: no point, no phase history."""
        self.phase = AcquisitionPhase.WAITING
        self.p_base: np.ndarray | None = None  # block centre from the newest blob, base frame (m)
        self.t_point: float | None = None  # capture time of that blob (s)
        self.t_phase = 0.0  # start of the current phase (s)
        self.t_image0: float | None = None  # start of the image law (smooth start), s
        self.handed_over = False
        self.in_view = False  # the newest blob was clear of the image border
        self.view_clear = False  # ... and at least min_range_m away: the view_axis term may act
        self.range_overestimated = False  # the newest point's range is an upper bound (cut, no depth)
        self._ignored = 0  # consecutive blobs ignored by the gate
        self.n_ignored = 0  # blobs ignored by the gate, in all
        self.view_weight = 0.0  # share of the view_axis term, ramped towards view_clear (0..1)
        self._t_view: float | None = None  # time of the last ramp step (s)
        self._ready = 0
        self._blob_only = 0
        self._recall_left = 0  # frames the image phase may still head for a recalled blob without one
        self._last_image_twist = np.zeros(6)

    @property
    def recalling(self) -> bool:
        """The image phase heads for a recalled blob (an excluded blob left none in view)."""
        return self._recall_left > 0 and self.p_base is not None

    @property
    def law_weight_active(self) -> bool:
        """The pose law contributes to the twist (``HANDOVER`` or ``LAW``)."""
        return self.phase in (AcquisitionPhase.HANDOVER, AcquisitionPhase.LAW)

    def forget_point(
        self,
        recalled: BlobObservation | None = None,
        camera: CameraModel | None = None,
        T_base_camera: np.ndarray | None = None,
    ) -> None:
        """The blob the point came from was another object: drop the point (no gate against the next
        blob). With ``recalled`` (another blob as it was seen with ``camera`` at ``T_base_camera``,
        4x4 m) the point becomes that blob's, and the image phase heads for it; else it waits for the
        block's blob."""
        self.p_base = None
        self.t_point = None
        self._ignored = 0
        self._ready = 0
        self.range_overestimated = False
        if recalled is not None and camera is not None and T_base_camera is not None:
            self._recall_left = self.params.recall_frames
            self.p_base, _ = self.point_from_blob(recalled, camera, T_base_camera)
            self.range_overestimated = self.range_is_upper_bound(recalled)

    def restart(self) -> None:
        """After a stop: the image law starts again with its smooth start (the point is kept)."""
        self.t_image0 = None
        self._t_view = None

    # -- observations -------------------------------------------------------------------------
    def point_from_blob(
        self, blob: BlobObservation, camera: CameraModel, T_base_camera: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """The block centre (base frame, m) and its range ``Z`` (m) from a blob seen at ``T_base_camera``."""
        if math.isfinite(blob.depth_m) and blob.depth_m > 0:
            z = blob.depth_m + self.half_depth_m
        else:
            z = math.sqrt(camera.fx * camera.fy * self.face_area_m2 / max(1.0, float(blob.area_px)))
        ray = np.array([(blob.u - camera.cx) / camera.fx, (blob.v - camera.cy) / camera.fy, 1.0])
        p_cam = z * ray
        T = np.asarray(T_base_camera, dtype=np.float64)
        return T[:3, :3] @ p_cam + T[:3, 3], z

    @staticmethod
    def range_is_upper_bound(blob: BlobObservation) -> bool:
        """Whether :meth:`point_from_blob`'s range of ``blob`` is only an upper bound: without depth it
        comes from the blob's area, too far when the image border cuts the blob."""
        return blob.touches_border and not (math.isfinite(blob.depth_m) and blob.depth_m > 0)

    def _off_ray(self, blob: BlobObservation, camera: CameraModel, T_base_camera: np.ndarray) -> float:
        """Distance (m) of the block's point from the viewing ray of ``blob``'s centroid (inf when the
        point is behind the camera); 0 without a point whose range was measured."""
        if self.p_base is None or self.range_overestimated:
            return 0.0
        T = np.asarray(T_base_camera, dtype=np.float64)
        ray = T[:3, :3] @ np.array([(blob.u - camera.cx) / camera.fx, (blob.v - camera.cy) / camera.fy, 1.0])
        ray /= np.linalg.norm(ray)
        d = self.p_base - T[:3, 3]
        along = float(d @ ray)
        if along <= 0.0:
            return math.inf
        return float(np.linalg.norm(d - along * ray))

    def observe(
        self,
        t: float,
        blob: BlobObservation | None,
        camera: CameraModel | None,
        T_base_camera: np.ndarray | None,
        pose_ok: bool,
    ) -> list[tuple[str, str]]:
        """Take one frame captured at ``t`` (s) into account; returns the phase changes as
        ``(kind, detail)``: kind ``"acquiring"`` (image phase), ``"handover"`` or ``"acquired"`` (law),
        and ``"note"`` when the blob gate starts ignoring blobs or takes one after ignoring them.
        An ignored blob (another object of the block's colour) counts as no blob.

        Args:
            blob: the frame's colour blob, or None.
            camera: the frame's intrinsics (needed with a blob).
            T_base_camera: camera pose at the frame (4x4, m; needed with a blob).
            pose_ok: the frame gave a full pose that passed the estimator's model check and was fused.
        """
        p = self.params
        notes: list[tuple[str, str]] = []
        z = math.nan
        if blob is None:
            self._recall_left = max(0, self._recall_left - 1)
        else:
            self._recall_left = 0
        if blob is not None and camera is not None and T_base_camera is not None:
            off = self._off_ray(blob, camera, T_base_camera)
            if off > p.blob_gate_m > 0:
                self._ignored += 1
                self.n_ignored += 1
                if self._ignored <= p.blob_gate_frames:
                    if self._ignored == 1:
                        notes.append(
                            (
                                "note",
                                f"colour blob ignored: its ray passes {1e3 * off:.0f} mm from the block "
                                f"(more than {1e3 * p.blob_gate_m:.0f} mm): another object of its colour",
                            )
                        )
                    blob = None
                else:
                    notes.append(("note", f"colour blob taken after {self._ignored - 1} ignored ones"))
        if blob is not None and camera is not None and T_base_camera is not None:
            self._ignored = 0
            self.p_base, z = self.point_from_blob(blob, camera, T_base_camera)
            self.t_point = t
            self.range_overestimated = self.range_is_upper_bound(blob)
        in_view = blob is not None and not blob.touches_border
        self.in_view = in_view
        self.view_clear = in_view and math.isfinite(z) and z >= p.min_range_m
        safe = math.isfinite(z) and z >= p.min_range_m and abs(z - self.target_depth_m) <= p.range_tol_m
        centred = blob is not None and camera is not None and self._centred(blob, camera)
        ready = pose_ok and in_view and safe and centred
        self._ready = self._ready + 1 if ready else 0
        self._blob_only = self._blob_only + 1 if (blob is not None and not pose_ok) else 0
        if self.phase is AcquisitionPhase.WAITING:
            if ready:
                self._enter(AcquisitionPhase.LAW, t)
                notes.append(
                    ("acquired", "the whole block in view at a safe range on the first frame: pose law")
                )
            elif blob is not None:
                self._enter(AcquisitionPhase.IMAGE, t)
                notes.append(("acquiring", f"image phase: {self._describe(blob, z, pose_ok)}"))
            elif pose_ok:  # a pose without a blob (a mono camera): nothing else to act on
                self._enter(AcquisitionPhase.LAW, t)
                notes.append(("acquired", "full pose without a colour blob: pose law"))
        elif self.phase is AcquisitionPhase.IMAGE:
            if self._ready >= p.handover_frames:
                self._enter(AcquisitionPhase.HANDOVER, t)
                self.handed_over = True
                notes.append(
                    (
                        "handover",
                        f"block in view at {z:.3f} m with a checked pose for {self._ready} frames: "
                        f"blending to the pose law over {p.blend_s:g} s",
                    )
                )
        elif p.reacquire_frames and self._blob_only >= p.reacquire_frames:  # HANDOVER or LAW
            self._enter(AcquisitionPhase.IMAGE, t)
            self.t_image0 = None
            notes.append(
                ("acquiring", f"pose lost, back to the image phase: {self._describe(blob, z, pose_ok)}")
            )
        return notes

    def confirms(
        self,
        blob: BlobObservation | None,
        camera: CameraModel | None,
        T_base_camera: np.ndarray | None,
        T_base_object: np.ndarray,
    ) -> bool:
        """Whether a frame's blob confirms the target estimate ``T_base_object`` (4x4, m): its centroid
        within ``confirm_px`` of the estimate's projected centre, and its range (with depth) within
        ``range_tol_m``; counted, at most ``confirm_frames`` in a row (reset by :meth:`observe` with a
        pose). Only after the hand-over (``HANDOVER`` or ``LAW``)."""
        p = self.params
        if not self.law_weight_active or p.confirm_px <= 0 or blob is None or camera is None:
            return False
        if T_base_camera is None or self._blob_only > p.confirm_frames:
            return False
        pc = invert(np.asarray(T_base_camera, dtype=np.float64)) @ np.asarray(T_base_object, dtype=np.float64)
        x, y, z = pc[:3, 3]
        if z <= 0:
            return False
        u, v = camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy
        if math.hypot(u - blob.u, v - blob.v) > p.confirm_px:
            return False
        return not (math.isfinite(blob.depth_m) and abs(blob.depth_m + self.half_depth_m - z) > p.range_tol_m)

    def trusts_range(self, z: float) -> bool:
        """Whether a full pose with the block centre at range ``z`` (m, camera frame) is trusted before
        the hand-over, to end the run on an unreachable goal: in front of the camera and no farther
        than the desired view's range plus ``range_tol_m`` (a pose from farther away -- a planar
        camera's PnP at 1 m flips between solutions -- waits until the image phase has come closer)."""
        return 0.0 < z <= self.target_depth_m + self.params.range_tol_m

    def _centred(self, blob: BlobObservation, camera: CameraModel) -> bool:
        """The blob centroid is within ``centre_fraction`` of the image half-size of the principal point."""
        f = self.params.centre_fraction
        half_w, half_h = 0.5 * max(1, blob.width), 0.5 * max(1, blob.height)
        return abs(blob.u - camera.cx) <= f * half_w and abs(blob.v - camera.cy) <= f * half_h

    def _enter(self, phase: AcquisitionPhase, t: float) -> None:
        self.phase = phase
        self.t_phase = float(t)
        self._ready = 0 if phase is AcquisitionPhase.IMAGE else self._ready

    @staticmethod
    def _describe(blob: BlobObservation | None, z: float, pose_ok: bool) -> str:
        if blob is None:
            return "no blob"
        where = "cut by the image border" if blob.touches_border else "inside the image"
        rng = f"{z:.3f} m" if math.isfinite(z) else "range unknown"
        pose = "checked pose" if pose_ok else "no full pose"
        return f"blob of {blob.area_px} px at ({blob.u:.0f}, {blob.v:.0f}) {where}, {rng}, {pose}"

    # -- the twist ----------------------------------------------------------------------------
    def _ramp_view(self, t: float) -> None:
        """Move :attr:`view_weight` towards 1 while :attr:`view_clear`, else towards 0, at
        ``1 / view_ramp_s`` per second of ``t`` (s): the twist stays continuous."""
        step = 0.0 if self._t_view is None else max(0.0, float(t) - self._t_view) / self.params.view_ramp_s
        self._t_view = float(t)
        target = 1.0 if self.view_clear else 0.0
        self.view_weight += max(-step, min(step, target - self.view_weight))

    def law_weight(self, t: float) -> float:
        """Share ``s`` of the pose law in the commanded twist at ``t`` (s): 0 image, 1 law."""
        if self.phase is AcquisitionPhase.LAW:
            return 1.0
        if self.phase is AcquisitionPhase.HANDOVER:
            if self.params.blend_s <= 0:
                return 1.0
            return smoothstep((t - self.t_phase) / self.params.blend_s)
        return 0.0

    def advance(self, t: float) -> list[tuple[str, str]]:
        """End the hand-over once its blend is complete; returns the phase change ``(kind, detail)``."""
        if self.phase is AcquisitionPhase.HANDOVER and self.law_weight(t) >= 1.0:
            self._enter(AcquisitionPhase.LAW, t)
            return [("acquired", "hand-over complete: the pose law alone drives the camera")]
        return []

    def twist(self, T_base_camera: np.ndarray, t: float) -> np.ndarray:
        """The image phase's camera twist (6: m/s, rad/s, camera frame) at ``t`` (s); 0 without a point."""
        p = self.params
        if self.p_base is None:
            return np.zeros(6)
        if self.t_image0 is None:
            self.t_image0 = float(t)
        T_c_b = invert(np.asarray(T_base_camera, dtype=np.float64))
        pc = T_c_b[:3, :3] @ self.p_base + T_c_b[:3, 3]
        v = p.gain * (pc - np.array([0.0, 0.0, self.target_depth_m]))
        if self.range_overestimated and v[2] > 0.0:
            v[2] = 0.0  # the block may be nearer than it looks: centre it, back off, never approach
        n = float(np.linalg.norm(pc))
        e_z = np.array([0.0, 0.0, 1.0])
        w = np.zeros(3) if n < 1e-9 else p.rotation_gain * np.cross(e_z, pc / n)
        if p.view_axis is not None and p.view_gain > 0:
            self._ramp_view(t)
            a = T_c_b[:3, :3] @ np.asarray(p.view_axis, dtype=np.float64)  # the view axis, camera frame
            w = w + self.view_weight * p.view_gain * np.cross(e_z, a)
        tau = p.smooth_start_s
        k = 1.0 if tau == 0 else 1.0 - math.exp(-max(0.0, t - self.t_image0) / tau)
        nv, nw = float(np.linalg.norm(v)), float(np.linalg.norm(w))
        cap = min(1.0, p.v_max / nv if nv > 0 else 1.0, p.omega_max / nw if nw > 0 else 1.0)
        out = np.concatenate([v, w]) * (k * cap)
        self._last_image_twist = out
        return out
