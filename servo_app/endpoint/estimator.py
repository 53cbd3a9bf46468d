"""``endpoint``: paper 2's end-point measurement from a fixed stereo head (eye-to-hand).

The head sees the coloured gripper marker and the coloured objects. Per synchronised
pair (:class:`drivers.types.StereoFrame`) this estimator reports the pre-grasp point of
the chosen object *relative to the marker*, both measured by the same two cameras
through the same head calibration ``T_base_left`` (pose of the left optical frame in the
robot base frame, m)::

    p_X      = C(T_base_left · p_left_X)                     every class X, base frame (m)
    p_goal   = p_object + (height / 2 + pregrasp_height_m) · n_up
    offset   = p_goal - p_marker + R_goal · t_cdes            ObjectPose.base_offset[:3, 3]

where ``[R_goal · R_cdes, offset]`` is ``T_base_object - p_marker`` for the loop's object
``[R_goal, p_goal] · T_cdes_object`` (``servo.T_cdes_object``; the desired "camera" -- the
marker -- is then the pre-grasp pose). ``R_goal · t_cdes`` is added in the base frame and
taken off again by the loop through FK, so it needs no vision.

with ``C`` the optional compensation (:mod:`servo_app.endpoint.compensation`, identity by
default) and ``n_up`` the table normal: the normal of the plane through the objects'
centres (``up: objects``, all objects stand on the table; averaged over the frames, since
the head and the table do not move) or the calibration's base z (``up: calibration``).
The servo loop adds the offset to the marker's FK position
(:class:`servo_app.loop.vision.VisionWorker`), so a translation error of the head
calibration cancels exactly and a rotation error to first order in the remaining
distance: the end-point closed loop. Measuring ``n_up`` from the objects removes the
rotation error from the one vector vision does not see, the pre-grasp height.

Blob centroids are not the projections of the objects' centres: an upright cylinder seen
from above and in front shows its top and front. Each centroid is first corrected by the
offset between the model silhouette's area centroid (convex hull of the projected top and
bottom outlines; the projected limb circle for the marker sphere) and the projected centre,
at the current estimate, then re-triangulated. The area centroid is quantised by the pixel
grid (a straight edge such as a cylinder side seen face-on moves it by up to half a pixel
times its share of the area -- 0.1 px of disparity is ~2 mm along the viewing ray here), so
with ``silhouette_fit: outline`` (default) the model outline is then fitted to the boundary
pixels of both blobs (:mod:`servo_app.endpoint.outline`) and the fitted centres
re-triangulated (twice for an object, once per frame for the marker). The objects' model is
a round cylinder, or a regular prism of ``object_facets`` sides (one vertex on the base x
axis): the simulator renders cylinders so, and a round model is up to 0.6 % of the radius off
such an outline. Where a blob borders a class nearer to the head (the marker in front of an
object), those pixels are left out of its fit: that boundary is an occluding contour. The
objects do not move, so each distinct pair of blobs is fitted once -- again when the table
normal its model stands along has moved by more than ``UP_REFIT_RAD`` (the first frames) --
and only until ``MAX_FITS`` full views are averaged. Two objects of one colour: the larger
blob in the left view wins (:class:`~servo_app.perception.stereo_objects.StereoObjectLocator`).

A class out of one view, or hidden (the arm in front of the marker): not found, with the
reason naming the class and the view (``marker: not in the left view``): the loop holds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, Field, field_validator, model_validator

from drivers.transforms import T_from_xyz_rpy, invert, make_T
from drivers.types import Frame, Intrinsics, StereoFrame
from servo_app.endpoint.compensation import Compensation
from servo_app.endpoint.outline import (
    boundary_band,
    camera_centre,
    fit_outline,
    outline,
    polygon_area_centroid,
    project,
    sphere_limb,
)
from servo_app.params import StageParams, expect
from servo_app.perception.registry import EstimatorContext
from servo_app.perception.stereo import projection_matrices, triangulate_points
from servo_app.perception.stereo_objects import (
    ClassPoint,
    StereoObjectLocator,
    StereoScene,
    classifier_from_colours,
)
from servo_app.perception.types import ObjectPose, PoseQuality

#: Desired gripper orientation at the pre-grasp point: flange z down (R_base_flange).
R_FLANGE_DOWN = np.diag([1.0, -1.0, -1.0])


class EndpointObject(StageParams):
    """One object the head can servo to: its class colour and height."""

    name: str = Field(..., min_length=1, description="class name (run --object)")
    rgb: tuple[int, int, int] = Field(..., description="nominal sRGB colour 0..255")
    radius: float = Field(0.025, gt=0.0, le=0.2, description="cylinder radius, m")
    height: float = Field(0.08, gt=0.0, le=0.5, description="height above the table, m")
    xy: tuple[float, float] | None = Field(
        None,
        description="where the simulator puts it (base frame, m): not used, so one YAML list serves both",
    )


class EndpointMarker(StageParams):
    """The coloured marker on the gripper (a sphere)."""

    name: str = Field("marker", min_length=1, description="class name")
    rgb: tuple[int, int, int] = Field((120, 40, 200), description="nominal sRGB colour 0..255")
    radius: float = Field(0.018, gt=0.0, le=0.1, description="sphere radius, m")
    offset: tuple[float, float, float] | None = Field(
        None, description="the simulator's mount in the flange (m): not used (the servo's hand_eye is it)"
    )


def _default_objects() -> list[EndpointObject]:
    return [
        EndpointObject(name="red", rgb=(200, 40, 35)),
        EndpointObject(name="green", rgb=(40, 160, 60)),
        EndpointObject(name="blue", rgb=(40, 70, 200)),
        EndpointObject(name="cyan", rgb=(40, 190, 200)),
    ]


class EndpointParams(StageParams):
    """``perception.endpoint``: the stereo end-point estimator (module doc)."""

    object: str | None = Field(None, description="the object to servo to (run --object); one of objects")
    objects: list[EndpointObject] = Field(default_factory=_default_objects, description="the objects")
    marker: EndpointMarker = Field(default_factory=EndpointMarker, description="the gripper marker")
    pregrasp_height_m: float = Field(
        0.10, ge=0.0, le=0.5, description="marker centre above the object's top at the pre-grasp point, m"
    )
    goal_yaw_deg: float = Field(
        0.0,
        ge=-180.0,
        le=180.0,
        description="gripper yaw about the vertical at the goal, deg (flange z down)",
    )
    T_base_left: tuple[tuple[float, ...], ...] | None = Field(
        None,
        description="head calibration: left optical frame in the base frame (4x4, m); null = the "
        "simulator's head (sim.stereo)",
    )
    head_error: tuple[float, float, float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        description="error added to T_base_left (tx ty tz m, rx ry rz deg, in the left camera frame): "
        "tests the end-point property",
    )
    up: Literal["objects", "calibration"] = Field(
        "objects", description="table normal: plane through the objects' centres, or the calibration's z"
    )
    compensation_file: str | None = Field(
        None,
        description="compensation YAML (key compensation: Compensation.to_dict()); null = none",
    )
    colour_radius: float = Field(10.0, gt=0.0, le=90.0, description="H-S circle radius of each class")
    colour_s_spread: float = Field(
        20.0,
        ge=0.0,
        le=128.0,
        description="each class stretched along S by this much either side (the S scatter of dark "
        "pixels), H-S units",
    )
    min_area_px: int = Field(15, ge=1, description="smallest blob kept, px")
    max_epipolar_px: float = Field(4.0, gt=0.0, description="largest distance from the epipolar line, px")
    silhouette_correction: bool = Field(
        True, description="correct blob centroids by the model silhouette (false: raw centroids)"
    )
    silhouette_fit: Literal["centroid", "outline"] = Field(
        "outline",
        description="centroid: the silhouette's area-centroid offset only; outline: then fit the "
        "model outline to the blobs' boundary pixels (sub-pixel)",
    )
    object_facets: int | None = Field(
        None,
        ge=3,
        le=1024,
        description="the objects are regular prisms of this many sides with a vertex on the base x "
        "axis (the simulator renders a cylinder as a 28-sided prism); null = round cylinders",
    )

    @field_validator("T_base_left")
    @classmethod
    def _matrix(cls, v: tuple[tuple[float, ...], ...] | None) -> tuple[tuple[float, ...], ...] | None:
        if v is None:
            return v
        T = np.asarray(v, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"expected a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.any(T[3] != [0, 0, 0, 1]):
            raise ValueError("expected a rigid transform (rotation block orthonormal, last row 0 0 0 1)")
        return v

    @field_validator("compensation_file")
    @classmethod
    def _readable_compensation(cls, v: str | None) -> str | None:
        """A config's file (the loader makes its path absolute) is checked before any device opens."""
        if v is not None and Path(v).is_absolute():
            try:
                read_compensation(Path(v))
            except ValueError as exc:
                raise ValueError(
                    f"got {v!r}: {exc}; expected a compensation YAML written by 'rgbd-servo calibrate "
                    "compensation' (relative paths: from the config file's directory)"
                ) from None
        return v

    @model_validator(mode="after")
    def _names(self) -> EndpointParams:
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"object names must be unique, got {names}")
        if self.marker.name in names:
            raise ValueError(f"the marker's name {self.marker.name!r} is also an object's")
        if self.object is not None and self.object not in names:
            raise ValueError(f"object {self.object!r} is not one of the objects {names}")
        return self

    def chosen(self) -> EndpointObject:
        """The object to servo to; ``ValueError`` when none is chosen."""
        for o in self.objects:
            if o.name == self.object:
                return o
        raise ValueError(
            f"no object chosen: give --object NAME (one of {[o.name for o in self.objects]}) "
            "or perception.endpoint.object"
        )

    def head(self) -> np.ndarray:
        """``T_base_left`` with ``head_error`` applied (4x4, m): what the estimator believes."""
        if self.T_base_left is None:
            raise ValueError("perception.endpoint.T_base_left: no head calibration given")
        e = np.asarray(self.head_error, dtype=np.float64)
        return np.asarray(self.T_base_left, dtype=np.float64) @ T_from_xyz_rpy(e[:3], np.radians(e[3:]))

    def R_goal(self) -> np.ndarray:
        """Desired flange orientation in the base frame: z down, turned by ``goal_yaw_deg``."""
        c, s = math.cos(math.radians(self.goal_yaw_deg)), math.sin(math.radians(self.goal_yaw_deg))
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return Rz @ R_FLANGE_DOWN


def _K(i: Intrinsics) -> np.ndarray:
    return np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])


def _fibonacci_sphere(n: int = 160) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = math.pi * (1 + 5**0.5) * k
    return np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])


#: Unit-sphere points (drawing test images, :func:`silhouette`); the estimator uses the exact limb.
_SPHERE = _fibonacci_sphere()

#: An object's blob smaller than this share of its model silhouette is partly hidden.
MIN_AREA_FRACTION = 0.85
#: A static object's frame enters its average only when both its blobs have at least this share
#: of the largest area seen for it in that view (the arm hides a little of it in the others).
FULL_AREA_FRACTION = 0.97
#: Distinct pairs of blobs fitted per object (each once): once this many full views are averaged,
#: a new one is fitted only when a blob is larger than any seen (a view less hidden).
MAX_FITS = 12
#: Views kept per object at most: beyond, the one whose blobs are the smallest share of the largest
#: seen (the most hidden) is dropped.
MAX_VIEWS = 3 * MAX_FITS
#: Points on a round outline (a cylinder's circles, a sphere's limb).
ROUND_POINTS = 64
#: Iterations of the area-centroid correction before the outline fit, and without it.
CENTROID_ITERATIONS = (1, 2)
#: Outline fits (each followed by a triangulation) per pair of blobs: a static object's (fitted once)
#: and the marker's (every frame; a second fit moves it by ~1 µm).
OUTLINE_ITERATIONS = 2
MARKER_OUTLINE_ITERATIONS = 1
#: The model areas of an object (the partly-hidden check) are recomputed when its raw point moved
#: more than this (m).
AREA_CACHE_M = 0.005


def _circle(n: int) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.column_stack([np.cos(t), np.sin(t)])


_CIRCLE = _circle(48)


def _cylinder(o: EndpointObject) -> np.ndarray:
    """Points on the top and bottom circles of upright cylinder ``o`` about its centre (z = axis, m)."""
    return prism_points(o.radius, o.height, None, 48)


def prism_points(radius: float, height: float, facets: int | None, n_round: int = ROUND_POINTS) -> np.ndarray:
    """The vertices of the top and bottom faces of an upright prism about its centre, in its own
    frame (z = axis, m): a regular ``facets``-gon with a vertex on +x, or ``n_round`` points of
    the circle (``facets`` None: a round cylinder). Their projected hull is its silhouette."""
    ring = radius * (_circle(facets) if facets is not None else _circle(n_round))
    return np.vstack([np.column_stack([ring, np.full(len(ring), z)]) for z in (-height / 2, height / 2)])


def _frame_of(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is the unit vector ``axis``."""
    x = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(axis, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


def tilt_to(up: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the base z axis to the unit vector ``up`` (base frame, 3x3): an
    upright solid's frame (x stays as close to the base x as the tilt allows)."""
    z = np.array([0.0, 0.0, 1.0])
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    axis = np.cross(z, u)
    s, c = float(np.linalg.norm(axis)), float(z @ u)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def silhouette(P: np.ndarray, points: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, float]:
    """(area centroid of the convex hull of ``points`` projected by ``P`` minus the projected
    ``centre`` (px), the hull's area (px²)).

    ``points`` (N, 3) and ``centre`` (3,) in the frame of ``P`` (3x4), m. For a convex solid, the
    hull of its projected boundary points is its silhouette.
    """
    area, c = polygon_area_centroid(outline(P, points))
    if area < 1e-9:
        return np.zeros(2), 0.0
    return c - project(P, np.asarray(centre, np.float64)[None])[0], area


#: The model's boundary points (N, 3, left frame, m) of a solid centred at ``p`` (left frame, m) as
#: seen by view 0 (left) or 1 (right).
ShapeOf = Callable[[np.ndarray, int], np.ndarray]

#: A static object's view is fitted again once the table normal moved more than this (rad) from the
#: one it was fitted with (its model stands along the normal).
UP_REFIT_RAD = 5e-4
#: Fit, re-estimate the normal, refit: at most this many passes per frame.
UP_PASSES = 4


@dataclass
class _View:
    """One distinct view of a static object: its blobs, the locator that found them, the table normal
    (base frame) it was fitted with and the fitted centre (base frame, m)."""

    point: ClassPoint
    locator: StereoObjectLocator
    up: np.ndarray
    centre: np.ndarray

    @property
    def areas(self) -> tuple[int, int]:
        return self.point.area_px


class EndpointEstimator:
    """The stereo end-point estimator (module doc). State: the averaged table normal and the objects'
    fitted centres."""

    Params: ClassVar[type[BaseModel]] = EndpointParams
    needs_depth: ClassVar[bool] = False
    uses_depth: ClassVar[bool] = False

    def __init__(
        self,
        params: EndpointParams,
        compensation: Compensation | None = None,
        T_cdes_object: np.ndarray | None = None,
    ) -> None:
        self.params = params
        self.T_cdes_object = np.eye(4) if T_cdes_object is None else np.asarray(T_cdes_object, np.float64)
        #: why this estimator cannot measure (no object chosen, no head calibration), or ""
        self.unusable = ""
        try:
            self.target = params.chosen()
            self.T_base_left = params.head()
        except ValueError as exc:
            self.unusable = f"error: {exc}"
            self.target = params.objects[0]
            self.T_base_left = np.eye(4)
        self.compensation = compensation or Compensation.identity()
        colours = {o.name: o.rgb for o in params.objects} | {params.marker.name: params.marker.rgb}
        self._classifier = classifier_from_colours(
            colours, radius=params.colour_radius, s_spread=params.colour_s_spread
        )
        self._locator: StereoObjectLocator | None = None
        self._locator_key: tuple | None = None
        self._eyes: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros(3))
        self._up_sum = np.zeros(3)
        self._objects = {o.name: o for o in params.objects}
        self._shapes = {
            o.name: prism_points(o.radius, o.height, params.object_facets) for o in params.objects
        }
        self._shape_cache: dict[tuple[str, bytes], np.ndarray] = {}
        # bumped whenever a kept view is added, dropped or refitted: the table normal is recomputed
        self._version = 0
        self._up_memo: tuple[int, np.ndarray] | None = None
        # per object, the distinct views fitted (and the keys of their blobs)
        self._seen: dict[str, list[_View]] = {}
        self._fitted: dict[str, set[tuple]] = {}
        self._areas: dict[str, tuple[np.ndarray, tuple[float, float]]] = {}
        self.last_scene: StereoScene | None = None
        #: the last estimate's corrected centres and table normal (base frame, m): keys
        #: ``object``, ``marker``, ``up``, ``goal`` (empty before the first estimate)
        self.last_points: dict[str, np.ndarray] = {}

    @classmethod
    def from_config(cls, params: BaseModel, context: EstimatorContext) -> EndpointEstimator:
        p = expect(params, EndpointParams, "endpoint")
        comp = None
        if p.compensation_file is not None:
            comp = load_compensation(Path(p.compensation_file))
        return cls(p, comp, context.T_cdes_object)

    @classmethod
    def params_for_config(cls, params: BaseModel, cfg: object) -> BaseModel:
        """``params`` with ``T_base_left`` filled from the simulator's head when the config gives none,
        and a relative ``compensation_file`` resolved against the config file's directory."""
        p = expect(params, EndpointParams, "endpoint")
        update: dict = {}
        if p.T_base_left is None:
            stereo = getattr(getattr(cfg, "sim_params", None), "stereo", None)
            if stereo is not None:  # else the estimator reports "no head calibration" on every frame
                update["T_base_left"] = tuple(
                    tuple(float(v) for v in row) for row in stereo.T_base_camera("left")
                )
        if p.compensation_file is not None and not Path(p.compensation_file).is_absolute():
            source = getattr(cfg, "source", None)
            if source and Path(str(source)).exists():
                update["compensation_file"] = str(Path(str(source)).parent / p.compensation_file)
        return p.model_copy(update=update) if update else p

    def reset(self) -> None:
        """Forget the averaged table normal and the objects seen (the next frame starts them again)."""
        self._up_sum = np.zeros(3)
        self._version += 1
        self._seen = {}
        self._fitted = {}
        self._areas = {}

    def _locator_for(self, frame: StereoFrame) -> StereoObjectLocator:
        key = (frame.intrinsics, frame.right_intrinsics, np.asarray(frame.T_left_right).tobytes())
        if self._locator is None or key != self._locator_key:
            assert frame.right_intrinsics is not None
            P1, P2 = projection_matrices(
                _K(frame.intrinsics), _K(frame.right_intrinsics), invert(frame.T_left_right)
            )
            self._locator = StereoObjectLocator(
                self._classifier,
                P1,
                P2,
                min_area_px=self.params.min_area_px,
                max_epipolar_px=self.params.max_epipolar_px,
                detect_width=min(320, frame.intrinsics.width),
            )
            self._locator_key = key
            self._eyes = (camera_centre(P1), camera_centre(P2))
            self._areas = {}
        return self._locator

    # -- geometry -------------------------------------------------------------------------------
    def to_base(self, p_left: np.ndarray) -> np.ndarray:
        """A left-optical-frame point (m) in the base frame through the head calibration and compensation."""
        T = self.T_base_left
        return self.compensation.apply(T[:3, :3] @ p_left + T[:3, 3])

    def object_shape(self, name: str, up: np.ndarray) -> ShapeOf:
        """Object ``name``'s boundary points about its centre (left frame, m) standing along ``up``
        (base frame, after the compensation: :meth:`to_base`): the same in both views."""
        key = (name, np.asarray(up, np.float64).tobytes())
        pts = self._shape_cache.get(key)
        if pts is None:
            R_base_left = self.compensation.T[:3, :3] @ self.T_base_left[:3, :3]
            pts = self._shapes[name] @ (R_base_left.T @ tilt_to(up)).T
            if len(self._shape_cache) > 64:  # the normal settles after the first frames
                self._shape_cache.clear()
            self._shape_cache[key] = pts
        return lambda p, view: p + pts

    def marker_shape(self) -> ShapeOf:
        """The marker sphere's limb as seen by each view (left frame, m)."""
        r = self.params.marker.radius
        return lambda p, view: sphere_limb(p, r, self._eyes[view], ROUND_POINTS)

    def marker_left(self, loc: StereoObjectLocator, cp: ClassPoint) -> np.ndarray:
        """The marker's centre (left frame, m) from its two blobs ``cp`` (:meth:`centre_left`)."""
        return self.centre_left(loc, cp, self.marker_shape(), MARKER_OUTLINE_ITERATIONS)

    def model_areas(
        self, loc: StereoObjectLocator, shape: ShapeOf, p_left: np.ndarray
    ) -> tuple[float, float]:
        """The solid's silhouette areas (left, right view, px²) at ``p_left`` (left frame, m)."""
        return (
            polygon_area_centroid(outline(loc.P_left, shape(p_left, 0)))[0],
            polygon_area_centroid(outline(loc.P_right, shape(p_left, 1)))[0],
        )

    def _whole(self, loc: StereoObjectLocator, cp: ClassPoint, shape: ShapeOf) -> bool:
        """Whether both blobs of ``cp`` (an object) have at least ``MIN_AREA_FRACTION`` of the model
        silhouette's area at its raw point: not partly hidden (by the arm)."""
        assert cp.p_left is not None
        cached = self._areas.get(cp.name)
        if cached is None or np.linalg.norm(cached[0] - cp.p_left) > AREA_CACHE_M:
            cached = (cp.p_left, self.model_areas(loc, shape, cp.p_left))
            self._areas[cp.name] = cached
        return all(a >= MIN_AREA_FRACTION * m for a, m in zip(cp.area_px, cached[1], strict=True))

    def centre_left(
        self,
        loc: StereoObjectLocator,
        cp: ClassPoint,
        shape: ShapeOf,
        outline_iterations: int = OUTLINE_ITERATIONS,
    ) -> np.ndarray:
        """The solid's centre (left frame, m) from its two blobs ``cp``: triangulated centroids,
        corrected by the model silhouette and, with ``silhouette_fit: outline``, its outline fitted to
        the blobs ``outline_iterations`` times (module doc)."""
        assert cp.uv_left is not None and cp.uv_right is not None, "a found class has both centroids"
        P = (loc.P_left, loc.P_right)
        obs = (np.asarray(cp.uv_left, float), np.asarray(cp.uv_right, float))
        p = triangulate_points(P[0], P[1], obs[0][None], obs[1][None])[0]
        if not self.params.silhouette_correction:
            return p
        blobs = (cp.blob_left, cp.blob_right)
        fit = self.params.silhouette_fit == "outline" and blobs[0] is not None and blobs[1] is not None
        for _ in range(CENTROID_ITERATIONS[0] if fit else CENTROID_ITERATIONS[1]):
            uv = []
            for v in (0, 1):
                _, c = polygon_area_centroid(outline(P[v], shape(p, v)))
                uv.append(obs[v] - (c - project(P[v], p[None])[0]))
            p = triangulate_points(P[0], P[1], uv[0][None], uv[1][None])[0]
        if not fit:
            return p
        bands = [boundary_band(b.mask, b.x0, b.y0, b.foreign) for b in blobs if b is not None]
        for _ in range(outline_iterations):
            uv = []
            for v in (0, 1):
                c0 = project(P[v], p[None])[0]
                uv.append(fit_outline(outline(P[v], shape(p, v)), c0, *bands[v]).centre_uv)
            p = triangulate_points(P[0], P[1], uv[0][None], uv[1][None])[0]
        return p

    def _remember(self, loc: StereoObjectLocator, cp: ClassPoint, up: np.ndarray) -> None:
        """Fit object ``cp``'s view standing along ``up`` (base frame) and keep it for its average,
        unless this pair of blobs was fitted already, or ``MAX_FITS`` full views are kept and neither
        blob is larger than any seen."""
        key = (cp.area_px, cp.uv_left, cp.uv_right)
        fitted = self._fitted.setdefault(cp.name, set())
        if key in fitted:
            return
        views = self._seen.setdefault(cp.name, [])
        a_l, a_r = cp.area_px
        if views:
            m_l, m_r = max(v.areas[0] for v in views), max(v.areas[1] for v in views)
            if a_l <= m_l and a_r <= m_r:
                full_l, full_r = FULL_AREA_FRACTION * m_l, FULL_AREA_FRACTION * m_r
                if sum(v.areas[0] >= full_l and v.areas[1] >= full_r for v in views) >= MAX_FITS:
                    return
        fitted.add(key)
        centre = self.to_base(self.centre_left(loc, cp, self.object_shape(cp.name, up)))
        views.append(_View(cp, loc, up, centre))
        self._version += 1
        if len(views) > MAX_VIEWS:
            m_l, m_r = max(v.areas[0] for v in views), max(v.areas[1] for v in views)
            views.remove(min(views, key=lambda v: min(v.areas[0] / m_l, v.areas[1] / m_r)))

    def _refit(self, up: np.ndarray) -> bool:
        """Fit again every kept view whose table normal is more than ``UP_REFIT_RAD`` from ``up`` (base
        frame); whether any was."""
        refitted = False
        for name, views in self._seen.items():
            for v in views:
                if float(np.arccos(np.clip(v.up @ up, -1.0, 1.0))) > UP_REFIT_RAD:
                    shape = self.object_shape(name, up)
                    v.centre = self.to_base(self.centre_left(v.locator, v.point, shape))
                    v.up = up
                    refitted = True
                    self._version += 1
        return refitted

    def _full(self, name: str) -> list[_View]:
        """Object ``name``'s views in which both its blobs have at least ``FULL_AREA_FRACTION`` of the
        largest area seen in that view."""
        views = self._seen.get(name) or []
        if not views:
            return []
        a_l = max(v.areas[0] for v in views)
        a_r = max(v.areas[1] for v in views)
        return [
            v
            for v in views
            if v.areas[0] >= FULL_AREA_FRACTION * a_l and v.areas[1] >= FULL_AREA_FRACTION * a_r
        ]

    def centre(self, name: str) -> np.ndarray | None:
        """Object ``name``'s centre (base frame, m) averaged over the views in which both its blobs
        have at least ``FULL_AREA_FRACTION`` of the largest area seen in that view; None if never seen.

        The head and the objects do not move, so a blob smaller than the largest is partly hidden (the
        arm passing in front) even when it passes the model check (``MIN_AREA_FRACTION``).
        """
        full = self._full(name)
        if not full:
            return None
        return np.mean([v.centre for v in full], axis=0)

    def centres(self) -> dict[str, np.ndarray]:
        """Every object seen whole so far: its averaged centre (base frame, m), see :meth:`centre`."""
        out = {}
        for name in self._seen:
            c = self.centre(name)
            if c is not None:
                out[name] = c
        return out

    def _up(self) -> np.ndarray:
        """Table normal in the base frame from the objects seen whole so far (see module doc)."""
        z = np.array([0.0, 0.0, 1.0])
        if self.params.up == "calibration":
            return z
        if self._up_memo is not None and self._up_memo[0] == self._version:
            return self._up_memo[1]
        up = self._table_normal()
        self._up_memo = (self._version, up)
        return up

    def _table_normal(self) -> np.ndarray:
        """The normal (base frame) of the table plane through the objects' centres (each at half its
        height above it), or the last one found when they do not span a plane (base z before any)."""
        z = np.array([0.0, 0.0, 1.0])
        centres = self.centres()
        names = [n for n in centres if n in self._objects]
        if len(names) >= 3:
            pts = np.array([centres[n] for n in names])
            h = np.array([self._objects[n].height / 2 for n in names])
            n = z
            for _ in range(2):  # the centres are at h/2 above the table: fit the table plane
                q = pts - h[:, None] * n
                sv = np.linalg.svd(q - q.mean(axis=0))
                if sv[1][1] < 1e-3 * np.sqrt(len(q)):  # collinear: no plane
                    break
                n = sv[2][-1] * (1.0 if sv[2][-1] @ z >= 0 else -1.0)
            else:
                self._up_sum = n
        norm = np.linalg.norm(self._up_sum)
        return self._up_sum / norm if norm > 0 else z

    # -- the estimator --------------------------------------------------------------------------
    def estimate(self, frame: Frame) -> ObjectPose:
        """The pre-grasp point relative to the marker (``ObjectPose.base_offset``), or not found with why."""
        t0 = time.perf_counter()
        if self.unusable:
            return ObjectPose.not_found(self.unusable, frame.t_host)
        if not isinstance(frame, StereoFrame):
            return ObjectPose.not_found(
                "error: the endpoint estimator needs a stereo pair (camera.params.camera: stereo)",
                frame.t_host,
            )
        loc = self._locator_for(frame)
        scene = loc.locate(frame.color, frame.right_color)
        self.last_scene = scene
        p = self.params
        need = (self.target.name, p.marker.name)
        missing = scene.missing(need)
        if missing:
            return ObjectPose.not_found(
                "not_found: " + "; ".join(missing), frame.t_host, timings_ms=dict(scene.timings_ms)
            )
        t1 = time.perf_counter()
        # table normal from the corrected centres of the objects seen whole (the head and the objects
        # do not move: each object's centre is averaged over the views it was seen whole in, see
        # centre())
        up = self._up()
        whole = set()
        for ob in p.objects:
            cp = scene.points[ob.name]
            if not cp.found or cp.p_left is None:
                continue
            if self._whole(loc, cp, self.object_shape(ob.name, up)):
                whole.add(ob.name)
                self._remember(loc, cp, up)
        # the models stand along the normal the centres give: refit until it settles (first frames)
        for _ in range(UP_PASSES):
            up = self._up()
            if not self._refit(up):
                break
        o = self.target
        po, pm = scene.points[o.name], scene.points[p.marker.name]
        if o.name not in whole:
            return ObjectPose.not_found(
                f"not_found: {o.name}: partly hidden in a view (blob smaller than "
                f"{MIN_AREA_FRACTION:.0%} of its silhouette)",
                frame.t_host,
                timings_ms=dict(scene.timings_ms),
            )
        p_obj = self.centre(o.name)
        assert p_obj is not None, "a whole object has been remembered"
        p_mk = self.to_base(self.marker_left(loc, pm))
        p_goal = p_obj + (o.height / 2 + p.pregrasp_height_m) * up
        self.last_points = {"object": p_obj, "marker": p_mk, "up": up, "goal": p_goal}
        # the loop's object is the goal pose composed with servo.T_cdes_object, so that the desired
        # "camera" (marker) pose is the pre-grasp pose: T_base_object = [R_goal, p_goal] · T_cdes_object
        R_goal = p.R_goal()
        Tc = self.T_cdes_object
        offset = make_T(R_goal @ Tc[:3, :3], p_goal - p_mk + R_goal @ Tc[:3, 3])
        timings = dict(scene.timings_ms) | {"endpoint": (time.perf_counter() - t1) * 1e3}
        timings["total"] = (time.perf_counter() - t0) * 1e3
        quality = PoseQuality(
            True,
            inliers=int(min(po.area_px) + min(pm.area_px)),
            fitness=1.0,
            rmse=max(po.epipolar_px, pm.epipolar_px),
            mask_area=int(po.area_px[0] + pm.area_px[0]),
        )
        return ObjectPose(offset.copy(), quality, frame.t_host, offset).with_timings(timings)


def read_compensation(path: Path) -> Compensation:
    """A stored compensation: YAML with key ``compensation`` (``Compensation.to_dict()``); ``ValueError``
    saying what is wrong with the file (without naming it)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict) or "compensation" not in data:
            raise ValueError("no 'compensation' mapping at its top level")
        return Compensation.from_dict(data["compensation"])
    except FileNotFoundError:
        raise ValueError("the file does not exist") from None
    except yaml.MarkedYAMLError as exc:
        where = f" at line {exc.problem_mark.line + 1}" if exc.problem_mark is not None else ""
        raise ValueError(f"not valid YAML: {exc.problem}{where}") from None
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        text = " ".join(str(exc).split())  # a YAML error spans lines
        raise ValueError(f"not a compensation file ({text})") from None


def load_compensation(path: Path) -> Compensation:
    """A stored compensation (:func:`read_compensation`); errors name the key and the file."""
    try:
        return read_compensation(path)
    except ValueError as exc:
        raise ValueError(f"perception.endpoint.compensation_file: {path}: {exc}") from None
